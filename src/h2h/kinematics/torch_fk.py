"""Differentiable forward kinematics in torch: site poses for any leading batch shape.

Same tree and aligned frames as :mod:`h2h.kinematics.numpy_fk` (see
:mod:`h2h.kinematics.model`). Two things make forward+backward fast:

1. **Depth levels, joint-major storage.** Joints at the same depth of the tree are processed
   together as one batched GEMM, so the Python loop runs once per level (14 for PrimeU), not
   once per joint or link, and only the joints that the requested sites depend on are
   evaluated. Poses are ``3x4`` ``[R | p]``, never ``4x4``.
2. **Analytic backward.** Instead of back-propagating through every matmul, the vector-Jacobian
   product uses the geometric Jacobian in closed form. For a revolute joint ``j`` with world
   axis ``z_j`` and origin ``o_j``, and site ``s`` with pose ``(p_s, R_s)`` and incoming
   gradients ``(g_s, G_s)``::

       dL/dq_j = z_j . sum_{s below j} [ a_s + p_s x g_s  -  o_j x g_s ]
       a_s     = (M23 - M32, M31 - M13, M12 - M21),   M = R_s G_s^T
               = sum_k R_s[:, k] x G_s[:, k]

   (from ``dp_s/dq_j = z_j x (p_s - o_j)`` and ``dR_s/dq_j = [z_j]x R_s``); for a prismatic
   joint ``dL/dq_j = z_j . sum_s g_s``. The sums over sites are one ``(K, S) @ (S, B*3)``
   GEMM with the 0/1 descendant mask. Double backward is not supported
   (``once_differentiable``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from h2h.errors import KinematicsError
from h2h.kinematics.model import KinematicModel, level_plan


class _SiteFK(torch.autograd.Function):
    """``q_sub (B, K) -> pos (B, S, 3), rot (B, S, 3, 3)`` with the analytic backward.

    ``q_sub`` holds the evaluated joints in level-major order, so a level's joints are a
    contiguous slice. Poses are stored joint-major, ``T = [R_B | p_B]`` ``(1 + K, B, 3, 4)``,
    so that one level is a single batched GEMM over its ``k`` joints with ``B*3`` rows each::

        X = T_parent @ C_j                       # the unmoved aligned frame, 3x4
        T = [c X_x + s X_y,  c X_y - s X_x,  X_z,  X_p (+ q X_z if prismatic)]

    computed as one ``(k, B*3, 4) @ (k, 4, 6)`` GEMM giving ``X_z, X_p, X_x, X_y, X_y, -X_x``.
    """

    @staticmethod
    def forward(ctx, q: torch.Tensor, fk: TorchFK) -> tuple[torch.Tensor, torch.Tensor]:
        B, K = q.shape
        pris = fk._prismatic
        cos_q = torch.where(pris, 1.0, torch.cos(q)).T.reshape(K, B, 1, 1)  # (K, B, 1, 1)
        sin_q = torch.where(pris, 0.0, torch.sin(q)).T.reshape(K, B, 1, 1)
        T_all = q.new_empty((1 + K, B, 3, 4))  # slot 0: the root (world) frame
        T_all[0] = torch.eye(3, 4, dtype=q.dtype, device=q.device)
        for lv, (start, stop, kind, p0, p1) in enumerate(fk._levels):
            k = stop - start
            Ms = fk._Mstack[start:stop]  # (k, 4, 6)
            if kind == "root":
                Y = Ms[:, None, :3, :]  # (k, 1, 3, 6): the parent is the identity
            else:
                if kind == "gather":
                    Tp = T_all[getattr(fk, f"_lv_par{lv}")]  # (k, B, 3, 4)
                elif kind == "broadcast":
                    Tp = T_all[p0:p1].expand(k, B, 3, 4)
                else:
                    Tp = T_all[p0:p1]
                Y = torch.bmm(Tp.reshape(k, B * 3, 4), Ms).view(k, B, 3, 6)  # (k, B, 3, 6)
            T = T_all[1 + start : 1 + stop]  # (k, B, 3, 4) written in place
            c, s = cos_q[start:stop], sin_q[start:stop]
            T[..., 2:] = Y[..., 0:2]  # z axis and origin do not depend on q_j
            T[..., :2] = torch.addcmul(Y[..., 2:4] * c, s, Y[..., 4:6])  # Rz(q) mixes x, y
            if fk._level_has_prismatic[lv]:
                d = torch.where(pris[start:stop], q[:, start:stop], 0.0).T.reshape(k, B, 1)
                T[..., 3].addcmul_(d, T[..., 2])  # prismatic: p += q z
        S = fk._site_anchor.shape[0]
        Ta = T_all[fk._site_anchor]  # (S, B, 3, 4)
        Ts = torch.bmm(Ta.reshape(S, B * 3, 4), fk._F).view(S, B, 3, 4)
        pos = Ts[..., 3].permute(1, 0, 2).contiguous()  # (B, S, 3)
        rot = Ts[..., :3].permute(1, 0, 2, 3).contiguous()  # (B, S, 3, 3)
        ctx.save_for_backward(T_all, pos, rot)
        ctx.fk = fk
        return pos, rot

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_pos: torch.Tensor | None, g_rot: torch.Tensor | None) -> tuple[torch.Tensor, None]:
        T_all, pos, rot = ctx.saved_tensors
        fk = ctx.fk
        K1, B = T_all.shape[:2]
        S = pos.shape[1]
        z = T_all[1:, :, :, 2]  # (K, B, 3) world joint axes
        o = T_all[1:, :, :, 3]  # (K, B, 3) world joint origins
        if g_pos is None:
            g_pos = torch.zeros_like(pos)
        w = torch.linalg.cross(pos, g_pos, dim=-1)  # (B, S, 3)
        if g_rot is not None:  # a_s = vee-part of R_s G_s^T = sum_k (column k of R_s) x (column k of G_s)
            w = w + torch.linalg.cross(rot, g_rot, dim=-2).sum(-1)
        D = fk._desc  # (K, S) 1 where joint k is above site s
        W = torch.mm(D, w.permute(1, 0, 2).reshape(S, B * 3)).view(K1 - 1, B, 3)  # (K, B, 3)
        Gs = torch.mm(D, g_pos.permute(1, 0, 2).reshape(S, B * 3)).view(K1 - 1, B, 3)
        rev = torch.where(fk._prismatic[:, None, None], Gs, W - torch.linalg.cross(o, Gs, dim=-1))
        return (z * rev).sum(-1).T, None


class TorchFK(torch.nn.Module):
    """Differentiable site FK, batched over any leading shape, float32/float64, any device.

    Args:
        model: the kinematic model.
        joint_order: names of the columns of ``q`` (all movable joints); ``None``:
            ``model.joint_names``.
        sites: site or link names to output; ``None``: the model's sites, or every link when it
            has none.
        dtype: ``torch.float32`` or ``torch.float64``; ``q`` must have this dtype.
        device: where the constant buffers live (``.to(device)`` moves them later).
        check_finite: reject non-finite ``q`` (one device sync per call).

    Call: ``pos, rot = tfk(q)`` with ``q (..., J)`` -> ``pos (..., S, 3)`` [m],
    ``rot (..., S, 3, 3)`` (``R_world_site``).
    """

    def __init__(
        self,
        model: KinematicModel,
        joint_order: Sequence[str] | None = None,
        sites: Sequence[str] | None = None,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
        check_finite: bool = True,
    ):
        super().__init__()
        if dtype not in (torch.float32, torch.float64):
            raise KinematicsError(f"TorchFK dtype must be torch.float32 or torch.float64, got {dtype}")
        self.model = model
        self.joint_order: tuple[str, ...] = (
            tuple(joint_order) if joint_order is not None else model.joint_names
        )
        tree, _ = model.compile()
        # q_tree = q[..., perm] * multiplier + offset (mimic joints follow their actuated joint;
        # autograd sums the mimic columns into the actuated one: the chain rule)
        perm = model.resolve_joint_order(joint_order)[tree.actuated]
        if sites is None:
            sites = model.site_names or model.link_names
        self.site_names: tuple[str, ...] = tuple(sites)
        self.check_finite = check_finite
        refs = [model.frame(n) for n in self.site_names]
        need = np.zeros(len(tree.joint_names), dtype=bool)
        for r in refs:
            if r.anchor >= 0:
                need |= tree.ancestors[r.anchor]
        plan = level_plan(tree, need)
        sub, K = plan.order, plan.order.size  # evaluated joints (tree indices), level-major
        self._levels = plan.levels  # (start, stop, kind, p0, p1) over slots of T_all (0 = root)
        self._level_has_prismatic = [bool(tree.prismatic[sub[a:b]].any()) for a, b, *_ in plan.levels]
        for lv, (level, par) in enumerate(zip(plan.levels, plan.parent_slots, strict=True)):
            if level[2] == "gather":
                self.register_buffer(f"_lv_par{lv}", torch.as_tensor(par, device=device), persistent=False)
        fdt = dict(dtype=dtype, device=device)
        # Per joint, the 6 columns of C_j = [[R_C, t_C], [0, 1]] the update needs:
        # [C e2, C e3 | C e0, C e1 | C e1, -C e0]  ->  T = [c Y2 + s Y4, c Y3 + s Y5, Y0, Y1]
        Ms = np.zeros((K, 4, 6))
        for k, j in enumerate(sub):
            C = np.eye(4)
            C[:3, :3], C[:3, 3] = tree.R_parent_joint[j], tree.t_parent_joint[j]
            Ms[k] = np.stack([C[:, 2], C[:, 3], C[:, 0], C[:, 1], C[:, 1], -C[:, 0]], axis=1)
        self.register_buffer("_Mstack", torch.as_tensor(Ms, **fdt), persistent=False)
        self.register_buffer("_perm_sub", torch.as_tensor(perm[sub], device=device), persistent=False)
        self._mimic = bool(np.any(tree.multiplier[sub] != 1.0) or np.any(tree.offset[sub] != 0.0))
        self.register_buffer("_mult_sub", torch.as_tensor(tree.multiplier[sub], **fdt), persistent=False)
        self.register_buffer("_off_sub", torch.as_tensor(tree.offset[sub], **fdt), persistent=False)
        self.register_buffer(
            "_prismatic", torch.as_tensor(tree.prismatic[sub], device=device), persistent=False
        )
        anchor = np.array([plan.slot[r.anchor] if r.anchor >= 0 else 0 for r in refs], dtype=np.int64)
        self.register_buffer("_site_anchor", torch.as_tensor(anchor, device=device), persistent=False)
        F = np.zeros((len(refs), 4, 4))
        for s, r in enumerate(refs):
            F[s, :3, :3], F[s, :3, 3], F[s, 3, 3] = r.R_anchor_frame, r.t_anchor_frame, 1.0
        self.register_buffer("_F", torch.as_tensor(F, **fdt), persistent=False)
        desc = np.zeros((K, len(refs)))
        for s, r in enumerate(refs):
            if r.anchor >= 0:
                desc[:, s] = tree.ancestors[r.anchor][sub]
        self.register_buffer("_desc", torch.as_tensor(desc, **fdt), persistent=False)

    @property
    def dof(self) -> int:
        return self.model.dof

    @property
    def dtype(self) -> torch.dtype:
        return self._Mstack.dtype

    @property
    def device(self) -> torch.device:
        return self._Mstack.device

    def forward(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Site poses.

        Args:
            q: ``(..., J)`` joint positions in :attr:`joint_order` [rad] or [m].

        Returns:
            ``pos (..., S, 3)`` [m] and ``rot (..., S, 3, 3)``, differentiable w.r.t. ``q``.

        Raises:
            KinematicsError: wrong shape, dtype or device, or non-finite entries.
        """
        if not isinstance(q, torch.Tensor):
            raise KinematicsError(f"TorchFK expects a torch.Tensor, got {type(q).__name__}")
        if q.ndim == 0 or q.shape[-1] != self.dof:
            raise KinematicsError(
                f"q must have shape (..., {self.dof}) (one column per joint), got {tuple(q.shape)}"
            )
        if q.dtype != self.dtype:
            raise KinematicsError(
                f"q has dtype {q.dtype} but this TorchFK computes in {self.dtype}; convert q "
                f"(q.to({self.dtype})) or build TorchFK(dtype={q.dtype})"
            )
        if q.device != self.device:
            raise KinematicsError(f"q is on {q.device} but TorchFK is on {self.device}; use tfk.to(q.device)")
        if self.check_finite and not bool(torch.isfinite(q).all()):
            raise KinematicsError("q contains NaN/inf; drop or repair those configurations before FK")
        lead = q.shape[:-1]
        S = len(self.site_names)
        q_sub = q.reshape(-1, self.dof)[:, self._perm_sub]  # (B, K) tree order, needed joints only
        if self._mimic:
            q_sub = torch.addcmul(self._off_sub, q_sub, self._mult_sub)
        pos, rot = _SiteFK.apply(q_sub, self)
        return pos.reshape(lead + (S, 3)), rot.reshape(lead + (S, 3, 3))

    def extra_repr(self) -> str:
        return f"model={self.model.name!r}, dof={self.dof}, sites={len(self.site_names)}, dtype={self.dtype}"
