"""The per-view detections stacked on the output timeline, and the values a recovery returns."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, Skeleton, ViewKeypoints
from h2h.capture.calibration import CameraCalibration
from h2h.capture.timeline import align_streams
from h2h.errors import RecoveryError
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.model_fit import ModelFit


class ViewStack(NamedTuple):
    """Per-view detections resampled onto the output timeline."""

    t_out: np.ndarray  # (T,)
    fps: float
    uv_px: np.ndarray  # (C, T, K, 2) NaN where missing
    confidence: np.ndarray  # (C, T, K) 0 where missing
    landmarks_m: np.ndarray  # (C, T, K, 3)
    row: np.ndarray  # (C, T) row of each view's ViewKeypoints, -1 where none
    ego_frame_index: np.ndarray  # (T,)
    alignment_report: dict


@dataclass
class Recovery:
    """Output of :func:`recover_from_views`: the skeleton plus what produced it."""

    skeleton: Skeleton
    cameras: list[CameraCalibration]
    stack: ViewStack
    bone_lengths_m: np.ndarray  # (B,)
    summary: dict[str, Any] = field(default_factory=dict)
    # what :func:`h2h.recovery.pipeline.evaluate_recovery` needs besides the above
    cameras_given: list[CameraCalibration] | None = None  # before the rotation refinement
    refine_stack: ViewStack | None = None  # the observations the refinement fitted
    refined: bool = False
    fit: ModelFit | None = None  # the articulated fit (None without the model)


@dataclass
class RecoveryResult:
    """Output of :func:`recover_session`."""

    skeleton: Skeleton
    path: Path
    summary: dict[str, Any]
    views: dict[str, ViewKeypoints]
    overlay_path: Path | None = None


# ----------------------------------------------------------------------------- stacking
def stack_views(views: Mapping[str, ViewKeypoints], config: RecoveryConfig,
                offsets_s: Mapping[str, float] | None = None,
                ego_timestamps_s: np.ndarray | None = None) -> ViewStack:
    """Resample every view's keypoints on one output timeline (nearest frame within tolerance)."""
    names = list(views)
    streams: dict[str, np.ndarray] = {}
    offsets = dict(offsets_s or {})
    ref = None
    if ego_timestamps_s is not None:
        streams["__ego__"] = np.asarray(ego_timestamps_s, float)
        offsets["__ego__"] = offsets.pop("ego", 0.0)
        ref = "__ego__"
    for n in names:
        t = np.asarray(views[n].timestamps_s, float)
        if not np.isfinite(t).all():
            raise RecoveryError(f"view {n!r}: keypoints have non-finite timestamps; re-run perception")
        streams[n] = t
    al = align_streams(streams, offsets, config.output_fps, config.tolerance_s, reference=ref)
    T, K, C = al.t_out.size, len(KEYPOINT_NAMES), len(names)
    uv = np.full((C, T, K, 2), np.nan)
    conf = np.zeros((C, T, K))
    lm = np.full((C, T, K, 3), np.nan)
    rows = np.full((C, T), -1, np.int64)
    for c, n in enumerate(names):
        v = views[n]
        idx = al.index(n)
        have = idx >= 0
        have[have] = v.status[idx[have]] == "ok"
        r = idx[have]
        rows[c, have] = r
        conf_c = v.confidence[r].astype(float)
        keep = conf_c >= config.min_confidence
        conf[c, have] = np.where(keep, conf_c, 0.0)
        uv[c, have] = np.where(keep[..., None], v.uv_px[r], np.nan)
        lm[c, have] = v.world_landmarks_m[r]
    ego_idx = al.index("__ego__") if ref else np.full(T, -1, np.int64)
    report = al.report()
    report["streams"] = {("ego" if k == "__ego__" else k): s for k, s in report["streams"].items()}
    return ViewStack(al.t_out, al.fps, uv, conf, lm, rows, ego_idx, report)


def wrist_from_hand(stack: ViewStack) -> ViewStack:
    """Use each view's hand-model wrist (where detected) as its ``{side}_wrist`` observation."""
    uv, conf = stack.uv_px.copy(), stack.confidence.copy()
    for side in ("left", "right"):
        b, h = KEYPOINT_NAMES.index(f"{side}_wrist"), KEYPOINT_NAMES.index(f"{side}_hand_wrist")
        has = stack.confidence[:, :, h] > 0  # (C, T)
        uv[:, :, b] = np.where(has[..., None], stack.uv_px[:, :, h], stack.uv_px[:, :, b])
        conf[:, :, b] = np.where(has, np.maximum(stack.confidence[:, :, h], stack.confidence[:, :, b]),
                                 stack.confidence[:, :, b])
    return stack._replace(uv_px=uv, confidence=conf)
