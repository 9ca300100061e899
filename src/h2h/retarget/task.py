"""The residual every stage hands to the LM solver: point combinations plus one frame orientation.

For stack element ``b`` with points ``p_m(q)`` (chain base frame), the residual stacks

    r_k   = w_k (sum_m C_km p_m(q) - t_k)                     k = 0..R-1   (3-vectors)
    r_ori = w_o Log(R_o(q)^T R*)                                (orientation of point o)

``C`` selects points (``C_km = 1``: a position target, e.g. a fingertip or an elbow) or forms
unit segment directions (``C = (e_b - e_a) / L_ab``: the direction of a rigid link of length
``L_ab`` matched to a human finger-segment direction). Jacobians follow linearly,
``dr_k/dq = w_k sum_m C_km J_lin,m``, and the orientation row uses the exact
``-J_l^{-1}(e) R^T J_ang`` (see :func:`h2h.retarget.lm.orientation_residual`).
Columns of joints that are not ``free`` are zeroed (used by the wrist refinement).

:meth:`PointTask.solve` runs :func:`h2h.retarget.lm.solve_lm` on this residual, through the
compiled kernel :func:`h2h.retarget.fast.lm_point_task` when numba is available (same maths,
one problem at a time; the numpy path is the reference it is tested against).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from h2h.errors import RetargetError
from h2h.retarget import fast
from h2h.retarget.chain import ChainStack
from h2h.retarget.lm import LMResult, orientation_residual, solve_lm


@dataclass
class PointTask:
    """Targets and weights over a :class:`ChainStack` (all arrays over the stack's ``B`` elements).

    Attributes:
        stack: the chains.
        C: ``(B, R, M)`` point coefficients.
        t: ``(B, R, 3)`` targets [m, or unitless for directions].
        w: ``(B, R)`` row weights (0 disables a row, e.g. a missing keypoint).
        ori_point: index of the point whose orientation is a target, or ``None``.
        w_ori: ``(B,)`` orientation weight [1/rad].
        R_target: ``(B, 3, 3)`` orientation target (chain base frame).
        free: ``(B, n)`` 1.0 where the joint may move in this solve.
    """

    stack: ChainStack
    C: np.ndarray
    t: np.ndarray
    w: np.ndarray
    ori_point: int | None = None
    w_ori: np.ndarray | None = None
    R_target: np.ndarray | None = None
    free: np.ndarray | None = None

    @classmethod
    def empty(cls, stack: ChainStack, rows: int, ori_point: int | None = None) -> PointTask:
        B = stack.B
        return cls(
            stack=stack,
            C=np.zeros((B, rows, stack.M)),
            t=np.zeros((B, rows, 3)),
            w=np.zeros((B, rows)),
            ori_point=ori_point,
            w_ori=np.zeros(B) if ori_point is not None else None,
            R_target=np.tile(np.eye(3), (B, 1, 1)) if ori_point is not None else None,
            free=np.ones((B, stack.n)),
        )

    def residual(self, q: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``q (B, n) -> (r (B, 3R [+3]), J (B, 3R [+3], n))``; ``rows`` selects stack elements."""
        fk = self.stack.fk(q, jacobian=True, rows=rows)
        sel = (lambda a: a) if rows is None else (lambda a: a[rows])  # noqa: E731
        C, t, w = sel(self.C), sel(self.t), sel(self.w)
        B, n = q.shape  # n variables (the Jacobian's columns, mimic rules applied)
        e = C @ fk.pos - t  # (B, R, 3)
        r = (w[..., None] * e).reshape(B, -1)  # (B, 3R)
        M = fk.jac.shape[1]
        Jl = (C @ fk.jac[:, :, :3].reshape(B, M, 3 * n)).reshape(B, -1, 3, n) * w[
            ..., None, None
        ]  # (B, R, 3, n)
        J = Jl.reshape(B, -1, n)  # (B, 3R, n)
        if self.ori_point is not None:
            o = self.ori_point
            w_ori = sel(self.w_ori)
            eo, Jo = orientation_residual(fk.rot[:, o], sel(self.R_target), fk.jac[:, o, 3:])
            r = np.concatenate([r, w_ori[:, None] * eo], axis=1)
            J = np.concatenate([J, w_ori[:, None, None] * Jo], axis=1)
        if self.free is not None:
            J = J * sel(self.free)[:, None, :]
        return r, J

    def solve(
        self,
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
        numpy: bool = False,
        start_from: np.ndarray | None = None,
        point_out: int | None = None,
    ) -> LMResult:
        """:func:`h2h.retarget.lm.solve_lm` of :meth:`residual` (same arguments and result).

        ``start_from (B,)``: problem ``b`` starts from the *solution* of problem
        ``start_from[b] < b`` where that is ``>= 0`` (a sequential warm start along a clip: each
        frame from the frame before), else from ``q_init[b]``. ``numpy=True`` (or
        :func:`h2h.retarget.fast.set_enabled` off) forces the reference path.
        ``point_out``: the compiled path also returns that point's position at each solution
        (``LMResult.points (B, 3)``, the FK's values bit for bit); the reference path leaves
        ``points`` None (the caller evaluates the FK).
        """
        if numpy or not fast.enabled():
            if start_from is not None:
                return self._solve_chained_numpy(
                    q_init, lower, upper, q_reg, lam, mu0, iterations, tol, abs_tol, rtol, start_from
                )
            return solve_lm(
                self.residual, q_init, lower, upper, q_reg, lam, mu0, iterations, tol, abs_tol, rtol
            )
        B, n = q_init.shape
        if (B, n) != (self.stack.B, self.stack.n):
            raise RetargetError(
                f"PointTask.solve needs q_init of shape ({self.stack.B}, {self.stack.n}), got {(B, n)}"
            )
        f8 = _f8
        lo, hi = f8(lower, (B, n)), f8(upper, (B, n))
        q_init = f8(q_init, (B, n))
        q_reg = np.clip(q_init, lo, hi) if q_reg is None else f8(q_reg, (B, n))
        st = self.stack
        ori = -1 if self.ori_point is None else int(self.ori_point)
        w_ori = np.zeros(B) if self.w_ori is None else f8(self.w_ori, (B,))
        R_t = np.zeros((B, 3, 3)) if self.R_target is None else f8(self.R_target, (B, 3, 3))
        free = np.ones((B, n)) if self.free is None else f8(self.free, (B, n))
        q, cost, r, cost0, ran, pts = fast.lm_point_task(
            q_init, lo, hi, q_reg, f8(lam, (B,)),
            st.chain_T0, st.chain_T1, st.chain_T2, st.chain_z, st.chain_link, st.chain_T_point,
            st.chain_var, st.chain_mult, st.chain_off,
            f8(self.C, self.C.shape), f8(self.t, self.t.shape), f8(self.w, self.w.shape),
            ori, w_ori, R_t, free, float(mu0), int(iterations), float(tol), float(abs_tol), float(rtol),
            _start_from(start_from, B), st.chain_nvar, st.chain_njoint,
            -1 if point_out is None else int(point_out),
        )  # fmt: skip
        it = min(int(ran.max(initial=0)) + 1, int(iterations))
        return LMResult(q, cost, r, it, cost0, None if point_out is None else pts)

    def _solve_chained_numpy(
        self, q_init, lower, upper, q_reg, lam, mu0, iterations, tol, abs_tol, rtol, start_from
    ) -> LMResult:  # noqa: ANN001 - the arguments of :meth:`solve`
        """Reference for ``start_from``: problems solved in waves of equal chain depth."""
        B, n = q_init.shape
        prev = _start_from(start_from, B)
        depth = np.zeros(B, np.int64)
        for b in range(B):
            depth[b] = 0 if prev[b] < 0 else depth[prev[b]] + 1
        lo, hi = np.broadcast_to(lower, (B, n)), np.broadcast_to(upper, (B, n))
        reg = np.clip(q_init, lo, hi) if q_reg is None else np.broadcast_to(q_reg, (B, n))
        la = np.broadcast_to(np.asarray(lam, float), (B,))
        q, cost, cost0 = np.array(q_init, float), np.zeros(B), np.zeros(B)
        r = np.zeros((B, self.residual(q[:1], rows=np.arange(1))[0].shape[1]))
        it = 0
        for d in range(int(depth.max(initial=0)) + 1):
            sub = np.flatnonzero(depth == d)
            q0 = np.where((prev[sub] >= 0)[:, None], q[np.maximum(prev[sub], 0)], q[sub])
            res = solve_lm(
                lambda x, rows=None, sub=sub: self.residual(x, rows=sub if rows is None else sub[rows]),
                q0, lo[sub], hi[sub], reg[sub], la[sub], mu0, iterations, tol, abs_tol, rtol,
            )  # fmt: skip
            q[sub], cost[sub], r[sub], cost0[sub] = res.q, res.cost, res.r, res.cost0
            it = max(it, res.iterations)
        return LMResult(q, cost, r, it, cost0)


def _start_from(start_from: np.ndarray | None, B: int) -> np.ndarray:
    """``(B,)`` int64 start indices (``-1``: start from ``q_init``); each must precede its problem."""
    if start_from is None:
        return np.full(B, -1, np.int64)
    s = np.ascontiguousarray(start_from, np.int64)
    if s.shape != (B,) or np.any(s >= np.arange(B)):
        raise RetargetError(f"start_from must be ({B},) with start_from[b] < b")
    return s


def _f8(a: np.ndarray | float, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` as a C-contiguous float64 array of ``shape`` (broadcast; no copy when it already is)."""
    a = np.asarray(a, dtype=float)
    if a.shape != shape:
        a = np.broadcast_to(a, shape)
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)
