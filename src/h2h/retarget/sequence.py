"""Sequence-level arm solve: one joint-space problem over a stretch of frames under hard limits.

Per arm, over a window of ``L`` frames with joint trajectory ``Y = (y_0 .. y_{L-1})``, ``y_t (n,)``:

    min_Y  sum_t ||r_t(y_t)||^2  +  s sum_t ||y_{t+1} - 2 y_t + y_{t-1}||^2  +  lam sum_t ||y_t - q_t||^2
    s.t.   lower <= y_t <= upper,   |y_{t+1} - y_t| <= V,   |y_{t+1} - 2 y_t + y_{t-1}| <= A

where ``r_t`` is the arm's task residual of frame ``t`` (a :class:`h2h.retarget.task.PointTask`:
wrist position, the fingertips carried by the hand pose, the palm orientation and the elbow as a
weak term), ``V = m v_max dt`` and ``A = m a_max dt^2`` the per-step bounds, and ``q_t`` the
per-frame solution (``lam`` small: it only picks among equally good trajectories). Unlike the
per-frame solve followed by a projection (or a causal clamp), the solution anticipates: where
the target moves faster than the arm can, the arm starts early and spreads the lag over the
frames around the fast move, so their task error is the least any rate-feasible trajectory of
this arm has (to the solver's tolerance).

Solver (SQP): linearize ``r_t`` around the current trajectory (``r_t + J_t dy_t``, the Jacobians
of the chain kernels), solve the QP with the limits as linear inequalities, keep the step when
the true (nonlinear) cost decreases (else damp harder, as LM does), repeat. Each QP is solved by
ADMM (OSQP's iteration, :func:`_qp_admm`): its linear system ``P + sigma I + rho A^T A`` is banded
(bandwidth ``2 n``: a dense ``n x n`` block per frame, coupled to two frames either side by the
difference rows), factored once per ``rho`` by a banded Cholesky (:func:`_band_cholesky`), so a
window costs ``O(L n^3)`` per factorization and ``O(L n^2)`` per iteration.

Pinning: the first ``pin_start`` and last ``pin_end`` frames are held at the start trajectory
(a weight of ``1e6``, as :func:`h2h.retarget.smooth.project_feasible` pins its windows), so a
window joins the trajectory around it; a window at the clip's start or end leaves that end free.
Offline, :func:`h2h.retarget.retargeter.retarget_skeleton` runs it where the rate-feasible
projection moved an arm; a fixed-lag streaming version pins the emitted past and leaves the
newest end free. The result is feasible to the ADMM tolerance (about ``1e-3`` of the bounds);
the guard that follows stays the guarantee.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from h2h.kinematics.lie import so3_log
from h2h.numeric.jit import njit
from h2h.retarget.task import PointTask


@dataclass(frozen=True)
class SequenceWeights:
    """The sequence-level arm solve (offline, after the rate-feasible projection).

    Attributes:
        enabled: run it (``False`` keeps the block-coordinate rate passes of
            :class:`h2h.retarget.retargeter.GiveWayWeights`).
        smooth: ``s``, weight of the squared second difference [residual units / rad^2].
        lam: pull towards the per-frame solution [residual units / rad^2].
        margin: fraction of the velocity/acceleration bounds the solution keeps (inside the
            projection's 0.97, so the projection after it has nothing left to do).
        pad_s: each window reaches this far [s] beyond the frames the projection moved.
        iterations: SQP iterations (each one QP).
        admm_iterations: ADMM iterations per QP at most.
        admm_tolerance: the ADMM's stopping tolerance, relative to the bounds (primal) and to
            the gradient's scale (dual).
        fingers: also solve each finger over the windows where the projection moved it (its
            hand-stage task under its bounds, :func:`h2h.retarget.retargeter._sequence_fingers`).
        robust: Huber's ``c`` of each frame's task residual (:func:`solve_arm_window`), as a
            multiple of the residual of a frame whose every part (wrist, fingertips, palm) sits
            at its status threshold; 0 is least squares. Default 0.5, the give-way trigger: a
            frame missing by more pulls with a bounded force, so a recovery glitch does not drag
            its neighbours off (SYNTHETIC gimbal swing with a 120 mm zig-zag on 6 frames, wrist
            error of the frames around it: 25 mm with least squares, 19 with 1.0, 11 with 0.5;
            ``test_a_recovery_glitch_does_not_drag_its_neighbours_off_target``).
        hands: the hand placed inside the sequence solve: where a fingertip target lies beyond its
            finger's reach and the frame is still beyond a threshold, the arm and that hand's
            fingers are solved together over the stretch (:class:`h2h.retarget.workspace.HandOnArmTask`,
            :func:`h2h.retarget.retargeter._sequence_hands`): the hand gives way within the wrist
            and palm tolerances, the fingers follow, the grasp aperture is kept, under every
            bound (bench_labels, session 10: G1 real_hands ok 0.07 -> 0.32, aperture p95 16.6 ->
            15.3 mm; the default robot's real_hands 0.926 -> 0.975; round trips unchanged).
        hand_iterations: SQP iterations of that solve (its hinges need more than the arm's).
        hand_poses: then, where a frame is still beyond a threshold, the hand's pose is placed
            with the fingers as they are (its rigid move within the wrist and palm tolerances,
            the arm giving way to it: :func:`h2h.retarget.retargeter._place_hand_poses`).
            Like ``hands``, offline (``retarget_skeleton``) only: ``Retargeter.step`` runs
            neither.
        finger_frames: before the hand poses are placed, each finger's rate-bounded trajectory that
            meets its target on the MOST frames where the other fingers meet theirs (a dynamic
            programme over a joint grid, :mod:`h2h.retarget.finger_paths`;
            :func:`h2h.retarget.retargeter._finger_frames`) instead of the least-squares one, on hands
            with a one-variable finger, kept only where the clip ends with fewer frames off and the
            grasp kept (:func:`h2h.retarget.retargeter._grasp_kept`: per side and thumb-finger pair,
            no more frames over any level at or above the fingertip threshold, and no median grown).
            Offline only. Off by default: it fails the label gate. bench_labels' G1 real_hands
            (session 12, main e09e1da, 10 clips): off 0.5223, with the grasp test 0.5223 (every clip
            rejected: the worst frames' errors grow; on the one clip main's test kept, the pinch's
            worst 32.8 -> 38.7 mm); with only the count over 15 mm 0.5263 but the thumb-little p95
            21.10 -> 21.26 mm; with no grasp test 0.5503 and the pinch p95 15.31 -> 14.14 mm, but
            thumb-little 21.10 -> 21.64 mm and the middle/little medians up
            (docs/results/grasp12_finger_frames_session12.json).
    """

    enabled: bool = True
    smooth: float = 1e-5
    lam: float = 1e-6
    margin: float = 0.96
    pad_s: float = 0.5
    iterations: int = 5
    admm_iterations: int = 4000
    admm_tolerance: float = 1e-3
    fingers: bool = True
    robust: float = 0.5
    hands: bool = True
    hand_iterations: int = 15
    hand_poses: bool = True
    finger_frames: bool = False


class WindowResult(NamedTuple):
    """``q (L, n)`` the window's trajectory; ``cost`` and ``cost0`` the objective at it and at
    the start trajectory; ``iterations`` SQP iterations run; ``feasible_gap`` the largest
    violation of a velocity/acceleration bound by ``q``, relative to the bound (0 when none)."""

    q: np.ndarray
    cost: float
    cost0: float
    iterations: int
    feasible_gap: float


# --- banded linear algebra -------------------------------------------------------------------
@njit(cache=True)
def _band_cholesky(ab):  # noqa: ANN001, ANN202
    """Cholesky ``H = L L^T`` of the SPD band matrix ``ab (kd + 1, N)`` (``ab[d, k] = H[k + d, k]``,
    LAPACK's lower band storage); returns ``L`` in the same storage."""
    kd1, N = ab.shape
    kd = kd1 - 1
    Lb = np.zeros((kd1, N))
    for j in range(N):
        s = ab[0, j]
        for k in range(max(0, j - kd), j):
            v = Lb[j - k, k]
            s -= v * v
        if s <= 0.0:
            s = 1e-300
        d = math.sqrt(s)
        Lb[0, j] = d
        for i in range(j + 1, min(N, j + kd + 1)):
            s = ab[i - j, j]
            for k in range(max(0, i - kd), j):
                s -= Lb[i - k, k] * Lb[j - k, k]
            Lb[i - j, j] = s / d
    return Lb


@njit(cache=True)
def _band_solve(Lb, b, out):  # noqa: ANN001, ANN202
    """``out = (L L^T)^{-1} b`` with the band factor of :func:`_band_cholesky`."""
    kd1, N = Lb.shape
    kd = kd1 - 1
    for i in range(N):
        s = b[i]
        for k in range(max(0, i - kd), i):
            s -= Lb[i - k, k] * out[k]
        out[i] = s / Lb[0, i]
    for i in range(N - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, min(N, i + kd + 1)):
            s -= Lb[k - i, i] * out[k]
        out[i] = s / Lb[0, i]


@njit(cache=True)
def _add_diff_band(ab, n, L, i, w0, w1, w2):  # noqa: ANN001, ANN202
    """Add ``w0 I + w1 D1^T D1 + w2 D2^T D2`` of joint ``i``'s time series to the band ``ab``
    (variables frame-major: ``k = t n + i``; ``D1``, ``D2`` first and second differences)."""
    for t in range(L):
        ab[0, t * n + i] += w0
    for t in range(L - 1):  # row y_{t+1} - y_t
        a, b = t * n + i, (t + 1) * n + i
        ab[0, a] += w1
        ab[0, b] += w1
        ab[n, a] -= w1
    for t in range(L - 2):  # row y_t - 2 y_{t+1} + y_{t+2}
        a, b, c = t * n + i, (t + 1) * n + i, (t + 2) * n + i
        ab[0, a] += w2
        ab[0, b] += 4.0 * w2
        ab[0, c] += w2
        ab[n, a] -= 2.0 * w2
        ab[n, b] -= 2.0 * w2
        ab[2 * n, a] += w2


@njit(cache=True)
def _constraints(x, n, L, s0, s1, s2, zb, z1, z2):  # noqa: ANN001, ANN202
    """The scaled constraint rows ``A x``: ``s0_i y_t``, ``s1_i (y_{t+1} - y_t)``,
    ``s2_i (y_t - 2 y_{t+1} + y_{t+2})`` per joint ``i`` into ``zb (L, n)``, ``z1``, ``z2``."""
    for t in range(L):
        for i in range(n):
            zb[t, i] = s0[i] * x[t * n + i]
    for t in range(L - 1):
        for i in range(n):
            z1[t, i] = s1[i] * (x[(t + 1) * n + i] - x[t * n + i])
    for t in range(L - 2):
        for i in range(n):
            z2[t, i] = s2[i] * (x[t * n + i] - 2.0 * x[(t + 1) * n + i] + x[(t + 2) * n + i])


@njit(cache=True)
def _constraints_t(n, L, s0, s1, s2, vb, v1, v2, out):  # noqa: ANN001, ANN202
    """``out = A^T v`` for the rows of :func:`_constraints`."""
    for t in range(L):
        for i in range(n):
            out[t * n + i] = s0[i] * vb[t, i]
    for t in range(L - 1):
        for i in range(n):
            c = s1[i] * v1[t, i]
            out[t * n + i] -= c
            out[(t + 1) * n + i] += c
    for t in range(L - 2):
        for i in range(n):
            c = s2[i] * v2[t, i]
            out[t * n + i] += c
            out[(t + 1) * n + i] -= 2.0 * c
            out[(t + 2) * n + i] += c


@njit(cache=True)
def _band_matvec(ab, x, out):  # noqa: ANN001, ANN202
    """``out = H x`` for the symmetric band ``ab`` (lower storage)."""
    kd1, N = ab.shape
    for k in range(N):
        out[k] = ab[0, k] * x[k]
    for d in range(1, kd1):
        for k in range(N - d):
            h = ab[d, k]
            out[k + d] += h * x[k]
            out[k] += h * x[k + d]


@njit(cache=True)
def _system(Pb, n, L, s0, s1, s2, rho, sigma):  # noqa: ANN001, ANN202
    """The factored ADMM system ``P + sigma I + rho A^T A``."""
    H = Pb.copy()
    for k in range(H.shape[1]):
        H[0, k] += sigma
    for i in range(n):
        _add_diff_band(H, n, L, i, rho * s0[i] * s0[i], rho * s1[i] * s1[i], rho * s2[i] * s2[i])
    return _band_cholesky(H)


@njit(cache=True)
def _inf(a):  # noqa: ANN001, ANN202
    m = 0.0
    for v in a.ravel():
        m = max(m, abs(v))
    return m


@njit(cache=True)
def _qp_admm(Pb, qv, n, L, lo, hi, V, A, x0, free, iterations, eps, eps_abs, warm, rho0):  # noqa: ANN001, ANN202, C901
    """ADMM (OSQP's iteration, over-relaxed, adaptive ``rho``) for

        min 0.5 x^T P x + q^T x   s.t.  lo <= y_t <= hi,  |y_{t+1} - y_t| <= V,  |D2 y| <= A

    with ``x = (y_0 .. y_{L-1})`` frame-major, ``P`` in lower band storage ``Pb``. The rows are
    scaled so that every bound is one (the box by half its range), so ``eps`` is relative to the
    bounds. Returns ``x``, the iterations run and the final primal residual."""
    N = n * L
    s0 = np.empty(n)
    s1 = 1.0 / V
    s2 = 1.0 / A
    for i in range(n):
        s0[i] = 2.0 / max(hi[i] - lo[i], 1e-9)
    x = x0.copy()
    xt = np.empty(N)
    zb, z1, z2 = np.empty((L, n)), np.empty((max(L - 1, 0), n)), np.empty((max(L - 2, 0), n))
    _constraints(x, n, L, s0, s1, s2, zb, z1, z2)
    for t in range(L):
        for i in range(n):
            zb[t, i] = min(max(zb[t, i], s0[i] * lo[i]), s0[i] * hi[i])
    for t in range(L - 1):
        for i in range(n):
            z1[t, i] = min(max(z1[t, i], -1.0), 1.0)
    for t in range(L - 2):
        for i in range(n):
            z2[t, i] = min(max(z2[t, i], -1.0), 1.0)
    yb, y1, y2 = warm  # the duals of the previous QP of the same window (zeros when cold)
    yb, y1, y2 = yb.copy(), y1.copy(), y2.copy()
    ab_, a1_, a2_ = np.empty_like(zb), np.empty_like(z1), np.empty_like(z2)
    tb, t1, t2 = np.empty_like(zb), np.empty_like(z1), np.empty_like(z2)
    rhs, aty, px = np.empty(N), np.empty(N), np.empty(N)
    diag = 0.0
    for k in range(N):
        diag += Pb[0, k]
    rho = max(diag / N, 1e-6) * 0.1 if rho0 <= 0 else rho0
    sigma, alpha = 1e-6 * max(diag / N, 1e-6), 1.6
    Lf = _system(Pb, n, L, s0, s1, s2, rho, sigma)
    prim = 1e300
    it = 0
    for it in range(1, iterations + 1):
        # x~ = (P + sigma I + rho A^T A)^{-1} (sigma x - q + A^T (rho z - y))
        for t in range(L):
            for i in range(n):
                tb[t, i] = rho * zb[t, i] - yb[t, i]
        for t in range(L - 1):
            for i in range(n):
                t1[t, i] = rho * z1[t, i] - y1[t, i]
        for t in range(L - 2):
            for i in range(n):
                t2[t, i] = rho * z2[t, i] - y2[t, i]
        _constraints_t(n, L, s0, s1, s2, tb, t1, t2, rhs)
        for k in range(N):
            rhs[k] += sigma * x[k] - qv[k]
        _band_solve(Lf, rhs, xt)
        _constraints(xt, n, L, s0, s1, s2, ab_, a1_, a2_)
        for k in range(N):
            x[k] = alpha * xt[k] + (1.0 - alpha) * x[k]
        # z, y updates (relaxed), box then the rate rows (bounds +-1 after scaling)
        for t in range(L):
            for i in range(n):
                zr = alpha * ab_[t, i] + (1.0 - alpha) * zb[t, i]
                zn = min(max(zr + yb[t, i] / rho, s0[i] * lo[i]), s0[i] * hi[i])
                yb[t, i] += rho * (zr - zn)
                zb[t, i] = zn
        for t in range(L - 1):
            for i in range(n):
                zr = alpha * a1_[t, i] + (1.0 - alpha) * z1[t, i]
                zn = min(max(zr + y1[t, i] / rho, -1.0), 1.0)
                y1[t, i] += rho * (zr - zn)
                z1[t, i] = zn
        for t in range(L - 2):
            for i in range(n):
                zr = alpha * a2_[t, i] + (1.0 - alpha) * z2[t, i]
                zn = min(max(zr + y2[t, i] / rho, -1.0), 1.0)
                y2[t, i] += rho * (zr - zn)
                z2[t, i] = zn
        if it % 10 != 0 and it != iterations:
            continue
        # residuals at x: primal ||A x - z||, dual ||P x + q + A^T y||
        _constraints(x, n, L, s0, s1, s2, ab_, a1_, a2_)
        prim = max(_inf(ab_ - zb), _inf(a1_ - z1), _inf(a2_ - z2))
        _band_matvec(Pb, x, px)
        _constraints_t(n, L, s0, s1, s2, yb, y1, y2, aty)
        dual, scale = 0.0, 1e-12
        for k in range(N):
            if free[k]:
                dual = max(dual, abs(px[k] + qv[k] + aty[k]))
                scale = max(scale, abs(px[k]), abs(qv[k]), abs(aty[k]))
        if prim <= eps and dual <= eps_abs + eps * scale:
            break
        if it % 50 == 0:  # adaptive rho (OSQP): balance the relative residuals, refactor
            ax = max(_inf(ab_), _inf(a1_), _inf(a2_), 1e-12)
            ratio = math.sqrt((prim / ax) / max(dual / scale, 1e-300))
            if ratio > 5.0 or ratio < 0.2:
                rho = min(max(rho * ratio, 1e-12), 1e12)
                Lf = _system(Pb, n, L, s0, s1, s2, rho, sigma)
    return x, it, prim, (yb, y1, y2), rho


# --- the SQP ---------------------------------------------------------------------------------
def _normal_band(JtJ: np.ndarray, diag: np.ndarray, smooth: float) -> np.ndarray:
    """``(2n + 1, L n)`` lower band of ``blockdiag(J_t^T J_t + diag(d_t)) + smooth D2^T D2``
    (``JtJ (L, n, n)``, ``diag (L, n)``)."""
    L, n, _ = JtJ.shape
    JtJ = JtJ.copy()
    JtJ[:, np.arange(n), np.arange(n)] += diag
    ab = np.zeros((2 * n + 1, L * n))
    for d in range(n):  # ab[d, t n + b] = block_t[b + d, b]
        b = np.arange(n - d)
        ab[d].reshape(L, n)[:, b] = JtJ[:, b + d, b]
    if smooth > 0:
        for i in range(n):
            _add_diff_band(ab, n, L, i, 0.0, 0.0, smooth)
    return ab


def _frame_costs(task: PointTask, Y: np.ndarray) -> np.ndarray:
    """``(L,)`` ``||r_t(y_t)||^2`` of :meth:`PointTask.residual` without its Jacobian (the
    compiled FK when available); a task of another kind (the hand on its arm,
    :class:`h2h.retarget.workspace.HandOnArmTask`) gives its own ``frame_costs``."""
    if not isinstance(task, PointTask):
        return task.frame_costs(Y)
    fk = task.stack.fk(Y)
    e = task.C @ fk.pos - task.t  # (L, R, 3)
    cost = np.sum((task.w[..., None] * e) ** 2, axis=(1, 2))
    if task.ori_point is not None:
        R = fk.rot[:, task.ori_point]
        eo = so3_log(np.swapaxes(R, -1, -2) @ task.R_target)  # (L, 3)
        cost += np.sum((task.w_ori[:, None] * eo) ** 2, axis=1)
    return cost


def huber(sq: np.ndarray, c: float) -> np.ndarray:
    """Huber's loss of the norms ``sqrt(sq)`` (``sq`` squared norms): ``s^2`` up to ``c``, then
    ``2 c s - c^2`` (linear); ``c <= 0`` is plain least squares."""
    if c <= 0:
        return sq
    s = np.sqrt(sq)
    return np.where(s <= c, sq, 2.0 * c * s - c * c)


def huber_weights(sq: np.ndarray, c: float) -> np.ndarray:
    """IRLS weights of :func:`huber` at the squared norms ``sq``: 1 up to ``c``, ``c / s`` beyond."""
    if c <= 0:
        return np.ones_like(sq)
    s = np.sqrt(sq)
    return np.where(s <= c, 1.0, c / np.maximum(s, 1e-300))


def _objective(
    task: PointTask, Y: np.ndarray, q_ref: np.ndarray, smooth: float, lam: float, pin_w: np.ndarray,
    q_pin: np.ndarray, robust: float = 0.0,
) -> float:
    """The window objective at ``Y (L, n)`` (the pinning included; ``robust``: :func:`huber`'s
    ``c`` on each frame's task residual, 0 for least squares)."""
    d2 = np.diff(Y, 2, axis=0)
    return (
        float(np.sum(huber(_frame_costs(task, Y), robust)))
        + smooth * float(np.sum(d2 * d2))
        + lam * float(np.sum((Y - q_ref) ** 2))
        + float(np.sum(pin_w * (Y - q_pin) ** 2))
    )  # fmt: skip


def rate_gap(Y: np.ndarray, V: np.ndarray, A: np.ndarray) -> float:
    """Largest relative violation of the per-step bounds ``V``, ``A`` by ``Y (L, n)`` (0: none)."""
    g = 0.0
    if len(Y) > 1:
        g = max(g, float((np.abs(np.diff(Y, axis=0)) / V - 1.0).max()))
    if len(Y) > 2:
        g = max(g, float((np.abs(np.diff(Y, 2, axis=0)) / A - 1.0).max()))
    return max(g, 0.0)


def solve_arm_window(
    task: PointTask,
    q_start: np.ndarray,
    q_ref: np.ndarray,
    V: np.ndarray,
    A: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    pin_start: int = 2,
    pin_end: int = 2,
    weights: SequenceWeights | None = None,
    hold: np.ndarray | None = None,
    robust: float = 0.0,
) -> WindowResult:
    """The sequence-level solve of one arm over one window (module docstring).

    Args:
        task: the arm's task over the window's ``L`` frames (a :class:`PointTask` on a stack of
            ``L`` copies of one arm chain; element ``t`` is frame ``t``).
        q_start: ``(L, n)`` start trajectory [rad]: rate-feasible (the projection's output); the
            pinned frames are held at it.
        q_ref: ``(L, n)`` the per-frame solution the ``lam`` term pulls towards.
        V, A: ``(n,)`` per-step velocity and acceleration bounds [rad/step, rad/step^2] (the
            margin already applied).
        lower, upper: ``(n,)`` position limits [rad].
        pin_start, pin_end: frames held at ``q_start`` at each end (0 leaves that end free).
        hold: ``(L, n)`` True where a joint is held at ``q_start`` (a part without targets:
            the wrist joints of a frame without a palm frame hold, as they do per frame).
        robust: ``c`` [residual units] of a Huber loss on each frame's task residual norm (0:
            least squares). A frame whose target no rate-feasible trajectory comes near (a
            recovery glitch, a target beyond a joint limit) then pulls with a bounded force
            instead of dragging its neighbours off their targets (IRLS: the frame's rows are
            weighted by ``min(1, c / ||r_t||)`` in each QP).
    """
    w = weights or SequenceWeights()
    L, n = q_start.shape
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    V, A = np.asarray(V, float), np.asarray(A, float)
    pin_w = np.zeros((L, n))
    pin_w[: min(pin_start, L)] = 1e6
    if pin_end > 0:
        pin_w[max(L - pin_end, 0) :] = 1e6
    if hold is not None:
        pin_w[np.asarray(hold, bool)] = 1e6
    Y = np.clip(np.asarray(q_start, float), lo, hi)
    q_pin = Y.copy()
    free = (pin_w == 0).ravel()  # (L n,) frame-major
    F = F0 = _objective(task, Y, q_ref, w.smooth, w.lam, pin_w, q_pin, robust)
    mu = 1e-4
    duals = (np.zeros((L, n)), np.zeros((max(L - 1, 0), n)), np.zeros((max(L - 2, 0), n)))
    rho = 0.0
    ran = 0
    for _ in range(w.iterations):
        ran += 1
        r, J = task.residual(Y)  # (L, m), (L, m, n)
        if robust > 0:  # IRLS: each frame's rows weighted by the Huber weight at its residual
            sw_t = np.sqrt(huber_weights(np.sum(r * r, axis=1), robust))  # (L,)
            r, J = r * sw_t[:, None], J * sw_t[:, None, None]
        # QP in the trajectory X: ||r + J (X - Y)||^2 + mu ||X - Y||^2 + lam ||X - q_ref||^2
        #   + pins + smooth ||D2 X||^2  ->  0.5 x^T P x + q^T x with P, q halved
        diag = mu + w.lam + pin_w
        JT = np.swapaxes(J, 1, 2)  # (L, n, m)
        JtJ = JT @ J  # (L, n, n)
        Pb = _normal_band(JtJ, diag, w.smooth)
        g = (JT @ r[..., None])[..., 0] - (JtJ @ Y[..., None])[..., 0]
        g -= mu * Y + w.lam * q_ref + pin_w * q_pin
        qv = np.ascontiguousarray(g.ravel())
        x, _, _, duals_new, rho_new = _qp_admm(
            Pb, qv, n, L, lo, hi, V, A, np.ascontiguousarray(Y.ravel()), free, int(w.admm_iterations),
            w.admm_tolerance, 1e-9, duals, rho,
        )  # fmt: skip
        X = np.clip(x.reshape(L, n), lo, hi)
        F_new = _objective(task, X, q_ref, w.smooth, w.lam, pin_w, q_pin, robust)
        if F_new < F:
            duals, rho = duals_new, rho_new
            step = float(np.abs(X - Y).max())
            gain = (F - F_new) / max(F, 1e-300)
            Y, F, mu = X, F_new, max(mu / 3.0, 1e-9)
            if gain < 1e-4 or step < 1e-6:
                break
        else:
            mu *= 10.0
            if mu > 1e3:
                break
    return WindowResult(Y, F, F0, ran, rate_gap(Y, V, A))
