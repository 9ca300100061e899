"""One coupled solve of a whole hand: every finger chain at once, plus distance rows between the
tip of one chain (the *anchor*, a thumb) and the tip of each other chain (DexPilot-style grasp
rows: pinches stay pinches).

Per frame, over the hand's actuated variables ``x`` (chain ``c`` moves ``x[V_c]``, its mimic
joints follow their rules, :mod:`h2h.retarget.chain`):

    min_{lo <= x <= hi}   sum_c sum_k || w_ck (sum_m C_ckm p_cm(x) - t_ck) ||^2          (chain rows)
                        + sum_{c != a} ( s_c (|p_c(x) - p_a(x)| - d_c) )^2                (pair rows)
                        + lam || x - x_reg ||^2

with ``p_cm`` the chain points (base frame of the hand), ``p_c`` the tip point of chain ``c``,
``a`` the anchor chain, ``d_c`` the wanted tip-to-tip distance and ``s_c`` its weight (0: no
row). The chain rows are those of :class:`h2h.retarget.task.PointTask` (tips and unit segment
directions); the Jacobian of a pair row is

    s_c u_c^T (J_c - J_a),     u_c = (p_c - p_a) / |p_c - p_a|

(``u_c`` = the given fallback direction where the two tips coincide), with ``J_c`` the linear
Jacobian of ``p_c`` in ``x``. The problem is solved by the projected Levenberg-Marquardt of
:func:`h2h.retarget.lm.solve_lm` (same steps, damping schedule, active set and stopping rules):
one LM problem over the whole hand instead of a block descent over its chains, which converges
only linearly where the blocks are coupled.

:func:`solve_coupled` runs the compiled kernel :func:`coupled_lm` when the kernels are enabled
(:func:`h2h.retarget.fast.enabled`); :func:`coupled_residual` is the numpy reference it is
tested against. Nothing here knows a robot: chains, variable map, rows and weights come from the
caller (the hand stage resolves them from the embodiment's names).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from h2h.errors import RetargetError
from h2h.retarget import fast
from h2h.retarget.chain import Chain, ChainStack
from h2h.retarget.fast import _chain_fk_n, _point_positions, lm_verdict, njit
from h2h.retarget.lm import LMResult, solve_lm


@dataclass(frozen=True)
class CoupledChains:
    """The structure of a coupled problem: ``C`` chains, the variable map and the rows' layout.

    Attributes:
        stack: the ``C`` chains (one copy; the per-chain arrays the kernels index).
        var_index: ``(C, nv)`` index into ``x`` of each chain variable (-1 where a chain has fewer).
        n: number of variables ``x``.
        lower, upper: ``(n,)`` limits of ``x`` [rad].
        coefficients: ``(C, R, M)`` chain-row point coefficients ``C_ckm`` (task.py's ``C``).
        anchor: the chain whose tip every pair row measures from.
        tip: the tip point index (the same in every chain).
    """

    stack: ChainStack
    var_index: np.ndarray
    n: int
    lower: np.ndarray
    upper: np.ndarray
    coefficients: np.ndarray
    anchor: int
    tip: int

    @classmethod
    def build(
        cls, chains: tuple[Chain, ...], var_index: np.ndarray, coefficients: np.ndarray, anchor: int, tip: int
    ) -> CoupledChains:
        """Check and freeze the structure (``var_index`` covers ``0..n-1``; a variable two chains
        share must have the same limits in both)."""
        stack = ChainStack(list(chains))
        vi = np.ascontiguousarray(var_index, np.int64)
        if vi.shape != (stack.C, stack.n) or not 0 <= anchor < stack.C:
            raise RetargetError(
                f"coupled hand: var_index {vi.shape} for {stack.C} chains of {stack.n} variables"
            )
        n = int(vi.max()) + 1
        lower, upper = np.full(n, np.nan), np.full(n, np.nan)
        for c, ch in enumerate(chains):
            if np.any(vi[c, : ch.n] < 0) or np.any(vi[c, ch.n :] >= 0):
                raise RetargetError(f"coupled hand: chain {c} has {ch.n} variables, var_index {vi[c]}")
            lower[vi[c, : ch.n]], upper[vi[c, : ch.n]] = ch.lower, ch.upper
        if not np.isfinite(lower).all():
            raise RetargetError("coupled hand: var_index leaves variables without a chain")
        C = np.ascontiguousarray(coefficients, float)
        if C.shape[0] != stack.C or C.shape[2] != stack.M:
            raise RetargetError(
                f"coupled hand: coefficients {C.shape} for {stack.C} chains of {stack.M} points"
            )
        for a in (vi, lower, upper, C):
            a.flags.writeable = False
        return cls(stack, vi, n, lower, upper, C, int(anchor), int(tip))

    @property
    def rows(self) -> int:
        """Residual length ``m = 3 C R + C`` (the chain rows, then one pair row per chain)."""
        C, R = self.coefficients.shape[:2]
        return 3 * C * R + C

    @functools.cached_property
    def row_columns(self) -> tuple[np.ndarray, np.ndarray]:
        """``cols (m, k)`` the columns of ``x`` a residual row can depend on (-1 padded) and
        ``ncol (m,)`` their count: a chain row its chain's variables, a pair row those of its
        chain and of the anchor (the Jacobian is zero elsewhere; the kernel sums only these)."""
        C, R = self.coefficients.shape[:2]
        own = [sorted(set(v[v >= 0].tolist())) for v in self.var_index]
        lists = [own[c] for c in range(C) for _ in range(3 * R)]
        lists += [sorted(set(own[c]) | set(own[self.anchor])) for c in range(C)]
        k = max(len(x) for x in lists)
        cols = -np.ones((len(lists), k), np.int64)
        for i, x in enumerate(lists):
            cols[i, : len(x)] = x
        ncol = np.array([len(x) for x in lists], np.int64)
        cols.flags.writeable = ncol.flags.writeable = False
        return cols, ncol


def chain_variables(cc: CoupledChains, x: np.ndarray) -> np.ndarray:
    """``x (F, n)`` -> per-chain variables ``(F, C, nv)`` (0 on padding)."""
    vi = cc.var_index
    return np.where(vi >= 0, x[:, np.maximum(vi, 0)], 0.0)


def coupled_residual(
    cc: CoupledChains,
    x: np.ndarray,
    t: np.ndarray,
    w: np.ndarray,
    pair_w: np.ndarray,
    pair_d: np.ndarray,
    pair_u: np.ndarray,
    rows: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The numpy reference: ``r (F, m)`` and ``J = dr/dx (F, m, n)`` at ``x (F, n)``.

    Args:
        t: ``(F, C, R, 3)`` chain-row targets; w: ``(F, C, R)`` their weights.
        pair_w, pair_d: ``(F, C)`` pair-row weights and distances [m] (the anchor's weight is ignored).
        pair_u: ``(F, C, 3)`` unit direction of a pair row where the two tips coincide.
        rows: evaluate only these frames (``x`` then holds them).
    """
    sel = (lambda a: a) if rows is None else (lambda a: a[rows])  # noqa: E731
    t, w, pair_w, pair_d, pair_u = sel(t), sel(w), sel(pair_w), sel(pair_d), sel(pair_u)
    F, n = x.shape
    st, Cm, a = cc.stack, cc.coefficients, cc.anchor
    C, R = Cm.shape[:2]
    fk = ChainStack(st.chains, repeat=F).fk_numpy(chain_variables(cc, x).reshape(F * C, -1), jacobian=True)
    pos = fk.pos.reshape(F, C, -1, 3)  # (F, C, M, 3)
    jl = fk.jac[:, :, :3].reshape(F, C, pos.shape[2], 3, -1)  # (F, C, M, 3, nv)
    e = np.einsum("ckm,fcmi->fcki", Cm, pos) - t  # (F, C, R, 3)
    r_chain = w[..., None] * e
    Jc = np.einsum("ckm,fcmiv->fckiv", Cm, jl) * w[..., None, None]  # (F, C, R, 3, nv)
    J = np.zeros((F, C, R, 3, n))
    Jtip = np.zeros((F, C, 3, n))  # tip Jacobian in x
    for c in range(C):
        for v, col in enumerate(cc.var_index[c]):
            if col >= 0:
                J[:, c, :, :, col] += Jc[:, c, :, :, v]
                Jtip[:, c, :, col] += jl[:, c, cc.tip, :, v]
    tip = pos[:, :, cc.tip]  # (F, C, 3)
    v = tip - tip[:, a : a + 1]
    dist = np.linalg.norm(v, axis=-1)  # (F, C)
    u = np.where((dist > 1e-9)[..., None], v / np.maximum(dist, 1e-9)[..., None], pair_u)
    s = np.where(np.arange(C) == a, 0.0, pair_w)  # (F, C)
    r_pair = s * (dist - pair_d)
    J_pair = s[..., None] * np.einsum("fci,fcin->fcn", u, Jtip - Jtip[:, a : a + 1])
    r = np.concatenate([r_chain.reshape(F, -1), r_pair], axis=1)
    return r, np.concatenate([J.reshape(F, -1, n), J_pair], axis=1)


def solve_coupled(
    cc: CoupledChains,
    x_init: np.ndarray,
    x_reg: np.ndarray,
    t: np.ndarray,
    w: np.ndarray,
    pair_w: np.ndarray,
    pair_d: np.ndarray,
    pair_u: np.ndarray,
    lam: float,
    iterations: int,
    abs_tol: float,
    mu0: float = 1e-4,
    tol: float = 1e-7,
    rtol: float = 1e-3,
    numpy: bool = False,
) -> LMResult:
    """Solve the coupled problem (module docstring) for ``F`` frames: ``x_init, x_reg (F, n)``,
    rows as in :func:`coupled_residual`; the stopping rules of :func:`h2h.retarget.lm.solve_lm`.
    ``numpy=True`` (or the kernels off) runs the reference path. Returns :class:`LMResult`
    (``r`` and the iteration count of the reference path only; the kernel returns ``r`` empty)."""
    F = x_init.shape[0]
    f8 = lambda a, shape: np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), shape))  # noqa: E731
    C, R = cc.coefficients.shape[:2]
    args = (
        f8(t, (F, C, R, 3)), f8(w, (F, C, R)), f8(pair_w, (F, C)), f8(pair_d, (F, C)), f8(pair_u, (F, C, 3))
    )  # fmt: skip
    x0, xr = f8(x_init, (F, cc.n)), f8(x_reg, (F, cc.n))
    if numpy or not fast.enabled():
        res = lambda x, rows=None: coupled_residual(cc, x, *args, rows=rows)  # noqa: E731
        return solve_lm(res, x0, cc.lower, cc.upper, xr, lam, mu0, iterations, tol, abs_tol, rtol)
    st = cc.stack
    cols, ncol = cc.row_columns
    x, cost, cost0, ran = coupled_lm(
        x0, cc.lower, cc.upper, xr, float(lam),
        st.chain_T0, st.chain_T1, st.chain_T2, st.chain_z, st.chain_link, st.chain_T_point,
        st.chain_var, st.chain_mult, st.chain_off, st.chain_njoint, cc.var_index, cc.coefficients,
        *args, cc.anchor, cc.tip, cols, ncol,
        float(mu0), int(iterations), float(tol), float(abs_tol), float(rtol),
    )  # fmt: skip
    return LMResult(x, cost, np.empty((F, 0)), int(ran.max(initial=0)), cost0)


# --- compiled kernel ---------------------------------------------------------------------------
# fmt: off
@njit(cache=True)
def _frame_residual(
    f, x, T0, T1, T2, link, Tp, jv, jm, jo, njoint, vi, Cm, t, w, pw, pd, anchor, tip, Fr, P, qc, r,
):  # noqa: ANN001, ANN202
    # fmt: on
    """Residual ``r (m,)`` of frame ``f`` at ``x (n,)`` (:func:`coupled_residual`); leaves the
    chain frames ``Fr (C, nj + 1, 4, 4)`` and point positions ``P (C, M, 4, 4)`` (``[:3, 3]``)
    for :func:`_frame_jacobian`. ``qc (nv,)``: work. Returns ``||r||^2``."""
    C, R, M = Cm.shape
    nv = vi.shape[1]
    for c in range(C):
        for v in range(nv):
            qc[v] = x[vi[c, v]] if vi[c, v] >= 0 else 0.0
        _chain_fk_n(c, qc, T0, T1, T2, jv, jm, jo, Fr[c], njoint[c])
        _point_positions(c, Fr[c], link, Tp, P[c], -1)
    rr = 0.0
    for c in range(C):
        for k in range(R):
            wk = w[f, c, k]
            row = 3 * (c * R + k)
            for a in range(3):
                acc = 0.0
                for m in range(M):
                    acc += Cm[c, k, m] * P[c, m, a, 3]
                val = wk * (acc - t[f, c, k, a])
                r[row + a] = val
                rr += val * val
    base = 3 * C * R
    for c in range(C):
        s = pw[f, c] if c != anchor else 0.0
        d0 = P[c, tip, 0, 3] - P[anchor, tip, 0, 3]
        d1 = P[c, tip, 1, 3] - P[anchor, tip, 1, 3]
        d2 = P[c, tip, 2, 3] - P[anchor, tip, 2, 3]
        val = s * (math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - pd[f, c])
        r[base + c] = val
        rr += val * val
    return rr


# fmt: off
@njit(cache=True)
def _frame_jacobian(  # noqa: C901 - numba kernel: one flat loop nest
    f, zl, link, jv, jm, njoint, vi, Cm, w, pw, pu, anchor, tip, Fr, P, Jp, J,
):  # noqa: ANN001, ANN202
    # fmt: on
    """Jacobian ``J (m, n)`` of the residual :func:`_frame_residual` just evaluated into ``Fr``,
    ``P`` (only the entries :attr:`CoupledChains.row_columns` names are written). ``Jp (C, M, 3,
    nv)``: the point Jacobians in the chain variables, ``z_i x (p_m - o_i)`` for ``i < k_m``."""
    C, R, M = Cm.shape
    nv = vi.shape[1]
    for c in range(C):
        for m in range(M):
            for a in range(3):
                for v in range(nv):
                    Jp[c, m, a, v] = 0.0
        for i in range(njoint[c]):
            Fi, a0, a1, a2 = Fr[c, i], zl[c, i, 0], zl[c, i, 1], zl[c, i, 2]  # z_i = R(F_i) z_local
            z0 = Fi[0, 0] * a0 + Fi[0, 1] * a1 + Fi[0, 2] * a2
            z1 = Fi[1, 0] * a0 + Fi[1, 1] * a1 + Fi[1, 2] * a2
            z2 = Fi[2, 0] * a0 + Fi[2, 1] * a1 + Fi[2, 2] * a2
            v, mv = jv[c, i], jm[c, i]
            for m in range(M):
                if i >= link[c, m]:
                    continue
                dx = P[c, m, 0, 3] - Fr[c, i + 1, 0, 3]
                dy = P[c, m, 1, 3] - Fr[c, i + 1, 1, 3]
                dz = P[c, m, 2, 3] - Fr[c, i + 1, 2, 3]
                Jp[c, m, 0, v] += mv * (z1 * dz - z2 * dy)
                Jp[c, m, 1, v] += mv * (z2 * dx - z0 * dz)
                Jp[c, m, 2, v] += mv * (z0 * dy - z1 * dx)
    for c in range(C):
        for k in range(R):
            wk = w[f, c, k]
            row = 3 * (c * R + k)
            for a in range(3):
                for v in range(nv):
                    if vi[c, v] < 0:
                        continue
                    acc = 0.0
                    for m in range(M):
                        acc += Cm[c, k, m] * Jp[c, m, a, v]
                    J[row + a, vi[c, v]] = wk * acc
    base = 3 * C * R
    for c in range(C):
        row = base + c
        s = pw[f, c] if c != anchor else 0.0
        d0 = P[c, tip, 0, 3] - P[anchor, tip, 0, 3]
        d1 = P[c, tip, 1, 3] - P[anchor, tip, 1, 3]
        d2 = P[c, tip, 2, 3] - P[anchor, tip, 2, 3]
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if dist > 1e-9:
            u0, u1, u2 = d0 / dist, d1 / dist, d2 / dist
        else:
            u0, u1, u2 = pu[f, c, 0], pu[f, c, 1], pu[f, c, 2]
        for v in range(nv):  # both chains' columns (a shared variable: both terms add)
            if vi[anchor, v] >= 0:
                J[row, vi[anchor, v]] = 0.0
            if vi[c, v] >= 0:
                J[row, vi[c, v]] = 0.0
        for v in range(nv):
            if vi[c, v] >= 0:
                J[row, vi[c, v]] += s * (
                    u0 * Jp[c, tip, 0, v] + u1 * Jp[c, tip, 1, v] + u2 * Jp[c, tip, 2, v]
                )
            if vi[anchor, v] >= 0:
                J[row, vi[anchor, v]] -= s * (
                    u0 * Jp[anchor, tip, 0, v] + u1 * Jp[anchor, tip, 1, v] + u2 * Jp[anchor, tip, 2, v]
                )


@njit(cache=True)
def _cholesky_solve(H, g, x, n):  # noqa: ANN001, ANN202
    """``x = H^{-1} g`` for symmetric positive definite ``H (n, n)`` (Cholesky; ``H`` overwritten
    by its factor)."""
    for j in range(n):
        acc = H[j, j]
        for k in range(j):
            acc -= H[j, k] * H[j, k]
        d = math.sqrt(acc)
        H[j, j] = d
        for i in range(j + 1, n):
            acc = H[i, j]
            for k in range(j):
                acc -= H[i, k] * H[j, k]
            H[i, j] = acc / d
    for i in range(n):
        acc = g[i]
        for k in range(i):
            acc -= H[i, k] * x[k]
        x[i] = acc / H[i, i]
    for i in range(n - 1, -1, -1):
        acc = x[i]
        for k in range(i + 1, n):
            acc -= H[k, i] * x[k]
        x[i] = acc / H[i, i]


@njit(cache=True)
def _normal_equations(J, r, cols, ncol, x, xr, la, mu, H, g):  # noqa: ANN001, ANN202
    """``H = J^T J + (lam + mu) I``, ``g = J^T r + lam (x - x_reg)``, summing each row over the
    columns it can depend on."""
    n = x.shape[0]
    for i in range(n):
        g[i] = la * (x[i] - xr[i])
        for j in range(n):
            H[i, j] = 0.0
    for row in range(J.shape[0]):
        rv = r[row]
        if rv == 0.0:  # a zero-weight row: zero Jacobian too (and a zero residual adds nothing to g)
            nz = False
            for ii in range(ncol[row]):
                if J[row, cols[row, ii]] != 0.0:
                    nz = True
            if not nz:
                continue
        for ii in range(ncol[row]):
            i = cols[row, ii]
            ji = J[row, i]
            g[i] += ji * rv
            for jj in range(ii, ncol[row]):
                H[i, cols[row, jj]] += ji * J[row, cols[row, jj]]
    for i in range(n):
        for j in range(i + 1, n):
            s = H[i, j] + H[j, i]  # one of the two is 0 (rows list their columns in order)
            H[i, j] = s
            H[j, i] = s
        H[i, i] += la + mu


# fmt: off
@njit(cache=True)
def coupled_lm(  # noqa: C901 - numba kernel: one flat loop nest
    x_init, lower, upper, x_reg, la, T0, T1, T2, zl, link, Tp, jv, jm, jo, njoint, vi, Cm,
    t, w, pw, pd, pu, anchor, tip, cols, ncol, mu0, iterations, tol, abs_tol, rtol,
):  # noqa: ANN001, ANN201
    # fmt: on
    """The projected LM of :func:`h2h.retarget.lm.solve_lm` on the coupled problem, frame by
    frame. Returns ``x (F, n)``, ``cost (F,)``, ``cost0 (F,)``, ``ran (F,)`` iterations."""
    F, n = x_init.shape
    C, R, M = Cm.shape
    nj, nv = T0.shape[1], vi.shape[1]
    m = 3 * C * R + C
    Fr, Fr2 = np.empty((C, nj + 1, 4, 4)), np.empty((C, nj + 1, 4, 4))
    P, P2 = np.empty((C, M, 4, 4)), np.empty((C, M, 4, 4))
    qc, Jp = np.empty(nv), np.empty((C, M, 3, nv))
    r, r2, J = np.empty(m), np.empty(m), np.zeros((m, n))
    H, g, dq, x, xt = np.empty((n, n)), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    hold = np.empty(n, np.bool_)
    x_out, cost_out, cost0_out = np.empty((F, n)), np.empty(F), np.empty(F)
    ran = np.zeros(F, np.int64)
    for f in range(F):
        for i in range(n):
            x[i] = min(max(x_init[f, i], lower[i]), upper[i])
        rr = _frame_residual(
            f, x, T0, T1, T2, link, Tp, jv, jm, jo, njoint, vi, Cm, t, w, pw, pd, anchor, tip, Fr, P, qc, r
        )  # fmt: skip
        reg = 0.0
        for i in range(n):
            reg += (x[i] - x_reg[f, i]) ** 2
        cost = rr + la * reg
        cost0_out[f] = cost
        mu = mu0
        if rr > abs_tol:
            _frame_jacobian(f, zl, link, jv, jm, njoint, vi, Cm, w, pw, pu, anchor, tip, Fr, P, Jp, J)
            for it in range(1, iterations + 1):
                ran[f] = it
                _normal_equations(J, r, cols, ncol, x, x_reg[f], la, mu, H, g)
                for i in range(n):
                    hold[i] = (x[i] <= lower[i] and g[i] > 0) or (x[i] >= upper[i] and g[i] < 0)
                for i in range(n):
                    if hold[i]:
                        for j in range(n):
                            H[i, j] = 0.0
                            H[j, i] = 0.0
                        H[i, i] = 1.0
                        g[i] = 0.0
                _cholesky_solve(H, g, dq, n)
                step = 0.0
                for i in range(n):
                    xt[i] = min(max(x[i] - dq[i], lower[i]), upper[i])
                    step = max(step, abs(xt[i] - x[i]))
                rr_t = _frame_residual(
                    f, xt, T0, T1, T2, link, Tp, jv, jm, jo, njoint, vi, Cm, t, w, pw, pd, anchor, tip,
                    Fr2, P2, qc, r2,
                )  # fmt: skip
                reg = 0.0
                for i in range(n):
                    reg += (xt[i] - x_reg[f, i]) ** 2
                cost_try = rr_t + la * reg
                better, mu, stop = lm_verdict(cost, cost_try, rr, rr_t, step, mu, tol, rtol, abs_tol)
                if better:
                    x[:] = xt
                    r[:] = r2
                    Fr, Fr2 = Fr2, Fr
                    P, P2 = P2, P
                    cost = cost_try
                    rr = rr_t
                if stop:
                    break
                if better:  # the Jacobian at the accepted point (its FK is in Fr, P), for the next step
                    _frame_jacobian(f, zl, link, jv, jm, njoint, vi, Cm, w, pw, pu, anchor, tip, Fr, P, Jp, J)
        x_out[f] = x
        cost_out[f] = cost
    return x_out, cost_out, cost0_out, ran


@njit(cache=True)
def coupled_residual_kernel(
    x, T0, T1, T2, zl, link, Tp, jv, jm, jo, njoint, vi, Cm, t, w, pw, pd, pu, anchor, tip
):  # noqa: ANN001, ANN201
    """``r (F, m)``, ``J (F, m, n)`` of the kernel path at ``x (F, n)`` (tested against
    :func:`coupled_residual`)."""
    F, n = x.shape
    C, R, M = Cm.shape
    nj, nv = T0.shape[1], vi.shape[1]
    m = 3 * C * R + C
    Fr, P = np.empty((C, nj + 1, 4, 4)), np.empty((C, M, 4, 4))
    qc, Jp = np.empty(nv), np.empty((C, M, 3, nv))
    r_out, J_out = np.empty((F, m)), np.zeros((F, m, n))
    for f in range(F):
        _frame_residual(
            f, x[f], T0, T1, T2, link, Tp, jv, jm, jo, njoint, vi, Cm, t, w, pw, pd, anchor, tip,
            Fr, P, qc, r_out[f],
        )  # fmt: skip
        _frame_jacobian(f, zl, link, jv, jm, njoint, vi, Cm, w, pw, pu, anchor, tip, Fr, P, Jp, J_out[f])
    return r_out, J_out
