"""Label quality: are retargeted labels executable and do they keep the task geometry?

Five measurements, each printed with its target (the anchor) and the ratio to it:

1. **Synthetic human manipulation** (:mod:`h2h.synthetic.manipulation`, labelled synthetic):
   human-proportioned skeletons with hands near the midline, crossing, raised, close together,
   near-full reaches and pinches. Per clip the ok fraction (target >= 95% overall, no clip under
   85%), the degraded frames broken down by reason code, and the grasp aperture error: the
   robot's thumb-tip to index-tip distance against the human's scaled by the hand-length ratio
   (target median <= 3 mm, p95 <= 10 mm), over all frames and over pinch frames.
1a. The clips of 1 with real hand poses: each hand is the real recorded right hand of
   ``../shared/data/dex-retargeting-hand`` (the left its mirror image) on the synthetic arm
   (:func:`h2h.synthetic.manipulation.with_real_hands`; the 621-frame recording plays forwards
   and backwards, never jumping from its last pose to its first): fingers that spread and bend as
   people's. Also per finger, how often its target lies beyond its reachable set
   (``finger_reach``, :func:`finger_reach_stats`) and the best tip error the finger can achieve,
   the same for the opt-in definition that moves the targets a finger cannot reach
   (``reachable_tips_opt_in``, :func:`h2h.retarget.stages.hand.reachable_tips`: its targets'
   reach, how many it moves and how far);
   the fraction where the human's own finger moves faster than the robot finger's velocity /
   acceleration bounds (``human_finger_faster_than_bounds``, :func:`human_finger_rate`); each
   fingertip over its threshold on a degraded frame by that evidence
   (``degraded_fingertips_by_evidence``); and the aperture error of every thumb-finger pair.
1b. **Synthetic appliance and box manipulation by other people** (``OBJECT_SCENES``: wide
   two-handed box grabs, high reaches, reaches near full extension, hands near the torso;
   ``varied_body``: short to tall, other arm and hand proportions; human speeds), written as
   SMPL-X joint files and read back by the SMPL-X importer: ok fraction, reasons, per scene.
1c. The same as 1b for ``APPLIANCE_SCENES`` (a box picked up from low down, reaches across the body,
   out to the side and above the head, a box carried while the torso turns).
2. **Round trip** (:mod:`h2h.synthetic.robot_roundtrip`): smooth random robot motions over
   70% of every joint range, FK'd to a human-layout skeleton and retargeted; errors against the
   ground truth (world frame): fraction of frames beyond the thresholds (target <= 1%), how many
   of those are labelled ok (target 0), median fingertip (<= 2 mm) and wrist (<= 1 mm) errors.
3. **DexYCB grasp** (``../shared/data/dexycb-grasp``, real): the hand retargeted in the CLI's
   configuration (palm alignment + rate guard); each fingertip the human had in contact is
   mapped back to the human's scale and pose (inverse similarity) and its distance to the object
   surface measured (target median <= 5 mm), next to the human's own fingertip distances;
   without and with the object-aware contact term (:mod:`h2h.retarget.contact`, fed the
   pickle's object mesh, poses and contact flags).
4. **pose2sim-single** (real video, optional ``--pose2sim-skeleton skeleton.npz`` from
   ``h2h recover``): ok fraction, reasons, and streaming vs offline palm error (target ratio <= 2).

Usage: ``python benchmarks/bench_labels.py --json [--clips 20] [--object-clips 12] [--appliance-clips 12]
[--roundtrips 25]``
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import shared_data  # noqa: E402

THRESHOLDS = {"wrist_mm": 20.0, "fingertip_mm": 15.0, "palm_deg": 15.0}
TIPS = (4, 8, 12, 16, 20)  # MediaPipe fingertip indices


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p95": None, "max": None, "n": 0}
    return {
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
        "max": float(x.max()),
        "n": int(x.size),
    }


def _reasons(labels_list) -> dict[str, int]:  # noqa: ANN001
    out: dict[str, int] = {}
    for lab in labels_list:
        for k, v in lab.verdict["reasons"].items():
            out[k] = out.get(k, 0) + v
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def robot_hand_tips(model, q: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """Robot fingertips ``(T, 2, 5, 3)`` in each hand's root frame at ``q (T, J)``."""
    from h2h.retarget.chain import ChainStack

    T, h = q.shape[0], model.hands[0]
    stack = ChainStack([c for h in model.hands for c in h.chains], repeat=T)
    qh = np.stack([model.hand_q(q, j) for j in range(2)], axis=1).reshape(T * 10, h.nv)
    return stack.fk(qh).pos[:, h.tip_point].reshape(T, 2, 5, 3)


FINGER_NAMES = ("thumb", "index", "middle", "ring", "little")


def clip_targets(model, skel, calibration: dict, reach: bool = False):  # noqa: ANN001, ANN201
    """The labels' targets of ``skel`` under their ``calibration`` (built once per clip for the
    diagnostics below); ``reach``: with the opt-in fingertip targets moved where their fingers
    cannot reach them (:func:`h2h.retarget.stages.hand.reachable_tips`)."""
    from h2h.retarget.calibration import Calibration
    from h2h.retarget.targets import skeleton_targets

    return skeleton_targets(skel.positions_m, skel.valid, model, Calibration.from_arrays(calibration), reach)


def tips_of(tg) -> list[np.ndarray]:  # noqa: ANN001
    """Per hand, the fingertip targets ``(T, 5, 3)`` of targets ``tg``; NaN where a finger has none."""
    return [np.where(h.valid[..., None], h.tip, np.nan) for h in tg.hands]


def finger_reach_mm(model, tips: list[np.ndarray]) -> np.ndarray:  # noqa: ANN001
    """``(T, 2, 5)`` each fingertip target's distance [mm] from everything its finger can reach
    with the hand at its target pose (:func:`h2h.retarget.workspace.fingertip_reach_mm`; ``tips``
    from :func:`tips_of`; NaN where a finger has no target)."""
    from h2h.retarget.workspace import fingertip_reach_mm

    return np.stack([fingertip_reach_mm(hm, t) for hm, t in zip(model.hands, tips, strict=True)], axis=1)


def targets_moved_mm(default, opt_in) -> np.ndarray:  # noqa: ANN001
    """``(T, 2, 5)`` how far [mm] the opt-in definition (:func:`h2h.retarget.stages.hand.reachable_tips`)
    moved each fingertip target from the default targets of the same clip (a curve finger's own
    length scale is in both); NaN where a finger has no target."""
    return np.stack(
        [
            np.where(h.valid, np.linalg.norm(h.tip - d.tip, axis=-1) * 1e3, np.nan)
            for d, h in zip(default.hands, opt_in.hands, strict=True)
        ],
        axis=1,
    )


def finger_reach_stats(reach: np.ndarray, threshold_mm: float = THRESHOLDS["fingertip_mm"]) -> dict:
    """Per finger (both hands pooled), of ``reach (T, 2, 5)`` [mm]: the fraction of hand-frames
    whose target lies beyond the threshold from the finger's reachable set, and the best tip error
    the finger can achieve (median, p95); the fraction of hand-frames with some finger beyond, and
    of frames with some finger of either hand beyond: with the hands at their target poses, no
    label of those frames can be ok (the arm may still move the hand, at the wrist's and palm's
    expense)."""
    with np.errstate(invalid="ignore"):
        out_ = reach > threshold_mm  # (T, 2, 5), NaN False
    flat = reach.reshape(-1, 5)
    return {
        "threshold_mm": threshold_mm,
        "fraction_beyond_per_finger": {
            f: round(float(out_[..., i].mean()), 4) for i, f in enumerate(FINGER_NAMES)
        },
        "best_tip_error_mm_median_per_finger": {
            f: round(float(np.nanmedian(flat[:, i])), 2) for i, f in enumerate(FINGER_NAMES)
        },
        "best_tip_error_mm_p95_per_finger": {
            f: round(float(np.nanpercentile(flat[:, i], 95)), 2) for i, f in enumerate(FINGER_NAMES)
        },
        "fraction_hand_frames_some_finger_beyond": float(out_.any(-1).mean()),
        "fraction_frames_some_finger_beyond": float(out_.any((1, 2)).mean()),
    }


def human_finger_rate(model, tg, fps: float) -> np.ndarray | None:  # noqa: ANN001
    """``(T, 2, 5)`` how fast the human's own finger moves against the robot finger's bounds:
    the largest ``|dq| / (v_max dt)`` and ``|d^2 q| / (a_max dt^2)`` over the finger's joints of
    the analytic seed (:func:`h2h.retarget.stages.hand.hand_seed`: the human segment angles as
    joint angles) at each frame (the frame's own step and the steps either side); above 1 no
    rate-bounded robot finger follows the human's, however it is solved. NaN where a finger has
    no target; None where the seed is not analytic (not the 4-joint layout). ``tg``: the clip's
    targets (:func:`clip_targets`) at ``fps``."""
    from h2h.retarget.stages.hand import hand_seed

    if not all(hm.four_joint_layout for hm in model.hands):
        return None
    T, dt = tg.wrist.shape[0], 1.0 / fps
    out = np.full((T, 2, 5), np.nan)
    for j, (hm, h) in enumerate(zip(model.hands, tg.hands, strict=True)):
        q = hand_seed(hm, h)  # (T, 5, 4)
        cols = model.hand_index[j].reshape(5, -1)  # (5, 4) action columns
        v = np.abs(np.diff(q, axis=0)) / (model.velocity_limit[cols] * dt)  # (T - 1, 5, 4)
        a = np.abs(np.diff(q, 2, axis=0)) / (model.acceleration_limit[cols] * dt * dt)  # (T - 2, 5, 4)
        r = np.zeros((T, 5))
        r[1:] = np.maximum(r[1:], v.max(-1))
        r[:-1] = np.maximum(r[:-1], v.max(-1))
        for k in range(3):  # the second difference at t - 1, t, t + 1 touches frame t
            r[k : T - 2 + k] = np.maximum(r[k : T - 2 + k], a.max(-1))
        out[:, j] = np.where(h.valid, r, np.nan)
    return out


def degraded_finger_causes(labels_list, reach: list, rate: list | None, threshold_mm: float) -> dict:  # noqa: ANN001
    """Each fingertip over its threshold on a degraded frame (torso frame), by the evidence of that
    frame: its target beyond what the finger can reach with the hand at its target pose
    (``finger_reach``), else the human's own finger faster than the robot finger's bounds
    (:func:`human_finger_rate` > 1; ``rate`` None: not known, that count is None), else the
    wrist off by more than its threshold (the arm), else none of these (the solver, smoothing or
    projection)."""
    counts = {"beyond_reach": 0, "human_faster_than_bounds": 0, "wrist_off": 0, "other": 0}
    rates = rate if rate is not None else [np.zeros_like(r) for r in reach]
    for lab, re, ra in zip(labels_list, reach, rates, strict=True):
        tip = lab.diagnostics["fingertip_error_mm"]  # (T, 2, 5)
        wrist = lab.diagnostics["wrist_error_mm"]  # (T, 2)
        with np.errstate(invalid="ignore"):
            miss = (tip > threshold_mm) & (lab.status != "ok")[:, None, None]
            beyond = re > threshold_mm
            fast = ra > 1.0
            w_off = np.broadcast_to((wrist > THRESHOLDS["wrist_mm"])[..., None], miss.shape)
        counts["beyond_reach"] += int((miss & beyond).sum())
        counts["human_faster_than_bounds"] += int((miss & ~beyond & fast).sum())
        counts["wrist_off"] += int((miss & ~beyond & ~fast & w_off).sum())
        counts["other"] += int((miss & ~beyond & ~fast & ~w_off).sum())
    total = int(sum(counts.values()))
    if rate is None:
        counts["human_faster_than_bounds"] = None
    return {"fingertip_frames_over_threshold": total, **counts}


def human_aperture_m(skel, calibration: dict, side: str) -> np.ndarray:  # noqa: ANN001
    """``(T,)`` the human's grasp aperture on hand ``side`` of ``skel``: its thumb-tip to index-tip
    distance scaled by the clip's hand-length ratio (``calibration["hand_scale"]``) [m]: what the
    robot's thumb-index distance is measured against."""
    from h2h.artifacts import hand_slice
    from h2h.retarget.stages.hand import HAND_INDEX

    hk = skel.positions_m[:, hand_slice(side)]
    d = np.linalg.norm(hk[:, HAND_INDEX["thumb_tip"]] - hk[:, HAND_INDEX["index_tip"]], axis=-1)
    return d * calibration["hand_scale"][("left", "right").index(side)]


#: ``--finger-frames``: the offline retargets run with ``SequenceWeights.finger_frames`` on.
FINGER_FRAMES: bool = False


def offline_config():  # noqa: ANN201 - a RetargetConfig
    """The offline retargets' :class:`h2h.retarget.retargeter.RetargetConfig`: the default, with
    ``SequenceWeights.finger_frames`` on under ``--finger-frames`` (the streaming one is never
    changed: the pass is offline only)."""
    import dataclasses

    from h2h.retarget.retargeter import RetargetConfig

    cfg = RetargetConfig()
    return dataclasses.replace(cfg, sequence=dataclasses.replace(cfg.sequence, finger_frames=FINGER_FRAMES))


def bench_manipulation(model, clips: int, frames: int, fps: float, real_hand_kp=None) -> dict:  # noqa: ANN001
    """``real_hand_kp (N, 21, 3)``: a real right hand's keypoints; each clip's hands are then its
    poses (:func:`h2h.synthetic.manipulation.with_real_hands`, offset 97 frames per clip)."""
    from h2h.artifacts import hand_slice
    from h2h.retarget.retargeter import retarget_skeleton
    from h2h.synthetic.manipulation import synthetic_manipulation_clip, with_real_hands

    per_clip, labels_list, ap_all, ap_pinch, wall, reach, rate, ap_pairs = [], [], [], [], 0.0, [], [], []
    reach_moved, moved = [], []
    for seed in range(clips):
        clip = synthetic_manipulation_clip(frames, fps, seed=1000 + seed)
        if real_hand_kp is not None:
            clip = with_real_hands(clip, real_hand_kp, offset=97 * seed)
        t0 = time.perf_counter()
        lab = retarget_skeleton(clip.skeleton, model, offline_config())
        wall += time.perf_counter() - t0
        labels_list.append(lab)
        if real_hand_kp is not None:
            tg = clip_targets(model, clip.skeleton, lab.calibration)  # built once per clip
            reach.append(finger_reach_mm(model, tips_of(tg)))
            rate.append(human_finger_rate(model, tg, clip.skeleton.fps))
            opt_in = clip_targets(model, clip.skeleton, lab.calibration, reach=True)
            moved.append(targets_moved_mm(tg, opt_in))
            reach_moved.append(finger_reach_mm(model, tips_of(opt_in)))
        per_clip.append(lab.verdict["ok_fraction"])
        tips = robot_hand_tips(model, lab.q)
        for j, s in enumerate(("left", "right")):
            hk = clip.skeleton.positions_m[:, hand_slice(s)]
            human = human_aperture_m(clip.skeleton, lab.calibration, s)
            robot = np.linalg.norm(tips[:, j, 0] - tips[:, j, 1], axis=-1)
            err = np.abs(robot - human) * 1e3
            ap_all.append(err)
            ap_pinch.append(err[clip.pinch[:, j] > 0.99])
            ht = hk[:, list(TIPS)]  # (T, 5, 3)
            human_all = np.linalg.norm(ht[:, 1:] - ht[:, :1], axis=-1) * lab.calibration["hand_scale"][j]
            robot_all = np.linalg.norm(tips[:, j, 1:] - tips[:, j, :1], axis=-1)  # (T, 4) thumb -> finger
            ap_pairs.append(np.abs(robot_all - human_all) * 1e3)
    ok = np.concatenate([lab.status == "ok" for lab in labels_list])
    ap_all, ap_pinch = np.concatenate(ap_all), np.concatenate(ap_pinch)
    data = "synthetic (h2h.synthetic.manipulation): human proportions, not the robot's"
    if real_hand_kp is not None:
        data += "; the hands are the real right hand of ../shared/data/dex-retargeting-hand (left: mirrored)"
    out = {
        "data": data,
        "clips": clips,
        "frames_per_clip": frames,
        "ok_fraction": float(ok.mean()),
        "target_ok_fraction": 0.95,
        "ratio_ok_fraction_to_target": float(ok.mean()) / 0.95,
        "worst_clip_ok_fraction": float(min(per_clip)),
        "target_worst_clip_ok_fraction": 0.85,
        "per_clip_ok_fraction": [round(float(x), 4) for x in per_clip],
        "degraded_frames_by_reason": _reasons(labels_list),
        "aperture_error_mm": _stats(ap_all),
        "aperture_error_pinch_frames_mm": _stats(ap_pinch),
        "target_aperture_median_mm": 3.0,
        "target_aperture_p95_mm": 10.0,
        "ratio_aperture_median_to_target": (_stats(ap_all)["median"] or np.nan) / 3.0,
        "ratio_aperture_p95_to_target": (_stats(ap_all)["p95"] or np.nan) / 10.0,
        "offline_fps": float(ok.size / wall),
    }
    pairs = np.concatenate(ap_pairs)  # (N, 4)
    out["aperture_error_every_pair_mm"] = {  # thumb to each finger (the aperture above: index)
        f: _stats(pairs[:, i]) for i, f in enumerate(FINGER_NAMES[1:])
    }
    if reach:
        out["finger_reach"] = finger_reach_stats(np.concatenate(reach))
        mv = np.concatenate(moved)  # (N, 2, 5) [mm]
        with np.errstate(invalid="ignore"):
            off = mv > 0.0
        out["reachable_tips_opt_in"] = {  # the targets only (labels need the retarget with them)
            "finger_reach": finger_reach_stats(np.concatenate(reach_moved)),
            "fraction_targets_moved_per_finger": {
                f: round(float(off[..., i].mean()), 4) for i, f in enumerate(FINGER_NAMES)
            },
            "fraction_hand_frames_some_target_moved": float(off.any(-1).mean()),
            "moved_distance_from_the_default_mm": _stats(mv[off]),
        }
        known = all(r is not None for r in rate)
        if known:
            fast = np.concatenate(rate) > 1.0  # (N, 2, 5), NaN False
            out["human_finger_faster_than_bounds"] = {
                "fraction_per_finger": {
                    f: round(float(fast[..., i].mean()), 4) for i, f in enumerate(FINGER_NAMES)
                },
                "fraction_hand_frames_some_finger": float(fast.any(-1).mean()),
            }
        out["degraded_fingertips_by_evidence"] = degraded_finger_causes(
            labels_list, reach, rate if known else None, THRESHOLDS["fingertip_mm"]
        )
    return out


def bench_object_scenes(
    model,  # noqa: ANN001
    clips: int,
    frames: int,
    fps: float,
    scenes: tuple[str, ...] | None = None,
    seed0: int = 2000,
    body_seed0: int = 500,
) -> dict:
    """Appliance and box manipulation by other people, as SMPL-X joint files through the importer
    (``scenes``: default :data:`OBJECT_SCENES`; clip ``k``: seed ``seed0 + k``, body ``body_seed0 + k``)."""
    import tempfile

    from h2h.importers.smpl import import_smpl
    from h2h.retarget.retargeter import retarget_skeleton
    from h2h.synthetic.importer_files import write_smpl
    from h2h.synthetic.manipulation import OBJECT_SCENES, synthetic_manipulation_clip, varied_body

    scenes = scenes or OBJECT_SCENES
    per_clip, labels_list, by_scene, bodies = [], [], {}, []
    for seed in range(clips):
        body = varied_body(np.random.default_rng(body_seed0 + seed))
        clip = synthetic_manipulation_clip(
            frames, fps, seed=seed0 + seed, body=body, scenes=scenes, mean_wrist_speed_mps=0.5
        )
        with tempfile.TemporaryDirectory() as d:
            P = clip.skeleton.positions_m
            f = write_smpl(Path(d) / "joints.npz", P, model="smplx", up_axis="y", fps=fps)
            skel = import_smpl(f, Path(d) / "out", "smplx").skeleton
        lab = retarget_skeleton(skel, model, offline_config())
        labels_list.append(lab)
        per_clip.append(lab.verdict["ok_fraction"])
        bodies.append(round(body.upper_arm + body.forearm, 3))
        for name in scenes:
            m = clip.scene == name
            row = by_scene.setdefault(name, {"frames": 0, "ok": 0, "reasons": {}})
            row["frames"] += int(m.sum())
            row["ok"] += int((lab.status[m] == "ok").sum())
            for codes in lab.reason_codes[m]:
                for c in filter(None, str(codes).split(",")):
                    row["reasons"][c] = row["reasons"].get(c, 0) + 1
    ok = np.concatenate([lab.status == "ok" for lab in labels_list])
    return {
        "data": f"synthetic (h2h.synthetic.manipulation scenes {list(scenes)}, varied_body: other people's "
        "proportions; mean wrist speed 0.5 m/s), written as SMPL-X joints and imported (h2h import smplx)",
        "clips": clips,
        "frames_per_clip": frames,
        "arm_length_m": bodies,
        "ok_fraction": float(ok.mean()),
        "target_ok_fraction": 0.95,
        "worst_clip_ok_fraction": float(min(per_clip)),
        "target_worst_clip_ok_fraction": 0.85,
        "per_clip_ok_fraction": [round(float(x), 4) for x in per_clip],
        "degraded_frames_by_reason": _reasons(labels_list),
        "by_scene": {k: {**v, "ok_fraction": v["ok"] / max(v["frames"], 1)} for k, v in by_scene.items()},
    }


def bench_roundtrip(model, motions: int, frames: int, fps: float) -> dict:  # noqa: ANN001
    from h2h.retarget.retargeter import retarget_skeleton
    from h2h.synthetic.robot_roundtrip import (
        roundtrip_world_errors,
        synthetic_robot_trajectory,
        synthetic_skeleton_from_robot,
    )

    tips, wrists, beyond, beyond_ok, labels_list, bad_motions = [], [], 0, 0, [], 0
    total = 0
    for seed in range(motions):
        q = synthetic_robot_trajectory(model, frames, fps, seed=seed, amplitude=0.7)
        skel = synthetic_skeleton_from_robot(model, q, fps, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
        lab = retarget_skeleton(skel, model, offline_config())
        labels_list.append(lab)
        e = roundtrip_world_errors(model, q, lab.q)
        tips.append(e.fingertip_mm.ravel())
        wrists.append(e.wrist_mm.ravel())
        b = (e.fingertip_mm.max(axis=(1, 2)) > THRESHOLDS["fingertip_mm"]) | (
            e.wrist_mm.max(axis=1) > THRESHOLDS["wrist_mm"]
        )
        beyond += int(b.sum())
        beyond_ok += int((b & (lab.status == "ok")).sum())
        bad_motions += int(b.any())
        total += frames
    tip_med, wr_med = float(np.median(np.concatenate(tips))), float(np.median(np.concatenate(wrists)))
    return {
        "data": "synthetic FK round trip, amplitude 0.7 (motions over 70% of every joint range)",
        "motions": motions,
        "frames_per_motion": frames,
        "frames_beyond_thresholds_fraction": beyond / total,
        "target_frames_beyond_fraction": 0.01,
        "frames_beyond_thresholds": beyond,
        "frames_beyond_thresholds_labelled_ok": beyond_ok,
        "motions_with_frames_beyond": bad_motions,
        "target_beyond_labelled_ok": 0,
        "fingertip_error_mm": _stats(np.concatenate(tips)),
        "wrist_error_mm": _stats(np.concatenate(wrists)),
        "ratio_fingertip_median_to_target": tip_med / 2.0,
        "ratio_wrist_median_to_target": wr_med / 1.0,
        "ok_fraction": float(np.mean(np.concatenate([lab.status == "ok" for lab in labels_list]))),
        "degraded_frames_by_reason": _reasons(labels_list),
    }


def _point_triangle_distance(p: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Distance from ``p (3,)`` to each triangle ``(A, B, C) (M, 3)`` (Ericson, closest point)."""
    ab, ac, ap = B - A, C - A, p - A
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - B
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - C
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v, w = vb / den, vc / den
        q = A + ab * v[:, None] + ac * w[:, None]  # inside the face
        # edges and vertices
        t_ab = np.clip(d1 / (d1 - d3), 0, 1)
        t_ac = np.clip(d2 / (d2 - d6), 0, 1)
        t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
    cands = np.stack(
        [q, A + ab * t_ab[:, None], A + ac * t_ac[:, None], B + (C - B) * t_bc[:, None]], 0
    )  # (4, M, 3)
    inside = (va >= 0) & (vb >= 0) & (vc >= 0) & (den > 0)
    dist = np.linalg.norm(np.nan_to_num(cands, nan=1e9) - p, axis=-1)  # (4, M)
    dist[0, ~inside] = np.inf
    return dist.min(axis=0)


def surface_distance(p: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Unsigned distance [m] from ``p (3,)`` to the mesh ``(V (N, 3), F (M, 3))``."""
    near = np.linalg.norm(V - p, axis=-1) < np.linalg.norm(V - p, axis=-1).min() + 0.02
    tri = F[near[F].any(axis=1)]
    return float(_point_triangle_distance(p, V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]]).min())


def _contact_distances(d: dict, kp: np.ndarray, res, hm, side: str) -> dict:  # noqa: ANN001
    """Robot contact fingertips mapped back by the inverse similarity -> surface distance [mm]."""
    from h2h.retarget.chain import ChainStack
    from h2h.retarget.contact import closest_points, mesh_geometry, winding_number
    from h2h.retarget.convention import palm_frame

    T = kp.shape[0]
    V0, F = np.asarray(d["object_mesh_vertices"], float), np.asarray(d["object_mesh_faces"], np.int64)
    poses = np.asarray(d["object_poses"], float)
    qf = hm.unflat(res.q).reshape(T * 5, hm.nv)
    tips = ChainStack(list(hm.chains), repeat=T).fk(qf).pos[:, hm.tip_point].reshape(T, 5, 3)
    pf = palm_frame(kp[:, 0], kp[:, 5], kp[:, 9], kp[:, 17], side)
    M = pf.R @ hm.R_off.T  # (T, 3, 3) robot hand root axes -> world (the inverse similarity's rotation)
    robot_world = kp[:, :1] + np.einsum("tij,tkj->tki", M, tips - hm.wrist_pos) / res.hand_scale
    robot_d, human_d, per_finger = [], [], {}
    names = ("thumb", "index", "middle", "ring", "little")
    mesh = mesh_geometry(V0, F)
    inside = 0  # robot fingertips (all five, every frame) more than 1 mm inside the object
    for t in range(T):
        x_obj = (robot_world[t] - poses[t, :3, 3]) @ poses[t, :3, :3]  # world -> object frame
        depth = closest_points(x_obj, mesh)[1]
        inside += int(((np.abs(winding_number(x_obj, mesh)) > 0.5) & (depth > 1e-3)).sum())
        contact = set(int(c) for c in d["contact_joint_indices"][t])
        V = V0 @ poses[t, :3, :3].T + poses[t, :3, 3]
        for f, tip in enumerate(TIPS):
            if tip not in contact:
                continue
            rd, hd = surface_distance(robot_world[t, f], V, F), surface_distance(kp[t, tip], V, F)
            robot_d.append(rd * 1e3)
            human_d.append(hd * 1e3)
            per_finger.setdefault(names[f], []).append(rd * 1e3)
    return {
        "contact_fingertip_frames": len(robot_d),
        "robot_fingertip_to_surface_mm": _stats(robot_d),
        "human_fingertip_to_surface_mm": _stats(human_d),
        "per_finger_robot_median_mm": {k: float(np.median(v)) for k, v in per_finger.items()},
        "robot_fingertips_over_1mm_inside_object": inside,
        "hand_status": {s: int((res.status == s).sum()) for s in ("ok", "degraded", "failed")},
    }


def bench_dexycb(model, data: Path) -> dict:  # noqa: ANN001
    """Hand-only retarget in the CLI configuration, without and with the object-aware contact
    term (:mod:`h2h.retarget.contact`, the pickle's object and contacts); same metric for both."""
    from h2h.importers.dexycb import object_track
    from h2h.retarget.convention import palm_frame
    from h2h.retarget.hand_only import retarget_hand_keypoints

    with open(data / "dexycb-grasp" / "dexycb_motion.pkl", "rb") as fh:
        d = pickle.load(fh)  # noqa: S301 - the shared third-party data file
    kp = np.asarray(d["world_hand_joints"], float)  # (T, 21, 3) world [m]
    T = kp.shape[0]
    V0 = np.asarray(d["object_mesh_vertices"], float)
    poses = np.asarray(d["object_poses"], float)
    # handedness: the palm normal (z of the palm frame) faces the object in the grasp
    obj_c = np.einsum("tij,j->ti", poses[:, :3, :3], V0.mean(0)) + poses[:, :3, 3]
    side_score = {}
    for s in ("left", "right"):
        pf = palm_frame(kp[:, 0], kp[:, 5], kp[:, 9], kp[:, 17], s)
        side_score[s] = float(np.nanmean(np.einsum("ti,ti->t", pf.R[:, :, 2], obj_c - kp[:, 0])))
    side = max(side_score, key=side_score.get)
    j = ("left", "right").index(side)
    hm = model.hands[j]
    idx = model.hand_joints(j)  # hm.joint_names order, no padding
    obj = object_track(d, side, up_axis="z")  # the keypoints' own (camera) world frame

    def run(objects):  # noqa: ANN001, ANN202 - the CLI's configuration (`h2h retarget --hand-keypoints`)
        return retarget_hand_keypoints(
            kp, hm, fps=30.0, **model.limits(idx), objects=objects,
        )

    without = _contact_distances(d, kp, run(None), hm, side)
    res = run((obj,))
    with_term = _contact_distances(d, kp, res, hm, side)
    shift = res.contact_shift_mm[res.contact_shift_mm > 0]
    med = with_term["robot_fingertip_to_surface_mm"]["median"]
    return {
        "data": "real DexYCB grasp (../shared/data/dexycb-grasp), hand-only retarget in the CLI config",
        "side": side,
        "frames": T,
        "without_contact_term": without,
        "with_contact_term": {**with_term, "target_shift_mm": _stats(shift)},
        "robot_fingertip_to_surface_mm": with_term["robot_fingertip_to_surface_mm"],
        "target_median_mm": 5.0,
        "ratio_median_to_target": (med or np.nan) / 5.0,
    }


def bench_pose2sim(model, skeleton_path: Path) -> dict:  # noqa: ANN001
    from h2h.artifacts import Skeleton
    from h2h.retarget.calibration import Calibration
    from h2h.retarget.retargeter import Retargeter, retarget_skeleton

    skel = Skeleton.load(skeleton_path)
    lab = retarget_skeleton(skel, model, offline_config())
    cal = Calibration.from_arrays(lab.calibration)  # the offline clip's scales, fingers included
    r = Retargeter(model, cal, skel.fps)
    palm = []
    for t in range(skel.num_frames):
        r.step(skel.positions_m[t], skel.valid[t], str(skel.frame_status[t]))
        palm.append(r.last_diagnostics["palm_orientation_error_deg"][0])
    while r.flush_step() is not None:
        palm.append(r.last_diagnostics["palm_orientation_error_deg"][0])
    palm = np.array(palm[r.latency_frames :])
    off = _stats(lab.diagnostics["palm_orientation_error_deg"])["median"]
    st = _stats(palm)["median"]
    return {
        "data": f"real video, recovered skeleton {skeleton_path}",
        "verdict": lab.verdict,
        "wrist_error_mm": _stats(lab.diagnostics["wrist_error_mm"]),
        "fingertip_error_mm": _stats(lab.diagnostics["fingertip_error_mm"]),
        "offline_palm_error_deg": _stats(lab.diagnostics["palm_orientation_error_deg"]),
        "streaming_palm_error_deg": _stats(palm),
        "ratio_streaming_to_offline_palm_median": (st / off) if off and st is not None else None,
        "target_ratio": 2.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--clips", type=int, default=20, help="synthetic manipulation clips")
    ap.add_argument("--frames", type=int, default=300, help="frames per synthetic clip / motion")
    ap.add_argument("--roundtrips", type=int, default=25, help="round-trip motions")
    ap.add_argument("--pose2sim-skeleton", type=Path, default=None, help="skeleton.npz of pose2sim-single")
    ap.add_argument(
        "--skip",
        nargs="*",
        default=[],
        choices=["manipulation", "real_hands", "objects", "appliances", "roundtrip", "dexycb", "pose2sim"],
    )
    ap.add_argument("--object-clips", type=int, default=12, help="synthetic appliance/box clips (SMPL-X)")
    ap.add_argument(
        "--appliance-clips", type=int, default=12, help="synthetic clips of APPLIANCE_SCENES (SMPL-X)"
    )
    ap.add_argument("--real-hand-clips", type=int, default=10, help="clips of 1 with the real hand poses")
    ap.add_argument("--robot", default="primeu", help="robot name or folder (h2h.embodiment.load_robot)")
    ap.add_argument(
        "--finger-frames", action="store_true", help="offline retargets with SequenceWeights.finger_frames on"
    )
    args = ap.parse_args()
    global FINGER_FRAMES
    FINGER_FRAMES = args.finger_frames
    from h2h.embodiment import load_robot
    from h2h.retarget.model import RobotModel

    model = RobotModel.from_embodiment(load_robot(args.robot))
    fps = 30.0
    out: dict = {
        "robot": model.name,
        "thresholds": THRESHOLDS,
        "note": "wall-clock on a shared 2-core CPU",
        "load_average": list(os.getloadavg()),
        "finger_frames": FINGER_FRAMES,
    }
    if "manipulation" not in args.skip:
        out["synthetic_manipulation"] = bench_manipulation(model, args.clips, args.frames, fps)
    data = shared_data()
    if "real_hands" not in args.skip:
        pkl = data / "dex-retargeting-hand" / "human_joint_right.pkl" if data else None
        if pkl is not None and pkl.exists():
            from h2h.retarget.hand_only import load_hand_keypoints

            out["synthetic_manipulation_real_hands"] = bench_manipulation(
                model, args.real_hand_clips, args.frames, fps, load_hand_keypoints(pkl)
            )
        else:
            out["synthetic_manipulation_real_hands"] = {"skipped": "no ../shared/data/dex-retargeting-hand"}
    if "objects" not in args.skip:
        out["synthetic_object_scenes"] = bench_object_scenes(model, args.object_clips, args.frames, fps)
    if "appliances" not in args.skip:
        from h2h.synthetic.manipulation import APPLIANCE_SCENES

        out["synthetic_appliance_scenes"] = bench_object_scenes(
            model, args.appliance_clips, args.frames, fps, APPLIANCE_SCENES, seed0=3000, body_seed0=700
        )
    if "roundtrip" not in args.skip:
        out["roundtrip"] = bench_roundtrip(model, args.roundtrips, args.frames, fps)
    if "dexycb" not in args.skip:
        ok = data is not None and (data / "dexycb-grasp").is_dir()
        out["dexycb_grasp"] = (
            bench_dexycb(model, data) if ok else {"skipped": "../shared/data/dexycb-grasp not found"}
        )
    if "pose2sim" not in args.skip:
        p = args.pose2sim_skeleton
        out["pose2sim_single"] = (
            bench_pose2sim(model, p)
            if p and p.exists()
            else {"skipped": "pass --pose2sim-skeleton (h2h recover)"}
        )
    print(json.dumps(out, indent=2 if args.json else None))


if __name__ == "__main__":
    main()
