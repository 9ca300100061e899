"""Batched, box-constrained, regularized Levenberg-Marquardt (the solver of Eq. ``part_ik``).

Every stage poses ``B`` independent small problems (one per finger, arm, ... and per frame)

    q* = argmin_{lower <= q <= upper}  ||W (f(q) - y*)||^2 + lam ||q - q0||^2

and hands them to :func:`solve_lm` as a function ``residual(q) -> (r, J)`` with ``r = W (f - y*)``
of shape ``(B, m)`` and ``J = dr/dq`` of shape ``(B, m, n)``. One iteration solves

    (J^T J + (lam + mu) I) dq = -(J^T r + lam (q - q0)),   q_try = clip(q + dq, lower, upper)

(projected LM: joint limits are box constraints, enforced exactly by the projection; joints on
a bound whose gradient points outwards are held for that step). A trial
is kept per problem only when its cost decreases; then ``mu <- mu / 3``, else ``mu <- 4 mu``
and the previous iterate is kept. Each iteration costs one residual/Jacobian evaluation.

Also: SO(3) helpers for orientation residuals ``e = Log(R^T R*)`` with exact Jacobians.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from h2h.kinematics.lie import so3_left_jacobian_inv, so3_log


class LMResult(NamedTuple):
    """``q (B, n)`` solution, ``cost (B,)`` final objective, ``r (B, m)`` final residual,
    ``iterations`` run, ``cost0 (B,)`` objective at the start point; ``points (B, 3)`` a point's
    position at the solution where the solver was asked for it (else None)."""

    q: np.ndarray
    cost: np.ndarray
    r: np.ndarray
    iterations: int
    cost0: np.ndarray
    points: np.ndarray | None = None


def solve_lm(
    residual: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    q_init: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    q_reg: np.ndarray | None = None,
    lam: float | np.ndarray = 0.0,
    mu0: float = 1e-4,
    iterations: int = 10,
    tol: float = 1e-7,
    abs_tol: float = 1e-20,
    rtol: float = 1e-3,
) -> LMResult:
    """Minimize ``||r(q)||^2 + lam ||q - q_reg||^2`` over the box, batched over ``B`` problems.

    Args:
        residual: ``(q (A, n), rows (A,) | None) -> (r (A, m), J (A, m, n))`` for the problems
            ``rows`` (all when None); converged problems drop out of the iteration (active set).
        q_init: ``(B, n)`` start point [rad] (clipped into the box first).
        lower, upper: ``(B, n)`` or ``(n,)`` joint limits [rad].
        q_reg: ``(B, n)`` regularization target ``q0`` (seed or previous solution); default q_init.
        lam: weight of the temporal / seed regularizer [1/rad^2 in residual units], scalar or ``(B,)``.
        mu0: initial LM damping.
        iterations: maximum iterations.
        tol: a problem has converged when an accepted step is below this [rad] (max-norm).
        abs_tol: ... or when its task residual ``||r||^2`` is below this,
        rtol: ... or when an accepted step lowers the cost by less than this fraction (or than
            ``abs_tol``).

    Returns:
        :class:`LMResult`.
    """
    B, n = q_init.shape
    lower = np.broadcast_to(lower, (B, n))
    upper = np.broadcast_to(upper, (B, n))
    q = np.clip(q_init, lower, upper)
    q_reg = q if q_reg is None else q_reg
    lam = np.broadcast_to(np.asarray(lam, float), (B,))
    r, J = residual(q)
    cost = np.einsum("bm,bm->b", r, r) + lam * np.einsum("bn,bn->b", q - q_reg, q - q_reg)
    cost0 = cost.copy()
    mu = np.full(B, mu0)
    eye = np.eye(n)
    act = np.flatnonzero(np.einsum("bm,bm->b", r, r) > abs_tol)  # problems still iterating
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007
        if act.size == 0:
            break
        qa, ra, Ja, la = q[act], r[act], J[act], lam[act]
        JT = np.swapaxes(Ja, 1, 2)  # (A, n, m)
        H = JT @ Ja + (la + mu[act])[:, None, None] * eye  # (A, n, n)
        g = (JT @ ra[..., None])[..., 0] + la[:, None] * (qa - q_reg[act])
        # joints on a bound whose descent direction points out of the box are held there (an
        # active set), so the remaining joints take the full step instead of a clipped one
        lo_a, hi_a = lower[act], upper[act]
        hold = ((qa <= lo_a) & (g > 0)) | ((qa >= hi_a) & (g < 0))
        if hold.any():
            free = ~hold
            H = H * (free[:, :, None] & free[:, None, :]) + hold[:, :, None] * eye
            g = np.where(hold, 0.0, g)
        dq = -np.linalg.solve(H, g[..., None])[..., 0]
        q_try = np.clip(qa + dq, lo_a, hi_a)
        r_try, J_try = residual(q_try, act)
        d = q_try - q_reg[act]
        cost_try = np.einsum("bm,bm->b", r_try, r_try) + la * np.einsum("bn,bn->b", d, d)
        c_old = cost[act]
        better = cost_try < c_old
        small_gain = better & (c_old - cost_try <= np.maximum(rtol * c_old, abs_tol))
        step = np.abs(q_try - qa).max(axis=1)
        acc = act[better]
        q[acc], r[acc], J[acc], cost[acc] = q_try[better], r_try[better], J_try[better], cost_try[better]
        mu[act] = np.where(better, mu[act] / 3.0, mu[act] * 4.0)
        rr = np.einsum("bm,bm->b", r[act], r[act])  # task residual only (not the regularizer)
        done = (better & (step < tol)) | small_gain | (rr <= abs_tol) | (mu[act] > 1e8)
        act = act[~done]
    return LMResult(q, cost, r, it, cost0)


def orientation_residual(
    R: np.ndarray, R_target: np.ndarray, J_ang: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Orientation residual ``e = Log(R^T R*)`` and its exact Jacobian.

    With the geometric angular Jacobian ``J_w`` (base frame), ``R(q + dq) = exp([J_w dq]x) R``, so
    ``R^T R* -> exp(-[R^T J_w dq]x) R^T R*`` and

        de/dq = -J_l^{-1}(e) R^T J_w.

    Args:
        R: ``(B, 3, 3)`` current frame orientation (base <- frame).
        R_target: ``(B, 3, 3)`` target orientation.
        J_ang: ``(B, 3, n)`` angular Jacobian in the base frame.

    Returns:
        ``e (B, 3)`` [rad] and ``de/dq (B, 3, n)``.
    """
    RT = np.swapaxes(R, -1, -2)
    e = so3_log(RT @ R_target)
    Je = -so3_left_jacobian_inv(e) @ (RT @ J_ang)
    return e, Je
