"""The ``skeleton.npz`` format: a compact metric 3D upper-body + hand skeleton.

This is the contract between motion recovery (producer) and retargeting (consumer).

Schema ``h2h.skeleton/1`` (all arrays; T frames, K keypoints, C exo cameras):

============================  ===========  =====================================================
key                           shape/dtype  meaning
============================  ===========  =====================================================
``schema_version``            () str       ``"h2h.skeleton/1"``
``timestamps_s``              (T,) f64     frame time in seconds, strictly increasing
``fps``                       () f64       nominal output rate (Hz)
``keypoint_names``            (K,) str     :data:`KEYPOINT_NAMES` (body first, then hands)
``positions_m``               (T, K, 3)    world frame, metres, Z up. NaN where ``valid`` is
                              f64          False (never a silent fill value)
``valid``                     (T, K) bool  the keypoint position is known
``confidence``                (T, K) f32   0..1 combined detector confidence (0 when invalid)
``reprojection_px``           (T, K) f32   mean reprojection error over views used (NaN when
                                           invalid or monocular)
``views_used``                (T, K) u32   bitmask over ``camera_names`` (bit c = camera c)
``camera_names``              (C,) str     exo camera names, in bitmask order
``frame_status``              (T,) str     one of :data:`FRAME_STATUSES`
``frame_status_reason``       (T,) str     human-readable reason ('' when ok)
``ego_frame_index``           (T,) i64     index of the matching ego video frame, -1 if none
``source``                    () str       e.g. ``"recovered"`` or ``"synthetic"``
``session_sha256``            () str       :func:`~h2h.artifacts.session.session_fingerprint` of
                                           the session it was recovered from ('' if none)
============================  ===========  =====================================================

Frame statuses:
- ``ok``: triangulated from >= 2 views.
- ``monocular``: placed from a single view (MediaPipe world landmarks + bone-length depth).
- ``interpolated``: filled across a short gap (<= 5 frames).
- ``partial``: some required keypoints (e.g. one hand) are missing.
- ``failed``: nothing usable; all keypoints invalid.

(:data:`h2h.artifacts.status.FRAME_STATUSES`.)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from h2h.artifacts.keypoints import KEYPOINT_NAMES
from h2h.artifacts.npz import load_versioned_npz, save_versioned_npz
from h2h.artifacts.status import FRAME_STATUSES
from h2h.errors import SkeletonFormatError

SCHEMA_VERSION = "h2h.skeleton/1"


def points_finite(points: np.ndarray) -> np.ndarray:
    """``(...)`` bool: every coordinate of each ``points (..., 3)`` point is finite.

    ``np.isfinite(points).all(axis=-1)`` gives the same; the reduction over an axis of 3 costs
    ~7x the CPU of the three strided comparisons (a 1,800 x 57 skeleton: ~4 vs ~0.6 ms).
    """
    return np.isfinite(points[..., 0]) & np.isfinite(points[..., 1]) & np.isfinite(points[..., 2])


@dataclass
class Skeleton:
    """In-memory skeleton; see the module docstring for the meaning of each field."""

    timestamps_s: np.ndarray  # (T,)
    positions_m: np.ndarray  # (T, K, 3)
    valid: np.ndarray  # (T, K)
    confidence: np.ndarray  # (T, K)
    frame_status: np.ndarray  # (T,)
    fps: float
    keypoint_names: tuple[str, ...] = KEYPOINT_NAMES
    reprojection_px: np.ndarray | None = None  # (T, K)
    views_used: np.ndarray | None = None  # (T, K)
    camera_names: tuple[str, ...] = ()
    frame_status_reason: np.ndarray | None = None  # (T,)
    ego_frame_index: np.ndarray | None = None  # (T,)
    source: str = "recovered"
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    session_sha256: str = ""  # the session it was recovered from ('' = not bound to one)

    def __post_init__(self) -> None:
        T = len(self.timestamps_s)
        K = len(self.keypoint_names)
        self.timestamps_s = np.asarray(self.timestamps_s, dtype=np.float64)
        self.positions_m = np.asarray(self.positions_m, dtype=np.float64)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.confidence = np.asarray(self.confidence, dtype=np.float32)
        self.frame_status = np.asarray(self.frame_status, dtype=str)
        if self.reprojection_px is None:
            self.reprojection_px = np.full((T, K), np.nan, np.float32)
        if self.views_used is None:
            self.views_used = np.zeros((T, K), np.uint32)
        if self.frame_status_reason is None:
            self.frame_status_reason = np.full(T, "", dtype=object).astype(str)
        if self.ego_frame_index is None:
            self.ego_frame_index = np.full(T, -1, np.int64)
        self.validate()

    @property
    def num_frames(self) -> int:
        return len(self.timestamps_s)

    def validate(self) -> None:
        """Check shapes, NaN/valid consistency, statuses and plausible metric units."""
        T, K = len(self.timestamps_s), len(self.keypoint_names)
        if T == 0:
            raise SkeletonFormatError("skeleton has no frames (empty clip); record a longer clip")
        expect = {
            "positions_m": (T, K, 3),
            "valid": (T, K),
            "confidence": (T, K),
            "reprojection_px": (T, K),
            "views_used": (T, K),
            "frame_status": (T,),
            "frame_status_reason": (T,),
            "ego_frame_index": (T,),
        }
        for key, shape in expect.items():
            got = np.shape(getattr(self, key))
            if got != shape:
                raise SkeletonFormatError(f"skeleton field {key!r} has shape {got}, expected {shape}")
        if T > 1 and not np.all(np.diff(self.timestamps_s) > 0):
            raise SkeletonFormatError("skeleton timestamps_s must be strictly increasing")
        if np.any(self.valid & ~points_finite(self.positions_m)):
            raise SkeletonFormatError("skeleton has valid keypoints with non-finite positions")
        bad = set(np.unique(self.frame_status)) - set(FRAME_STATUSES)
        if bad:
            raise SkeletonFormatError(f"unknown frame_status values {sorted(bad)}; use {FRAME_STATUSES}")
        check_metric_units(self)

    def save(self, path: str | os.PathLike, compressed: bool = True) -> Path:
        """Write atomically as ``skeleton.npz`` (schema :data:`SCHEMA_VERSION`; ``compressed``: deflate)."""
        positions = np.where(self.valid[..., None], self.positions_m, np.nan)
        arrays = dict(
            timestamps_s=self.timestamps_s,
            fps=np.array(float(self.fps)),
            keypoint_names=np.array(self.keypoint_names, dtype=str),
            positions_m=positions,
            valid=self.valid,
            confidence=self.confidence.astype(np.float32),
            reprojection_px=np.asarray(self.reprojection_px, np.float32),
            views_used=np.asarray(self.views_used, np.uint32),
            camera_names=np.array(self.camera_names, dtype=str),
            frame_status=self.frame_status.astype(str),
            frame_status_reason=np.asarray(self.frame_status_reason).astype(str),
            ego_frame_index=np.asarray(self.ego_frame_index, np.int64),
            source=np.array(self.source),
            session_sha256=np.array(self.session_sha256),
        )
        for k, v in self.extra.items():
            arrays[f"extra_{k}"] = v
        return save_versioned_npz(path, SCHEMA_VERSION, arrays, compressed=compressed)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Skeleton:
        """Read and validate a ``skeleton.npz``; raises :class:`SkeletonFormatError`."""
        data = load_versioned_npz(
            path, SCHEMA_VERSION,
            ("timestamps_s", "fps", "keypoint_names", "positions_m", "valid", "confidence", "frame_status"),
            SkeletonFormatError, "skeleton", "re-run `h2h recover` to regenerate it",
        )
        names = tuple(str(n) for n in data["keypoint_names"])
        extra = {k[len("extra_"):]: v for k, v in data.items() if k.startswith("extra_")}
        opt = {k: data[k] for k in ("reprojection_px", "views_used", "frame_status_reason",
                                     "ego_frame_index") if k in data}
        return cls(
            timestamps_s=data["timestamps_s"],
            positions_m=data["positions_m"],
            valid=data["valid"],
            confidence=data["confidence"],
            frame_status=data["frame_status"],
            fps=float(data["fps"]),
            keypoint_names=names,
            camera_names=tuple(str(n) for n in data["camera_names"]) if "camera_names" in data else (),
            source=str(data["source"]) if "source" in data else "recovered",
            extra=extra,
            session_sha256=str(data["session_sha256"]) if "session_sha256" in data else "",
            **opt,
        )


# Plausible adult bone lengths in metres: (keypoint a, keypoint b, min, max).
_UNIT_BONES = (
    ("left_shoulder", "right_shoulder", 0.15, 0.7),
    ("left_shoulder", "left_elbow", 0.12, 0.6),
    ("right_shoulder", "right_elbow", 0.12, 0.6),
    ("left_elbow", "left_wrist", 0.1, 0.6),
    ("right_elbow", "right_wrist", 0.1, 0.6),
    ("left_hand_wrist", "left_hand_middle_mcp", 0.03, 0.2),
    ("right_hand_wrist", "right_hand_middle_mcp", 0.03, 0.2),
)


def check_metric_units(skel: Skeleton) -> None:
    """Raise :class:`SkeletonFormatError` when bone lengths look like mm or cm, not metres."""
    names = list(skel.keypoint_names)
    ratios = []
    for a, b, lo, hi in _UNIT_BONES:
        if a not in names or b not in names:
            continue
        ia, ib = names.index(a), names.index(b)
        ok = skel.valid[:, ia] & skel.valid[:, ib]
        if not ok.any():
            continue
        d = skel.positions_m[ok, ia] - skel.positions_m[ok, ib]
        length = float(np.median(np.linalg.norm(d, axis=-1)))
        ratios.append((a, b, length, lo, hi))
    if not ratios:
        return
    lengths = np.array([r[2] for r in ratios])
    lows = np.array([r[3] for r in ratios])
    highs = np.array([r[4] for r in ratios])
    if np.median(lengths / highs) > 10:
        unit = "millimetres" if np.median(lengths / highs) > 300 else "centimetres"
        a, b, length, *_ = ratios[0]
        raise SkeletonFormatError(
            f"bone lengths look like {unit}, not metres (median {a}-{b} = {length:.3g}); "
            "convert positions to metres before saving"
        )
    if np.median(lengths / lows) < 0.1:
        raise SkeletonFormatError(
            f"bone lengths are implausibly small for metres (e.g. {ratios[0][2]:.3g}); check the units"
        )
