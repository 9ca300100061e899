"""``ViewKeypoints``: the 2D keypoints of one exo view, and its own npz format.

This is the contract between perception (producer) and recovery (consumer).

Schema ``h2h.keypoints2d/1`` (T frames of one camera, K = 57 :data:`KEYPOINT_NAMES`):

=========================  ===========  ========================================================
key                        shape/dtype  meaning
=========================  ===========  ========================================================
``schema_version``         () str       ``"h2h.keypoints2d/1"``
``camera``                 () str       camera name (as in the calibration)
``image_size``             (2,) i64     ``(width, height)`` in pixels of the full image
``frame_index``            (T,) i64     index of the frame in the decoded video stream
``timestamps_s``           (T,) f64     presentation time of the frame in seconds
``keypoint_names``         (K,) str     :data:`KEYPOINT_NAMES` (body 15, left hand 21, right 21)
``uv_px``                  (T, K, 2)    full-image pixel coordinates (x right, y down; pixel
                           f32          centres at integers). NaN where ``confidence == 0``
``confidence``             (T, K) f32   0..1; 0 = not detected (or rejected by the mask)
``world_landmarks_m``      (T, K, 3)    MediaPipe-style world landmarks in metres, hip-centred,
                           f32          camera-aligned axes (x right, y down, z away from the
                                        camera). Hands are placed relative to the pose wrist.
                                        NaN where unknown
``box_xyxy``               (T, 4) f32   demonstrator box ``(x0, y0, x1, y1)`` in pixels; NaN when
                                        no demonstrator in the frame
``status``                 (T,) str     one of :data:`VIEW_STATUSES`
``status_reason``          (T,) str     human-readable reason ('' when ok)
``rejected_by_mask``       (T, K) bool  a detection existed but fell outside the person mask
``source``                 () str       e.g. ``"mediapipe_holistic"``, ``"coco_wholebody"``,
                                        ``"synthetic"``
=========================  ===========  ========================================================

Frame statuses:
- ``ok``: the demonstrator's body was detected (hands may still be missing: see ``confidence``).
- ``no_person``: nobody was found in the search region.
- ``lost``: a person was found but it is not the tracked demonstrator (identity jump).
- ``rejected_by_mask``: the body detection falls mostly outside the demonstrator's mask.
- ``skipped``: the frame was not processed (e.g. outside the requested range).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from h2h.artifacts.keypoints import BODY_KEYPOINTS, KEYPOINT_NAMES, hand_slice
from h2h.artifacts.npz import load_versioned_npz, save_versioned_npz
from h2h.artifacts.status import VIEW_STATUSES
from h2h.errors import KeypointsFormatError

SCHEMA_VERSION = "h2h.keypoints2d/1"

#: Number of keypoints K (57): 15 body, 21 left hand, 21 right hand.
NUM_KEYPOINTS = len(KEYPOINT_NAMES)
BODY_SLICE = slice(0, len(BODY_KEYPOINTS))



@dataclass
class ViewKeypoints:
    """2D keypoints of the demonstrator in one view; see the module docstring for each field.

    Construct with :meth:`empty` and fill frame by frame, or with all arrays at once.
    """

    camera: str
    image_size: tuple[int, int]  # (width, height) px
    frame_index: np.ndarray  # (T,)
    timestamps_s: np.ndarray  # (T,)
    uv_px: np.ndarray  # (T, K, 2)
    confidence: np.ndarray  # (T, K)
    world_landmarks_m: np.ndarray  # (T, K, 3)
    box_xyxy: np.ndarray  # (T, 4)
    status: np.ndarray  # (T,)
    status_reason: np.ndarray | None = None  # (T,)
    rejected_by_mask: np.ndarray | None = None  # (T, K)
    keypoint_names: tuple[str, ...] = KEYPOINT_NAMES
    source: str = "mediapipe_holistic"
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        T = len(self.frame_index)
        K = len(self.keypoint_names)
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))
        self.frame_index = np.asarray(self.frame_index, np.int64)
        self.timestamps_s = np.asarray(self.timestamps_s, np.float64)
        self.uv_px = np.asarray(self.uv_px, np.float32)
        self.confidence = np.asarray(self.confidence, np.float32)
        self.world_landmarks_m = np.asarray(self.world_landmarks_m, np.float32)
        self.box_xyxy = np.asarray(self.box_xyxy, np.float32)
        self.status = np.asarray(self.status).astype(str)
        if self.status_reason is None:
            self.status_reason = np.full(T, "", dtype=object).astype(str)
        self.status_reason = np.asarray(self.status_reason).astype(str)
        if self.rejected_by_mask is None:
            self.rejected_by_mask = np.zeros((T, K), bool)
        self.rejected_by_mask = np.asarray(self.rejected_by_mask, bool)
        self.validate()

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(
        cls, camera: str, image_size: tuple[int, int], num_frames: int, source: str = "mediapipe_holistic"
    ) -> ViewKeypoints:
        """All-missing keypoints for ``num_frames`` frames (status ``skipped``), to be filled in."""
        T, K = num_frames, NUM_KEYPOINTS
        return cls(
            camera=camera,
            image_size=image_size,
            frame_index=np.arange(T, dtype=np.int64),
            timestamps_s=np.full(T, np.nan),
            uv_px=np.full((T, K, 2), np.nan, np.float32),
            confidence=np.zeros((T, K), np.float32),
            world_landmarks_m=np.full((T, K, 3), np.nan, np.float32),
            box_xyxy=np.full((T, 4), np.nan, np.float32),
            status=np.full(T, "skipped", dtype="<U16"),
            status_reason=np.full(T, "", dtype="<U64"),
            source=source,
        )

    @property
    def num_frames(self) -> int:
        return len(self.frame_index)

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Check shapes, statuses, and that uv is NaN exactly where confidence is 0."""
        T, K = len(self.frame_index), len(self.keypoint_names)
        expect = {
            "timestamps_s": (T,),
            "uv_px": (T, K, 2),
            "confidence": (T, K),
            "world_landmarks_m": (T, K, 3),
            "box_xyxy": (T, 4),
            "status": (T,),
            "status_reason": (T,),
            "rejected_by_mask": (T, K),
        }
        for key, shape in expect.items():
            got = np.shape(getattr(self, key))
            if got != shape:
                raise KeypointsFormatError(f"keypoints field {key!r} has shape {got}, expected {shape}")
        bad = set(np.unique(self.status)) - set(VIEW_STATUSES)
        if bad:
            raise KeypointsFormatError(f"unknown keypoint frame status {sorted(bad)}; use {VIEW_STATUSES}")
        if np.any((self.confidence < 0) | (self.confidence > 1)):
            raise KeypointsFormatError("keypoint confidence must lie in [0, 1]")
        detected = self.confidence > 0
        finite = np.isfinite(self.uv_px).all(axis=-1)
        if np.any(detected & ~finite):
            raise KeypointsFormatError("keypoints with confidence > 0 must have finite uv_px")
        if np.any(~detected & finite):
            raise KeypointsFormatError("keypoints with confidence 0 must have NaN uv_px (never a fill value)")

    # ------------------------------------------------------------------ summaries
    def detection_rate(self) -> dict[str, float]:
        """Fraction of frames where the body (both shoulders), left and right hand were detected.

        A hand counts as detected when its wrist landmark (``*_hand_wrist``) has confidence > 0.
        """
        names = list(self.keypoint_names)
        T = max(self.num_frames, 1)
        sh = [names.index("left_shoulder"), names.index("right_shoulder")]
        body = (self.confidence[:, sh] > 0).all(axis=1)
        left = self.confidence[:, hand_slice("left").start] > 0
        right = self.confidence[:, hand_slice("right").start] > 0
        return {
            "body": float(body.sum() / T),
            "left_hand": float(left.sum() / T),
            "right_hand": float(right.sum() / T),
        }

    # ------------------------------------------------------------------ io
    def save(self, path: str | os.PathLike) -> Path:
        """Write atomically as npz (schema :data:`SCHEMA_VERSION`)."""
        arrays = dict(
            camera=np.array(self.camera),
            image_size=np.array(self.image_size, np.int64),
            frame_index=self.frame_index,
            timestamps_s=self.timestamps_s,
            keypoint_names=np.array(self.keypoint_names, dtype=str),
            uv_px=self.uv_px,
            confidence=self.confidence,
            world_landmarks_m=self.world_landmarks_m,
            box_xyxy=self.box_xyxy,
            status=self.status.astype(str),
            status_reason=self.status_reason.astype(str),
            rejected_by_mask=self.rejected_by_mask,
            source=np.array(self.source),
        )
        for k, v in self.extra.items():
            arrays[f"extra_{k}"] = np.asarray(v)
        return save_versioned_npz(path, SCHEMA_VERSION, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ViewKeypoints:
        """Read and validate a keypoints npz written by :meth:`save`."""
        data = load_versioned_npz(
            path, SCHEMA_VERSION,
            ("camera", "image_size", "frame_index", "timestamps_s", "keypoint_names", "uv_px", "confidence",
             "world_landmarks_m", "box_xyxy", "status"),
            KeypointsFormatError, "keypoints", "re-run perception or import the keypoints again",
        )
        names = tuple(str(n) for n in data["keypoint_names"])
        if names != KEYPOINT_NAMES:
            raise KeypointsFormatError(
                f"{path} has keypoint names {names[:3]}...; expected KEYPOINT_NAMES"
            )
        extra = {k[len("extra_") :]: v for k, v in data.items() if k.startswith("extra_")}
        return cls(
            camera=str(data["camera"]),
            image_size=tuple(int(v) for v in data["image_size"]),
            frame_index=data["frame_index"],
            timestamps_s=data["timestamps_s"],
            uv_px=data["uv_px"],
            confidence=data["confidence"],
            world_landmarks_m=data["world_landmarks_m"],
            box_xyxy=data["box_xyxy"],
            status=data["status"],
            status_reason=data["status_reason"] if "status_reason" in data else None,
            rejected_by_mask=data["rejected_by_mask"] if "rejected_by_mask" in data else None,
            keypoint_names=names,
            source=str(data["source"]) if "source" in data else "unknown",
            extra=extra,
        )
