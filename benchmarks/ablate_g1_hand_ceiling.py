"""The ceiling of the real-hands label set: the best ANY retargeter could do under the status thresholds.

For each frame and hand of ``bench_labels``' real_hands set (the synthetic manipulation clips with
the real recorded hand of ``../shared/data/dex-retargeting-hand``, the same clips, targets and
calibration as the labels), the question is whether SOME robot hand posture meets every fingertip
target within the status threshold while the hand itself stays within the status tolerances:

    exists  x = (q_fingers, rotvec, shift):  lower <= q_fingers <= upper,
            |shift| <= wrist threshold,  |rotvec| <= palm threshold,
            |w + R(rotvec) (y_f(q) - w) + shift - tip*_f| <= fingertip threshold  for every finger f

(``y_f`` the robot's fingertip in its hand root frame, ``w`` the wrist point, ``tip*_f`` the
fingertip target in the hand's target root frame: exactly how :func:`h2h.retarget.retargeter.
compute_diagnostics` measures the wrist error (the wrist point's distance), the palm error (the
hand frame's rotation angle) and the fingertip errors (torso frame, the hand-frame targets carried
by the wrist and palm targets)). The thresholds are read from :class:`h2h.retarget.retargeter.
RetargetConfig`, never restated. The arm is assumed to put the hand wherever asked (its reach and
rate bounds ignored: an upper bound on what a whole-body retargeter can do).

Solved as the minimum of the squared hinge violations (0 exactly where such an ``x`` exists) by
box-constrained LM from several starts (:data:`STARTS`: each finger's nearest reachable posture,
the labels' own fingers, random hand moves, random finger postures), the best kept; a frame is
within where the best start ends with every error within its threshold (checked exactly,
not with the solve's hinges). ``tips_and_aperture`` also asks for the grasp aperture (the robot's
thumb-index tip distance against the human's scaled by the hand-length ratio: ``bench_labels``'
aperture measure) within the fingertip threshold.

Rate-bounded ceilings (an achievable LOWER bound; the per-frame ceiling is the upper bound): the
finger trajectories are alternately projected onto the rate bounds (:func:`h2h.retarget.smooth.
project_feasible`) and re-solved per frame near the projection (the prox form of alternating
projections; the frames no posture meets are interpolated over first), then the fingers are
fixed at the last projection and only the hand pose is solved per frame.
``labels_fingers``: the labels' own finger trajectories (under every finger bound) with only the
hand pose solved per frame: what a better hand placement alone could still gain.
``velocity``: the URDF velocity bounds only (made exact by a forward clamp);
``velocity_acceleration``: also the mapping's acceleration bounds (feasible to the projection's
tolerance, about 1e-3 of the bounds).

    PYTHONPATH=src python benchmarks/ablate_g1_hand_ceiling.py --json [--robot g1_brainco] [--clips 10]

``--skeleton PATH`` (repeatable): the same ceilings on a recovered skeleton (``h2h recover``'s
``skeleton.npz``, e.g. pose2sim-single) instead of the real_hands clips, with its own labels,
calibration and fps: how many of its frames any retargeter could label ok.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from h2h.artifacts import Skeleton
from h2h.embodiment import load_robot
from h2h.kinematics.lie import so3_exp
from h2h.retarget.chain import ChainStack
from h2h.retarget.finger_paths import most_frames_path
from h2h.retarget.hand_only import load_hand_keypoints
from h2h.retarget.lm import solve_lm
from h2h.retarget.model import RobotModel
from h2h.retarget.retargeter import RetargetConfig, retarget_skeleton
from h2h.retarget.smooth import project_feasible
from h2h.retarget.workspace import (
    MOVE_HI,
    MOVE_LO,
    finger_columns,
    nearest_reachable,
    rigid_move,
    rigid_rows,
    thumb_gap_rows,
)
from h2h.synthetic.manipulation import synthetic_manipulation_clip, with_real_hands

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _shared import shared_data  # noqa: E402
from bench_labels import clip_targets, human_aperture_m  # noqa: E402

#: Starts of the multi-start solve, in order (``random_*`` drawn from a fixed seed).
STARTS: tuple[str, ...] = (
    "nearest",
    "labels",
    "random_move",
    "random_move",
    "random_move",
    "random_fingers",
    "random_fingers",
    "random_fingers",
)
#: The solve's hinges sit this fraction inside each threshold (the check uses the thresholds).
INSIDE: float = 1.0 - 1e-3
ITERATIONS: int = 80


def thresholds_si() -> dict[str, float]:
    """The status thresholds of :class:`RetargetConfig` in metres and radians."""
    th = RetargetConfig().thresholds()
    return {
        "tip_m": th["fingertip_mm"] * 1e-3,
        "wrist_m": th["wrist_mm"] * 1e-3,
        "palm_rad": np.radians(th["palm_deg"]),
    }


def _scalar_hinge(a: np.ndarray, Ja: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """``sign(a) max(0, |a| - bound)`` and its Jacobian for ``a (N,)``, ``Ja (N, n)``."""
    on = np.abs(a) > bound
    return np.where(on, a - np.sign(a) * bound, 0.0), np.where(on[:, None], Ja, 0.0)


class HandCeiling:
    """The feasibility problem of one hand over ``N`` problems (module docstring): variables
    ``x = (fingers (dof,), rotvec (3,), shift (3,))``; ``tip (N, 5, 3)`` targets in the target root
    frame (NaN: none); ``gap (N,)`` the thumb-index distance to keep (NaN: not asked); bounds in
    metres / radians (0: plain least squares on that term)."""

    def __init__(
        self,
        hm,
        tip: np.ndarray,
        gap: np.ndarray | None,
        tip_m: float,
        wrist_m: float,
        palm_rad: float,
        ap_m: float,
    ) -> None:  # noqa: ANN001 - a HandModel
        self.hm, self.N, self.dof = hm, tip.shape[0], hm.dof
        self.ok = np.isfinite(tip).all(-1)  # (N, 5)
        self.want = np.where(self.ok[..., None], tip, 0.0)
        self.gap = None if gap is None else np.where(np.isfinite(gap) & self.ok[:, :2].all(1), gap, np.nan)
        self.bounds = (tip_m, wrist_m, palm_rad, ap_m)
        self.stack = ChainStack(list(hm.chains), repeat=max(self.N, 1))
        self.lo, self.hi = np.concatenate([hm.lower, MOVE_LO]), np.concatenate([hm.upper, MOVE_HI])

    def parts(self, x: np.ndarray, act: np.ndarray) -> tuple:
        """``d (A, 5, 3)`` placed fingertip minus target, its Jacobian ``(A, 5, 3, n)``, the
        hand-frame fingertips ``y (A, 5, 3)`` and their Jacobian ``(A, 5, 3, n)``."""
        hm, dof, A = self.hm, self.dof, len(act)
        rows = (act[:, None] * 5 + np.arange(5)).ravel()
        fk = self.stack.fk_numpy(hm.unflat(x[:, :dof]).reshape(A * 5, -1), jacobian=True, rows=rows)
        P = hm.tip_point
        y = fk.pos[:, P].reshape(A, 5, 3)
        jl = fk.jac[:, P, :3].reshape(A, 5, 3, -1)
        Jy = finger_columns(jl, hm.finger_var, dof + 6)
        R = so3_exp(x[:, dof : dof + 3])
        v = np.einsum("aij,afj->afi", R, y - hm.wrist_pos)
        J = np.einsum("aij,afjk->afik", R, Jy)
        return rigid_move(hm.wrist_pos, v, J, x[:, dof:], self.want[act], dof), J, y, Jy

    def residual(self, x: np.ndarray, act: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        act = np.arange(self.N) if act is None else act
        dof = self.dof
        tip_m, wrist_m, palm_rad, ap_m = self.bounds
        d, J, y, Jy = self.parts(x, act)
        bounds = (INSIDE * tip_m, INSIDE * wrist_m, INSIDE * palm_rad)
        r0, J0 = rigid_rows(d, J, self.ok[act], x[:, dof:], dof, *bounds)
        r, Jr = [r0], [J0]
        if self.gap is not None:
            gap = self.gap[act]
            on = np.isfinite(gap)
            g, Jg = y[:, 1:2] - y[:, :1], Jy[:, 1:2] - Jy[:, :1]  # thumb -> index (A, 1, 3)
            a, Ja = thumb_gap_rows(g, Jg, np.where(on, gap, 0.0)[:, None], on[:, None].astype(float))
            ra, Jra = _scalar_hinge(a[:, 0], Ja[:, 0], INSIDE * ap_m)
            r.append(ra[:, None])
            Jr.append(Jra[:, None])
        return np.concatenate(r, axis=1), np.concatenate(Jr, axis=1)

    def errors(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The status measures at ``x (N, n)``: per-fingertip error (N, 5) [m], wrist [m],
        palm [rad], aperture [m] (NaN where not asked)."""
        act = np.arange(self.N)
        d, _, y, _ = self.parts(x, act)
        ap = np.full(self.N, np.nan)
        if self.gap is not None:
            ap = np.abs(np.linalg.norm(y[:, 1] - y[:, 0], axis=-1) - self.gap)
        return {
            "tip": np.where(self.ok, np.linalg.norm(d, axis=-1), np.nan),
            "wrist": np.linalg.norm(x[:, self.dof + 3 :], axis=1),
            "palm": np.linalg.norm(x[:, self.dof : self.dof + 3], axis=1),
            "aperture": ap,
        }

    def within(self, x: np.ndarray) -> np.ndarray:
        """``(N,)`` every measure within its threshold (exactly, not the solve's hinges)."""
        e = self.errors(x)
        tip_m, wrist_m, palm_rad, ap_m = self.bounds
        ok = (
            (np.nan_to_num(e["tip"], nan=0.0) <= tip_m).all(1)
            & (e["wrist"] <= wrist_m)
            & (e["palm"] <= palm_rad)
        )
        if self.gap is not None:
            ok &= ~(e["aperture"] > ap_m)  # NaN: not asked
        return ok

    def solve(self, x0: np.ndarray, lower=None, upper=None, q_reg=None, lam: float = 0.0) -> np.ndarray:  # noqa: ANN001
        """LM from ``x0 (N, n)`` (box ``lower``/``upper``, default the joint ranges; ``lam``
        ``|x - q_reg|^2``); returns the solution."""
        lo = self.lo if lower is None else lower
        hi = self.hi if upper is None else upper
        res = solve_lm(
            self.residual,
            x0,
            lo,
            hi,
            q_reg=q_reg,
            lam=max(lam, 1e-12),
            iterations=ITERATIONS,
            tol=1e-10,
            abs_tol=1e-16,
            rtol=1e-9,
        )
        return res.q


def starts(hc: HandCeiling, q_labels: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """The :data:`STARTS` of ``hc`` (``q_labels (N, dof)``: the labels' own finger variables)."""
    N, dof = hc.N, hc.dof
    _, wrist_m, palm_rad, _ = hc.bounds
    near = hc.hm.flat(nearest_reachable(hc.hm, np.where(hc.ok[..., None], hc.want, np.nan))[1])
    out = []
    for kind in STARTS:
        x = np.zeros((N, dof + 6))
        x[:, :dof] = near
        if kind == "labels":
            x[:, :dof] = q_labels
        elif kind == "random_move":
            u = rng.normal(size=(N, 2, 3))
            u /= np.linalg.norm(u, axis=-1, keepdims=True)
            x[:, dof : dof + 3] = 0.7 * palm_rad * u[:, 0]
            x[:, dof + 3 :] = 0.7 * wrist_m * u[:, 1]
        elif kind == "random_fingers":
            x[:, :dof] = rng.uniform(hc.hm.lower, hc.hm.upper, size=(N, dof))
        out.append(x)
    return out


def best_of(hc: HandCeiling, xs: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The solutions from every start in ``xs``: the best per problem (fewest hinge violations),
    which start it was, and ``(S, N)`` each start's within."""
    sols = [hc.solve(x) for x in xs]
    cost = np.stack([np.sum(hc.residual(s)[0] ** 2, axis=1) for s in sols])  # (S, N)
    win = np.stack([hc.within(s) for s in sols])
    score = np.where(win, -1.0, cost)  # any start within wins
    k = score.argmin(0)
    best = np.stack(sols)[k, np.arange(hc.N)]
    return best, k, win


def _velocity_clamp(q: np.ndarray, V: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``q (T, n)`` made exactly velocity-feasible (``|q_{t+1} - q_t| <= V``) by a forward clamp."""
    out = q.copy()
    for t in range(1, len(q)):
        out[t] = np.clip(np.clip(out[t], out[t - 1] - V, out[t - 1] + V), lo, hi)
    return out


def _fill_misses(q: np.ndarray, within: np.ndarray, C: int, T: int) -> np.ndarray:
    """``q (C T, n)`` with the frames not ``within`` replaced by the linear interpolation of the
    frames that are (per clip and variable): a frame no posture meets does not pull the
    projection of its neighbours."""
    out = q.reshape(C, T, -1).copy()
    w = within.reshape(C, T)
    t = np.arange(T)
    for c in range(C):
        if w[c].all() or not w[c].any():
            continue
        for k in range(out.shape[2]):
            out[c, ~w[c], k] = np.interp(t[~w[c]], t[w[c]], out[c, w[c], k])
    return out.reshape(C * T, -1)


def rate_bounded(
    hc: HandCeiling,
    best: np.ndarray,
    T: int,
    fps: float,
    v_max: np.ndarray,
    a_max: np.ndarray | None,
    rounds: int = 6,
) -> np.ndarray:
    """``(N,)`` within for a rate-feasible finger trajectory (``N = clips x T`` problems, clip-major;
    ``a_max`` None: velocity only; module docstring): alternating projection / per-frame prox
    re-solve from ``best``, then the fingers fixed at the projection and the hand pose solved."""
    dof, C = hc.dof, hc.N // T
    lo, hi = hc.hm.lower, hc.hm.upper
    A = np.full(dof, 1e12) if a_max is None else a_max

    def project(x: np.ndarray) -> np.ndarray:
        q = x[:, :dof].reshape(C, T, dof)
        out = np.stack([project_feasible(qc, fps, v_max, A, lo, hi, margin=1.0, pad_s=1.0) for qc in q])
        if a_max is None:  # exact: the projection is feasible to ~1e-3 of the bounds
            out = np.stack([_velocity_clamp(qc, v_max / fps, lo, hi) for qc in out])
        return out.reshape(C * T, dof)

    x = best.copy()
    for _ in range(rounds):
        xp = x.copy()
        xp[:, :dof] = project(_fill_misses(x[:, :dof], hc.within(x), C, T))
        x = hc.solve(xp, q_reg=xp, lam=1e-6)
    qf = project(_fill_misses(x[:, :dof], hc.within(x), C, T))
    return fixed_fingers(hc, qf, [x[:, dof:], np.zeros((hc.N, 6))])


def fixed_fingers(hc: HandCeiling, qf: np.ndarray, rigid0: list[np.ndarray]) -> np.ndarray:
    """``(N,)`` within with the fingers fixed at ``qf (N, dof)`` and only the hand pose solved per
    frame, from each of the hand poses ``rigid0`` (``(N, 6)`` each)."""
    dof = hc.dof
    lo, hi = np.repeat(hc.lo[None], hc.N, 0), np.repeat(hc.hi[None], hc.N, 0)
    lo[:, :dof], hi[:, :dof] = qf, qf
    out = np.zeros(hc.N, bool)
    for rigid in rigid0:
        out |= hc.within(hc.solve(np.concatenate([qf, rigid], axis=1), lo, hi))
    return out


#: Cells per one-variable finger of :func:`rate_upper_bound`.
UPPER_CELLS: int = 32


def cell_feasible(
    hc: HandCeiling, best: np.ndarray, var: int, edges: np.ndarray, rows: np.ndarray
) -> np.ndarray:
    """``(N, K)`` whether the hand problem ``hc`` (module docstring: every fingertip within its
    threshold, the hand within the wrist and palm tolerances, the other fingers free) has a
    solution with finger variable ``var`` in cell ``k`` (``edges (K + 1,)``), on the problems
    ``rows`` (the others False): LM from ``best (N, n)`` (the per-frame ceiling's solution) with
    that variable clipped into the cell, checked exactly (:meth:`HandCeiling.within`)."""
    out = np.zeros((hc.N, len(edges) - 1), bool)
    if rows.size == 0:
        return out
    sub = HandCeiling(hc.hm, np.where(hc.ok[rows, :, None], hc.want[rows], np.nan), None, *hc.bounds)
    for k in range(len(edges) - 1):
        lo, hi = np.repeat(sub.lo[None], sub.N, 0), np.repeat(sub.hi[None], sub.N, 0)
        lo[:, var], hi[:, var] = edges[k], edges[k + 1]
        x0 = np.clip(best[rows], lo, hi)
        out[rows, k] = sub.within(sub.solve(x0, lo, hi))
    return out


def rate_upper_bound(
    model,
    data: list[dict],
    fps: float,
    hcs: list,
    bests: list,
    frame_ok: np.ndarray,  # noqa: ANN001
) -> dict:
    """An UPPER bound on the frames any retargeter can make ok under the finger VELOCITY bounds,
    from each one-variable finger alone (the frames all fingers meet cannot exceed the fewest any
    one meets): per side and finger, the most frames of a velocity-bounded trajectory of its
    variable on which the frame's hand problem stays feasible with the variable there (the other
    fingers and the hand pose free per frame: :func:`cell_feasible`) and the per-frame ceiling of
    both sides ``frame_ok (N,)`` holds. Exact on a relaxed grid
    (:func:`h2h.retarget.finger_paths.most_frames_path`): the variable's range in
    :data:`UPPER_CELLS` cells, a cell counts where some value in it is feasible, and a step may
    cross one cell more than the bound allows (``floor(V / h) + 1``), so every continuous trajectory
    maps to a cell path that counts at least its frames. As exact as the per-frame solves (local
    LM: a cell it calls infeasible might not be, as for the per-frame ceiling)."""
    T = data[0]["targets"].wrist.shape[0]
    fingers = {}
    for j, side in enumerate(("left", "right")):
        hm, hc, best = model.hands[j], hcs[j], bests[j]
        for f, chain in enumerate(hm.chains):
            if chain.n != 1:
                continue  # a multi-variable finger (the thumb) needs a joint grid; the min needs no more
            var = int(hm.finger_var[f, 0])
            col = model.hand_index[j].reshape(5, -1)[f, 0]
            edges = np.linspace(hm.lower[var], hm.upper[var], UPPER_CELLS + 1)
            v_cells = int(np.floor(model.velocity_limit[col] / fps / (edges[1] - edges[0]))) + 1
            t0 = time.process_time()
            met = cell_feasible(hc, best, var, edges, np.flatnonzero(frame_ok)) & frame_ok[:, None]
            count = sum(most_frames_path(m, None, v_cells).count for m in np.split(met, len(data)))
            fingers[f"{side}_{hm.joint_names[var]}"] = {
                "frames": round(count / len(frame_ok), 4),
                "cpu_s": round(time.process_time() - t0, 1),
            }
    return {
        "per_finger": fingers,
        "upper_bound": min(v["frames"] for v in fingers.values()),
        "cells": UPPER_CELLS,
        "frames_per_clip": T,
    }


def clip_data(model, clips: int, frames: int, fps: float, kp: np.ndarray) -> list[dict]:  # noqa: ANN001
    """Per clip of bench_labels' real_hands set: its labels (the current retargeter), targets and
    the human's scaled thumb-index distance per hand ``(T, 2)`` (bench_labels' aperture)."""
    out = []
    for seed in range(clips):
        clip = with_real_hands(
            synthetic_manipulation_clip(frames, fps, seed=1000 + seed), kp, offset=97 * seed
        )
        lab = retarget_skeleton(clip.skeleton, model)
        tg = clip_targets(model, clip.skeleton, lab.calibration)
        gap = np.stack(
            [human_aperture_m(clip.skeleton, lab.calibration, s) for s in ("left", "right")], axis=1
        )
        out.append({"labels": lab, "targets": tg, "gap": gap})
    return out


def skeleton_data(model, path: Path) -> dict:  # noqa: ANN001
    """:func:`clip_data`'s entry for a recovered skeleton (``h2h recover``'s ``skeleton.npz``)."""
    skel = Skeleton.load(path)
    lab = retarget_skeleton(skel, model)
    gap = np.stack([human_aperture_m(skel, lab.calibration, s) for s in ("left", "right")], axis=1)
    return {"labels": lab, "targets": clip_targets(model, skel, lab.calibration), "gap": gap, "fps": skel.fps}


def _stats_mm(x: np.ndarray) -> dict[str, float | None]:
    """Median and p95 of ``x`` [m] in mm (None when empty)."""
    if x.size == 0:
        return {"median": None, "p95": None}
    return {"median": round(float(np.median(x)) * 1e3, 2), "p95": round(float(np.percentile(x, 95)) * 1e3, 2)}


def _frac(x: np.ndarray) -> float:
    return round(float(np.mean(x)), 4)


def ceiling(
    model, data: list[dict], fps: float, aperture: bool, rate: bool, seed: int = 0,  # noqa: ANN001
    lower: bool = True, upper: bool = True,
) -> dict:  # fmt: skip
    """The ceilings of ``data`` (:func:`clip_data`), per side and both sides; with ``rate``, the
    rate-bounded lower bounds (``lower``) and, without ``aperture``, :func:`rate_upper_bound`
    (``upper``)."""
    th = thresholds_si()
    T = data[0]["targets"].wrist.shape[0]
    rng = np.random.default_rng(seed)
    res: dict = {"per_side": {}}
    within = {}
    hcs, bests = [], []
    for j, side in enumerate(("left", "right")):
        hm = model.hands[j]
        tip = np.concatenate(
            [
                np.where(d["targets"].hands[j].valid[..., None], d["targets"].hands[j].tip, np.nan)
                for d in data
            ]
        )  # (N, 5, 3)
        gap = np.concatenate([d["gap"][:, j] for d in data]) if aperture else None
        hc = HandCeiling(hm, tip, gap, th["tip_m"], th["wrist_m"], th["palm_rad"], th["tip_m"])
        ql = np.concatenate([hm.flat(model.hand_q(d["labels"].q, j)) for d in data])
        t0 = time.process_time()
        best, k, win = best_of(hc, starts(hc, ql, rng))
        hcs.append(hc)
        bests.append(best)
        w = win.any(0)
        e = hc.errors(best)
        side_out = {
            "within_no_rate_bounds": _frac(w),
            "within_by_start": {f"{i}_{s}": _frac(win[i]) for i, s in enumerate(STARTS)},
            "within_first_two_starts": _frac(win[:2].any(0)),
            "found_by_one_start_only": int((win.sum(0) == 1).sum()),
            "not_within_worst_tip_error_mm": _stats_mm(np.nanmax(e["tip"], 1)[~w]),
            "cpu_s": round(time.process_time() - t0, 1),
        }
        within[(side, "none")] = w
        # the labels' own fingers (under every finger bound), the hand pose re-solved per frame:
        # what placing the hand better could still gain without touching the fingers
        wl = fixed_fingers(hc, ql, [np.zeros((hc.N, 6)), best[:, hc.dof :]])
        side_out["within_labels_fingers_best_hand_pose"] = _frac(wl)
        within[(side, "labels_fingers")] = wl
        if rate and lower:
            cols = model.hand_index[j][model.hand_index[j] >= 0]
            for name, a in (("velocity", None), ("velocity_acceleration", model.acceleration_limit[cols])):
                t0 = time.process_time()
                wr = rate_bounded(hc, best, T, fps, model.velocity_limit[cols], a)
                side_out[f"within_{name}_bounds_lower_bound"] = _frac(wr)
                side_out[f"cpu_s_{name}"] = round(time.process_time() - t0, 1)
                within[(side, name)] = wr
        res["per_side"][side] = side_out
    names = ["none", "labels_fingers"] + (["velocity", "velocity_acceleration"] if rate and lower else [])
    res["both_sides"] = {n: _frac(within[("left", n)] & within[("right", n)]) for n in names}
    lab_ok = np.concatenate([d["labels"].status == "ok" for d in data])
    res["labels_ok_fraction"] = _frac(lab_ok)
    res["labels_ok_where_ceiling_not"] = int(
        (lab_ok & ~(within[("left", "none")] & within[("right", "none")])).sum()
    )
    if rate and upper and not aperture:  # the documented velocity bound: how far above the lower bound?
        res["velocity_upper_bound"] = rate_upper_bound(
            model, data, fps, hcs, bests, within[("left", "none")] & within[("right", "none")]
        )
    per_clip = np.split(within[("left", "none")] & within[("right", "none")], len(data))
    res["both_sides_no_rate_bounds_per_clip"] = [_frac(c) for c in per_clip]
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--robot", default="g1_brainco")
    ap.add_argument("--clips", type=int, default=10, help="real_hands clips (bench_labels' default 10)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--no-rate", action="store_true", help="skip the rate-bounded ceilings")
    ap.add_argument("--no-upper", action="store_true", help="skip the velocity upper bound (the slow part)")
    ap.add_argument("--upper-only", action="store_true", help="tips only: per-frame ceiling + upper bound")
    ap.add_argument(
        "--skeleton", type=Path, action="append", default=[],
        help="a recovered skeleton.npz (h2h recover): its ceilings, not the real_hands clips (repeatable)",
    )  # fmt: skip
    args = ap.parse_args()
    if args.skeleton:
        model = RobotModel.from_embodiment(load_robot(args.robot))
        out = {"robot": model.name, "load_average": list(os.getloadavg()), "skeletons": {}}
        for path in args.skeleton:
            d = skeleton_data(model, path)
            out["skeletons"][str(path)] = {
                "tips_only": ceiling(
                    model, [d], d["fps"], aperture=False, rate=not args.no_rate, upper=not args.no_upper
                ),
                "tips_and_aperture": ceiling(model, [d], d["fps"], aperture=True, rate=not args.no_rate),
            }
        print(json.dumps(out, indent=2 if args.json else None))
        return
    data_dir = shared_data()
    pkl = data_dir / "dex-retargeting-hand" / "human_joint_right.pkl" if data_dir else None
    if pkl is None or not pkl.exists():
        print(json.dumps({"skipped": "no ../shared/data/dex-retargeting-hand"}))
        return
    model = RobotModel.from_embodiment(load_robot(args.robot))
    fps = 30.0
    t0 = time.process_time()
    data = clip_data(model, args.clips, args.frames, fps, load_hand_keypoints(pkl))
    out = {
        "robot": model.name,
        "data": "bench_labels real_hands: synthetic manipulation clips with the real dex-retargeting hand",
        "clips": args.clips,
        "frames_per_clip": args.frames,
        "thresholds": {k: float(v) for k, v in thresholds_si().items()},
        "aperture_threshold_m": "the fingertip threshold (thumb-index distance vs the human's, scaled)",
        "load_average": list(os.getloadavg()),
        "cpu_s_labels": round(time.process_time() - t0, 1),
    }
    rate, lower, upper = not args.no_rate, not args.upper_only, not args.no_upper
    out["tips_only"] = ceiling(model, data, fps, aperture=False, rate=rate, lower=lower, upper=upper)
    if not args.upper_only:
        out["tips_and_aperture"] = ceiling(model, data, fps, aperture=True, rate=rate)
    print(json.dumps(out, indent=2 if args.json else None))


if __name__ == "__main__":
    main()
