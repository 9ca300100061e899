"""The MediaPipe hand *landmark* model on a hand region given by the caller (no palm detector).

MediaPipe Hands finds a hand in two steps: a palm detector proposes a rotated box, then the
landmark model (``hand_landmark_{lite,full}.tflite``, bundled) places the 21 landmarks in that
box. When the palm detector misses (motion blur, a hand seen edge-on, a crop around a wrong pose
wrist) the landmark model never runs. Recovery knows better where the hand is once the 3D model
is fitted: :class:`HandLandmarkModel` runs the landmark model alone, through MediaPipe's own
``HandLandmarkCpu`` subgraph, on a box the caller predicts.

Box. :func:`hand_box_from_keypoints` builds it from 21 predicted 2D hand keypoints the way
MediaPipe's tracking builds the next frame's box from the last landmarks: rotated so the wrist
-> middle-MCP direction points up, the bounding box of the palm and the proximal finger joints in
that frame, scaled 2x, shifted 0.1 of its side towards the fingers, made square.

The crop is cut here (``cv2.warpAffine``, rotation included), so the subgraph sees an upright
square image and its landmarks map back to full-image pixels through the inverse of that affine
map exactly.

Output. ``None`` when the model says no hand is present (its own presence threshold, 0.5);
otherwise ``(uv_px (21, 2), world_m (21, 3), score)`` in :data:`~h2h.artifacts.HAND_KEYPOINTS`
order. ``score`` is the model's handedness score, as the first-pass hand stage reports it
(:class:`h2h.perception.mediapipe_backend.HandStage`); the side itself is ignored (it assumes a
mirrored selfie image).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.artifacts import HAND_KEYPOINTS
from h2h.native_log import quiet_native_logs
from h2h.perception.mediapipe_backend import _hand_indices, _landmarks_array

#: Hand keypoints the box is built from (MediaPipe's landmarks-to-rect subset: palm + PIPs).
_BOX_POINTS = tuple(HAND_KEYPOINTS.index(n) for n in (
    "wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "index_mcp", "index_pip", "middle_mcp", "middle_pip",
    "ring_mcp", "ring_pip", "pinky_mcp", "pinky_pip"))
_WRIST, _MIDDLE_MCP = HAND_KEYPOINTS.index("wrist"), HAND_KEYPOINTS.index("middle_mcp")

_GRAPH = """
input_stream: "IMAGE:image"
input_stream: "ROI:roi"
output_stream: "LANDMARKS:landmarks"
output_stream: "WORLD_LANDMARKS:world_landmarks"
output_stream: "HANDEDNESS:handedness"
node {
  calculator: "HandLandmarkCpu"
  input_stream: "IMAGE:image"
  input_stream: "ROI:roi"
  input_side_packet: "MODEL_COMPLEXITY:model_complexity"
  output_stream: "LANDMARKS:landmarks"
  output_stream: "WORLD_LANDMARKS:world_landmarks"
  output_stream: "HANDEDNESS:handedness"
}
"""


class HandBox(NamedTuple):
    """A rotated square in full-image pixels: centre, side, and the angle that turns it upright."""

    center_px: np.ndarray  # (2,)
    side_px: float
    rotation_rad: float  # the image is rotated by this (counter-clockwise) to make the hand point up


def hand_box_from_keypoints(uv_px: np.ndarray, scale: float = 2.0, shift: float = -0.1) -> HandBox:
    """MediaPipe's tracking box of a hand from its 21 (predicted) 2D keypoints [px]."""
    uv = np.asarray(uv_px, float)
    d = uv[_MIDDLE_MCP] - uv[_WRIST]
    # angle of the wrist -> middle MCP direction from "up" (-v), counter-clockwise positive
    rot = float(np.arctan2(d[0], -d[1]))
    c, s = np.cos(rot), np.sin(rot)
    R = np.array([[c, s], [-s, c]])  # image -> hand-upright frame (rotates d onto -v)
    p = (uv[list(_BOX_POINTS)] - uv[_WRIST]) @ R.T
    lo, hi = p.min(0), p.max(0)
    center_up = 0.5 * (lo + hi)
    side = scale * float(max(hi - lo))
    center_up = center_up + np.array([0.0, shift * side])  # towards the fingers (-v when upright)
    center = uv[_WRIST] + center_up @ R  # back to the image
    return HandBox(center, max(side, 1.0), rot)


def _affine(box: HandBox, out_px: int) -> np.ndarray:
    """(2, 3) map full-image px -> crop px: rotate by ``box.rotation_rad`` about the centre, scale."""
    k = out_px / box.side_px
    c, s = np.cos(box.rotation_rad), np.sin(box.rotation_rad)
    A = k * np.array([[c, s], [-s, c]])
    b = 0.5 * out_px - A @ box.center_px
    return np.concatenate([A, b[:, None]], axis=1)


class HandLandmarkModel:
    """MediaPipe's hand landmark model on caller-given boxes (``model_complexity`` 0 or 1)."""

    def __init__(self, model_complexity: int = 1, input_px: int = 224):
        from google.protobuf import text_format
        from mediapipe.framework import calculator_pb2
        from mediapipe.framework.formats import rect_pb2
        from mediapipe.python.solution_base import SolutionBase

        self.input_px = input_px
        self._idx = _hand_indices()
        self._full_roi = rect_pb2.NormalizedRect(x_center=0.5, y_center=0.5, width=1.0, height=1.0)
        graph = text_format.Parse(_GRAPH, calculator_pb2.CalculatorGraphConfig())
        with quiet_native_logs():
            self._graph = SolutionBase(graph_config=graph, side_inputs={"model_complexity": model_complexity},
                                       outputs=["landmarks", "world_landmarks", "handedness"])

    def detect(self, rgb: np.ndarray, box: HandBox) -> tuple[np.ndarray, np.ndarray, float] | None:
        """21 landmarks in ``box`` of the (H, W, 3) uint8 RGB frame, or None (no hand there)."""
        import cv2

        M = _affine(box, self.input_px)
        crop = cv2.warpAffine(rgb, M, (self.input_px, self.input_px), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT)
        with quiet_native_logs():
            res = self._graph.process({"image": crop, "roi": self._full_roi})
        if res.landmarks is None:
            return None
        lm = _landmarks_array(res.landmarks.landmark, with_visibility=False)[self._idx]  # (21, 4)
        crop_px = lm[:, :2] * self.input_px  # (21, 2)
        A, b = M[:, :2], M[:, 2]
        uv = (crop_px - b) @ np.linalg.inv(A).T  # crop px -> full-image px
        world = np.full((len(HAND_KEYPOINTS), 3), np.nan)
        if res.world_landmarks is not None:
            world = _landmarks_array(res.world_landmarks.landmark, with_visibility=False)[self._idx, :3]
        score = 1.0
        if res.handedness is not None and res.handedness.classification:
            score = float(res.handedness.classification[0].score)
        return uv, world, min(max(score, 1e-3), 1.0)

    def close(self) -> None:
        with quiet_native_logs():
            self._graph.close()
