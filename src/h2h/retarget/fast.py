"""Compiled (numba) kernels for the hot loops: chain FK + Jacobian + point-task residual + the
small projected LM solves, and the trajectory guard.

These are line-by-line ports of the pure-numpy reference path, which stays the definition
(and what the tests compare against, to ~1e-9):

- :func:`lm_point_task` = :func:`h2h.retarget.lm.solve_lm` on
  :meth:`h2h.retarget.task.PointTask.residual` over :meth:`h2h.retarget.chain.ChainStack.fk`.
  Each of the ``B`` problems is solved on its own (a scalar loop over frames x chains), so
  numpy's per-call overhead on ``4 x 4`` systems disappears and no ``(B, M, 6, n)`` temporary
  is ever built. Per problem and iteration (Eq. ``part_ik``, see :mod:`h2h.retarget.lm`):

      F_{i+1} = F_i (T0_i + sin q_i T1_i + (1 - cos q_i) T2_i)          (chain FK, Rodrigues)
      J_lin[:, i] = z_i x (p_m - o_i),  J_ang[:, i] = z_i                 (i < k_m)
      r = [w_k (sum_m C_km p_m - t_k) ; w_o Log(R_o^T R*)]
      (J^T J + (lam + mu) I) dq = -(J^T r + lam (q - q_reg)),  q <- clip(q + dq)

  the linear solve is Gaussian elimination with partial pivoting (LAPACK ``gesv``'s algorithm).
- :func:`fk_points` = ``ChainStack.fk(q)`` (positions and rotations only).

Every kernel takes the chains' mimic rules ``jv, jm, jo (C, nj)`` (:class:`h2h.retarget.chain.ChainStack`
``chain_var/_mult/_off``): internal joint ``i`` of chain ``c`` turns by ``jm[c, i] q[jv[c, i]] + jo[c, i]``
and its Jacobian column is added, times ``jm``, to the column of variable ``jv[c, i]``.
- :func:`guard_trajectory` = :func:`h2h.retarget.guard.guard_clip`.

``H2H_RETARGET_NUMPY=1`` (or :func:`set_enabled`) switches every caller to the numpy path;
numba missing does the same. numba itself is imported by the first kernel call, not by importing
this module (:func:`h2h.numeric.jit.njit`), so commands that retarget nothing do not load LLVM.
Kernels are compiled with ``cache=True`` (first use per machine compiles them, later processes load
them from ``__pycache__``).
"""

from __future__ import annotations

import math
import os

import numpy as np

from h2h.numeric.jit import HAVE_NUMBA, njit

_ENABLED = HAVE_NUMBA and os.environ.get("H2H_RETARGET_NUMPY", "") not in ("1", "true", "yes")


def enabled() -> bool:
    """Whether the compiled kernels are used (numba installed and not switched off)."""
    return _ENABLED


def set_enabled(on: bool) -> bool:
    """Switch the compiled path on/off (tests compare both); returns the previous setting."""
    global _ENABLED
    prev = _ENABLED
    _ENABLED = bool(on) and HAVE_NUMBA
    return prev


# --- SO(3) -----------------------------------------------------------------------------------
_COS3 = math.cos(3.0)


@njit(cache=True)
def _so3_log(R, out):  # noqa: ANN001, ANN202
    """``out = Log(R)`` (3,), as :func:`h2h.retarget.lm.so3_log`: arccos route below 3 rad,
    Shepperd quaternion route (:func:`h2h.kinematics.lie.so3_log`) near pi."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(max(0.5 * (tr - 1.0), -1.0), 1.0)
    if c > _COS3:
        t = math.acos(c)
        if t < 1e-4:
            k = 0.5 + t * t / 12.0
        else:
            k = t / (2.0 * math.sin(t))
        out[0] = k * (R[2, 1] - R[1, 2])
        out[1] = k * (R[0, 2] - R[2, 0])
        out[2] = k * (R[1, 0] - R[0, 1])
        return
    m00, m01, m02 = R[0, 0], R[0, 1], R[0, 2]
    m10, m11, m12 = R[1, 0], R[1, 1], R[1, 2]
    m20, m21, m22 = R[2, 0], R[2, 1], R[2, 2]
    d0, d1, d2, d3 = 1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22
    if d0 >= d1 and d0 >= d2 and d0 >= d3:
        w, x, y, z = d0, m21 - m12, m02 - m20, m10 - m01
    elif d1 >= d2 and d1 >= d3:
        w, x, y, z = m21 - m12, d1, m01 + m10, m02 + m20
    elif d2 >= d3:
        w, x, y, z = m02 - m20, m01 + m10, d2, m12 + m21
    else:
        w, x, y, z = m10 - m01, m02 + m20, m12 + m21, d3
    nq = math.sqrt(w * w + x * x + y * y + z * z)
    s = 1.0 / nq if w >= 0.0 else -1.0 / nq
    w, x, y, z = w * s, x * s, y * s, z * s
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-8:
        scale = 2.0 / w * (1.0 - n * n / (3.0 * w * w))
    else:
        scale = 2.0 * math.atan2(n, w) / n
    out[0], out[1], out[2] = scale * x, scale * y, scale * z


@njit(cache=True)
def _jl_inv(phi, out, K):  # noqa: ANN001, ANN202
    """``out = J_l^{-1}(phi)`` (3, 3), as :func:`h2h.retarget.lm.so3_left_jacobian_inv`
    (``K (3, 3)`` scratch)."""
    t = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    if t < 1e-4:
        coef = 1.0 / 12.0 + t * t / 720.0
    else:
        coef = 1.0 / (t * t) - (1.0 + math.cos(t)) / (2.0 * t * math.sin(t))
    K[0, 0], K[1, 1], K[2, 2] = 0.0, 0.0, 0.0
    K[0, 1], K[0, 2], K[1, 2] = -phi[2], phi[1], -phi[0]
    K[1, 0], K[2, 0], K[2, 1] = phi[2], -phi[1], phi[0]
    for i in range(3):
        for j in range(3):
            kk = 0.0
            for m in range(3):
                kk += K[i, m] * K[m, j]
            out[i, j] = (1.0 if i == j else 0.0) - 0.5 * K[i, j] + coef * kk


# --- chain FK ----------------------------------------------------------------------------------
@njit(cache=True)
def _chain_fk(c, q, T0, T1, T2, jv, jm, jo, F):  # noqa: ANN001, ANN202
    """Frames ``F[0..nj]`` (4x4) of chain ``c`` at variables ``q (n,)``:
    ``F_{i+1} = F_i (T0 + s T1 + (1-c) T2)`` at angle ``jm q[jv] + jo`` of internal joint ``i``.

    Every factor is rigid (last row ``0 0 0 1``), so only the top 3 x 4 block is multiplied."""
    _chain_fk_n(c, q, T0, T1, T2, jv, jm, jo, F, T0.shape[1])


@njit(cache=True)
def _chain_fk_n(c, q, T0, T1, T2, jv, jm, jo, F, n):  # noqa: ANN001, ANN202
    """:func:`_chain_fk` of the first ``n`` internal joints only (frames ``F[0..n]``): a chain
    padded to a longer stack has identity padding joints, whose frames equal ``F[n]``."""
    for a in range(4):
        for b in range(4):
            F[0, a, b] = 1.0 if a == b else 0.0
    for i in range(n):
        qi = jm[c, i] * q[jv[c, i]] + jo[c, i]
        s, co = math.sin(qi), 1.0 - math.cos(qi)
        # column b of the joint factor A = T0 + s T1 + (1 - c) T2 (scalars: no buffer per call)
        for b in range(4):
            a0 = T0[c, i, 0, b] + s * T1[c, i, 0, b] + co * T2[c, i, 0, b]
            a1 = T0[c, i, 1, b] + s * T1[c, i, 1, b] + co * T2[c, i, 1, b]
            a2 = T0[c, i, 2, b] + s * T1[c, i, 2, b] + co * T2[c, i, 2, b]
            for a in range(3):
                v = F[i, a, 0] * a0 + F[i, a, 1] * a1 + F[i, a, 2] * a2
                F[i + 1, a, b] = v + F[i, a, 3] if b == 3 else v
        F[i + 1, 3, 0] = 0.0
        F[i + 1, 3, 1] = 0.0
        F[i + 1, 3, 2] = 0.0
        F[i + 1, 3, 3] = 1.0


@njit(cache=True)
def _points(c, F, link, Tp, P):  # noqa: ANN001, ANN202
    """Point poses ``P[m] = F[k_m] T_point[m]`` (4x4, rigid) of chain ``c``."""
    M = link.shape[1]
    for m in range(M):
        k = link[c, m]
        for a in range(3):
            f0, f1, f2 = F[k, a, 0], F[k, a, 1], F[k, a, 2]
            for b in range(3):
                P[m, a, b] = f0 * Tp[c, m, 0, b] + f1 * Tp[c, m, 1, b] + f2 * Tp[c, m, 2, b]
            P[m, a, 3] = f0 * Tp[c, m, 0, 3] + f1 * Tp[c, m, 1, 3] + f2 * Tp[c, m, 2, 3] + F[k, a, 3]
        P[m, 3, 0] = 0.0
        P[m, 3, 1] = 0.0
        P[m, 3, 2] = 0.0
        P[m, 3, 3] = 1.0


@njit(cache=True)
def _point_positions(c, F, link, Tp, P, ori):  # noqa: ANN001, ANN202
    """:func:`_points` where only the positions ``P[m, :3, 3]`` are needed, and the rotation of
    point ``ori`` (``-1``: none): the same products, without the other points' rotations."""
    M = link.shape[1]
    for m in range(M):
        k = link[c, m]
        for a in range(3):
            f0, f1, f2 = F[k, a, 0], F[k, a, 1], F[k, a, 2]
            if m == ori:
                for b in range(3):
                    P[m, a, b] = f0 * Tp[c, m, 0, b] + f1 * Tp[c, m, 1, b] + f2 * Tp[c, m, 2, b]
            P[m, a, 3] = f0 * Tp[c, m, 0, 3] + f1 * Tp[c, m, 1, 3] + f2 * Tp[c, m, 2, 3] + F[k, a, 3]


@njit(cache=True)
def fk_points(q, T0, T1, T2, link, Tp, jv, jm, jo):  # noqa: ANN001, ANN201
    """``pos (B, M, 3)``, ``rot (B, M, 3, 3)`` of ``B`` stack elements (element ``b`` uses chain
    ``b % C`` of the per-chain arrays ``T0, T1, T2 (C, nj, 4, 4)``, ``link (C, M)``, ``Tp (C, M, 4, 4)``,
    mimic rules ``jv, jm, jo (C, nj)``)."""
    B = q.shape[0]
    nj = T0.shape[1]
    C, M = link.shape
    pos = np.empty((B, M, 3))
    rot = np.empty((B, M, 3, 3))
    F = np.empty((nj + 1, 4, 4))
    P = np.empty((M, 4, 4))
    for b in range(B):
        c = b % C
        _chain_fk(c, q[b], T0, T1, T2, jv, jm, jo, F)
        _points(c, F, link, Tp, P)
        for m in range(M):
            for a in range(3):
                pos[b, m, a] = P[m, a, 3]
                for e in range(3):
                    rot[b, m, a, e] = P[m, a, e]
    return pos, rot


@njit(cache=True)
def _task_r(b, c, q, T0, T1, T2, link, Tp, jv, jm, jo, Cm, t, w, ori, R_t, w_ori, F, P, eo, r, nj, S):  # noqa: ANN001, ANN202, E501
    """Residual ``r (m,)`` of problem ``b`` (chain ``c``, ``nj`` internal joints) at ``q``, the
    point task of :meth:`h2h.retarget.task.PointTask.residual`; leaves the frames ``F``, point
    poses ``P`` and the orientation error ``eo`` for :func:`_task_J`. Returns ``||r||^2``.
    Rows of zero weight are 0 (``eo`` is then not computed for the orientation row).
    ``S (3, 3, 3)``: scratch (no allocation per call)."""
    M = link.shape[1]
    R = Cm.shape[1]
    _chain_fk_n(c, q, T0, T1, T2, jv, jm, jo, F, nj)
    _point_positions(c, F, link, Tp, P, ori)
    rr = 0.0
    for k in range(R):
        wk = w[b, k]
        if wk == 0.0:
            r[3 * k] = 0.0
            r[3 * k + 1] = 0.0
            r[3 * k + 2] = 0.0
            continue
        for a in range(3):
            acc = 0.0
            for m in range(M):
                cm = Cm[b, k, m]
                if cm != 0.0:  # exact: adding 0 * p to a sum that starts at +0.0 changes no bit
                    acc += cm * P[m, a, 3]
            v = wk * (acc - t[b, k, a])
            r[3 * k + a] = v
            rr += v * v
    if ori >= 0 and w_ori[b] == 0.0:
        r[3 * R] = 0.0
        r[3 * R + 1] = 0.0
        r[3 * R + 2] = 0.0
    elif ori >= 0:
        # e = Log(R^T R*)
        RtR = S[0]
        for a in range(3):
            for e in range(3):
                RtR[a, e] = (
                    P[ori, 0, a] * R_t[b, 0, e] + P[ori, 1, a] * R_t[b, 1, e] + P[ori, 2, a] * R_t[b, 2, e]
                )
        _so3_log(RtR, eo)
        wo = w_ori[b]
        for a in range(3):
            v = wo * eo[a]
            r[3 * R + a] = v
            rr += v * v
    return rr


@njit(cache=True)
def _task_J(b, c, zl, link, jv, jm, Cm, w, ori, w_ori, free, F, P, eo, J, nj, n, z, S):  # noqa: C901, ANN001, ANN202 - numba kernel: one flat loop nest
    """Jacobian ``J (m, :n)`` (columns of the chain's ``n`` variables, ``nj`` internal joints; the
    padding columns are not written) of the residual :func:`_task_r` just evaluated into ``F``,
    ``P``, ``eo``. ``z (>= nj, 3)``, ``S (3, 3, 3)``: scratch (no allocation per call)."""
    M = link.shape[1]
    R = Cm.shape[1]
    for row in range(J.shape[0]):
        for i in range(n):
            J[row, i] = 0.0
    # joint axes z_i = R(F_i) z_local_i and origins o_i = p(F_{i+1})
    for i in range(nj):
        for a in range(3):
            z[i, a] = F[i, a, 0] * zl[c, i, 0] + F[i, a, 1] * zl[c, i, 1] + F[i, a, 2] * zl[c, i, 2]
    for k in range(R):
        wk = w[b, k]
        if wk == 0.0:
            continue
        for i in range(nj):
            jx = 0.0
            jy = 0.0
            jz = 0.0
            for m in range(M):
                cm = Cm[b, k, m]
                if cm == 0.0 or i >= link[c, m]:
                    continue
                dx = P[m, 0, 3] - F[i + 1, 0, 3]
                dy = P[m, 1, 3] - F[i + 1, 1, 3]
                dz = P[m, 2, 3] - F[i + 1, 2, 3]
                jx += cm * (z[i, 1] * dz - z[i, 2] * dy)
                jy += cm * (z[i, 2] * dx - z[i, 0] * dz)
                jz += cm * (z[i, 0] * dy - z[i, 1] * dx)
            v, mv = jv[c, i], jm[c, i] * wk
            J[3 * k, v] += mv * jx
            J[3 * k + 1, v] += mv * jy
            J[3 * k + 2, v] += mv * jz
    if ori >= 0 and w_ori[b] != 0.0:
        # de/dq = -J_l^{-1}(e) R^T J_ang
        Jli = S[0]
        _jl_inv(eo, Jli, S[2])
        G = S[1]  # -J_l^{-1} R^T
        for a in range(3):
            for e in range(3):
                G[a, e] = -(Jli[a, 0] * P[ori, e, 0] + Jli[a, 1] * P[ori, e, 1] + Jli[a, 2] * P[ori, e, 2])
        wo = w_ori[b]
        k0 = 3 * R
        for a in range(3):
            for i in range(nj):
                if i < link[c, ori]:
                    J[k0 + a, jv[c, i]] += (
                        jm[c, i] * wo * (G[a, 0] * z[i, 0] + G[a, 1] * z[i, 1] + G[a, 2] * z[i, 2])
                    )
    for row in range(J.shape[0]):
        for i in range(n):
            J[row, i] *= free[b, i]


@njit(cache=True)
def _solve_inplace(H, g, x, n):  # noqa: ANN001, ANN202
    """``x[:n] = H[:n, :n]^{-1} g[:n]`` by Gaussian elimination with partial pivoting (``H``, ``g``
    overwritten)."""
    for k in range(n):
        p = k
        best = abs(H[k, k])
        for i in range(k + 1, n):
            if abs(H[i, k]) > best:
                best, p = abs(H[i, k]), i
        if p != k:
            for j in range(n):
                H[k, j], H[p, j] = H[p, j], H[k, j]
            g[k], g[p] = g[p], g[k]
        for i in range(k + 1, n):
            f = H[i, k] / H[k, k]
            if f != 0.0:
                for j in range(k, n):
                    H[i, j] -= f * H[k, j]
                g[i] -= f * g[k]
    for k in range(n - 1, -1, -1):
        acc = g[k]
        for j in range(k + 1, n):
            acc -= H[k, j] * x[j]
        x[k] = acc / H[k, k]


@njit(cache=True)
def lm_verdict(cost, cost_try, rr, rr_t, step, mu, tol, rtol, abs_tol):  # noqa: ANN001, ANN201
    """One Levenberg-Marquardt trial's verdict, shared by the LM kernels: ``(better, mu, stop)``.
    The trial is taken when its cost drops (damping ``mu / 3``), else the damping grows ``x 4``;
    the solve stops on a small accepted step or gain, a residual ``rr`` at ``abs_tol``, or damping
    beyond 1e8."""
    better = cost_try < cost
    small_gain = better and (cost - cost_try <= max(rtol * cost, abs_tol))
    mu = mu / 3.0 if better else mu * 4.0
    rr_now = rr_t if better else rr
    stop = (better and step < tol) or small_gain or rr_now <= abs_tol or mu > 1e8
    return better, mu, stop


# fmt: off
@njit(cache=True)
def lm_point_task(  # noqa: C901 - numba kernel: one flat loop nest, calls would cost in the hot path
    q_init, lower, upper, q_reg, lam, T0, T1, T2, zl, link, Tp, jv, jm, jo, Cm, t, w, ori, w_ori, R_t,
    free, mu0, iterations, tol, abs_tol, rtol, start_from, nvar, njoint, point_out,
):  # noqa: ANN001, ANN201
    # fmt: on
    """Projected LM (see module docstring) for ``B`` point-task problems, one at a time, in order.

    ``start_from (B,)``: problem ``b`` starts from the solution of problem ``start_from[b] < b``
    when it is ``>= 0`` (a sequential warm start along a clip), else from ``q_init[b]``.
    ``nvar, njoint (C,)``: each chain's own variable and internal joint counts (a stack pads
    shorter chains with identity joints and fixed ``[0, 0]`` variables).

    ``point_out``: a point index whose position at each solution is returned too (``-1``: none):
    the ``pos[:, point_out]`` of :func:`fk_points` at ``q``, bit for bit (the same products), so a
    caller that needs the point there need not evaluate the FK again.

    Returns ``q (B, n)``, ``cost (B,)``, ``r (B, m)``, ``cost0 (B,)``, ``ran (B,)`` iterations and
    ``points (B, 3)`` (``(0, 3)`` when ``point_out < 0``).

    The one LM definition: the offline stages and :func:`stream_frame_kernel` both call it. The
    iteration is written out here, in the loop over problems, on purpose: as a separate kernel
    called once per problem (session 6's ``_lm_one``) it ran 15-25% slower (LLVM cannot inline a
    body this size, so each problem paid a 30-array call and the work buffers became opaque
    arguments: their constant ``4 x 4`` trailing shapes and noalias allocations were lost).
    """
    B, n = q_init.shape
    R = Cm.shape[1]
    M = link.shape[1]
    m = 3 * R + (3 if ori >= 0 else 0)
    C = link.shape[0]
    q_out = np.empty((B, n))
    r_out = np.empty((B, m))
    cost_out = np.empty(B)
    cost0_out = np.empty(B)
    ran = np.zeros(B, np.int64)
    pts = np.empty((B if point_out >= 0 else 0, 3))
    F = np.empty((T0.shape[1] + 1, 4, 4))
    P = np.empty((M, 4, 4))
    F2 = np.empty((T0.shape[1] + 1, 4, 4))
    P2 = np.empty((M, 4, 4))
    eo = np.zeros(3)
    eo2 = np.zeros(3)
    r = np.empty(m)
    J = np.empty((m, n))
    r2 = np.empty(m)
    q = np.empty(n)
    qt = np.empty(n)
    H = np.empty((n, n))
    g = np.empty(n)
    dq = np.empty(n)
    hold = np.empty(n, np.bool_)
    rows = np.empty(m, np.int64)
    z = np.empty((T0.shape[1], 3))
    S = np.empty((3, 3, 3))
    for b in range(B):
        c = b % C
        nv, nj = nvar[c], njoint[c]
        la = lam[b]
        s = start_from[b]
        for i in range(n):
            q[i] = min(max(q_init[b, i] if s < 0 else q_out[s, i], lower[b, i]), upper[b, i])
        rr = _task_r(b, c, q, T0, T1, T2, link, Tp, jv, jm, jo, Cm, t, w, ori, R_t, w_ori, F, P, eo, r, nj, S)
        reg = 0.0
        for i in range(n):
            reg += (q[i] - q_reg[b, i]) ** 2
        cost = rr + la * reg
        cost0_out[b] = cost
        mu = mu0
        if rr > abs_tol:
            # the residual rows of nonzero weight (the others have zero Jacobian rows), in order
            nr = 0
            for k in range(R):
                if w[b, k] != 0.0:
                    rows[nr], rows[nr + 1], rows[nr + 2] = 3 * k, 3 * k + 1, 3 * k + 2
                    nr += 3
            if ori >= 0 and w_ori[b] != 0.0:
                rows[nr], rows[nr + 1], rows[nr + 2] = 3 * R, 3 * R + 1, 3 * R + 2
                nr += 3
            # J is evaluated at the current point only when another step is taken from it
            _task_J(b, c, zl, link, jv, jm, Cm, w, ori, w_ori, free, F, P, eo, J, nj, nv, z, S)
            for it in range(1, iterations + 1):
                ran[b] = it
                # H = J^T J + (lam + mu) I,  g = J^T r + lam (q - q_reg)  (the chain's variables:
                # a padding variable is fixed at its [0, 0] bound, its step is 0)
                for i in range(nv):
                    acc = 0.0
                    for kk in range(nr):
                        k = rows[kk]
                        acc += J[k, i] * r[k]
                    g[i] = acc + la * (q[i] - q_reg[b, i])
                    for j in range(i, nv):
                        acc = 0.0
                        for kk in range(nr):
                            k = rows[kk]
                            acc += J[k, i] * J[k, j]
                        H[i, j] = acc
                        H[j, i] = acc
                    H[i, i] += la + mu
                for i in range(nv):
                    hold[i] = (q[i] <= lower[b, i] and g[i] > 0) or (q[i] >= upper[b, i] and g[i] < 0)
                for i in range(nv):
                    if hold[i]:
                        for j in range(nv):
                            H[i, j] = 0.0
                            H[j, i] = 0.0
                        H[i, i] = 1.0
                        g[i] = 0.0
                _solve_inplace(H, g, dq, nv)
                step = 0.0
                for i in range(nv):
                    qt[i] = min(max(q[i] - dq[i], lower[b, i]), upper[b, i])
                    step = max(step, abs(qt[i] - q[i]))
                for i in range(nv, n):
                    qt[i] = q[i]
                rr_t = _task_r(
                    b, c, qt, T0, T1, T2, link, Tp, jv, jm, jo, Cm, t, w, ori, R_t, w_ori, F2, P2, eo2, r2,
                    nj, S,
                )  # fmt: skip
                reg = 0.0
                for i in range(n):
                    reg += (qt[i] - q_reg[b, i]) ** 2
                cost_try = rr_t + la * reg
                better, mu, stop = lm_verdict(cost, cost_try, rr, rr_t, step, mu, tol, rtol, abs_tol)
                if better:
                    q[:] = qt
                    r[:] = r2
                    F, F2 = F2, F
                    P, P2 = P2, P
                    eo, eo2 = eo2, eo
                    cost = cost_try
                    rr = rr_t
                if stop:
                    break
                if better:
                    _task_J(b, c, zl, link, jv, jm, Cm, w, ori, w_ori, free, F, P, eo, J, nj, nv, z, S)
        cost_out[b] = cost
        q_out[b] = q
        r_out[b] = r
        if point_out >= 0:  # P holds the point poses at q (swapped in with every accepted step)
            for a in range(3):
                pts[b, a] = P[point_out, a, 3]
    return q_out, cost_out, r_out, cost0_out, ran, pts


@njit(cache=True)
def _badness_row(P, wrist_t, R_t, palm_valid, wrist_pt, hand_pt, wrist_mm, palm_deg, RtR, e):  # noqa: ANN001, ANN202
    """:func:`arm_badness` of one arm whose point poses ``P`` are evaluated (``wrist_t (3,)``,
    ``R_t (3, 3)`` its targets; ``RtR``, ``e`` scratch)."""
    d2 = 0.0
    for a in range(3):
        d = P[wrist_pt, a, 3] - wrist_t[a]
        d2 += d * d
    bad = math.sqrt(d2) * 1e3 / wrist_mm
    if palm_valid:
        for a in range(3):
            for k in range(3):
                RtR[a, k] = (
                    P[hand_pt, 0, a] * R_t[0, k] + P[hand_pt, 1, a] * R_t[1, k] + P[hand_pt, 2, a] * R_t[2, k]
                )
        _so3_log(RtR, e)
        pe = math.degrees(math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])) / palm_deg
        bad = max(bad, pe)
    return bad


@njit(cache=True)
def arm_badness(q, T0, T1, T2, link, Tp, jv, jm, jo, wrist_t, R_t, palm_valid, wrist_pt, hand_pt,
                wrist_mm, palm_deg):  # noqa: ANN001, ANN201, E501
    """``(F,)`` worse of the wrist error / ``wrist_mm`` and the palm error / ``palm_deg`` of one
    arm chain at ``q (F, n)`` (the palm only where ``palm_valid``), as
    :func:`h2h.retarget.retargeter._arm_badness`: :func:`arm_tip_badness` without fingertips."""
    B = q.shape[0]
    no_tips = np.empty((B, 0, 3))
    return arm_tip_badness(q, T0, T1, T2, link, Tp, jv, jm, jo, wrist_t, R_t, palm_valid, wrist_pt,
                           hand_pt, wrist_mm, palm_deg, no_tips, no_tips, np.empty((B, 0), np.bool_),
                           1.0)[0]  # fmt: skip


@njit(cache=True)
def point_positions(q, T0, T1, T2, link, Tp, jv, jm, jo, point):  # noqa: ANN001, ANN201
    """``(B, 3)`` position of point ``point`` of every stack element at ``q (B, n)``: the
    ``pos[:, point]`` of :func:`fk_points`, bit for bit (the same products), without the other
    points and the rotations."""
    B = q.shape[0]
    C = link.shape[0]
    out = np.empty((B, 3))
    F = np.empty((T0.shape[1] + 1, 4, 4))
    for b in range(B):
        c = b % C
        _chain_fk(c, q[b], T0, T1, T2, jv, jm, jo, F)
        k = link[c, point]
        for a in range(3):
            out[b, a] = (
                F[k, a, 0] * Tp[c, point, 0, 3] + F[k, a, 1] * Tp[c, point, 1, 3]
                + F[k, a, 2] * Tp[c, point, 2, 3] + F[k, a, 3]
            )  # fmt: skip
    return out


@njit(cache=True)
def carry_points(origin, R, x):  # noqa: ANN001, ANN201
    """``origin + R x`` for points ``x (T, S, K, 3)`` carried by the poses ``origin (T, S, 3)``,
    ``R (T, S, 3, 3)``: ``origin[:, :, None] + einsum('tjab,tjfb->tjfa', R, x)`` bit for bit
    (the sum over the axes runs in numpy's einsum order: terms 0, 2, then 1)."""
    T, S, K = x.shape[0], x.shape[1], x.shape[2]
    out = np.empty((T, S, K, 3))
    for t in range(T):
        for j in range(S):
            for k in range(K):
                for a in range(3):
                    rt = (R[t, j, a, 0] * x[t, j, k, 0] + R[t, j, a, 2] * x[t, j, k, 2]) + (
                        R[t, j, a, 1] * x[t, j, k, 1]
                    )
                    out[t, j, k, a] = origin[t, j, a] + rt
    return out

@njit(cache=True)
def _tip_badness_row(P, hand_pt, tip_hand, target, valid, tip_mm):  # noqa: ANN001, ANN202
    """The worst fingertip error / ``tip_mm`` of one arm whose point poses ``P`` are evaluated:
    ``tip_hand (K, 3)`` carried by the hand pose, against ``target (K, 3)`` where ``valid (K,)``
    (0 elsewhere; NaN propagates as in ``np.max``). The sum over the hand axes runs in the order
    of numpy's ``einsum('fab,fkb->fka')`` (terms 0, 2, then 1), so it equals the numpy path bit
    for bit."""
    worst = 0.0
    for k in range(tip_hand.shape[0]):
        if not valid[k]:
            continue
        d2 = 0.0
        for a in range(3):
            rt = (P[hand_pt, a, 0] * tip_hand[k, 0] + P[hand_pt, a, 2] * tip_hand[k, 2]) + (
                P[hand_pt, a, 1] * tip_hand[k, 1]
            )
            d = (P[hand_pt, a, 3] + rt) - target[k, a]
            d2 += d * d
        err = math.sqrt(d2) * 1e3 / tip_mm
        if err > worst or err != err:
            worst = err
        if worst != worst:
            return worst
    return worst


@njit(cache=True)
def arm_tip_badness(q, T0, T1, T2, link, Tp, jv, jm, jo, wrist_t, R_t, palm_valid, wrist_pt, hand_pt,
                    wrist_mm, palm_deg, tip_hand, tip_target, tip_valid, tip_mm):  # noqa: ANN001, ANN201, E501
    """:func:`arm_badness` ``(F,)`` and the fingertip badness ``(F,)`` (the torso-frame fingertip
    error / ``tip_mm``, :func:`h2h.retarget.retargeter._tip_badness`; ``tip_hand, tip_target
    (F, K, 3)``, ``tip_valid (F, K)``) of one arm chain at ``q (F, n)``, from one FK per frame."""
    B = q.shape[0]
    nj = T0.shape[1]
    M = link.shape[1]
    out = np.empty(B)
    tips = np.empty(B)
    F = np.empty((nj + 1, 4, 4))
    P = np.empty((M, 4, 4))
    RtR = np.empty((3, 3))
    e = np.empty(3)
    for b in range(B):
        _chain_fk(0, q[b], T0, T1, T2, jv, jm, jo, F)
        _points(0, F, link, Tp, P)
        out[b] = _badness_row(
            P, wrist_t[b], R_t[b], palm_valid[b], wrist_pt, hand_pt, wrist_mm, palm_deg, RtR, e
        )  # fmt: skip
        tips[b] = _tip_badness_row(P, hand_pt, tip_hand[b], tip_target[b], tip_valid[b], tip_mm)
    return out, tips

# --- one streaming frame -------------------------------------------------------------------------
@njit(cache=True)
def _fill_stream_task(  # noqa: C901 - numba kernel: one flat loop nest
    Cm, t, w, w_ori, R_t, tips, dirs, fvalid, row_w, wrist, elbow, hand_R, arm_valid, palm_valid,
    head_R, torso_R, head_valid, torso_valid, arm_w, head_w, torso_w, has_neck, has_waist,
    wrist_pt, elbow_pt,
):  # noqa: ANN001, ANN202
    """The fused streaming task of one frame (stack rows: 10 fingers, 2 arms, neck, waist), as
    :func:`h2h.retarget.retargeter._solve_fused` writes it (``hand_task_rows``, ``fill_arm_task``,
    ``fill_neck_waist_task``); the fingers' coefficients ``Cm`` are constant (already written)."""
    P = row_w.shape[2]
    for j in range(2):
        for f in range(5):
            c = 5 * j + f
            for a in range(3):
                v = tips[j][0, f, a]
                t[c, 0, a] = v if math.isfinite(v) else 0.0
                for p in range(1, P):
                    v = dirs[j][0, f, p - 1, a]
                    t[c, p, a] = v if math.isfinite(v) else 0.0
            on = 1.0 if fvalid[j][0, f] else 0.0
            for p in range(P):
                w[c, p] = on * row_w[j, f, p]
    for j in range(2):
        c = 10 + j
        Cm[c, 0, wrist_pt] = 1.0
        Cm[c, 1, elbow_pt] = 1.0
        for a in range(3):
            v = wrist[0, j, a]
            t[c, 0, a] = v if math.isfinite(v) else 0.0
            v = elbow[0, j, a]
            t[c, 1, a] = v if math.isfinite(v) else 0.0
            for e in range(3):
                R_t[c, a, e] = hand_R[0, j, a, e]
        av = 1.0 if arm_valid[0, j] else 0.0
        w[c, 0] = arm_w[0] * av
        w[c, 1] = arm_w[1] * av
        w_ori[c] = arm_w[2] * (1.0 if palm_valid[0, j] else 0.0)
    for k in range(w.shape[1]):
        w[12, k] = 0.0
        w[13, k] = 0.0
    w_ori[12] = head_w * (1.0 if head_valid[0] else 0.0) * (1.0 if has_neck else 0.0)
    w_ori[13] = torso_w * (1.0 if torso_valid[0] else 0.0) * (1.0 if has_waist else 0.0)
    for a in range(3):
        for e in range(3):
            R_t[12, a, e] = head_R[0, a, e]
            R_t[13, a, e] = torso_R[0, a, e]


# fmt: off
@njit(cache=True)
def stream_frame_kernel(  # noqa: C901 - numba kernel: one flat loop nest, calls would cost in the hot path
    q_init, all_index, all_valid, lower, upper, lam, T0, T1, T2, zl, link, Tp, jv, jm, jo, nvar, njoint,
    Cm, t, w, w_ori, R_t, free, tips, dirs, fvalid, row_w, wrist, elbow, hand_R, arm_valid, palm_valid,
    head_R, torso_R, head_valid, torso_valid, arm_w, head_w, torso_w, has_neck, has_waist,
    hand_index, body_index, ori, wrist_pt, elbow_pt, mu0, iterations, tol, abs_tol, rtol, kw2, ko2,
    wrist_mm, palm_deg,
):  # noqa: ANN001, ANN201
    # fmt: on
    """One warm streaming frame of :func:`h2h.retarget.retargeter.solve_stages` in one call:
    the fused task (:func:`_fill_stream_task`), the LM of its 14 chains (:func:`lm_point_task`,
    one problem per chain), the hands written into ``q``, the wrist stage residual ``E (2,)`` and,
    where the wrist refinement is skipped (every ``E <= abs_tol``), the arms written into ``q`` and
    their :func:`arm_badness` (the give-way trigger).

    ``tips, dirs, fvalid``: per side (tuples) the hand targets of the frame; ``row_w (2, 5, P)``
    the hand task's row weights; ``arm_w = (wrist, elbow, palm)`` weights.

    Returns ``q (1, J)``, ``qa (14, W)`` the chains' solutions, ``skip`` and ``badness (2,)``
    (NaN unless ``skip``).
    """
    B, W = all_index.shape
    R = Cm.shape[1]
    M = link.shape[1]
    m = 3 * R + 3
    _fill_stream_task(
        Cm, t, w, w_ori, R_t, tips, dirs, fvalid, row_w, wrist, elbow, hand_R, arm_valid, palm_valid,
        head_R, torso_R, head_valid, torso_valid, arm_w, head_w, torso_w, has_neck, has_waist,
        wrist_pt, elbow_pt,
    )  # fmt: skip
    q0 = np.empty((B, W))
    for c in range(B):
        for k in range(W):
            q0[c, k] = q_init[all_index[c, k]] if all_valid[c, k] else 0.0
    qa, _, r_all, _, _, _ = lm_point_task(
        q0, lower, upper, q0, lam, T0, T1, T2, zl, link, Tp, jv, jm, jo, Cm, t, w, ori, w_ori, R_t,
        free, mu0, iterations, tol, abs_tol, rtol, np.full(B, -1, np.int64), nvar, njoint, -1,
    )  # fmt: skip
    r_arm = r_all[10:12]
    out = q_init.copy().reshape(1, -1)
    nh = hand_index.shape[1] // 5
    for j in range(2):
        for f in range(5):
            for k in range(nh):
                ik = hand_index[j, nh * f + k]
                if ik >= 0:
                    out[0, ik] = qa[5 * j + f, k]
    skip = True
    for j in range(2):
        E = kw2 * (r_arm[j, 0] ** 2 + r_arm[j, 1] ** 2 + r_arm[j, 2] ** 2) + ko2 * (
            r_arm[j, m - 3] ** 2 + r_arm[j, m - 2] ** 2 + r_arm[j, m - 1] ** 2
        )
        skip = skip and E <= abs_tol
    bad = np.full(2, np.nan)
    if not skip:
        return out, qa, skip, bad
    nb = body_index.shape[1]
    for b in range(4):
        n = 0
        for k in range(nb):
            if body_index[b, k] >= 0:
                n += 1
        for k in range(n):
            out[0, body_index[b, k]] = qa[10 + b, k]
    F = np.empty((T0.shape[1] + 1, 4, 4))
    P = np.empty((M, 4, 4))
    RtR = np.empty((3, 3))
    e = np.empty(3)
    for j in range(2):
        c = 10 + j
        _chain_fk_n(c, qa[c], T0, T1, T2, jv, jm, jo, F, njoint[c])
        _points(c, F, link, Tp, P)
        bad[j] = _badness_row(
            P, wrist[0, j], hand_R[0, j], palm_valid[0, j], wrist_pt, ori, wrist_mm, palm_deg, RtR, e
        )
    return out, qa, skip, bad


# --- guard -------------------------------------------------------------------------------------
@njit(cache=True)
def _braking(D, A):  # noqa: ANN001, ANN202
    D = max(D, 0.0)
    k = math.floor((math.sqrt(1.0 + 8.0 * D / A) - 1.0) / 2.0)
    return (D + A * k * (k + 1) / 2.0) / (k + 1.0) * (1.0 - 1e-12)


@njit(cache=True)
def _guard_joint(x, xp, qp, up, lo_j, hi_j, V, A, flag_tol):  # noqa: ANN001, ANN202
    """One joint, one step of :func:`h2h.retarget.guard.guard_step` after the first two frames'
    special cases: ``x`` desired (clipped), ``xp`` previous desired, ``qp`` previous output,
    ``up`` previous step. Returns ``(q_new, u_new, velocity_clamped, acceleration_clamped)``."""
    u_des = x - qp
    u = min(max(u_des, up - A), up + A)
    e = xp - qp  # tracking error left from the previous step; brake so as not to overshoot it
    if e >= 0.0:
        u = min(u, x - xp + _braking(e, A))
    if e <= 0.0:
        u = max(u, x - xp - _braking(-e, A))
    u = min(max(u, up - A), up + A)
    a_fl = abs(u - u_des) > flag_tol
    u_v = min(max(u, -V), V)
    v_fl = abs(u_v - u) > flag_tol
    lo = -_braking(qp - lo_j, A)
    hi = _braking(hi_j - qp, A)
    u_b = min(max(u_v, lo), hi)
    v_fl = v_fl or abs(u_b - u_v) > flag_tol
    a_fl = a_fl or abs(u_b - up) > A * (1 + 1e-9)
    q_new = min(max(qp + u_b, lo_j), hi_j)
    return q_new, q_new - qp, v_fl, a_fl


@njit(cache=True)
def guard_step_kernel(q, x_prev, q_prev, u_prev, have_u, lower, upper, V, A, flag_tol):  # noqa: ANN001, ANN201
    """One step of :func:`h2h.retarget.guard.guard_step` for a sequence that has a previous
    position ``q_prev (J,)`` and previous (clipped) desired ``x_prev (J,)``; ``u_prev (J,)`` is
    used when ``have_u`` (else the step is only velocity-bounded, the clip may start in motion).
    Returns ``q, u, lim, vel, acc``."""
    nj = q.shape[0]
    out = np.empty(nj)
    u_out = np.empty(nj)
    lim = np.zeros(nj, np.bool_)
    vel = np.zeros(nj, np.bool_)
    acc = np.zeros(nj, np.bool_)
    for j in range(nj):
        x = min(max(q[j], lower[j]), upper[j])
        up = u_prev[j] if have_u else min(max(x - q_prev[j], -V[j]), V[j])
        out[j], u_out[j], vel[j], acc[j] = _guard_joint(
            x, x_prev[j], q_prev[j], up, lower[j], upper[j], V[j], A[j], flag_tol
        )
        lim[j] = (out[j] <= lower[j] + 1e-6) or (out[j] >= upper[j] - 1e-6)
    return out, u_out, lim, vel, acc


@njit(cache=True)
def guard_trajectory(q, lower, upper, V, A, flag_tol):  # noqa: ANN001, ANN201
    """:func:`h2h.retarget.guard.guard_clip` over ``q (T, J)`` with per-step bounds ``V, A (J,)``.

    Returns ``q (T, J)`` and the ``limit_active``, ``velocity_clamped``, ``acceleration_clamped``
    masks ``(T, J)``.
    """
    T, nj = q.shape
    out = np.empty((T, nj))
    lim = np.zeros((T, nj), np.bool_)
    vel = np.zeros((T, nj), np.bool_)
    acc = np.zeros((T, nj), np.bool_)
    u_prev = np.zeros(nj)
    for t in range(T):
        for j in range(nj):
            x = min(max(q[t, j], lower[j]), upper[j])
            if t == 0:
                out[t, j] = x
            else:
                qp = out[t - 1, j]
                if t == 1:
                    u_prev[j] = min(max(x - qp, -V[j]), V[j])
                xp = min(max(q[t - 1, j], lower[j]), upper[j])
                out[t, j], u_prev[j], vel[t, j], acc[t, j] = _guard_joint(
                    x, xp, qp, u_prev[j], lower[j], upper[j], V[j], A[j], flag_tol
                )
            lim[t, j] = (out[t, j] <= lower[j] + 1e-6) or (out[t, j] >= upper[j] - 1e-6)
    return out, lim, vel, acc


# --- calibrated targets (h2h.retarget.targets.skeleton_targets) --------------------------------
@njit(cache=True, error_model="numpy")
def _unit(v, out):  # noqa: ANN001, ANN202
    """``out = v / |v|`` (NaN when ``|v| <= 1e-12`` or ``v`` is not finite), as ``convention._normalize``."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    d = n if n > 1e-12 else np.nan
    out[0], out[1], out[2] = v[0] / d, v[1] / d, v[2] / d


@njit(cache=True, error_model="numpy")
def _ortho_unit(v, axis, out):  # noqa: ANN001, ANN202
    """``out = unit(v - (v . axis) axis)``, as ``convention._ortho``."""
    d = v[0] * axis[0] + v[1] * axis[1] + v[2] * axis[2]
    w = np.empty(3)
    for a in range(3):
        w[a] = v[a] - d * axis[a]
    _unit(w, out)


@njit(cache=True)
def _cross3(a, b, out):  # noqa: ANN001, ANN202
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def _finite3(v):  # noqa: ANN001, ANN202
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@njit(cache=True)
def _finite33(R):  # noqa: ANN001, ANN202
    for a in range(3):
        for b in range(3):
            if not math.isfinite(R[a, b]):
                return False
    return True


@njit(cache=True)
def _matmul33(A, B, out):  # noqa: ANN001, ANN202
    for a in range(3):
        for b in range(3):
            out[a, b] = A[a, 0] * B[0, b] + A[a, 1] * B[1, b] + A[a, 2] * B[2, b]


@njit(cache=True)
def _matmul33_bt(A, B, out):  # noqa: ANN001, ANN202
    """``out = A B^T``."""
    for a in range(3):
        for b in range(3):
            out[a, b] = A[a, 0] * B[b, 0] + A[a, 1] * B[b, 1] + A[a, 2] * B[b, 2]


@njit(cache=True)
def _matmul33_at(A, B, out):  # noqa: ANN001, ANN202
    """``out = A^T B``."""
    for a in range(3):
        for b in range(3):
            out[a, b] = A[0, a] * B[0, b] + A[1, a] * B[1, b] + A[2, a] * B[2, b]


@njit(cache=True, error_model="numpy")
def skeleton_targets_kernel(  # noqa: C901 - numba kernel: one flat loop nest, calls would cost in the hot path
    P, valid, kp, hand0, finger_idx, palm_idx, R_kp, H_off, shoulder, arm_scale, hand_scale, R_off, wrist_pos
):  # noqa: ANN001, ANN201
    """:func:`h2h.retarget.targets.skeleton_targets` (same frames and formulas, frame by frame).

    Args:
        P: ``(T, K, 3)`` positions [m]; valid: ``(T, K)``.
        kp: keypoint indices of (l_hip, r_hip, l_sh, r_sh, nose, l_eye, r_eye, l_ear, r_ear,
            l_elbow, r_elbow, l_wrist, r_wrist).
        hand0: ``(2,)`` index of each side's ``hand_wrist`` (21 hand keypoints follow).
        finger_idx: ``(2, 5, P)`` hand keypoint indices of each finger's chain points, per side.
        palm_idx: ``(4,)`` hand keypoint indices of wrist, index, middle and pinky MCP.
        R_kp, H_off: robot torso keypoint frame and the head frame offset ``(3, 3)``.
        shoulder: ``(2, 3)``; arm_scale, hand_scale: ``(2,)``; R_off: ``(2, 3, 3)``;
        wrist_pos: ``(2, 3)`` robot hand wrist points.

    Returns:
        ``wrist, elbow (T, 2, 3)``, ``hand_R (T, 2, 3, 3)``, ``head_R, torso_R (T, 3, 3)``,
        ``arm_valid, palm_valid (T, 2)``, ``head_valid, torso_valid, hips (T,)``,
        ``tip (2, T, 5, 3)``, ``dirs (2, T, 5, P - 1, 3)``, ``finger_valid (2, T, 5)``,
        ``hand_palm_valid (2, T)``.
    """
    T = P.shape[0]
    nan = np.nan
    wrist = np.empty((T, 2, 3))
    elbow = np.empty((T, 2, 3))
    hand_R = np.empty((T, 2, 3, 3))
    head_R = np.empty((T, 3, 3))
    torso_R = np.empty((T, 3, 3))
    arm_valid = np.zeros((T, 2), np.bool_)
    palm_valid = np.zeros((T, 2), np.bool_)
    head_valid = np.zeros(T, np.bool_)
    torso_valid = np.zeros(T, np.bool_)
    hips_ok = np.zeros(T, np.bool_)
    tip = np.empty((2, T, 5, 3))
    NP = finger_idx.shape[2]
    dirs = np.empty((2, T, 5, NP - 1, 3))
    fvalid = np.zeros((2, T, 5), np.bool_)
    hpalm = np.zeros((2, T), np.bool_)
    zup = np.array([0.0, 0.0, 1.0])
    X = np.empty((13, 3))
    a, b, v, y, z, x = np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    mid = np.empty(3)
    Rr, Rt, Rh, RT, RTt, tmp, Rp, Mh = (
        np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)),
        np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)),
    )  # fmt: skip
    hk = np.empty((21, 3))
    rel = np.empty((21, 3))
    iw, ii, im, ip = palm_idx[0], palm_idx[1], palm_idx[2], palm_idx[3]
    for t in range(T):
        for i in range(13):
            for e in range(3):
                X[i, e] = P[t, kp[i], e] if valid[t, kp[i]] else nan
        lhip, rhip, lsh, rsh = X[0], X[1], X[2], X[3]
        # root: hips (chest when hidden), y = ortho(a - b, z_up), R = [y x z, y, z]
        hips = _finite3(lhip) and _finite3(rhip)
        hips_ok[t] = hips
        for e in range(3):
            a[e] = lhip[e] if hips else lsh[e]
            b[e] = rhip[e] if hips else rsh[e]
            v[e] = a[e] - b[e]
        _ortho_unit(v, zup, y)
        _cross3(y, zup, x)
        for e in range(3):
            Rr[e, 0], Rr[e, 1], Rr[e, 2] = x[e], y[e], zup[e]
        root_ok = _finite33(Rr) and _finite3(a) and _finite3(b)
        # torso: y = unit(l_sh - r_sh), z = ortho(spine | up, y), R = [y x z, y, z]
        for e in range(3):
            v[e] = lsh[e] - rsh[e]
            mid[e] = 0.5 * (lsh[e] + rsh[e])
        _unit(v, y)
        for e in range(3):
            v[e] = mid[e] - 0.5 * (lhip[e] + rhip[e])
        if not _finite3(v):
            v[:] = zup
        _ortho_unit(v, y, z)
        _cross3(y, z, x)
        for e in range(3):
            Rt[e, 0], Rt[e, 1], Rt[e, 2] = x[e], y[e], z[e]
        torso_ok = _finite33(Rt) and _finite3(mid)
        _matmul33_bt(Rt, R_kp, RT)  # world <- implied robot torso link
        for e in range(3):
            for f in range(3):
                RTt[e, f] = RT[f, e]
        _matmul33_at(Rr, RT, torso_R[t])
        tv = torso_ok and root_ok
        torso_valid[t] = tv
        if not tv:
            for e in range(3):
                for f in range(3):
                    torso_R[t, e, f] = 1.0 if e == f else 0.0
        # head: ears (eyes when hidden), y = unit(a - b), x = ortho(nose - mid, y), R = [x, y, x x y]
        ears = _finite3(X[7]) and _finite3(X[8])
        for e in range(3):
            a[e] = X[7, e] if ears else X[5, e]
            b[e] = X[8, e] if ears else X[6, e]
            v[e] = a[e] - b[e]
            mid[e] = 0.5 * (a[e] + b[e])
        _unit(v, y)
        for e in range(3):
            v[e] = X[4, e] - mid[e]
        _ortho_unit(v, y, x)
        _cross3(x, y, z)
        for e in range(3):
            Rh[e, 0], Rh[e, 1], Rh[e, 2] = x[e], y[e], z[e]
        hv = _finite33(Rh) and _finite3(mid) and torso_ok
        head_valid[t] = hv
        if hv:
            _matmul33(RTt, Rh, tmp)
            _matmul33_bt(tmp, H_off, head_R[t])
        else:
            for e in range(3):
                for f in range(3):
                    head_R[t, e, f] = 1.0 if e == f else 0.0
        for j in range(2):
            sh, el = X[2 + j], X[9 + j]
            h0 = hand0[j]
            for i in range(21):
                for e in range(3):
                    hk[i, e] = P[t, h0 + i, e] if valid[t, h0 + i] else nan
            wr = X[11 + j]
            for e in range(3):
                if not math.isfinite(wr[e]):
                    wr[e] = hk[iw, e]
            sa = arm_scale[j]
            for e in range(3):
                acc_e = 0.0
                acc_w = 0.0
                for f in range(3):
                    acc_e += RTt[e, f] * (el[f] - sh[f])
                    acc_w += RTt[e, f] * (wr[f] - sh[f])
                elbow[t, j, e] = shoulder[j, e] + sa * acc_e
                wrist[t, j, e] = shoulder[j, e] + sa * acc_w
            arm_valid[t, j] = _finite3(elbow[t, j]) and _finite3(wrist[t, j]) and torso_ok
            # palm: x = unit(middle_mcp - wrist), y = s ortho(index_mcp - pinky_mcp, x), z = x x y
            sgn = 1.0 if j == 0 else -1.0
            for e in range(3):
                v[e] = hk[im, e] - hk[iw, e]
            _unit(v, x)
            for e in range(3):
                v[e] = hk[ii, e] - hk[ip, e]
            _ortho_unit(v, x, y)
            for e in range(3):
                y[e] *= sgn
            _cross3(x, y, z)
            for e in range(3):
                Rp[e, 0], Rp[e, 1], Rp[e, 2] = x[e], y[e], z[e]
            pv = _finite33(Rp) and _finite3(hk[iw])
            hpalm[j, t] = pv
            palm_valid[t, j] = pv and torso_ok
            if pv and torso_ok:
                _matmul33(RTt, Rp, tmp)
                _matmul33_bt(tmp, R_off[j], hand_R[t, j])
            else:
                for e in range(3):
                    for f in range(3):
                        hand_R[t, j, e, f] = 1.0 if e == f else 0.0
            # hand targets: M = R_off R_palm^T, rel = M (x - x_wrist)
            _matmul33_bt(R_off[j], Rp, Mh)
            for i in range(21):
                for e in range(3):
                    rel[i, e] = (
                        Mh[e, 0] * (hk[i, 0] - hk[iw, 0])
                        + Mh[e, 1] * (hk[i, 1] - hk[iw, 1])
                        + Mh[e, 2] * (hk[i, 2] - hk[iw, 2])
                    )
            s = hand_scale[j]
            for f in range(5):
                ok = pv
                for k in range(NP):
                    if not _finite3(rel[finger_idx[j, f, k]]):
                        ok = False
                fvalid[j, t, f] = ok
                for e in range(3):
                    tip[j, t, f, e] = wrist_pos[j, e] + s * rel[finger_idx[j, f, NP - 1], e]
                for k in range(NP - 1):
                    for e in range(3):
                        v[e] = rel[finger_idx[j, f, k + 1], e] - rel[finger_idx[j, f, k], e]
                    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
                    for e in range(3):
                        dirs[j, t, f, k, e] = v[e] / n
    return (
        wrist, elbow, hand_R, head_R, torso_R, arm_valid, palm_valid, head_valid, torso_valid, hips_ok,
        tip, dirs, fvalid, hpalm,
    )  # fmt: skip


# --- diagnostics (h2h.retarget.retargeter.compute_diagnostics) ---------------------------------
@njit(cache=True)
def _rot_err_deg(R, R_t, M, w):  # noqa: ANN001, ANN202
    """``|Log(R^T R*)|`` [deg] of two ``(3, 3)`` rotations (``M (3, 3)``, ``w (3,)`` scratch)."""
    _matmul33_at(R, R_t, M)
    _so3_log(M, w)
    return math.degrees(math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]))


# fmt: off
@njit(cache=True)
def diagnostics_kernel(  # noqa: C901 - numba kernel: one flat loop nest, calls would cost in the hot path
    q, hand_index, body_index, hT0, hT1, hT2, hlink, hTp, hjv, hjm, hjo, bT0, bT1, bT2, blink, bTp,
    bjv, bjm, bjo, tip_t, tip_v, wrist_t, elbow_t, hand_R, head_R, torso_R, arm_valid, palm_valid,
    head_valid, torso_valid, tip_point, wrist_point, elbow_point, hand_point, hand_wrist,
):  # noqa: ANN001, ANN201
    # fmt: on
    """FK of ``q (T, J)`` against the targets: fingertip ``(T, 2, 5)`` [mm] in the torso frame and
    in the hand root frame, wrist and elbow ``(T, 2)`` [mm], palm ``(T, 2)`` and head, torso
    ``(T,)`` orientation errors [deg]; NaN where the target is missing. Hand chain ``5 j + f`` with
    variables ``hand_index[j, nv f : nv (f + 1)]`` (-1: padding); body chains [left arm, right arm,
    neck, waist] (point 0 of neck and waist is the orientation target). The torso-frame fingertip
    target is ``y_w + R_h* (y_tip - w_r)`` (the hand-frame target carried by the wrist target
    ``y_w`` and hand orientation target ``R_h*``; ``w_r`` = ``hand_wrist (2, 3)``, the robot wrist
    point in the hand root frame), so it sees arm errors."""
    T = q.shape[0]
    nan = np.nan
    tip = np.empty((T, 2, 5))
    tip_torso = np.empty((T, 2, 5))
    wrist = np.empty((T, 2))
    elbow = np.empty((T, 2))
    palm = np.empty((T, 2))
    head = np.empty(T)
    torso = np.empty(T)
    nh = hand_index.shape[1] // 5
    nb = body_index.shape[1]
    Fh = np.empty((hT0.shape[1] + 1, 4, 4))
    Ph = np.empty((hlink.shape[1], 4, 4))
    Fb = np.empty((bT0.shape[1] + 1, 4, 4))
    Pb = np.empty((blink.shape[1], 4, 4))
    qh = np.zeros(nh)
    qb = np.zeros(nb)
    arm_R = np.empty((2, 3, 3))
    arm_p = np.empty((2, 3))
    M3 = np.empty((3, 3))
    w3 = np.empty(3)
    for t in range(T):
        for c in range(4):
            for k in range(nb):
                qb[k] = q[t, body_index[c, k]] if body_index[c, k] >= 0 else 0.0
            _chain_fk(c, qb, bT0, bT1, bT2, bjv, bjm, bjo, Fb)
            # the positions and the one rotation read below (the values of _points, bit for bit)
            _point_positions(c, Fb, blink, bTp, Pb, hand_point if c < 2 else 0)
            if c < 2:
                for a in range(3):
                    arm_p[c, a] = Pb[hand_point, a, 3]
                    for e in range(3):
                        arm_R[c, a, e] = Pb[hand_point, a, e]
                if arm_valid[t, c]:
                    dw = 0.0
                    de = 0.0
                    for e in range(3):
                        dw += (Pb[wrist_point, e, 3] - wrist_t[t, c, e]) ** 2
                        de += (Pb[elbow_point, e, 3] - elbow_t[t, c, e]) ** 2
                    wrist[t, c] = math.sqrt(dw) * 1e3
                    elbow[t, c] = math.sqrt(de) * 1e3
                else:
                    wrist[t, c] = nan
                    elbow[t, c] = nan
                ok = palm_valid[t, c]
                palm[t, c] = _rot_err_deg(Pb[hand_point, :3, :3], hand_R[t, c], M3, w3) if ok else nan
            elif c == 2:
                head[t] = _rot_err_deg(Pb[0, :3, :3], head_R[t], M3, w3) if head_valid[t] else nan
            else:
                torso[t] = _rot_err_deg(Pb[0, :3, :3], torso_R[t], M3, w3) if torso_valid[t] else nan
        for j in range(2):
            in_torso = arm_valid[t, j] and palm_valid[t, j]
            for f in range(5):
                c = 5 * j + f
                if not tip_v[t, j, f]:
                    tip[t, j, f] = nan
                    tip_torso[t, j, f] = nan
                    continue
                for k in range(nh):
                    ik = hand_index[j, nh * f + k]
                    qh[k] = q[t, ik] if ik >= 0 else 0.0
                _chain_fk(c, qh, hT0, hT1, hT2, hjv, hjm, hjo, Fh)
                _point_positions(c, Fh, hlink, hTp, Ph, -1)  # the positions only (as _points)
                d = 0.0
                for e in range(3):
                    d += (Ph[tip_point, e, 3] - tip_t[t, j, f, e]) ** 2
                tip[t, j, f] = math.sqrt(d) * 1e3
                if not in_torso:
                    tip_torso[t, j, f] = nan
                    continue
                d = 0.0
                for a in range(3):
                    got = arm_p[j, a]
                    want = wrist_t[t, j, a]
                    for e in range(3):
                        got += arm_R[j, a, e] * Ph[tip_point, e, 3]
                        want += hand_R[t, j, a, e] * (tip_t[t, j, f, e] - hand_wrist[j, e])
                    d += (got - want) ** 2
                tip_torso[t, j, f] = math.sqrt(d) * 1e3
    return tip_torso, tip, wrist, elbow, palm, head, torso


# fmt: off
@njit(cache=True)
def stream_diagnostics_kernel(  # noqa: C901 - numba kernel: one flat loop nest
    q, q_smooth, hand_index, body_index, hT0, hT1, hT2, hlink, hTp, hjv, hjm, hjo, bT0, bT1, bT2, blink,
    bTp, bjv, bjm, bjo, tips, tip_valid, wrist_t, elbow_t, hand_R, head_R, torso_R, arm_valid, palm_valid,
    head_valid, torso_valid, tip_point, wrist_point, elbow_point, hand_point, hand_wrist, flags_ok,
    wrist_mm, tip_mm, palm_deg, guard_rad,
):  # noqa: ANN001, ANN201
    # fmt: on
    """The diagnostics of one streamed frame ``q (1, J)`` (:func:`diagnostics_kernel`, as float32
    like ``compute_diagnostics`` returns them), its guard correction ``|q - q_smooth|`` (float32),
    and ``clean``: True only where no error is within ``1e-6`` (relative) of its threshold or over
    it and ``flags_ok`` (every part has its keypoints, the skeleton frame is ok), i.e. where
    :func:`h2h.retarget.retargeter.frame_status` certainly finds nothing to mark, whatever the
    float32 rounding. ``tips, tip_valid``: per side (tuples) the hand targets."""
    nh = tips[0].shape[1]
    tip_t = np.empty((1, 2, nh, 3))
    tip_v = np.empty((1, 2, nh), np.bool_)
    for j in range(2):
        for f in range(nh):
            tip_v[0, j, f] = tip_valid[j][0, f]
            for a in range(3):
                tip_t[0, j, f, a] = tips[j][0, f, a]
    tip, tip_hand, wrist, elbow, palm, head, torso = diagnostics_kernel(
        q, hand_index, body_index, hT0, hT1, hT2, hlink, hTp, hjv, hjm, hjo, bT0, bT1, bT2, blink, bTp,
        bjv, bjm, bjo, tip_t, tip_v, wrist_t, elbow_t, hand_R, head_R, torso_R, arm_valid, palm_valid,
        head_valid, torso_valid, tip_point, wrist_point, elbow_point, hand_point, hand_wrist,
    )  # fmt: skip
    k = 1.0 - 1e-6
    clean = flags_ok
    for j in range(2):  # NaN (no target) is never over a threshold
        clean = clean and not (wrist[0, j] > k * wrist_mm) and not (palm[0, j] > k * palm_deg)
        for f in range(nh):
            clean = clean and not (tip[0, j, f] > k * tip_mm)
    J = q.shape[1]
    corr = np.empty((1, J), np.float32)
    for i in range(J):
        d = abs(q[0, i] - q_smooth[i])
        corr[0, i] = d
        clean = clean and not (d > k * guard_rad)
    return (
        tip.astype(np.float32), tip_hand.astype(np.float32), wrist.astype(np.float32),
        palm.astype(np.float32), elbow.astype(np.float32), head.astype(np.float32),
        torso.astype(np.float32), corr, clean,
    )  # fmt: skip
