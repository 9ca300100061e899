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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from h2h.retarget.chain import ChainStack
from h2h.retarget.lm import orientation_residual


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
        B, n = q.shape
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
