"""Each finger's reachable set, and how far a fingertip target lies outside it.

A finger chain of ``n`` variables (mimic joints follow them, :mod:`h2h.retarget.chain`) moves its
tip over a curve (``n = 1``, e.g. a coupled under-actuated finger), a surface (``n = 2``) or a
volume (``n >= 3``) in the hand root frame. :func:`fingertip_reach_mm` is the distance from a
target to that set: the nearest of a grid of joint samples over the joint ranges (built once per
hand, :func:`finger_samples`), refined by box-constrained LM on that finger alone (a one-off IK
whose residual is the best tip error the finger can achieve with the hand where its target puts
it). The status uses it to tell "this fingertip target is out of the finger's reach" from "the
solver or the rate bounds missed a reachable target" (:func:`h2h.retarget.retargeter._cause`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.kinematics.lie import skew, so3_exp
from h2h.retarget.chain import ChainStack, per_object
from h2h.retarget.lm import solve_lm
from h2h.retarget.stages.hand import HandModel, tip_task
from h2h.retarget.task import PointTask

#: Joint samples per finger (about: the grid has ``round(SAMPLES ** (1 / n))`` values per variable).
SAMPLES: int = 1024
#: LM starts per target: its ``SEEDS`` nearest samples (the finger's tip set can fold back on itself).
SEEDS: int = 3
#: LM iterations of the refinement from the nearest samples.
REFINE_ITERATIONS: int = 12


class FingerSamples(NamedTuple):
    """``q (S, n)`` joint samples of one finger chain (padded to the hand stack's width) and
    ``tip (S, 3)`` their fingertip positions in the hand root frame [m]."""

    q: np.ndarray
    tip: np.ndarray


#: :func:`finger_samples` of the hands alive (:func:`h2h.retarget.chain.per_object`).
_SAMPLES: dict = {}


def _grid(lower: np.ndarray, upper: np.ndarray, width: int) -> np.ndarray:
    """``(S, width)`` a grid over the box ``[lower, upper] (n,)`` of about :data:`SAMPLES` points
    (a zero-width variable gets one value); columns past ``n`` are 0 (stack padding)."""
    n = len(lower)
    moving = upper > lower
    k = max(2, int(round(SAMPLES ** (1.0 / max(int(moving.sum()), 1)))))
    axes = [
        np.linspace(a, b, k) if m else np.array([a]) for a, b, m in zip(lower, upper, moving, strict=True)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)  # (S, n)
    out = np.zeros((len(grid), width))
    out[:, :n] = grid
    return out


def finger_samples(hm: HandModel) -> tuple[FingerSamples, ...]:
    """Per finger (thumb..little), a grid of joint samples over its ranges and their fingertips
    (computed once per hand)."""
    return per_object(_SAMPLES, hm, lambda: _finger_samples(hm))


def _finger_samples(hm: HandModel) -> tuple[FingerSamples, ...]:
    width = max(c.n for c in hm.chains)
    out = []
    for c in hm.chains:
        q = _grid(c.lower, c.upper, width)[:, : c.n]  # (S, n) the chain's own variables
        tip = ChainStack([c], repeat=len(q)).fk_numpy(q).pos[:, hm.tip_point]  # (S, 3)
        out.append(FingerSamples(np.pad(q, ((0, 0), (0, width - c.n))), tip))
    return tuple(out)


def _nearest(samples: FingerSamples, x: np.ndarray, k: int) -> np.ndarray:
    """``(N, k)`` indices of the ``k`` sample tips nearest to each point ``x (N, 3)`` (brute
    force, in chunks; in no particular order)."""
    s2 = np.einsum("sk,sk->s", samples.tip, samples.tip)
    out = np.empty((len(x), k), np.int64)
    for a in range(0, len(x), 512):
        d2 = s2[None, :] - 2.0 * x[a : a + 512] @ samples.tip.T  # (n, S), + |x|^2 (constant per row)
        out[a : a + 512] = np.argpartition(d2, k - 1, axis=1)[:, :k] if k > 1 else np.argmin(d2, 1)[:, None]
    return out


def fingertip_reach_mm(hm: HandModel, tip: np.ndarray) -> np.ndarray:
    """``(N, 5)`` distance [mm] of each fingertip target ``tip (N, 5, 3)`` [m, hand root frame]
    from everything that finger can reach within its joint ranges and mimic rules: 0 where the
    finger can put its tip on the target, NaN where the target is not finite
    (:func:`nearest_reachable`)."""
    return nearest_reachable(hm, tip)[0]


def beyond_reach(hm: HandModel, tip: np.ndarray, threshold_mm: float) -> np.ndarray:
    """``(N,)`` some finger's target in ``tip (N, 5, 3)`` [m, hand root frame; NaN: none] lies
    farther than ``threshold_mm`` from everything that finger reaches (:func:`fingertip_reach_mm`)."""
    with np.errstate(invalid="ignore"):  # NaN (no target) compares False
        return (fingertip_reach_mm(hm, tip) > threshold_mm).any(-1)


def nearest_reachable(hm: HandModel, tip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 5)`` :func:`fingertip_reach_mm` and ``(N, 5, nv)`` the finger variables whose tip is
    nearest to each target (0 where it is not finite).

    The nearest :data:`SEEDS` of :func:`finger_samples`, each refined by LM on the finger alone,
    the best kept (an estimate from above of the true distance: local, but started from the
    nearest points of a dense grid)."""
    tip = np.asarray(tip, float)
    samples = finger_samples(hm)
    out = np.full(tip.shape[:2], np.nan)
    q_out = np.zeros(tip.shape[:2] + samples[0].q.shape[1:])
    ok = np.isfinite(tip).all(-1)  # (N, 5)
    rows = np.flatnonzero(ok.any(1))
    if rows.size == 0:
        return out, q_out
    k = SEEDS
    want = np.repeat(tip[rows], k, axis=0).reshape(rows.size, k, 5, 3)  # (R, k, 5, 3)
    q0 = np.empty(want.shape[:3] + samples[0].q.shape[1:])  # (R, k, 5, n)
    for f in range(5):
        bad = ~ok[rows, f]
        want[bad, :, f] = samples[f].tip[0]  # no target: the first sample itself (residual 0)
        q0[:, :, f] = samples[f].q[_nearest(samples[f], want[:, 0, f], k)]
    task = tip_task(hm, want.reshape(-1, 5, 3), np.ones((rows.size * k, 5)))  # one hand per start
    stack = task.stack
    res = task.solve(q0.reshape(stack.B, -1), stack.lower, stack.upper, iterations=REFINE_ITERATIONS)
    dist = np.linalg.norm(res.r, axis=-1).reshape(rows.size, k, 5) * 1e3
    best = dist.argmin(1)  # (R, 5) the best start per finger
    R5 = np.arange(rows.size)[:, None], np.arange(5)[None]
    out[rows] = np.where(ok[rows], dist[R5[0], best, R5[1]], np.nan)
    q_best = res.q.reshape(rows.size, k, 5, -1)[R5[0], best, R5[1]]  # (R, 5, n)
    q_out[rows] = np.where(ok[rows][..., None], q_best, 0.0)
    return out, q_out


class HandPlacement(NamedTuple):
    """A hand pose near its target pose and finger postures that put every fingertip near its
    target (:func:`place_hand`), per frame: ``feasible (N,)`` all within the bounds; ``q (N, 5,
    nv)`` the finger variables; ``wrist_shift_m (N, 3)`` and ``rotvec (N, 3)`` the hand's rigid
    move about its wrist point, in its target root frame (``x -> w + R(rotvec) (x - w) + shift``);
    ``tip_error_m (N, 5)`` each fingertip's distance from its target then (NaN: no target)."""

    feasible: np.ndarray
    q: np.ndarray
    wrist_shift_m: np.ndarray
    rotvec: np.ndarray
    tip_error_m: np.ndarray


#: The placements' hinges sit at this fraction of each bound (room for the arm solve's error).
#: So the sequence placement is for the targets beyond this fraction of the fingertip threshold
#: from their finger's reach (:func:`h2h.retarget.retargeter._out_of_reach`: a finger that only
#: just reaches leaves nothing for the arm's error), while a status's "reach" cause is the
#: threshold itself (:func:`h2h.retarget.retargeter._cause_inputs`: that target cannot be met
#: within it with the hand at its target pose). The opt-in per-frame placement
#: (:func:`h2h.retarget.retargeter._place_hands`) asks the status's test (as landed in cccc340),
#: although its solve aims at this fraction too: asking at the aim instead (the frames 13.5-15 mm
#: beyond reach placed as well) lowered its G1 ok fraction on the 10 real-hand clips of 300 frames
#: (bench_labels' real_hands clips, place_hands=True) from 0.4123 to 0.4093 (main 12e0190, session 12).
PLACE_MARGIN: float = 0.9
#: Weight of :func:`place_hand`'s thumb-finger distance rows (relative to the fingertip hinges).
APERTURE_WEIGHT: float = 3.0
#: [m/rad] the palm hinge's scale in metres (a fingertip about 0.1 m from the wrist).
_PALM_ARM_M: float = 0.1
#: Bounds of the hand's rigid move ``(rotvec (3,) [rad], shift (3,) [m])`` in the placement solves.
MOVE_LO: np.ndarray = np.r_[np.full(3, -np.pi / 2), np.full(3, -0.1)]
MOVE_HI: np.ndarray = np.r_[np.full(3, np.pi / 2), np.full(3, 0.1)]


def hinge(d: np.ndarray, J: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """``r = max(0, 1 - bound / |d|) d`` (so ``|r| = max(0, |d| - bound)``) and its exact Jacobian,
    for ``d (..., 3)`` with Jacobian ``J (..., 3, n)``."""
    e = np.maximum(np.linalg.norm(d, axis=-1), 1e-12)[..., None]
    on = e > bound
    dTJ = np.einsum("...k,...kn->...n", d, J)
    Jr = (1.0 - bound / e)[..., None] * J + (bound / e**3)[..., None] * d[..., None] * dTJ[..., None, :]
    return np.where(on, (1.0 - bound / e) * d, 0.0), np.where(on[..., None], Jr, 0.0)


def rigid_move(
    w: np.ndarray, v: np.ndarray, J: np.ndarray, x_move: np.ndarray, want: np.ndarray, o: int
) -> np.ndarray:
    """The hand's rigid move ``y -> w + R(rotvec) (y - w) + shift`` of its fingertips:
    ``d (A, 5, 3)`` moved fingertip minus target ``want (A, 5, 3)`` from ``v = R (y - w)``, wrist
    point ``w (3,)`` and move ``x_move (A, 6) = (rotvec, shift)``; fills the move's columns
    ``o : o + 6`` of the Jacobian ``J (A, 5, 3, n)`` in place (``-skew(v)``: d(R v)/d rotvec, its
    left Jacobian taken as I; the identity for the shift)."""
    J[..., o : o + 3] = -skew(v)
    J[..., o + 3 : o + 6] = np.eye(3)
    return w + v + x_move[:, None, 3:] - want


def rigid_rows(
    d: np.ndarray, J: np.ndarray, ok: np.ndarray, x_move: np.ndarray, o: int,
    tip_b: float, wrist_b: float, palm_b: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The placement solves' hinge rows (:func:`hinge`): every fingertip error ``d (A, 5, 3)``
    (Jacobian ``J (A, 5, 3, n)``; ``ok (A, 5)``: a target, else no row) beyond ``tip_b``, then the
    move's shift beyond ``wrist_b`` and its rotation vector beyond ``palm_b`` (scaled by
    :data:`_PALM_ARM_M`), the move ``x_move (A, 6) = (rotvec, shift)`` in columns ``o : o + 6``:
    ``r (A, 21)``, ``J (A, 21, n)``."""
    A, n = J.shape[0], J.shape[-1]
    r_tip, J_tip = hinge(d, J, tip_b)
    r_tip, J_tip = r_tip * ok[..., None], J_tip * ok[..., None, None]
    sel = np.zeros((2, A, 3, n))
    sel[0, :, :, o + 3 : o + 6] = np.eye(3)
    sel[1, :, :, o : o + 3] = np.eye(3)
    r_w, J_w = hinge(x_move[:, 3:], sel[0], wrist_b)
    r_p, J_p = hinge(x_move[:, :3], sel[1], palm_b)
    r = np.concatenate([r_tip.reshape(A, 15), r_w, _PALM_ARM_M * r_p], axis=1)
    return r, np.concatenate([J_tip.reshape(A, 15, n), J_w, _PALM_ARM_M * J_p], axis=1)


def finger_columns(J: np.ndarray, finger_var: np.ndarray, width: int) -> np.ndarray:
    """Per-finger Jacobian columns ``J (A, 5, ..., nv)`` (column ``k`` of finger ``f``: its ``k``-th
    variable) as columns of the hand's variables, ``(A, 5, ..., width)``: column ``finger_var[f, k]``
    (:attr:`HandModel.finger_var`, :attr:`HandModel.joint_names` order), the others 0 (``width``
    past the hand's ``dof``: a caller's further variables)."""
    out = np.zeros(J.shape[:-1] + (width,))
    for f in range(5):
        for k in np.flatnonzero(finger_var[f] >= 0):
            out[:, f, ..., finger_var[f, k]] = J[:, f, ..., k]
    return out


def thumb_gaps(aperture_tip: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``gap (N, 4)`` each finger's distance from the thumb in ``aperture_tip (N, 5, 3)`` (0 where
    not kept) and ``on (N, 4)`` bool: kept, the finger and the thumb seen (``seen (N, 5)``) and
    the distance finite: the thumb-finger distance rows of :func:`place_hand` and
    :class:`HandOnArmTask`."""
    a = np.asarray(aperture_tip, float)
    gap = np.linalg.norm(a[:, 1:] - a[:, :1], axis=-1)  # (N, 4) the human's, scaled
    on = seen[:, 1:] & seen[:, :1] & np.isfinite(gap)
    return np.where(on, gap, 0.0), on


def thumb_gap_rows(
    g: np.ndarray, Jg: np.ndarray, gap: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The rows ``w (|g_f| - gap_f)`` of the thumb-finger vectors ``g (A, 4, 3)`` (fingertip minus
    thumb tip) with Jacobian ``Jg (A, 4, 3, n)``: ``r (A, 4)`` and ``J (A, 4, n)`` (exact);
    ``gap``, ``w (A, 4)`` from :func:`thumb_gaps` (``w`` = weight x ``on``)."""
    gn = np.maximum(np.linalg.norm(g, axis=-1), 1e-9)  # (A, 4)
    return w * (gn - gap), w[..., None] * np.einsum("afk,afkn->afn", g / gn[..., None], Jg)


def place_hand(
    hm: HandModel, tip: np.ndarray, tip_m: float, wrist_m: float, palm_rad: float, iterations: int = 60,
    aperture_tip: np.ndarray | None = None, aperture_weight: float = APERTURE_WEIGHT,
    start: HandPlacement | None = None, lam: float = 0.0,
) -> HandPlacement:
    """Fingertip targets ``tip (N, 5, 3)`` [m, hand root frame; NaN: no target] that the fingers
    cannot all reach with the hand at its target pose may still be met within ``tip_m`` if the
    hand itself moves a little: its wrist point by up to ``wrist_m`` and its palm turned by up
    to ``palm_rad`` (the status's own tolerances), the fingers within their ranges and mimic rules.

    A feasibility solve per frame: LM on the hinges ``max(0, e_f - m tip_m)`` of every fingertip
    error and ``max(0, |shift| - m wrist_m)``, ``max(0, |rotvec| - m palm_rad)`` of the hand's move
    (``m`` = :data:`PLACE_MARGIN`; exact Jacobians), from each finger's nearest reachable posture
    (:func:`nearest_reachable`) and the hand at its target pose, so it moves no more than it must.
    ``feasible`` where it ends with every fingertip within ``tip_m`` and the move within the bounds.
    Local: a frame it calls infeasible may still have a placement.

    ``aperture_tip (N, 5, 3)``: the grasp is kept too (DexPilot-style): one row per finger,
    ``aperture_weight (|p_f - p_thumb| - |a_f - a_thumb|)``, so that among the placements the
    hinges allow it takes the one with the human's thumb-finger distances (a rigid move of the
    hand changes no distance between its fingertips: these rows act on the fingers alone).

    ``start``: start there instead (and, with ``lam`` > 0, stay near it: ``lam |x - x_start|^2``
    over the finger variables [rad], rotation vector [rad] and shift [m]), e.g. a placement
    smoothed over time, so that neighbouring frames are placed alike."""

    tip = np.asarray(tip, float)
    N, dof = tip.shape[0], hm.dof
    ok = np.isfinite(tip).all(-1)  # (N, 5)
    want = np.where(ok[..., None], tip, 0.0)
    stack = ChainStack(list(hm.chains), repeat=max(N, 1))
    P, w_pt, var = hm.tip_point, hm.wrist_pos, hm.finger_var
    lo, hi = np.concatenate([hm.lower, MOVE_LO]), np.concatenate([hm.upper, MOVE_HI])
    m = PLACE_MARGIN

    def errors(x: np.ndarray, act: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``d (A, 5, 3)`` fingertip minus target and ``J (A, 5, 3, dof + 6)`` its Jacobian."""
        A = len(act)
        rows = (act[:, None] * 5 + np.arange(5)).ravel()
        fk = stack.fk_numpy(hm.unflat(x[:, :dof]).reshape(A * 5, -1), jacobian=True, rows=rows)
        y = fk.pos[:, P].reshape(A, 5, 3)
        R = so3_exp(x[:, dof : dof + 3])  # (A, 3, 3)
        v = np.einsum("aij,afj->afi", R, y - w_pt)  # (A, 5, 3)
        RJ = np.einsum("aij,afjk->afik", R, fk.jac[:, P, :3].reshape(A, 5, 3, -1))
        J = finger_columns(RJ, var, dof + 6)
        return rigid_move(w_pt, v, J, x[:, dof:], want[act], dof), J

    def residual(x: np.ndarray, act: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        act = np.arange(N) if act is None else act
        d, J = errors(x, act)
        r0, J0 = rigid_rows(d, J, ok[act], x[:, dof:], dof, m * tip_m, m * wrist_m, m * palm_rad)
        r, Jr = [r0], [J0]
        if gap is not None:  # thumb-finger distances: d + want = the placed fingertips
            v = d[:, 1:] - d[:, :1] + (want[act, 1:] - want[act, :1])  # (A, 4, 3)
            r_g, J_g = thumb_gap_rows(v, J[:, 1:] - J[:, :1], gap[act], pair[act] * aperture_weight)
            r.append(r_g)
            Jr.append(J_g)
        return np.concatenate(r, axis=1), np.concatenate(Jr, axis=1)

    gap = pair = None
    if aperture_tip is not None and aperture_weight > 0:
        gap, pair = thumb_gaps(aperture_tip, ok)
    x0 = np.zeros((N, dof + 6))
    if start is None:
        x0[:, :dof] = hm.flat(nearest_reachable(hm, tip)[1])
    else:
        x0[:, :dof] = hm.flat(start.q)
        x0[:, dof : dof + 3], x0[:, dof + 3 :] = start.rotvec, start.wrist_shift_m
    x = solve_lm(residual, x0, lo, hi, lam=max(lam, 1e-10), iterations=iterations, rtol=1e-6).q if N else x0
    e = np.where(ok, np.linalg.norm(errors(x, np.arange(N))[0], axis=-1), np.nan) if N else np.zeros((0, 5))
    shift, rotvec = x[:, dof + 3 :], x[:, dof : dof + 3]
    feasible = (
        (np.where(ok, e, 0.0).max(1, initial=0.0) <= tip_m)
        & (np.linalg.norm(shift, axis=1) <= wrist_m)
        & (np.linalg.norm(rotvec, axis=1) <= palm_rad)
    )
    return HandPlacement(feasible, hm.unflat(x[:, :dof]), shift, rotvec, e)


class HandPose(NamedTuple):
    """The hand's rigid move about its wrist point in its target root frame (``x -> w + R(rotvec)
    (x - w) + shift``), per frame (:func:`place_hand_pose`): ``rotvec (N, 3)``, ``wrist_shift_m
    (N, 3)``, ``within (N,)`` every fingertip within the threshold and the move within its bounds."""

    rotvec: np.ndarray
    wrist_shift_m: np.ndarray
    within: np.ndarray


def place_hand_pose(
    wrist_pos: np.ndarray, tip_hand: np.ndarray, tip: np.ndarray, tip_m: float, wrist_m: float,
    palm_rad: float, iterations: int = 30, margin: float = PLACE_MARGIN,
) -> HandPose:
    """With the fingers as they are, the hand's rigid move that puts every fingertip within
    ``tip_m`` of its target: :func:`place_hand` with the finger variables fixed (the fingers keep
    their rate-feasible trajectories; only the arm has to follow).

    ``wrist_pos (3,)`` the wrist point, ``tip_hand (N, 5, 3)`` the fingertips and ``tip (N, 5, 3)``
    their targets (NaN: none), all in the hand's (target) root frame [m]. LM from no move on the
    hinges ``max(0, e_f - m tip_m)`` of every fingertip error and ``max(0, |shift| - m wrist_m)``,
    ``max(0, |rotvec| - m palm_rad)`` of the move (``m`` = ``margin``, default :data:`PLACE_MARGIN`;
    six variables per frame, no FK: the fingertips move rigidly), so it moves no more than it must.
    ``within``: every error within its threshold (unscaled) at the end."""
    tip = np.asarray(tip, float)
    N = tip.shape[0]
    ok = np.isfinite(tip).all(-1)  # (N, 5)
    want = np.where(ok[..., None], tip, 0.0)
    y = np.asarray(tip_hand, float) - wrist_pos  # (N, 5, 3) from the wrist point
    m = margin

    def moved(x: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``d (A, 5, 3)`` moved fingertip minus target of frames ``rows`` and its Jacobian."""
        v = np.einsum("aij,afj->afi", so3_exp(x[:, :3]), y[rows])
        J = np.zeros(v.shape + (6,))
        return rigid_move(wrist_pos, v, J, x, want[rows], 0), J

    def residual(x: np.ndarray, act: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        rows = np.arange(N) if act is None else act
        d, J = moved(x, rows)
        return rigid_rows(d, J, ok[rows], x, 0, m * tip_m, m * wrist_m, m * palm_rad)

    x = np.zeros((N, 6))
    if N:
        x = solve_lm(residual, x, MOVE_LO, MOVE_HI, lam=1e-10, iterations=iterations, rtol=1e-6).q
    e = np.where(ok, np.linalg.norm(moved(x, np.arange(N))[0], axis=-1), 0.0) if N else np.zeros((0, 5))
    within = (
        (e.max(1, initial=0.0) <= tip_m)
        & (np.linalg.norm(x[:, 3:], axis=1) <= wrist_m)
        & (np.linalg.norm(x[:, :3], axis=1) <= palm_rad)
    )
    return HandPose(x[:, :3], x[:, 3:], within)


#: :class:`HandOnArmTask`'s hinge weight on each fingertip error beyond :data:`PLACE_MARGIN` of
#: its threshold (relative to the plain rows, weight 1 per metre).
HINGE_WEIGHT: float = 10.0
#: ... and on the wrist and palm beyond theirs (stiffer: a fingertip gives way before the wrist).
ARM_HINGE_WEIGHT: float = 50.0


class HandOnArmTask:
    """One arm and its hand's fingers over ``L`` frames as one task (the sequence solve's
    placement, :func:`h2h.retarget.sequence.solve_arm_window`): variables ``y_t = (q_arm (na,),
    x (dof,))``, the arm joints then the hand's finger variables (:attr:`HandModel.joint_names`
    order). Per frame the residual stacks

        the arm task's rows (wrist, elbow, palm: ``arm``, a :class:`PointTask` on the arm chain),
        w_tip (p_H + R_H y_f(x) - tip*_f)                    fingertips, torso frame (5 x 3)
        w_dir (C_f p_f(x) - d*_f)                            finger segment directions (hand frame)
        w_ap (|y_f - y_thumb| - |a_f - a_thumb|)             thumb-finger distances (4)
        H max(0, |e_f| - m tip_m) e_f / |e_f|                each fingertip beyond m x its threshold
        H' max(0, |e_w| - b_w) e_w / |e_w|                   wrist beyond its bound
        H' a max(0, |e_o| - b_o) e_o / |e_o|                 palm beyond its bound

    (``p_H, R_H`` the hand root frame of the arm; ``y_f`` fingertip ``f`` in it; ``m`` =
    :data:`PLACE_MARGIN`, ``H``, ``H'`` = :data:`HINGE_WEIGHT`, :data:`ARM_HINGE_WEIGHT`, ``a`` =
    0.1 m/rad; the bounds ``b`` are ``m`` x the wrist and palm thresholds, or a frame's error at
    the start where it is larger, :meth:`keep_start`). Where the fingers cannot reach their
    targets with the hand at its target pose, the fingertip rows move the hand, the plain wrist
    and palm rows keep it near its target and the hinges within the status tolerances; the
    fingers follow jointly; the grasp aperture is kept. On reachable targets every row is 0 at
    the exact solution (nothing moves away from the truth)."""

    def __init__(
        self, arm: PointTask, hm: HandModel, tip_target: np.ndarray, tip_w: np.ndarray,
        dir_target: np.ndarray, dir_w: np.ndarray, coefficients: np.ndarray,
        aperture_tip: np.ndarray | None, aperture_w: float, wrist_m: float, palm_rad: float, tip_m: float,
        hand_point: int,
    ) -> None:  # fmt: skip
        """``arm``: the arm's task over the ``L`` frames (rows wrist, elbow; the palm
        orientation of point ``hand_point``, the hand root frame); ``tip_target (L, 5, 3)`` the
        fingertip targets in the torso frame with weights ``tip_w (L, 5)`` (0: none);
        ``dir_target (L, 5, P - 1, 3)``, ``dir_w`` the segment direction rows of the hand task
        (:func:`h2h.retarget.stages.hand.hand_task_rows`) and ``coefficients (5, P, P)`` their
        :func:`h2h.retarget.stages.hand.hand_coefficients`; ``aperture_tip (L, 5, 3)`` the
        fingertips whose thumb-finger distances are kept, with weight ``aperture_w``; the
        status thresholds ``wrist_m``, ``palm_rad``, ``tip_m``."""
        self.arm, self.hm = arm, hm
        L = arm.stack.B
        self.L, self.na, self.stack = L, arm.stack.n, arm.stack
        self.hand = ChainStack(list(hm.chains), repeat=L)  # element b: finger b % 5 of frame b // 5
        self.tip_target = np.where(np.isfinite(tip_target), tip_target, 0.0)  # (L, 5, 3)
        self.tip_w = np.asarray(tip_w, float)  # (L, 5)
        self.dir_target, self.dir_w = dir_target, dir_w  # (L, 5, P - 1, 3), (L, 5, P - 1)
        self.C = coefficients[:, 1:]  # (5, P - 1, P) the segment rows
        self.gap = self.pair = None
        if aperture_tip is not None and aperture_w > 0:
            self.gap, on = thumb_gaps(aperture_tip, self.tip_w > 0)  # (L, 4)
            self.pair = on * aperture_w
        self.bounds = (PLACE_MARGIN * wrist_m, PLACE_MARGIN * palm_rad, PLACE_MARGIN * tip_m)
        self.arm_bounds = (np.full(L, self.bounds[0]), np.full(L, self.bounds[1]))
        self.H = hand_point
        self.var = hm.finger_var
        self.rows_tip = hm.tip_point

    @property
    def n(self) -> int:
        return self.na + self.hm.dof

    def _arm_errors(self, r_a: np.ndarray, J_a: np.ndarray) -> list:
        """The wrist and palm errors ``e (L, 3)`` [m, rad], their Jacobians and the palm hinge's
        scale, from the arm task's rows (its weights divided out)."""
        out = []
        parts = ((slice(0, 3), self.arm.w[:, 0], 1.0), (slice(6, 9), self.arm.w_ori, _PALM_ARM_M))
        for sl, wgt, scale in parts:
            inv = np.where(wgt > 0, 1.0 / np.maximum(wgt, 1e-300), 0.0)
            out.append((r_a[:, sl] * inv[:, None], J_a[:, sl] * inv[:, None, None], scale))
        return out

    def keep_start(self, Y: np.ndarray) -> None:
        """The wrist and palm hinges start at no less than their errors at ``Y`` (a frame already
        beyond its tolerance may stay as far off, no further: no pull beyond the plain rows)."""
        r_a, J_a = self.arm.residual(Y[:, : self.na])
        for k, (e, _, _) in enumerate(self._arm_errors(r_a, J_a)):
            self.arm_bounds[k][:] = np.maximum(self.bounds[k], np.linalg.norm(e, axis=1))

    def _fingers(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``pos (L, 5, P, 3)`` the finger points (hand root frame) at the finger variables
        ``x (L, dof)`` and ``Jx (L, 5, P, 3, dof)`` their Jacobian."""
        L, dof = self.L, self.hm.dof
        fh = self.hand.fk(self.hm.unflat(x).reshape(L * 5, -1), jacobian=True)
        P = fh.pos.shape[1]
        jl = fh.jac[:, :, :3].reshape(L, 5, P, 3, -1)  # (L, 5, P, 3, nv)
        return fh.pos.reshape(L, 5, P, 3), finger_columns(jl, self.var, dof)

    def _pad(self, J: np.ndarray, arm: bool) -> np.ndarray:
        """``J (L, m, na)`` or ``(L, m, dof)`` as columns of all ``na + dof`` variables."""
        out = np.zeros(J.shape[:2] + (self.n,))
        if arm:
            out[..., : self.na] = J
        else:
            out[..., self.na :] = J
        return out

    def residual(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Y (L, na + dof) -> r (L, m), J (L, m, na + dof)`` (class docstring)."""
        L, na, n = self.L, self.na, self.n
        qa = Y[:, :na]
        r_a, J_a = self.arm.residual(qa)  # (L, 9), (L, 9, na): wrist, elbow, palm
        fa = self.stack.fk(qa, jacobian=True)
        pos, Jx = self._fingers(Y[:, na:])
        R, pH, Ja = fa.rot[:, self.H], fa.pos[:, self.H], fa.jac[:, self.H]  # (L, 3, 3), (L, 3), (L, 6, na)
        y, Jy = pos[:, :, self.rows_tip], Jx[:, :, self.rows_tip]  # (L, 5, 3) hand frame, (L, 5, 3, dof)
        v = np.einsum("lab,lfb->lfa", R, y)
        rows, jacs = [r_a], [self._pad(J_a, True)]
        # fingertips in the torso frame
        Jt = np.zeros((L, 5, 3, n))
        Jt[..., :na] = Ja[:, None, :3] - np.einsum("lfab,lbk->lfak", skew(v), Ja[:, 3:])
        Jt[..., na:] = np.einsum("lab,lfbk->lfak", R, Jy)
        e_tip = (pH[:, None] + v - self.tip_target) * (self.tip_w > 0)[..., None]  # (L, 5, 3)
        w = self.tip_w[..., None]
        rows.append((w * e_tip).reshape(L, 15))
        jacs.append((w[..., None] * Jt).reshape(L, 15, n))
        # segment directions (hand frame)
        wd = self.dir_w[..., None]
        d = np.einsum("fsp,lfpa->lfsa", self.C, pos) - self.dir_target  # (L, 5, S, 3)
        rows.append((wd * d).reshape(L, -1))
        Jd = wd[..., None] * np.einsum("fsp,lfpak->lfsak", self.C, Jx)  # (L, 5, S, 3, dof)
        jacs.append(self._pad(Jd.reshape(L, -1, n - na), False))
        if self.gap is not None:  # thumb-finger distances (hand frame: the fingers alone)
            r_g, J_g = thumb_gap_rows(y[:, 1:] - y[:, :1], Jy[:, 1:] - Jy[:, :1], self.gap, self.pair)
            rows.append(r_g)
            jacs.append(self._pad(J_g, False))
        # hinges: each fingertip beyond m x its threshold, the wrist and palm beyond their bounds
        rh, Jh = hinge(e_tip, Jt, self.bounds[2])
        rows.append(HINGE_WEIGHT * rh.reshape(L, 15))
        jacs.append(HINGE_WEIGHT * Jh.reshape(L, 15, n))
        for k, (e, Je, scale) in enumerate(self._arm_errors(r_a, J_a)):
            rh, Jh = hinge(e, Je, self.arm_bounds[k][:, None])
            rows.append(ARM_HINGE_WEIGHT * scale * rh)
            jacs.append(self._pad(ARM_HINGE_WEIGHT * scale * Jh, True))
        return np.concatenate(rows, axis=1), np.concatenate(jacs, axis=1)

    def tips(self, Y: np.ndarray) -> np.ndarray:
        """``(L, 5, 3)`` the fingertips at ``Y``'s finger variables, hand root frame [m]."""
        x = self.hm.unflat(Y[:, self.na :]).reshape(self.L * 5, -1)
        return self.hand.fk(x).pos[:, self.rows_tip].reshape(self.L, 5, 3)

    def frame_costs(self, Y: np.ndarray) -> np.ndarray:
        """``(L,)`` ``||r_t(y_t)||^2``."""
        r = self.residual(Y)[0]
        return np.sum(r * r, axis=1)
