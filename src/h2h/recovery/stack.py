"""The per-view detections stacked on the output timeline, and the values a recovery returns."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, Skeleton, ViewKeypoints
from h2h.capture.calibration import CameraCalibration
from h2h.capture.timeline import align_streams, nearest_frame, nominal_fps
from h2h.errors import RecoveryError
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.model_fit import ModelFit

#: ``skeleton.extra`` ``(T, K)`` bool flags of the keypoints a frame's views did not triangulate:
#: filled in time (``interpolated``), from one view (``monocular``), placed by the articulated model
#: alone (``model_filled``); the overlay draws them soft.
KEYPOINT_FLAG_EXTRAS: tuple[str, ...] = ("interpolated", "monocular", "model_filled")
#: Every ``skeleton.extra`` array of a recovery that has a frame axis, and that axis: 0, one row
#: per frame (the flags, the fit's ``(T, P)`` frame parameters), or 1, one column per frame
#: (``(C, T)`` per view); the others are per clip (:func:`at_output_times` takes its frames along it).
FRAME_EXTRA_AXIS: dict[str, int] = {
    **dict.fromkeys(KEYPOINT_FLAG_EXTRAS, 0), "model_frame_params": 0, "left_right_swapped": 1,
}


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
    # the recovery at the views' rate this one was taken from (:func:`at_output_times`; None: this
    # one is the fit's): what :func:`h2h.recovery.pipeline.evaluate_recovery`'s refits run on
    fit_recovery: Recovery | None = None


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


# ----------------------------------------------------------------------------- fit rate
def capture_fps(views: Mapping[str, ViewKeypoints]) -> float:
    """The finest frame rate among the views [Hz] (their timestamps' nominal rates)."""
    return max(nominal_fps(np.asarray(v.timestamps_s, float)) for v in views.values())


def capture_rate_config(views: Mapping[str, ViewKeypoints], config: RecoveryConfig,
                        output: ViewStack) -> RecoveryConfig:
    """The options to recover at: the views' own rate when it is an integer multiple (>= 2) of the
    rate of the output timeline ``output`` (every detection enters the fit; each output instant is
    a capture instant, which :func:`at_output_times` then takes), else ``config`` itself.

    A 30 fps output of a 60 fps capture stacked only every second frame: the detections of the
    others were made and dropped, and a hand seen by one view on consecutive output frames (where
    the dropped frames had two or three) could flip in the fit (pose2sim-single, t = 1.40-1.53 s:
    the left hand turned ~120 deg and its wrist 150 mm off its 4-view body wrist; 0.88 of the label
    frames ok at 30 fps against 0.95 at 60).

    Other ratios (25 fps of 30 or 60, an ego stream at 25 fps with views at 30) keep the output
    timeline: there the last output instant can lie more than half an output period past the last
    capture-rate instant. A tolerance the user set is kept where it is tighter than half the
    capture period.
    """
    fine = capture_fps(views)
    ratio = round(fine / output.fps)
    if ratio < 2 or abs(fine - ratio * output.fps) > 1e-6 * fine:
        return config
    tol = None if config.tolerance_s is None else min(config.tolerance_s, 0.5 / fine)
    return replace(config, output_fps=fine, tolerance_s=tol)


def at_output_times(rec: Recovery, output: ViewStack) -> Recovery:
    """``rec`` (recovered on a finer timeline) at the instants of ``output``: each output frame is
    the row of the ``rec`` frame nearest to it (within the output's half period, as a detection
    frame is matched to an output instant); times, rate, ego frame index and alignment report are
    the output's. The summary keeps the fit's as ``fit_fps``, ``fit_frames`` and ``alignment_fit``,
    and the result ``rec`` itself as :attr:`Recovery.fit_recovery` (the leave-one-view-out evaluation
    refits at the fit's rate, on its frames).

    Raises:
        RuntimeError: an output instant has no ``rec`` frame within its half period (a bug: a
        caller chose a timeline that does not cover the output's; see :func:`capture_rate_config`).
    """
    t_fine = rec.stack.t_out
    idx = nearest_frame(t_fine, output.t_out)
    if np.any(np.abs(t_fine[idx] - output.t_out) > 0.5 / output.fps + 1e-9):  # a bug, not bad input
        raise RuntimeError("the capture-rate timeline does not cover the output timeline")
    sk = rec.skeleton
    extra = {k: v if k not in FRAME_EXTRA_AXIS else np.take(v, idx, axis=FRAME_EXTRA_AXIS[k])
             for k, v in sk.extra.items()}
    skel = Skeleton(
        timestamps_s=output.t_out, positions_m=sk.positions_m[idx], valid=sk.valid[idx],
        confidence=sk.confidence[idx], frame_status=sk.frame_status[idx], fps=output.fps,
        keypoint_names=sk.keypoint_names, reprojection_px=sk.reprojection_px[idx],
        views_used=sk.views_used[idx], camera_names=sk.camera_names,
        frame_status_reason=sk.frame_status_reason[idx], ego_frame_index=output.ego_frame_index,
        source=sk.source, extra=extra, session_sha256=sk.session_sha256,
    )

    def rows(st: ViewStack | None) -> ViewStack | None:
        if st is None:
            return None
        return st._replace(t_out=output.t_out, fps=output.fps, uv_px=st.uv_px[:, idx],
                           confidence=st.confidence[:, idx], landmarks_m=st.landmarks_m[:, idx],
                           row=st.row[:, idx], ego_frame_index=output.ego_frame_index,
                           alignment_report=output.alignment_report)

    fit = rec.fit
    if fit is not None:
        fit = fit._replace(theta=fit.theta[idx], positions_m=fit.positions_m[idx],
                           error_px=fit.error_px[:, idx], robust_weight=fit.robust_weight[:, idx])
    summary = dict(rec.summary)
    summary.update(frames=int(idx.size), fps=float(output.fps), alignment=output.alignment_report,
                   alignment_fit=rec.summary.get("alignment"), fit_fps=float(rec.stack.fps),
                   fit_frames=int(t_fine.size))
    return replace(rec, skeleton=skel, stack=rows(rec.stack), refine_stack=rows(rec.refine_stack), fit=fit,
                   summary=summary, fit_recovery=rec.fit_recovery or rec)
