"""Motion recovery: synchronized exo views -> metric 3D skeleton (``skeleton.npz``).

Entry points:

- :func:`recover_from_views` turns per-view 2D keypoints (PERCEPTION's ``ViewKeypoints``) and a
  calibration into a :class:`~h2h.artifacts.Skeleton`. Pure numpy/OpenCV; used for
  synthetic data, precomputed keypoints, and by the functions below.
- :func:`recover_at_output_rate`: :func:`recover_from_views` and the second hand pass
  (:func:`redetect_and_refit`) on every detected frame (at the views' own rate when it is an
  integer multiple of the output rate), then the output instants.
- :func:`detect_and_recover`: decode and detect every exo view (views spread over ``workers``
  processes), then :func:`recover_at_output_rate`. Not evaluated.
- :func:`recover_session` runs the whole chain on a ``session.yaml``: check the inputs,
  :func:`detect_and_recover`, :func:`evaluate_recovery`, write ``skeleton.npz`` and (optionally)
  an overlay video.

Per output frame (timeline: :func:`h2h.capture.video.align_streams` of the exo views, with the
ego stream as reference when the session has one):

1. gather detections of every view; a frame whose view status is not ``ok`` contributes
   nothing, and detections with confidence < ``min_confidence`` are ignored; undo the detector's
   left/right label swaps, decided once per view over the clip in 3D
   (:mod:`h2h.recovery.laterality`); optionally take the hand model's
   wrist as the body wrist observation (``wrist_from_hand``);
2. with >= 3 views, refine the camera rotations from the body model's arm keypoints and the
   hand model's palm keypoints, observed before step 1's wrist substitution
   (``refine_keypoints``; :mod:`h2h.recovery.refine`, ``refine_extrinsics``; at most ~1 deg
   per camera) and use the refined cameras from here on;
   triangulate (:mod:`h2h.recovery.triangulation`): weighted DLT + outlier-view dropping;
3. keypoints seen by exactly one view are placed from that view's world landmarks
   (:mod:`h2h.recovery.monocular`): the whole body when no body keypoint triangulates (frame
   status ``monocular``), or a hand anchored at its triangulated wrist;
4. temporal (:mod:`h2h.recovery.temporal`): drop body-keypoint spikes (``reject_spikes``),
   fill gaps <= ``max_gap`` frames (``interpolated``),
   zero-phase Butterworth low-pass (6 Hz body / 8 Hz hands by default);
5. per-subject bone lengths (median over triangulated frames) and a soft correction
   (:mod:`h2h.recovery.bones`);
6. statuses: ``ok`` (the 6 arm keypoints triangulated), ``monocular``, ``interpolated`` (some
   arm keypoints only known by gap filling), ``partial`` (some arm keypoints or a whole hand
   missing), ``failed`` (nothing valid).
"""

from __future__ import annotations

import os
import queue as queue_mod
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from h2h.artifacts import (
    BODY_KEYPOINTS,
    FRAME_STATUSES,
    KEYPOINT_NAMES,
    Session,
    Skeleton,
    ViewKeypoints,
    hand_slice,
    session_fingerprint,
    status_counts,
)
from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.capture.video import probe, timestamps
from h2h.errors import NoPersonFoundError, RecoveryError
from h2h.perception.config import PerceptionConfig
from h2h.perception.hand_landmarks import HandCrops
from h2h.perception.worker import DetectionPool, detect_worker, pool_size, raise_from_worker, worker_died
from h2h.recovery import bones as bones_mod
from h2h.recovery import temporal
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.evaluation import (
    ARM_KEYPOINTS,
    BODY_PARTS,
    leave_one_view_out_errors,
    loo_summary,
    reprojection_by_part,
    reprojection_errors,
)
from h2h.recovery.laterality import resolve_left_right, swap_sides
from h2h.recovery.model_stage import WarmStart, check_explained, fit_stage, hand_chirality_mm, model_extras
from h2h.recovery.monocular import place_monocular
from h2h.recovery.overlay import write_overlay
from h2h.recovery.redetect import Finder, redetect_hands, video_hand_finder
from h2h.recovery.refine import refine_extrinsics
from h2h.recovery.stack import (
    Recovery,
    RecoveryResult,
    ViewStack,
    at_output_times,
    capture_rate_config,
    stack_views,
    wrist_from_hand,
)
from h2h.recovery.sync import estimate_time_offsets
from h2h.recovery.triangulation import triangulate_pixels

_NB = len(BODY_KEYPOINTS)


# ----------------------------------------------------------------------------- core
def _triangulate_stack(cameras: Sequence[CameraCalibration], stack: ViewStack, config: RecoveryConfig,
                       use: Sequence[int] | None = None):
    use = list(range(len(cameras))) if use is None else list(use)
    return triangulate_pixels([cameras[i] for i in use], stack.uv_px[use], stack.confidence[use],
                              threshold_px=config.threshold_px, huber_px=config.huber_px)


def _reconstruct(cameras: Sequence[CameraCalibration], stack: ViewStack, config: RecoveryConfig,
                 use: Sequence[int] | None = None, warm: Any = None) -> dict[str, np.ndarray]:
    """Steps 2-5 of the module docstring on the views ``use`` (indices into ``cameras``);
    ``warm``: an earlier fit to start the model fit from (:class:`~h2h.recovery.model_stage.WarmStart`)."""
    use = list(range(len(cameras))) if use is None else list(use)
    tri = _triangulate_stack(cameras, stack, config, use)
    T, K = tri.valid.shape
    pos = tri.points_m.copy()
    valid = tri.valid.copy()
    # views_used in the bit order of ALL cameras (use may be a subset).
    bits = np.zeros((T, K), np.uint32)
    for j, c in enumerate(use):
        bits |= ((tri.views_used >> np.uint32(j)) & np.uint32(1)) << np.uint32(c)
    conf_used = np.zeros((T, K))
    for j, c in enumerate(use):
        m = ((tri.views_used >> np.uint32(j)) & np.uint32(1)) > 0
        conf_used += np.where(m, stack.confidence[c], 0.0)
    conf = np.where(valid, conf_used / np.maximum(tri.num_views, 1), 0.0)
    lengths = bones_mod.bone_lengths(pos, valid)
    mono_frame = np.zeros(T, bool)
    mono_kp = np.zeros((T, K), bool)
    if config.monocular:
        det = stack.confidence[use] > 0  # (C', T, K)
        n_det = det.sum(0)
        body_tri = valid[:, :_NB].any(axis=1)  # (T,)
        for j, c in enumerate(use):
            cam = cameras[c]
            lm = stack.landmarks_m[c]
            if not np.isfinite(lm).any():
                continue
            # (a) whole-body placement on frames where the body does not triangulate.
            frames = ~body_tri & (det[j][:, :_NB].sum(1) >= 3) & ~mono_frame
            if frames.any():
                pl = place_monocular(cam, stack.uv_px[c][frames], stack.confidence[c][frames], lm[frames],
                                     lengths if np.isfinite(lengths[:4]).any() else None)
                fr = np.flatnonzero(frames)
                ok = pl.valid & ~valid[fr]
                pos[fr] = np.where(ok[..., None], pl.points_world_m, pos[fr])
                valid[fr] |= ok
                mono_kp[fr] |= ok
                conf[fr] = np.where(ok, 0.5 * stack.confidence[c][fr], conf[fr])
                bits[fr] |= np.where(ok, np.uint32(1) << np.uint32(c), np.uint32(0)).astype(np.uint32)
                mono_frame[fr[pl.valid.any(1)]] = True
            # (b) a hand seen by this view only, anchored at its triangulated body wrist.
            for side in ("left", "right"):
                hs = hand_slice(side)
                wrist = KEYPOINT_NAMES.index(f"{side}_wrist")
                only = (n_det[:, hs].max(1) == 1) & det[j][:, hs].any(1)
                only &= ~valid[:, hs].any(1) & valid[:, wrist]
                only &= np.isfinite(lm[:, hs.start]).all(-1)
                if not only.any():
                    continue
                fr = np.flatnonzero(only)
                rel = lm[fr, hs] - lm[fr, hs.start][:, None]  # (n, 21, 3) camera-aligned axes
                world = rel @ cam.R_cam_world + pos[fr, wrist][:, None]  # R^T rel, anchored
                ok = np.isfinite(world).all(-1)
                sub = pos[fr, hs]
                pos[fr, hs] = np.where(ok[..., None], world, sub)
                valid[fr, hs] |= ok
                mono_kp[fr, hs] |= ok
                conf[fr, hs] = np.where(ok, 0.5 * stack.confidence[c][fr, hs], conf[fr, hs])
                bits[fr, hs] |= np.where(ok, np.uint32(1) << np.uint32(c), np.uint32(0)).astype(np.uint32)
    filled = np.zeros((T, K), bool)
    if config.smooth:
        if config.spike_threshold_m is not None:  # body keypoints only (hands move faster)
            spikes = np.zeros((T, K), bool)
            spikes[:, :_NB] = temporal.reject_spikes(pos[:, :_NB], (valid & ~mono_kp)[:, :_NB],
                                                     threshold_m=config.spike_threshold_m)
            valid = valid & ~spikes
            pos[spikes] = np.nan
        gf = temporal.fill_gaps(pos, valid, config.max_gap)
        filled = gf.filled
        pos, valid = gf.positions, gf.valid
        conf = np.where(filled, 0.5 * temporal.fill_gaps(conf[..., None], ~filled & (conf > 0),
                                                         config.max_gap).positions[..., 0], conf)
        conf = np.nan_to_num(conf)
        cut = np.where(np.arange(K) < _NB, config.cutoff_body_hz, config.cutoff_hand_hz)
        pos = temporal.lowpass(pos, valid, stack.fps, cut, config.filter_order)
        # bone lengths from the filtered, triangulated (not monocular / filled) samples
        lengths = bones_mod.bone_lengths(pos, valid & ~filled & ~mono_kp)
        if config.bone_alpha > 0:
            pos = bones_mod.correct_bone_lengths(pos, valid, lengths, config.bone_alpha)
    pos[~valid] = np.nan
    conf = np.where(valid, np.clip(conf, 0, 1), 0.0)
    bits = np.where(valid & ~filled, bits, 0).astype(np.uint32)
    out = dict(positions=pos, valid=valid, confidence=conf, views_used=bits, filled=filled,
               monocular_kp=mono_kp, monocular_frame=mono_frame, lengths=lengths, model=None)
    if config.model_fit and config.smooth:
        out.update(_model(cameras, stack, config, use, pos, valid, warm))
    return out


def _model(cameras: Sequence[CameraCalibration], stack: ViewStack, config: RecoveryConfig, use: list[int],
           pos: np.ndarray, valid: np.ndarray, warm: Any = None) -> dict[str, Any]:
    """The articulated fit on the views ``use``, as reconstruction fields (bit order: all cameras)."""
    st = fit_stage([cameras[c] for c in use], stack.uv_px[use], stack.confidence[use], stack.fps, pos, valid,
                   config.subject, config.fit, config.wrist_from_hand, config.max_gap, warm)
    bits = np.zeros(st["views_used"].shape, np.uint32)
    for j, c in enumerate(use):
        bits |= ((st["views_used"] >> np.uint32(j)) & np.uint32(1)) << np.uint32(c)
    n = st["num_views"]
    seen = n > 0
    mono_frame = seen.any(1) & ~(n >= 2).any(1)
    mono_kp = seen & mono_frame[:, None]
    lengths = bones_mod.bone_lengths(st["positions"], st["valid"] & ~st["model_filled"])
    return dict(positions=st["positions"], valid=st["valid"], confidence=st["confidence"], views_used=bits,
                filled=st["model_filled"], monocular_kp=mono_kp, monocular_frame=mono_frame, lengths=lengths,
                model=st)


def _statuses(rec: dict[str, Any], T: int, subject: str = "body") -> tuple[np.ndarray, np.ndarray]:
    if subject == "hands":
        return _hand_statuses(rec, T)
    valid, filled, mono = rec["valid"], rec["filled"], rec["monocular_kp"]
    how = "model-filled (no view saw them)" if rec.get("model") is not None else "filled across a short gap"
    status = np.full(T, "ok", dtype="<U16")
    reason = np.full(T, "", dtype="<U96")
    arm = list(ARM_KEYPOINTS)
    arm_valid = valid[:, arm].all(1)
    hands_missing = [~valid[:, hand_slice(s)].any(1) for s in ("left", "right")]
    for t in range(T):  # per-frame bookkeeping only (strings)
        if not valid[t].any():
            status[t], reason[t] = "failed", "no keypoint recovered (no view saw the demonstrator)"
        elif rec["monocular_frame"][t] and mono[t, arm].any():
            status[t], reason[t] = "monocular", "body seen by one view only: placed from its world landmarks"
        elif not arm_valid[t]:
            status[t], reason[t] = "partial", "some shoulder/elbow/wrist keypoints missing"
        elif filled[t, arm].any():
            status[t], reason[t] = "interpolated", f"arm keypoints {how}"
        elif hands_missing[0][t] or hands_missing[1][t]:
            which = [s for s, m in zip(("left", "right"), hands_missing, strict=True) if m[t]]
            status[t], reason[t] = "partial", f"{' and '.join(which)} hand not recovered"
        elif filled[t].any():
            status[t], reason[t] = "interpolated", f"some hand keypoints {how}"
        elif mono[t].any():
            reason[t] = "a hand was seen by one view only (placed at its wrist from world landmarks)"
    return status, reason


def _hand_statuses(rec: dict[str, Any], T: int) -> tuple[np.ndarray, np.ndarray]:
    """Hands-only captures: ``ok`` when every recovered hand is observed by >= 2 views on the frame,
    ``monocular`` when by one view, ``interpolated`` (model-filled) when by none."""
    model = rec.get("model")
    sides = model["fit"].layout.hands if model is not None else tuple(
        s for s in ("left", "right") if rec["valid"][:, hand_slice(s)].any())
    status = np.full(T, "failed", dtype="<U16")
    reason = np.full(T, "no hand recovered", dtype="<U96")
    if not sides:
        return status, reason
    n = model["num_views"] if model is not None else (rec["views_used"] > 0).astype(int) * 2
    per_side = np.stack([n[:, hand_slice(s)].max(1) for s in sides], 1)  # (T, H)
    valid = np.stack([rec["valid"][:, hand_slice(s)].all(1) for s in sides], 1)
    for t in range(T):
        if not valid[t].all():
            status[t], reason[t] = (("partial", "a hand is missing") if valid[t].any()
                                    else ("failed", reason[t]))
        elif (per_side[t] >= 2).all():
            status[t], reason[t] = "ok", ""
        elif (per_side[t] >= 1).all():
            status[t], reason[t] = "monocular", "a hand was seen by one view only: placed by the hand model"
        else:
            status[t], reason[t] = ("interpolated",
                                    "a hand no view saw: model-filled (hand model + temporal prior)")
    return status, reason


def recover_from_views(  # noqa: C901 - steps 1-6 in order, each a helper call; the branches pick which apply
    views: Mapping[str, ViewKeypoints],
    calibration: Calibration,
    config: RecoveryConfig | None = None,
    offsets_s: Mapping[str, float] | None = None,
    ego_timestamps_s: np.ndarray | None = None,
    evaluate: bool = True,
    source: str = "recovered",
    previous: Recovery | None = None,
    refit_frames: np.ndarray | None = None,
) -> Recovery:
    """3D skeleton from per-view 2D keypoints (steps 1-6 of the module docstring).

    Args:
        views: ``{camera: ViewKeypoints}`` (camera names as in ``calibration``), >= 1 view.
        calibration: cameras of the views, one world frame (Z up, metres).
        config: options (default :class:`RecoveryConfig()`).
        offsets_s: per-camera time offsets [s] (``"ego"`` for the ego stream).
        ego_timestamps_s: ego frame times; when given, the output timeline follows the ego rate
            and ``ego_frame_index`` is filled.
        evaluate: also compute reprojection and leave-one-view-out errors per body part.
        source: the skeleton's ``source`` field (``"synthetic"`` for synthetic inputs).
        previous: a recovery of the same clip from these views less a few observations (the
            second hand-detection pass): its refined camera rotations are kept, not refined again,
            and its model fit is the starting point of this one (the LOO evaluation still refines
            per fold and fits from scratch).
        refit_frames: with ``previous``, (T,) bool: only these frames of its model fit are solved
            again, the rest held (:class:`h2h.recovery.model_stage.WarmStart`); None: all of them.

    Returns:
        :class:`Recovery` (``skeleton``, ``summary`` with ``reprojection_px`` /
        ``loo_reprojection_px`` medians per body part, ...).

    Raises:
        RecoveryError: no views; CalibrationError: a view's camera is not calibrated or its
        image size differs; NoPersonFoundError: no view detected the demonstrator at all.
    """
    config = config or RecoveryConfig()
    if not views:
        raise RecoveryError("no exo views given; a session needs at least one exo video")
    names = list(views)
    calibration.check_covers(names, {n: v.image_size for n, v in views.items()})
    cameras = [calibration[n] for n in names]
    if not any((v.status == "ok").any() for v in views.values()):
        raise NoPersonFoundError(
            f"no person found in any frame of the views {names}; check that the demonstrator is visible "
            "(or give a seed box)"
        )
    t0 = time.perf_counter()
    laterality: dict[str, Any] = {}

    def prepared_stack(offsets):
        st = stack_views(views, config, offsets, ego_timestamps_s)
        sw = np.zeros((len(names), st.t_out.size), bool)
        if config.subject == "hands":
            st, sw = _hands_laterality(cameras, st, config, laterality)
        elif config.fix_left_right and len(names) >= 2:
            lr = resolve_left_right(cameras, st.uv_px, st.confidence)
            sw = lr.swapped
            laterality.update(_left_right_summary(names, lr))
            st = st._replace(uv_px=swap_sides(st.uv_px, sw), confidence=swap_sides(st.confidence, sw),
                             landmarks_m=swap_sides(st.landmarks_m, sw))
        # (stack used from here on, the same with body-model wrists for the refinement, swaps)
        return (wrist_from_hand(st) if config.wrist_from_hand else st), st, sw

    estimated = None
    if config.estimate_offsets and len(names) >= 3:
        sync_calib = calibration
        if config.refine_extrinsics:  # a biased calibration would be absorbed by wrong offsets
            pre, _ = _refine(cameras, prepared_stack(offsets_s)[1], config)
            if pre is not None:
                sync_calib = Calibration.from_cameras(pre.cameras, source=calibration.source)
        estimated = estimate_time_offsets(views, sync_calib, offsets_s=offsets_s)
        offsets_s = _with_estimated(offsets_s, estimated.offsets_s)
    stack, body_stack, swapped = prepared_stack(offsets_s)
    T = stack.t_out.size
    cameras_given = cameras
    refinement, refine_note = None, "off"
    refined = False
    if previous is not None:  # its rotations (refined on nearly the same observations)
        cameras, refined = previous.cameras, previous.refined
    elif config.refine_extrinsics and len(cameras) >= 3:
        refinement, refine_note = _refine(cameras, body_stack, config)
        if refinement is not None:
            cameras, refined = refinement.cameras, True
    warm = None if previous is None or previous.fit is None else WarmStart(previous.fit, refit_frames)
    rec = _reconstruct(cameras, stack, config, warm=warm)
    t_reconstruct = time.perf_counter() - t0
    model = rec["model"]
    if model is not None:
        check_explained(names, model["residual_px"], config.max_view_residual_px, config.subject)
    status, reason = _statuses(rec, T, config.subject)
    pos = rec["positions"]
    err = reprojection_errors(cameras, pos, stack.uv_px, stack.confidence)  # (C, T, K)
    C = len(cameras)
    used = ((rec["views_used"][None] >> np.arange(C, dtype=np.uint32)[:, None, None]) & 1) > 0
    used &= ~rec["monocular_kp"][None]
    with np.errstate(invalid="ignore"):
        e_used = np.where(used & np.isfinite(err), err, 0.0)
        n_used = used.sum(0)
        reproj = np.where(n_used > 0, e_used.sum(0) / np.maximum(n_used, 1), np.nan)
    skel = Skeleton(
        timestamps_s=stack.t_out, positions_m=pos, valid=rec["valid"], confidence=rec["confidence"],
        frame_status=status, fps=stack.fps, reprojection_px=reproj.astype(np.float32),
        views_used=rec["views_used"], camera_names=tuple(names), frame_status_reason=reason,
        ego_frame_index=stack.ego_frame_index, source=source,
        extra={"bone_lengths_m": np.asarray(rec["lengths"], np.float64),
               "interpolated": rec["filled"] if model is None else np.zeros_like(rec["filled"]),
               "monocular": rec["monocular_kp"],
               "left_right_swapped": swapped,  # (C, T) the views' labels swapped before triangulation
               **(model_extras(model["fit"], model, names) if model is not None else {})},
    )
    summary: dict[str, Any] = {
        "frames": int(T),
        "views": names,
        "fps": float(stack.fps),
        "detection_rate": {n: v.detection_rate() for n, v in views.items()},
        **_frame_summary(skel),
        "alignment": stack.alignment_report,
        "subject": config.subject,
    }
    if laterality:
        summary["hands_laterality" if config.subject == "hands" else "left_right"] = laterality
    if model is not None:
        summary["model"] = _model_summary(model["fit"], model["model_filled"], model["residual_px"], names)
    if estimated is not None:
        summary["estimated_offsets_s"] = estimated.offsets_s
        summary["offset_cost_px"] = {"estimated": estimated.cost_px, "unshifted": estimated.cost_unshifted_px,
                                     "note": "offsets minimise the LOO arm error: LOO below is fitted"}
    summary["extrinsic_refinement"] = (previous.summary["extrinsic_refinement"] if previous is not None
                                       else _refinement_summary(names, refinement, refine_note))
    summary["timing_ms"] = {"triangulate_filter": 1e3 * t_reconstruct}
    out = Recovery(skel, cameras, stack, rec["lengths"], summary, cameras_given, body_stack, refined=refined,
                   fit=model["fit"] if model is not None else None)
    if evaluate:
        evaluate_recovery(out, config)
    return out


def evaluate_recovery(rec: Recovery, config: RecoveryConfig) -> None:
    """Add the reprojection and leave-one-view-out errors to ``rec.summary`` (in place).

    What ``recover_from_views(..., evaluate=True)`` does at its end; separate so that a caller
    that may fit again (:func:`redetect_and_refit`) evaluates only the recovery it keeps.
    The in-sample reprojection is the skeleton's (its frames); the evaluations that fit again
    (leave-one-view-out, the hands-only dropped fingertips) fit as the skeleton was fitted: on the
    recovery at the fit's rate it was taken from (:attr:`Recovery.fit_rate`, a 30 fps output of a
    60 fps capture), on every frame of it, ``loo_fps`` that rate.
    """
    t0 = time.perf_counter()
    sk, cameras, stack, summary = rec.skeleton, rec.cameras, rec.stack, rec.summary
    C = len(cameras)
    used = ((sk.views_used[None] >> np.arange(C, dtype=np.uint32)[:, None, None]) & 1) > 0
    used &= ~sk.extra["monocular"][None]
    tri_pos = np.where(used.any(0)[..., None], sk.positions_m, np.nan)  # monocular: no reprojection
    summary["reprojection_px"] = reprojection_by_part(cameras, tri_pos, stack.uv_px, stack.confidence,
                                                      sk.views_used)
    fit = rec.fit_rate or rec  # what the refits fit: the fit's timeline and observations
    summary.update(_evaluate_loo(fit.cameras_given or fit.cameras, fit.stack, config, fit.refined,
                                 fit.refine_stack))
    summary["loo_fps"] = float(fit.stack.fps)  # the rate of the frames LOO refits and scores
    if fit is not rec and "loo_protocol" in summary:
        summary["loo_protocol"] += (f"; at the {fit.stack.fps:g} Hz of the skeleton's fit, every frame of it "
                                    f"scored (the output is at {stack.fps:g} Hz)")
    if config.subject == "hands" and summary.get("model") is not None:
        dropped = _fingertips_dropped(fit.cameras, fit.stack, config)
        summary["fingertip_reprojection_px_view_dropped"] = dropped
    summary["timing_ms"]["evaluation"] = 1e3 * (time.perf_counter() - t0)


def redetect_and_refit(
    rec: Recovery,
    views: Mapping[str, ViewKeypoints],
    calibration: Calibration,
    config: RecoveryConfig,
    find: Finder,
    offsets_s: Mapping[str, float] | None = None,
    ego_timestamps_s: np.ndarray | None = None,
    source: str = "recovered",
) -> tuple[Recovery, dict[str, ViewKeypoints], dict[str, Any]]:
    """The second hand-detection pass (:mod:`h2h.recovery.redetect`) and, when it found hands,
    the recovery fitted again on the views with them: ``(recovery, views, report)``.

    Not evaluated (call :func:`evaluate_recovery` on the result); ``report`` also goes to
    ``summary["hand_redetection"]``.
    """
    cpu0 = time.process_time()
    new_views, _, report = redetect_hands(rec, views, find, config.redetect_max_palm_error)
    report["refitted"] = report["detections_accepted"] > 0
    if report["refitted"]:
        frames = _refit_window(rec.stack.t_out.size, report["frames_recovered"], rec.stack.fps,
                               config.redetect_refit_window_s)
        report["frames_refitted"] = int(frames.sum()) if frames is not None else int(rec.stack.t_out.size)
        rec = recover_from_views(new_views, calibration, config, offsets_s, ego_timestamps_s, evaluate=False,
                                 source=source, previous=rec, refit_frames=frames)
    report["frames_model_filled_any_after"] = (rec.summary.get("model") or {}).get("frames_model_filled_any")
    report["cpu_s"] = time.process_time() - cpu0
    report["note"] = (
        "hands no view saw were looked for again with the hand landmark model on boxes the fitted 3D hand "
        "predicts in each view; a detection is kept only when its palm reprojects within "
        f"{config.redetect_max_palm_error} palm lengths of the model's; then the model is refitted")
    rec.summary["hand_redetection"] = report
    return rec, dict(new_views), report


def _refit_window(T: int, frames_recovered: Mapping[str, Sequence[int]], fps: float,
                  window_s: float | None) -> np.ndarray | None:
    """(T,) bool: the frames within ``window_s`` of a frame with a re-detected hand (None: all)."""
    if window_s is None:
        return None
    m = int(np.ceil(window_s * fps - 1e-9))  # frames; 0.2 s at 60 Hz is 12, not 13
    out = np.zeros(T, bool)
    for t in (t for ts in frames_recovered.values() for t in ts):
        out[max(t - m, 0):t + m + 1] = True
    return out


def recover_at_output_rate(
    views: Mapping[str, ViewKeypoints], calibration: Calibration, config: RecoveryConfig,
    offsets_s: Mapping[str, float] | None = None, ego_timestamps_s: np.ndarray | None = None,
    find: Finder | None = None,
) -> tuple[Recovery, dict[str, ViewKeypoints]]:
    """:func:`recover_from_views` and, with ``find``, :func:`redetect_and_refit`, on every frame of
    the views (:func:`~h2h.recovery.stack.capture_rate_config`: at the views' rate when it is an
    integer multiple >= 2 of the output rate), then at the output timeline of ``config``; not
    evaluated (:func:`evaluate_recovery` refits at the fit's rate, :attr:`Recovery.fit_rate`).
    Returns the recovery and the views (with the second pass's detections)."""
    offsets = dict(offsets_s or {})
    fit_config = capture_rate_config(views, config, stack_views(views, config, offsets, ego_timestamps_s))
    rec = recover_from_views(views, calibration, fit_config, offsets, ego_timestamps_s, evaluate=False)
    if find is not None:
        rec, views, _ = redetect_and_refit(rec, views, calibration, fit_config, find, offsets,
                                           ego_timestamps_s)
    if fit_config is not config:
        rec = _at_output(rec, views, config, offsets, ego_timestamps_s)
    return rec, dict(views)


#: ``summary["hand_redetection"]`` entries that are frames (indices or counts) of the fit's timeline;
#: :func:`_at_output` prefixes them ``fit_`` where that is not the output's.
_FIT_FRAME_KEYS = ("frames_recovered", "frames_still_unseen", "frames_refitted",
                   "frames_model_filled_any_after")


def _at_output(rec: Recovery, views: Mapping[str, ViewKeypoints], config: RecoveryConfig,
               offsets_s: Mapping[str, float], ego_timestamps_s: np.ndarray | None) -> Recovery:
    """A recovery made at the views' rate (:func:`~h2h.recovery.stack.capture_rate_config`) at the
    output timeline of ``config`` (with the time offsets that recovery used), its summary's
    per-frame counts recounted there and the second hand pass's frames of the fit named ``fit_*``."""
    offsets = _with_estimated(offsets_s, rec.summary.get("estimated_offsets_s", {}))
    out = at_output_times(rec, stack_views(views, config, offsets, ego_timestamps_s))
    sk = out.skeleton
    out.summary.update(_frame_summary(sk))
    if out.fit is not None and "model" in out.summary:
        out.summary["model"] = _model_summary(out.fit, sk.extra["model_filled"],
                                              sk.extra["model_residual_px_per_view"], sk.camera_names)
    if "hand_redetection" in out.summary:  # its frames are the fit's: named so
        out.summary["hand_redetection"] = {(f"fit_{k}" if k in _FIT_FRAME_KEYS else k): v
                                           for k, v in out.summary["hand_redetection"].items()}
    return out


def _with_estimated(offsets_s: Mapping[str, float] | None,
                    estimated_s: Mapping[str, float]) -> dict[str, float]:
    """The given time offsets [s] plus the estimated corrections (:func:`estimate_time_offsets`)."""
    out = dict(offsets_s or {})
    for n, d in estimated_s.items():
        out[n] = out.get(n, 0.0) + d
    return out


def _frame_summary(skel: Skeleton) -> dict[str, Any]:
    """The per-frame counts of a recovery's summary (frame statuses, valid and swapped fractions)."""
    swapped = skel.extra["left_right_swapped"]
    return {
        "frame_status": status_counts(skel.frame_status, FRAME_STATUSES),
        "valid_fraction": {p: float(skel.valid[:, list(ids)].mean()) for p, ids in BODY_PARTS.items()},
        "left_right_swapped_fraction": {n: float(swapped[c].mean()) for c, n in enumerate(skel.camera_names)},
    }


def _model_summary(fit: Any, filled: np.ndarray, residual_px: np.ndarray,
                   names: Sequence[str]) -> dict[str, Any]:
    lay = fit.layout
    T = filled.shape[0]
    arm = list(ARM_KEYPOINTS)
    return {
        "subject": lay.mode,
        "hands": list(lay.hands),
        "iterations": len(fit.cost_history),
        "residual_px_per_view": {n: (float(r) if np.isfinite(r) else None)
                                 for n, r in zip(names, residual_px, strict=True)},
        "bone_lengths_m": {n: float(v) for n, v in zip(lay.global_param_names(), fit.g, strict=True)
                           if n.endswith("_length")},
        "frames_model_filled_arm": int(filled[:, arm].any(1).sum()) if lay.mode == "body" else None,
        "frames_model_filled_any": int(filled.any(1).sum()),
        "keypoints_model_filled_fraction": float(filled[:, lay.modelled].mean()),
        "frames": T,
    }


def _left_right_summary(names: Sequence[str], lr) -> dict[str, Any]:
    """What the clip-level left/right decision (:func:`resolve_left_right`) decided, for the summary."""
    return {
        "clip_swapped": {n: bool(v) for n, v in zip(names, lr.clip_swapped, strict=True)},
        "frames_departing_from_clip": {n: float((lr.swapped[c] != lr.clip_swapped[c]).mean())
                                       for c, n in enumerate(names)},
        "face_forward_m": lr.face_forward_m if np.isfinite(lr.face_forward_m) else None,
        "note": "left/right decided once per view over the clip in 3D (a vote of all frames' reprojection "
                "with and without each view's labels swapped), the mirror once per clip (the face in front "
                "of the shoulders); a view departs only on runs of frames that clearly say so",
    }


def _hands_laterality(cameras: Sequence[CameraCalibration], st: ViewStack, config: RecoveryConfig,
                      info: dict[str, Any]) -> tuple[ViewStack, np.ndarray]:
    """Hands-only captures: left/right decided once per clip, in 3D.

    1. Views that see one hand on most frames but put it in the other slot than the best view
       are swapped whole (the per-view label is a guess of a mirrored-image classifier).
    2. The hands are triangulated; a slot whose 3D chirality (:func:`hand_chirality_mm`) says it
       holds the other hand (by more than 3 mm) swaps every view's slots on every frame.
    """
    C, T = st.confidence.shape[:2]
    hw = {s: st.confidence[:, :, hand_slice(s).start] > 0 for s in ("left", "right")}  # (C, T)
    frac = {s: hw[s].mean(1) for s in hw}  # (C,)
    single = {c: (frac["left"][c] + frac["right"][c]) > 0 and min(frac["left"][c], frac["right"][c]) < 0.05
              for c in range(C)}
    best = int(np.argmax(frac["left"] + frac["right"]))
    dominant = lambda c: "left" if frac["left"][c] > frac["right"][c] else "right"  # noqa: E731
    sw = np.zeros((C, T), bool)
    for c in range(C):
        if single[c] and single[best] and dominant(c) != dominant(best):
            sw[c] = True
    st = st._replace(uv_px=swap_sides(st.uv_px, sw), confidence=swap_sides(st.confidence, sw),
                     landmarks_m=swap_sides(st.landmarks_m, sw))
    tri = _triangulate_stack(cameras, st, config)
    chir = {s: hand_chirality_mm(tri.points_m, hand_slice(s)) for s in ("left", "right")}
    vote = sum((1 if (v > 0) == (s == "left") else -1)
               for s, v in chir.items() if v is not None and abs(v) > 3)
    flip = vote < 0
    if flip:
        allv = np.ones((C, T), bool)
        st = st._replace(uv_px=swap_sides(st.uv_px, allv), confidence=swap_sides(st.confidence, allv),
                         landmarks_m=swap_sides(st.landmarks_m, allv))
        sw = ~sw
    info.update(views_swapped_whole=[cameras[c].name for c in range(C) if sw[c].all()],
                chirality_mm=chir, swapped_by_chirality=bool(flip),
                note="left/right decided once per clip from the triangulated hands' chirality "
                     "(fingers curl to -n on a right hand, "
                     "n = (pinky_mcp - index_mcp) x (middle_mcp - wrist))")
    return st, sw


def _fingertips_dropped(cameras: Sequence[CameraCalibration], stack: ViewStack,
                        config: RecoveryConfig) -> dict[str, Any]:
    """Hands-only: per view, fit without that view's fingertips and measure them [px, median]."""
    tips = [hand_slice(s).start + i for s in ("left", "right") for i in (4, 8, 12, 16, 20)]
    out: dict[str, Any] = {}
    allerr = []
    for c, cam in enumerate(cameras):
        conf = stack.confidence.copy()
        conf[c][:, tips] = 0.0
        pos = _reconstruct(cameras, stack._replace(confidence=conf), config)["positions"]
        e = reprojection_errors([cam], pos[:, tips], stack.uv_px[c:c + 1, :, tips],
                                stack.confidence[c:c + 1, :, tips])[0]
        e = e[np.isfinite(e)]
        allerr.append(e)
        out[cam.name] = float(np.median(e)) if e.size else None
    e = np.concatenate(allerr)
    out["all"] = float(np.median(e)) if e.size else None
    out["note"] = ("each view's fingertips are dropped from the fit (triangulation init and model); the "
                   "model places them from the other views, bone lengths and joint ranges")
    return out


def _refine(cameras: Sequence[CameraCalibration], stack: ViewStack, config: RecoveryConfig,
            frames: np.ndarray | None = None):
    """Rotation refinement on ``config.refine_keypoints``; ``(None, reason)`` when it cannot run."""

    try:
        keypoints = [KEYPOINT_NAMES.index(n) for n in config.refine_keypoints]
        ref = refine_extrinsics(cameras, stack.uv_px, stack.confidence, keypoints, frames,
                                sigma_deg=config.refine_sigma_deg)
    except RecoveryError as err:
        return None, f"skipped: {err}"
    return ref, f"rotations refined from {len(keypoints)} keypoints (h2h.recovery.refine)"


def _refinement_summary(names: Sequence[str], ref, note: str) -> dict[str, Any]:
    out: dict[str, Any] = {"applied": ref is not None, "note": note}
    if ref is not None:
        out.update(rotation_deg={n: float(r) for n, r in zip(names, ref.rotation_deg, strict=True)},
                   median_px_before=ref.median_before_px, median_px_after=ref.median_after_px,
                   observations=ref.num_observations)
    return out


def _evaluate_loo(cameras: Sequence[CameraCalibration], stack: ViewStack, config: RecoveryConfig,
                  refined: bool, refine_stack: ViewStack | None = None) -> dict[str, Any]:
    """Leave-one-view-out errors; cross-fitted over the two halves of the clip when ``refined``.

    ``refine_stack``: the observations the rotation refinement fits (default ``stack``), as in
    :func:`recover_from_views`.

    Without refinement: camera ``c``'s detections vs the recovery from the other cameras, on every
    frame. With refinement, for each fold (fit, test) = (first half, second half) and the reverse,
    the rotations are refined on the ``fit`` frames only, the other cameras' recovery runs on the
    whole clip with those cameras, and only the ``test`` frames are scored; the two folds' test
    frames together cover the clip once. The held-out view's detections never shape the 3D
    point they are compared with.
    """
    names = [c.name for c in cameras]
    uv, conf = stack.uv_px, stack.confidence
    refine_stack = stack if refine_stack is None else refine_stack

    def errors(cams):
        def smoothed(use):
            return _reconstruct(cams, stack, config, use)["positions"]

        def raw(use):
            return _triangulate_stack(cams, stack, config, use).points_m

        return (leave_one_view_out_errors(cams, uv, conf, smoothed),
                leave_one_view_out_errors(cams, uv, conf, raw))

    full0, raw0 = errors(cameras)
    out: dict[str, Any] = {}
    if refined:
        full, raw = np.full_like(full0, np.nan), np.full_like(raw0, np.nan)
        notes = []
        for cams, test, note in cross_fitted_folds(cameras, refine_stack, config):
            notes.append(note)
            f, r = errors(cams)
            full[:, test], raw[:, test] = f[:, test], r[:, test]
        out["loo_protocol"] = ("2-fold temporal cross-fitting: camera rotations refined on one half of "
                               "the clip, LOO scored on the other half (and the reverse); folds: "
                               + "; ".join(notes))
        out["loo_reprojection_px_unrefined_calibration"] = loo_summary(names, full0)["by_part"]
    else:
        full, raw = full0, raw0
        out["loo_protocol"] = "LOO on every frame with the given calibration"
    loo = loo_summary(names, full)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        per_kp = np.nanmedian(full.reshape(-1, full.shape[-1]), axis=0)
    out["loo_reprojection_px_per_keypoint"] = {
        n: float(v) for n, v in zip(KEYPOINT_NAMES, per_kp, strict=True) if np.isfinite(v)}
    out["loo_wrists_px_by_source"] = _wrists_by_source(stack, config, full)
    out["loo_reprojection_px"] = loo["by_part"]
    out["loo_reprojection_px_per_camera"] = loo["per_camera"]
    out["loo_reprojection_px_raw_triangulation"] = loo_summary(names, raw)["by_part"]
    return out


def cross_fitted_folds(cameras: Sequence[CameraCalibration], refine_stack: ViewStack, config: RecoveryConfig
                       ) -> Iterator[tuple[list[CameraCalibration], np.ndarray, str]]:
    """The two folds of the LOO protocol's temporal cross-fitting (:func:`_evaluate_loo`): for
    (fit, test) = (first half, second half) and the reverse, ``(cameras, test, note)`` with the
    camera rotations refined on the ``fit`` frames of ``refine_stack`` only (the given ``cameras``
    where the refinement declines), ``test`` (T,) bool the frames to score, and the refinement's note."""
    T = refine_stack.uv_px.shape[1]
    first = np.arange(T) < T // 2
    for fit, test in ((first, ~first), (~first, first)):
        ref, note = _refine(cameras, refine_stack, config, fit)
        yield (list(ref.cameras) if ref is not None else list(cameras)), test, note


def _wrists_by_source(stack: ViewStack, config: RecoveryConfig, err: np.ndarray) -> dict[str, Any]:
    """LOO wrist medians [px] split by which model gave the held-out view's wrist observation.

    With ``wrist_from_hand`` a view's ``{side}_wrist`` is the hand model's wrist wherever the hand
    model found that hand (:func:`wrist_from_hand`), else the body model's. The two differ in
    quality, so the ``wrists`` median alone hides the mix.
    """
    parts: dict[str, list[np.ndarray]] = {"hand_model": [], "body_model": []}
    for side in ("left", "right"):
        b, h = KEYPOINT_NAMES.index(f"{side}_wrist"), KEYPOINT_NAMES.index(f"{side}_hand_wrist")
        from_hand = stack.confidence[:, :, h] > 0  # (C, T)
        if not config.wrist_from_hand:
            from_hand = np.zeros_like(from_hand)
        e = err[:, :, b]  # (C, T)
        parts["hand_model"].append(e[from_hand & np.isfinite(e)])
        parts["body_model"].append(e[~from_hand & np.isfinite(e)])
    out: dict[str, Any] = {}
    n = {k: int(sum(a.size for a in v)) for k, v in parts.items()}
    for k, v in parts.items():
        out[k] = float(np.median(np.concatenate(v))) if n[k] else None
    out["hand_model_fraction"] = n["hand_model"] / max(n["hand_model"] + n["body_model"], 1)
    return out


# ----------------------------------------------------------------------------- session
def detect_views(
    jobs: Sequence[tuple[str, Path, tuple[int, int]]],
    perception: PerceptionConfig | None = None,
    workers: int = 2,
    progress: Callable[[str], None] | None = None,
    hand_crops: dict[str, HandCrops] | None = None,
    crop_budget_mb: float = RecoveryConfig.redetect_crop_budget_mb,
    pool: DetectionPool | None = None,
) -> tuple[dict[str, ViewKeypoints | None], dict[str, dict[str, float]]]:
    """Decode + detect each ``(camera, video, image_size)``; views in ``workers`` processes.

    A view where nobody is found comes back as ``None`` (the caller records ``no_person``);
    any other error is raised in the caller as the same :class:`H2HError` subclass.
    ``progress(camera)`` is called once per decoded frame (in this process, as frames go).
    ``hand_crops``: if given, filled per camera with the crops around the hands each view missed
    (:class:`HandCrops`, at most ``crop_budget_mb`` MiB per view) for :func:`video_hand_finder`.
    ``pool``: the caller's :class:`DetectionPool`, started ahead (its size replaces ``workers``;
    the caller closes it); else one of :func:`pool_size` processes is started here, or none.
    """
    results: dict[str, ViewKeypoints | None] = {}
    timings: dict[str, dict[str, float]] = {}
    budget = crop_budget_mb if hand_crops is not None else None
    args = [(cam, str(path), tuple(size), perception, budget) for cam, path, size in jobs]
    on_frame = progress or (lambda _cam: None)

    def handle(cam: str, out: Any, tm: dict[str, float], crops: HandCrops | None) -> None:
        if isinstance(out, tuple):
            if out[0] == "NoPersonFoundError":
                results[cam] = None
            else:
                raise_from_worker(*out)
        else:
            results[cam] = out
        timings[cam] = tm
        if hand_crops is not None and crops is not None:
            hand_crops[cam] = crops

    if pool is None and pool_size(workers, len(args)) == 0:
        for a in args:
            handle(*detect_worker(a, on_frame))
    else:
        own = pool is None
        for out in _detect_in_pool(pool or DetectionPool(pool_size(workers, len(args))), args, on_frame, own):
            handle(*out)
    return {cam: results[cam] for cam, _, _ in jobs}, timings


def _detect_in_pool(pool: DetectionPool, args: list[tuple], on_frame: Callable[[str], None],
                    close: bool) -> list[tuple]:
    """:func:`detect_worker` of each of ``args`` in ``pool``, results in job order (so errors are
    raised for the first failing view); frame counts go to ``on_frame`` as they come. ``close``:
    shut the pool down after."""

    def drain() -> None:
        while True:
            try:
                on_frame(pool.frames.get_nowait())
            except queue_mod.Empty:
                return

    try:
        futures = [pool.executor.submit(detect_worker, a) for a in args]
        pending = set(futures)
        while pending:
            _, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            drain()
        time.sleep(0.05)  # the queue's feeder thread may still be flushing the last counts
        drain()
        return [f.result() for f in futures]
    except BrokenProcessPool as exc:
        raise worker_died(exc) from None
    finally:
        if close:
            pool.close()


def _no_person_view(camera: str, path: Path, image_size: tuple[int, int]) -> ViewKeypoints:
    ts = timestamps(path)
    vk = ViewKeypoints.empty(camera, image_size, len(ts))
    vk.timestamps_s = ts
    vk.status[:] = "no_person"
    vk.status_reason[:] = "no person found in this view"
    return vk


class DetectedRecovery(NamedTuple):
    """Output of :func:`detect_and_recover`."""

    recovery: Recovery  # fitted, not evaluated
    views: dict[str, ViewKeypoints]  # the views the recovery used (the second pass's hands included)
    timings: dict[str, dict[str, float]]  # per detected view, its worker's stage timers
    detect_s: float  # wall time of the detection
    fit_s: float  # wall time after it: the recovery and the second hand pass
    no_person_views: list[str]  # detected views where nobody was found


def detect_and_recover(
    videos: Mapping[str, str | os.PathLike],
    jobs: Sequence[tuple[str, Path, tuple[int, int]]],
    calibration: Calibration,
    config: RecoveryConfig,
    perception: PerceptionConfig | None = None,
    workers: int = 2,
    given: Mapping[str, ViewKeypoints] | None = None,
    offsets_s: Mapping[str, float] | None = None,
    ego_timestamps_s: np.ndarray | None = None,
    progress: Callable[[str], None] | None = None,
    detected: Callable[[], None] | None = None,
    pool: DetectionPool | None = None,
) -> DetectedRecovery:
    """:func:`recover_session`'s path from videos to the fitted recovery: detect the ``jobs``
    ``(camera, video, image_size)`` (:func:`detect_views`, keeping the crops of the hands each view
    missed), then recover from them and the ``given`` views with the second hand pass on those crops
    (:func:`recover_at_output_rate` with :func:`video_hand_finder`, which decodes only frames no crop
    holds). Not evaluated.

    ``videos``: every view's video, in view order (those of ``given`` views too: the second pass
    looks for hands there by decoding); ``progress(camera)``: once per decoded frame;
    ``detected()``: called when the detection is done; ``pool``: see :func:`detect_views` (without
    one, one is started here when :func:`pool_size` says so). The pool stays open for the second
    hand pass: its landmark model runs in a process that has MediaPipe loaded.
    """
    second_pass = config.redetect_hands and config.model_fit and config.subject == "body"
    crops: dict[str, HandCrops] = {}
    t0 = time.perf_counter()
    own = pool is None and pool_size(workers, len(jobs)) > 0
    if own:
        pool = DetectionPool(pool_size(workers, len(jobs)))
    try:
        found, timings = (detect_views(jobs, perception, workers, progress, crops if second_pass else None,
                                       config.redetect_crop_budget_mb, pool) if jobs else ({}, {}))
        t_detect = time.perf_counter() - t0
        views = dict(given or {})
        for c, path, size in jobs:
            views[c] = found[c] if found[c] is not None else _no_person_view(c, path, size)
        views = {c: views[c] for c in videos}
        if detected is not None:
            detected()
        t1 = time.perf_counter()
        find, finder_stats = None, {}
        if second_pass:
            find = video_hand_finder(videos, stats=finder_stats, crops=crops, pool=pool)
        rec, views = recover_at_output_rate(views, calibration, config, offsets_s, ego_timestamps_s, find)
    finally:
        t_close0 = time.perf_counter()
        if own:
            pool.close()
        t_close = time.perf_counter() - t_close0
    if second_pass:
        rec.summary["hand_redetection"].update(finder_stats)
    # the pool's shutdown is counted in the detection's time (where it was before the pool stayed open
    # for the second pass), not in the fit's
    return DetectedRecovery(rec, views, timings, t_detect + t_close, t_close0 - t1,
                            [c for c, _, _ in jobs if found.get(c) is None])


def recover_session(
    session: Session,
    out_path: str | os.PathLike,
    overlay: str | os.PathLike | None = None,
    workers: int = 2,
    progress: Callable[[str, int, int], None] | None = None,
    config: RecoveryConfig | None = None,
    perception: PerceptionConfig | None = None,
    pool: DetectionPool | None = None,
) -> RecoveryResult:
    """Recover the demonstrator's 3D skeleton from a session and write ``skeleton.npz``.

    Args:
        session: the session (:class:`h2h.artifacts.Session`).
        out_path: where to write ``skeleton.npz`` (atomically).
        overlay: optional ``.mp4`` path for the overlay video (tiled exo views with the
            reprojected 3D skeleton and the demonstrator box).
        workers: processes for per-view detection (views are spread over them).
        progress: optional ``progress(stage, done, total)`` callback.
        config: recovery options; perception: per-view detection options.
        pool: detection processes the caller started ahead (:class:`DetectionPool`, sized with
            :func:`~h2h.perception.worker.pool_size`; the caller closes it), used instead of
            ``workers`` new ones.

    Returns:
        :class:`RecoveryResult` with the skeleton, its path, the summary and the 2D keypoints.

    Raises:
        SessionError / CalibrationError / VideoError: bad input (missing or undecodable video,
        calibration without some exo camera, image size mismatch); NoPersonFoundError: nobody
        in any view.
    """

    t_start = time.perf_counter()
    config = config or RecoveryConfig(output_fps=session.output_fps)
    if config.output_fps is None and session.output_fps:
        config = replace(config, output_fps=session.output_fps)
    if config.subject == "hands":
        perception = replace(perception or PerceptionConfig(), subject="hands")
    calibration = Calibration.load(session.calibration_path)
    cams = list(session.exo_cameras)
    # Check everything before the expensive part: files decode, cameras covered, sizes match.
    infos = {c: probe(session.exo_stream(c).path, decode_check=True) for c in cams}
    calibration.check_covers(cams, {c: (i.width, i.height) for c, i in infos.items()})
    note = progress or (lambda *_: None)
    views: dict[str, ViewKeypoints] = {}
    to_detect = []
    for c in cams:
        if c in session.keypoints:
            views[c] = ViewKeypoints.load(session.keypoints[c])
        else:
            to_detect.append((c, session.exo_stream(c).path, (infos[c].width, infos[c].height)))
    done = [0]
    total = sum(max(infos[c].num_frames, 1) for c, _, _ in to_detect)  # header frame counts

    def step(cam: str) -> None:  # one decoded exo frame
        done[0] += 1
        note("detect", min(done[0], total), total)

    ego_ts = timestamps(session.ego.path) if session.ego is not None else None
    offsets = {s.name: s.offset_s for s in session.exo}
    if session.ego is not None:
        offsets["ego"] = session.ego.offset_s
    videos = {c: session.exo_stream(c).path for c in cams}
    d = detect_and_recover(videos, to_detect, calibration, config, perception, workers, views, offsets,
                           ego_ts, step, lambda: note("triangulate", 0, 1), pool)
    rec, views, timings, t_detect, t_fit = d.recovery, d.views, d.timings, d.detect_s, d.fit_s
    t1 = time.perf_counter()  # the recovery's output is complete here; the rest is evaluation
    evaluate_recovery(rec, config)
    t_recover = t_fit + time.perf_counter() - t1
    note("triangulate", 1, 1)
    rec.skeleton.session_sha256 = session_fingerprint(session)  # export checks its labels against it
    path = rec.skeleton.save(out_path)
    overlay_path = None
    if overlay is not None:
        overlay_path = write_overlay(overlay, session, rec, views)
    total = time.perf_counter() - t_start
    n_view_frames = int(sum(views[c].num_frames for c, _, _ in to_detect))
    t_e2e = t_detect + 1e-3 * rec.summary["timing_ms"]["triangulate_filter"]
    summary = dict(rec.summary)
    summary["skeleton_path"] = str(path)
    summary["no_person_views"] = d.no_person_views
    summary["keypoint_files"] = sorted(c for c in cams if c in session.keypoints)  # given, not detected
    summary["timing"] = {
        "detect_s": t_detect,
        "recover_s": t_recover,
        "total_s": total,
        "exo_view_frames": n_view_frames,
        "exo_view_frames_per_s": n_view_frames / t_e2e if t_e2e > 0 and n_view_frames else None,
        # everything that makes the skeleton: detection, the fits, the second hand pass (not the evaluation)
        "fit_s": t_fit,
        "exo_view_frames_per_s_detect_and_fit": (n_view_frames / (t_detect + t_fit)
                                                 if n_view_frames and t_detect + t_fit > 0 else None),
        "per_view_s": timings,
        "workers": workers,
    }
    if overlay_path is not None:
        summary["overlay_path"] = str(overlay_path)
    return RecoveryResult(rec.skeleton, path, summary, views, overlay_path)
