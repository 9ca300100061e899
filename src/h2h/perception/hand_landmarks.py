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

Crops. :class:`HandCrops` keeps, during the first pass, the image region around each pose wrist
whose hand was not found, so the second pass (:mod:`h2h.recovery.redetect`) can run the model on
those frames without decoding the video again (an H.264 frame costs ~7 ms CPU at 1080x1920, and a
late frame is decoded from its keyframe on). :meth:`HandLandmarkModel.detect` takes such a crop with
its origin and gives the same landmarks as on the whole frame (the crop's sampling footprint is
checked first: :meth:`HandCrops.region`).

Output. ``None`` when the model says no hand is present (its own presence threshold, 0.5);
otherwise ``(uv_px (21, 2), world_m (21, 3), score)`` in :data:`~h2h.artifacts.HAND_KEYPOINTS`
order. ``score`` is the model's handedness score, as the first-pass hand stage reports it
(:class:`h2h.perception.mediapipe_backend.HandStage`); the side itself is ignored (it assumes a
mirrored selfie image).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.artifacts import BODY_KEYPOINTS, HAND_KEYPOINTS, hand_slice
from h2h.native_log import quiet_native_logs
from h2h.perception.mediapipe_backend import HAND_INPUT_PX, _hand_indices, _landmarks_array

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


def warp_box(image: np.ndarray, box: HandBox, out_px: int, origin_px: tuple[int, int] = (0, 0)):
    """``(crop (out_px, out_px, 3), M (2, 3) full-image px -> crop px)`` of ``box``.

    ``image`` holds the frame's pixels from ``origin_px`` (x, y) on: the whole frame (origin
    (0, 0)) or a part of it (a :meth:`HandCrops.region`). The warp always reads the same part of
    the frame, the box's footprint (:func:`box_footprint`) cut to the image, with its sampling grid
    shifted to that part's corner: OpenCV's warp computes source points in float32, whose rounding
    depends on where the source image starts, so the whole frame and any part that holds the
    footprint give the same crop, to the bit.
    """
    import cv2

    M = _affine(box, out_px)
    lo, hi = box_footprint(box, out_px)
    ox, oy = int(origin_px[0]), int(origin_px[1])
    h, w = image.shape[:2]
    x0, y0 = max(int(lo[0]), ox), max(int(lo[1]), oy)
    x1, y1 = min(int(hi[0]) + 1, ox + w), min(int(hi[1]) + 1, oy + h)
    if x1 <= x0 or y1 <= y0:  # the box lies off the image: only the constant border
        return np.zeros((out_px, out_px) + image.shape[2:], image.dtype), M
    part = image[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
    Minv = cv2.invertAffineTransform(M)  # crop px -> full-image px
    Minv[:, 2] -= (x0, y0)
    crop = cv2.warpAffine(part, Minv, (out_px, out_px), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT)
    return crop, M


def box_footprint(box: HandBox, out_px: int) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` (2,) each: the full-image pixels a warp of ``box`` samples lie in [lo, hi]
    (bilinear: both neighbours of each output pixel's source point, one pixel of margin)."""
    import cv2

    Minv = cv2.invertAffineTransform(_affine(box, out_px))
    q = np.array([[0, 0], [out_px - 1, 0], [0, out_px - 1], [out_px - 1, out_px - 1]], np.float64)
    p = q @ Minv[:, :2].T + Minv[:, 2]  # (4, 2) source points of the corner pixels
    return np.floor(p.min(0)) - 1.0, np.ceil(p.max(0)) + 1.0


#: :meth:`HandCrops.keep`'s body keypoints (indices in BODY_KEYPOINTS, resolved once).
_SHOULDERS = [BODY_KEYPOINTS.index("left_shoulder"), BODY_KEYPOINTS.index("right_shoulder")]
_WRIST_ELBOW = {
    side: (BODY_KEYPOINTS.index(f"{side}_wrist"), BODY_KEYPOINTS.index(f"{side}_elbow"))
    for side in ("left", "right")
}


class HandCrops:
    """The image around each pose wrist whose hand a view's first pass did not find.

    Kept per ``(frame_index, side)`` (the view's own left / right label) as the frame's pixels in a
    square of half-side ``max(reach_forearms * forearm, reach_shoulders * shoulder width,
    min_reach_px)`` about the pose wrist, clipped to the image; frames without a pose wrist on that
    side get none. At most ``budget_mb`` MiB are kept (first come); :attr:`dropped` counts the
    crops the budget left out. Those frames, and boxes that reach outside their crop, are decoded
    again by the second pass.
    """

    def __init__(self, budget_mb: float = 128.0, reach_forearms: float = 2.0, reach_shoulders: float = 1.25,
                 min_reach_px: float = 96.0):
        self.budget_bytes = int(budget_mb * 2**20)
        self.reach_forearms = reach_forearms
        self.reach_shoulders = reach_shoulders
        self.min_reach_px = min_reach_px
        self.crops: dict[tuple[int, str], tuple[tuple[int, int], np.ndarray]] = {}
        self.image_size: tuple[int, int] | None = None  # (W, H)
        self.nbytes = 0
        self.dropped = 0

    def keep(self, frame_index: int, rgb: np.ndarray, uv_px: np.ndarray, confidence: np.ndarray) -> None:
        """Keep the wrist regions of the sides whose hand has no keypoint in this frame's detection."""
        H, W = rgb.shape[:2]
        self.image_size = (W, H)
        sh = _SHOULDERS
        seen = (confidence > 0) & np.isfinite(uv_px).all(axis=1)  # (K,)
        shoulder_px = float(np.linalg.norm(uv_px[sh[0]] - uv_px[sh[1]])) if seen[sh].all() else 0.0
        for side in ("left", "right"):
            w, e = _WRIST_ELBOW[side]
            if confidence[hand_slice(side)].max() > 0 or not seen[w]:
                continue
            forearm_px = float(np.linalg.norm(uv_px[w] - uv_px[e])) if seen[e] else 0.0
            reach = max(self.reach_forearms * forearm_px, self.reach_shoulders * shoulder_px,
                        self.min_reach_px)
            (u, v) = (float(c) for c in uv_px[w])
            x0, y0 = max(int(np.floor(u - reach)), 0), max(int(np.floor(v - reach)), 0)
            x1, y1 = min(int(np.ceil(u + reach)) + 1, W), min(int(np.ceil(v + reach)) + 1, H)
            if x1 <= x0 or y1 <= y0:
                continue
            size = (x1 - x0) * (y1 - y0) * rgb.shape[2]
            if self.nbytes + size > self.budget_bytes:
                self.dropped += 1
                continue
            self.crops[(int(frame_index), side)] = ((x0, y0), rgb[y0:y1, x0:x1].copy())
            self.nbytes += size

    def region(self, frame_index: int, side: str, box: HandBox, out_px: int
               ) -> tuple[np.ndarray, tuple[int, int]] | None:
        """``(crop, origin_px)`` holding everything a warp of ``box`` samples, or None.

        A footprint past the image's edge is fine where the crop ends at that edge too (both
        warps sample the constant border there)."""
        kept = self.crops.get((int(frame_index), side))
        if kept is None or self.image_size is None:
            return None
        (x0, y0), crop = kept
        x1, y1 = x0 + crop.shape[1], y0 + crop.shape[0]
        W, H = self.image_size
        lo, hi = box_footprint(box, out_px)
        inside = ((lo[0] >= x0 or x0 == 0) and (lo[1] >= y0 or y0 == 0)
                  and (hi[0] <= x1 - 1 or x1 == W) and (hi[1] <= y1 - 1 or y1 == H))
        return (crop, (x0, y0)) if inside else None


class HandLandmarkModel:
    """MediaPipe's hand landmark model on caller-given boxes (``model_complexity`` 0 or 1)."""

    def __init__(self, model_complexity: int = 1, input_px: int = HAND_INPUT_PX):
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

    def detect(self, rgb: np.ndarray, box: HandBox, origin_px: tuple[int, int] = (0, 0)
               ) -> tuple[np.ndarray, np.ndarray, float] | None:
        """21 landmarks in ``box`` of the (H, W, 3) uint8 RGB frame, or None (no hand there).

        ``rgb`` may be a part of the frame whose top-left pixel is the frame's ``origin_px`` (a
        :meth:`HandCrops.region`); ``box`` and the landmarks are in full-frame pixels either way."""
        crop, M = warp_box(rgb, box, self.input_px, origin_px)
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
