"""Stage 2: arms. Damped (LM) Jacobian IK over the 7 arm joints.

Targets (torso link frame, from :mod:`h2h.retarget.targets`): wrist position ``y_w``, elbow
position ``y_e`` (shoulder-relative, arm-scaled) and the hand-root (palm) orientation ``R_h*``.
Per arm, Eq. ``part_ik`` with

    r(q) = [ w_w (p_wrist(q) - y_w) ;  w_e (p_elbow(q) - y_e) ;  w_o Log(R_hand(q)^T R_h*) ]

plus ``lam ||q - q_prev||^2`` and the joint-limit box. The arm shares one batched LM call with
the neck and waist (:mod:`h2h.retarget.stages.neck_waist`): their problems are independent, so
stacking them changes nothing but speed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from h2h.kinematics.lie import axis_rotation
from h2h.numeric.jit import njit
from h2h.retarget.chain import Chain, ChainStack, per_object
from h2h.retarget.task import PointTask

#: Point indices in the arm chain (see :mod:`h2h.retarget.model`).
HAND, WRIST, ELBOW, SHOULDER = 0, 1, 2, 3


def arm_bone_lengths_m(pos: np.ndarray) -> np.ndarray:
    """``(..., 2)`` shoulder->elbow and elbow->wrist distances [m] of an arm chain's points
    ``pos (..., M, 3)`` (its FK points: hand, wrist, elbow, shoulder)."""
    return np.linalg.norm(pos[..., [ELBOW, WRIST], :] - pos[..., [SHOULDER, ELBOW], :], axis=-1)


#: Length [m] of the hand-frame axis points of :func:`hand_axes_chain`.
HAND_AXIS_M = 0.1
#: :func:`hand_axes_chain` of the chains alive (:func:`h2h.retarget.chain.per_object`).
_HAND_AXES: dict = {}


def hand_axes_chain(chain: Chain) -> Chain:
    """``chain`` with three more points, ``HAND_AXIS_M`` along the x, y and z axes of its hand
    point (indices ``len(chain.point_names) + 0..2``): any point ``t`` fixed in the hand frame
    is then an affine combination of chain points, ``p_hand + R_hand t = (1 - sum_k t_k / L)
    p_hand + sum_k (t_k / L) p_k`` (:func:`hand_point_coefficients`), so a task row can follow
    it with per-frame coefficients. One per chain (cached while the chain lives)."""
    return per_object(_HAND_AXES, chain, lambda: _hand_axes_chain(chain))


def _hand_axes_chain(chain: Chain) -> Chain:
    T = np.tile(chain.T_point[HAND], (3, 1, 1))
    T[:, :3, 3] += HAND_AXIS_M * chain.T_point[HAND, :3, :3].T  # row k: L along hand axis k
    return replace(
        chain,
        point_names=chain.point_names + ("hand_x", "hand_y", "hand_z"),
        point_link=np.concatenate([chain.point_link, np.repeat(chain.point_link[HAND], 3)]),
        T_point=np.concatenate([chain.T_point, T]),
    )


def hand_point_coefficients(t_hand: np.ndarray, n_points: int) -> np.ndarray:
    """``(..., n_points + 3)`` row coefficients over the points of :func:`hand_axes_chain` (with
    ``n_points`` original points) of the points ``t_hand (..., 3)`` fixed in the hand frame [m]."""
    c = np.zeros(t_hand.shape[:-1] + (n_points + 3,))
    c[..., n_points:] = t_hand / HAND_AXIS_M
    c[..., HAND] = 1.0 - t_hand.sum(-1) / HAND_AXIS_M
    return c


class FingertipTargets(NamedTuple):
    """The fingertips as arm targets: ``tip_hand (T, 2, 5, 3)`` the robot's fingertips in each
    hand root frame [m] (the hand stage's solution), ``target (T, 2, 5, 3)`` where the status
    wants them in the torso frame [m], ``valid (T, 2, 5)``."""

    tip_hand: np.ndarray
    target: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True)
class ArmWeights:
    """``wrist``, ``elbow`` [1/m]; ``palm`` orientation [1/rad]; ``lam`` temporal weight."""

    wrist: float = 1.0
    elbow: float = 0.3
    palm: float = 0.05
    lam: float = 1e-5


def fill_arm_task(
    task: PointTask,
    rows: np.ndarray,
    wrist: np.ndarray,
    elbow: np.ndarray,
    hand_R: np.ndarray,
    arm_valid: np.ndarray,
    palm_valid: np.ndarray,
    weights: ArmWeights,
) -> None:
    """Write arm targets into stack rows ``rows (T, 2)`` (left, right).

    Args:
        task: a :class:`PointTask` with 2 position rows and ``ori_point = HAND``.
        rows: stack element of each (frame, side).
        wrist, elbow: ``(T, 2, 3)`` targets [m] (torso frame).
        hand_R: ``(T, 2, 3, 3)`` hand-root orientation targets (torso frame).
        arm_valid, palm_valid: ``(T, 2)`` masks; invalid rows get zero weight.
    """
    task.C[rows, 0, WRIST] = 1.0
    task.C[rows, 1, ELBOW] = 1.0
    task.t[rows, 0] = np.where(np.isfinite(wrist), wrist, 0.0)
    task.t[rows, 1] = np.where(np.isfinite(elbow), elbow, 0.0)
    task.w[rows, 0] = weights.wrist * arm_valid
    task.w[rows, 1] = weights.elbow * arm_valid
    task.w_ori[rows] = weights.palm * palm_valid
    task.R_target[rows] = hand_R


_SEED_AXES = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0]], float)


@njit(cache=True)
def _viterbi(unary, cand, w_step):  # noqa: ANN001, ANN202
    """Index path ``(T,)`` minimising ``sum_t unary[t, k_t] + sum_t sum_j w_j (cand[t, k_t, j] -
    cand[t-1, k_{t-1}, j])^2`` over ``K`` candidates per frame (``unary (T, K)``, ``cand (T, K, n)``)."""
    T, K = unary.shape
    n = cand.shape[2]
    cost = unary[0].copy()
    back = np.zeros((T, K), np.int64)
    new = np.empty(K)
    for t in range(1, T):
        for k in range(K):
            best, arg = np.inf, 0
            for p in range(K):
                c = cost[p]
                for j in range(n):
                    d = cand[t, k, j] - cand[t - 1, p, j]
                    c += w_step[j] * d * d
                if c < best:
                    best, arg = c, p
            new[k] = best + unary[t, k]
            back[t, k] = arg
        cost[:] = new
    path = np.empty(T, np.int64)
    path[T - 1] = int(np.argmin(cost))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


#: Branch choice weights: limit excess [1/rad] dominates; the squared step [1/rad^2] breaks ties
#: by continuity (a real arm moves continuously, so it changes branch only where branches meet).
LIMIT_EXCESS_WEIGHT = 1e3


def choose_branches(cand: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """One candidate per frame for the whole clip: ``cand (T, K, n)`` -> ``(T, n)``.

    Minimises the total limit excess of every joint over the clip plus the squared joint step
    between frames (dynamic programming over the ``K`` candidates), so a frame is never locked in
    a branch because of its own limits alone, and frame 0 is chosen with the whole clip in view.
    Frames without a finite candidate (missing targets) are bridged: they take the previous
    frame's candidates at no cost, so the choice stays continuous across a gap.
    """
    ok = np.isfinite(cand).all(axis=(1, 2))
    if not ok.any():
        return np.zeros(cand.shape[::2])
    idx = np.where(ok, np.arange(len(ok)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = np.flatnonzero(ok)[0]
    c = cand[idx]  # (T, K, n) gaps filled from the last frame that has candidates
    excess = (np.maximum(lower - c, 0) + np.maximum(c - upper, 0)).sum(-1)  # (T, K)
    excess[~ok] = 0.0
    # a tiny pull to the middle of the range: the candidate with margin wins an exact tie
    mid = 0.5 * (lower + upper)
    unary = LIMIT_EXCESS_WEIGHT * excess + 1e-6 * ((c - mid) ** 2).sum(-1) * ok[:, None]
    path = _viterbi(np.ascontiguousarray(unary), np.ascontiguousarray(c), np.ones(c.shape[-1]))
    return np.where(ok[:, None], c[np.arange(c.shape[0]), path], np.nan)


def arm_seed(
    chain,
    R_hand_rest: np.ndarray,
    shoulder: np.ndarray,
    elbow: np.ndarray,
    wrist: np.ndarray,
    hand_R: np.ndarray,
) -> np.ndarray | None:  # noqa: ANN001 - chain: h2h.retarget.chain.Chain
    """Analytic seed for a pitch-roll-yaw / pitch / roll-pitch-yaw arm hanging along -z at rest.

    With upper-arm direction ``u`` and forearm direction ``f`` (torso frame):
    ``roll = asin(u_y)``, ``pitch = atan2(-u_x, -u_z)``, ``elbow = -angle(u, f)``,
    ``yaw = atan2(f'_y, f'_x)`` with ``f' = (Ry(pitch) Rx(roll))^T f``; the wrist angles are the
    Z-X-Y Euler angles of ``R_fore^T R_hand* R_hand_rest^T``. Returns ``None`` when the chain's
    axes do not follow this layout (the caller then seeds from the previous/home posture).

    Args:
        chain: the arm chain; R_hand_rest: ``(3, 3)`` hand root orientation at q = 0 (torso frame).
        shoulder: ``(3,)``; elbow, wrist: ``(T, 3)`` targets [m]; hand_R: ``(T, 3, 3)`` targets.

    Returns:
        ``(T, 7)`` [rad], clipped to the limits, or ``None``.
    """
    if (
        chain.n != 7
        or not np.allclose(chain.axis, _SEED_AXES)
        or not np.allclose(chain.T_fixed[:, :3, :3], np.eye(3), atol=1e-9)
    ):
        return None
    u = elbow - shoulder
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)
    f = wrist - elbow
    f = f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
    roll_a = np.arcsin(np.clip(u[:, 1], -1, 1))
    pitch_a = np.arctan2(-u[:, 0], -u[:, 2])
    # the second shoulder branch (pitch + pi, pi - roll) points the upper arm the same way
    roll_b = np.where(roll_a >= 0, np.pi, -np.pi) - roll_a
    pitch_b = np.where(pitch_a > 0, pitch_a - np.pi, pitch_a + np.pi)
    el = -np.arccos(np.clip(np.sum(u * f, -1), -1, 1))
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    cands = []
    for pitch, roll in ((pitch_a, roll_a), (pitch_b, roll_b)):
        R_sh = axis_rotation(1, pitch) @ axis_rotation(0, roll)
        fl = np.einsum("tji,tj->ti", R_sh, f)
        yaw = np.arctan2(fl[:, 1], fl[:, 0])
        R_fore = R_sh @ axis_rotation(2, yaw) @ axis_rotation(1, el)
        Rw = np.swapaxes(R_fore, 1, 2) @ hand_R @ R_hand_rest.T
        wp = np.arcsin(np.clip(Rw[:, 2, 1], -1, 1))
        wy = np.arctan2(-Rw[:, 2, 0], Rw[:, 2, 2])
        wr = np.arctan2(-Rw[:, 0, 1], Rw[:, 1, 1])
        wb = (wrap(wr + np.pi), np.where(wp >= 0, np.pi, -np.pi) - wp, wrap(wy + np.pi))
        for w in ((wr, wp, wy), wb):
            cands.append(np.stack([pitch, roll, yaw, el, *w], -1))
    # every arm limit (yaw and wrist included) and continuity over the clip pick the branch
    q = choose_branches(np.stack(cands, 1), chain.lower, chain.upper)
    return np.clip(np.nan_to_num(q), chain.lower, chain.upper)


#: A warm-started seed frame that misses its wrist by more than this [m] or its palm by more than
#: this [rad] is also multi-started (a joint limit or a branch change on the way): the better kept.
RESEED_WRIST_M = 0.005
RESEED_PALM_RAD = 0.1


def numeric_arm_seed(
    chain,
    wrist: np.ndarray,
    elbow: np.ndarray,
    hand_R: np.ndarray,
    arm_valid: np.ndarray,
    palm_valid: np.ndarray,
    weights: ArmWeights,
    starts: int = 12,
    iterations: int = 12,
    seed: int = 0,
) -> np.ndarray:  # noqa: ANN001 - chain: h2h.retarget.chain.Chain
    """Seed for any arm (when :func:`arm_seed`'s axis layout does not apply), frame by frame.

    The arm task (Eq. ``part_ik``, this stage's weights) is solved along the clip, each frame
    warm-started from the solution of the frame before (one sequential LM pass), so the arm keeps
    its branch as it moves. A multi-start (the rest posture and ``starts - 1`` fixed pseudo-random
    postures inside the limits, ``iterations`` LM iterations each, lowest cost kept) chooses the
    branch where there is no frame before: the first frame of each run of valid frames (clip
    start, after a gap). Where the warm start leaves a run of frames more than ``RESEED_WRIST_M``
    off the wrist or ``RESEED_PALM_RAD`` off the palm (a limit or a branch change on the way, or a
    target out of reach), the run's first frame is multi-started too; if that lowers its cost, the
    run is solved again from there, and each frame keeps the better of its two solutions.

    Args:
        chain: the arm chain; wrist, elbow: ``(T, 3)``; hand_R: ``(T, 3, 3)``; arm_valid,
            palm_valid: ``(T,)``.

    Returns:
        ``(T, n)`` [rad] inside the limits.
    """
    T = wrist.shape[0]
    targets = (wrist, elbow, hand_R, arm_valid, palm_valid)
    valid = np.asarray(arm_valid, bool)
    first = np.flatnonzero(valid & ~np.concatenate([[False], valid[:-1]]))  # a run of valid frames starts
    q0 = np.tile(np.clip(np.zeros(chain.n), chain.lower, chain.upper), (T, 1))
    q0[first] = _multi_start(chain, first, targets, weights, starts, iterations, seed)[0]
    res = _chained(chain, np.arange(T), targets, weights, q0, iterations)
    q, cost = res.q, res.cost
    miss = _misses(res.r, weights) & valid
    miss[first] = False
    heads = np.flatnonzero(miss & ~np.concatenate([[False], miss[:-1]]))  # first frame of each run
    if heads.size == 0:
        return q
    q_h, cost_h = _multi_start(chain, heads, targets, weights, starts, iterations, seed)
    better = cost_h < cost[heads]
    if better.any():
        run = np.cumsum(np.isin(np.arange(T), heads[better]) | ~miss) * miss  # run id per frame
        redo = np.flatnonzero(np.isin(run, run[heads[better]]))  # the frames of the improved runs
        q_r = q[redo].copy()
        q_r[np.isin(redo, heads)] = q_h[better]
        res2 = _chained(chain, redo, targets, weights, q_r, iterations)
        keep = res2.cost < cost[redo]
        q[redo[keep]] = res2.q[keep]
    return q


def _misses(r: np.ndarray, weights: ArmWeights) -> np.ndarray:
    """``(B,)`` where the arm-task residual ``r (B, 9)`` (wrist, elbow, palm rows) is more than
    ``RESEED_WRIST_M`` off the wrist or ``RESEED_PALM_RAD`` off the palm."""
    wrist = np.linalg.norm(r[:, :3], axis=1) / max(weights.wrist, 1e-12)
    palm = np.linalg.norm(r[:, -3:], axis=1) / max(weights.palm, 1e-12)
    return (wrist > RESEED_WRIST_M) | (palm > RESEED_PALM_RAD)


def _arm_task(chain, frames: np.ndarray, targets: tuple, weights: ArmWeights) -> PointTask:  # noqa: ANN001
    """The arm task of ``frames (B,)`` (repeats allowed) over ``ChainStack([chain], repeat=B)``."""
    wrist, elbow, hand_R, arm_valid, palm_valid = (a[frames][:, None] for a in targets)  # (B, 1, ...)
    task = PointTask.empty(ChainStack([chain], repeat=len(frames)), rows=2, ori_point=HAND)
    fill_arm_task(task, np.arange(len(frames))[:, None], wrist, elbow, hand_R, arm_valid, palm_valid, weights)
    return task


def _chained(chain, frames, targets, weights, q0, iterations):  # noqa: ANN001, ANN202
    """LM over ``frames`` (sorted) in order, each from the solution of the frame before it where
    that is in ``frames`` too, else from ``q0``: the :class:`LMResult`."""
    task = _arm_task(chain, frames, targets, weights)
    prev = np.searchsorted(frames, frames - 1)
    has_prev = (prev < len(frames)) & (frames[np.minimum(prev, len(frames) - 1)] == frames - 1)
    start_from = np.where(has_prev, prev, -1)
    st = task.stack
    return task.solve(q0, st.lower, st.upper, q_reg=q0, iterations=iterations, start_from=start_from)


def _multi_start(chain, frames, targets, weights, starts, iterations, seed):  # noqa: ANN001, ANN202
    """Best of ``starts`` LM solves per frame of ``frames (F,)``: ``q (F, n)``, ``cost (F,)``."""
    F, n = len(frames), chain.n
    lo, hi = chain.lower, chain.upper
    rng = np.random.default_rng(seed)
    q_starts = np.concatenate([np.clip(np.zeros((1, n)), lo, hi), rng.uniform(lo, hi, (starts - 1, n))])
    if F == 0:
        return np.zeros((0, n)), np.zeros(0)
    task = _arm_task(chain, np.repeat(frames, starts), targets, weights)
    q0 = np.tile(q_starts, (F, 1))
    res = task.solve(q0, task.stack.lower, task.stack.upper, q_reg=q0, iterations=iterations)
    cost = res.cost.reshape(F, starts)
    best = np.argmin(cost, axis=1)
    return res.q.reshape(F, starts, n)[np.arange(F), best], cost[np.arange(F), best]
