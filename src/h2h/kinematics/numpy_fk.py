"""Batched forward kinematics and geometric site Jacobians in numpy.

Work per tree level (all movable joints at one depth together; see
:mod:`h2h.kinematics.model` for the aligned frames ``A``/``B`` and :func:`level_plan`),
vectorized over the batch, on ``[R | p]`` ``3x4`` poses stored ``(3, n, 4)`` per joint::

    X   = [R_B | p_B][parent] @ [[R_C, t_C], [0, 1]]   # one stacked GEMM: rotation + translation
    R_B = [c X_x + s X_y,  c X_y - s X_x,  X_z]        # revolute: Rz(q) mixes two columns,
                                                       #   one complex product exp(-iq) (X_x + i X_y)
    p_B = X_p + q X_z                                  # prismatic instead (R_B = X_R)

with ``c, s = cos q_j, sin q_j``. The batch is processed in chunks (default 1024) so the
working set stays in cache, and only joints that some requested frame depends on are evaluated.

Geometric Jacobian of a site ``s`` (world frame, rows ``[v; w]``), column of joint ``j``::

    revolute:   [z_j x (p_s - o_j);  z_j]     prismatic: [z_j;  0]

with ``z_j`` the world joint axis (the aligned frame's z) and ``o_j`` its origin; zero when ``j``
is not an ancestor of the site. Mimic joints (``q_k = m_k q_a + o_k``) add ``m_k`` times their
column to the column of their actuated joint ``a`` (chain rule).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from h2h.errors import KinematicsError
from h2h.kinematics.model import FrameRef, KinematicModel, LevelPlan, level_plan


class SitePoses(NamedTuple):
    """Site poses in the world (base) frame.

    Attributes:
        pos: ``(..., S, 3)`` positions [m].
        rot: ``(..., S, 3, 3)`` rotations ``R_world_site``.
    """

    pos: np.ndarray
    rot: np.ndarray


class _Plan(NamedTuple):
    plan: LevelPlan
    M: np.ndarray  # (K, 4, 4) [[R_C, t_C], [0, 1]] in level order
    M4: np.ndarray  # (K, 1, 4, 4) the same, ready to broadcast over the 3 pose rows
    prismatic: np.ndarray  # (K,)
    level_has_prismatic: list[bool]


def check_q(q: np.ndarray, dof: int) -> np.ndarray:
    """Validate a configuration batch: float array ``(..., dof)``, finite.

    Raises:
        KinematicsError: wrong last dimension, or NaN/inf entries (reports how many rows).
    """
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != dof:
        raise KinematicsError(f"q must have shape (..., {dof}) (one column per joint), got {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = ~np.all(np.isfinite(q.reshape(-1, dof)), axis=-1)
        raise KinematicsError(
            f"q contains NaN/inf in {int(bad.sum())} of {bad.size} configurations "
            f"(first bad row {int(np.argmax(bad))}); drop or repair them before FK"
        )
    return q


class NumpyFK:
    """Batched numpy FK bound to a model, a joint order and a set of sites.

    Args:
        model: the kinematic model.
        joint_order: names of the columns of ``q`` (all movable joints, any order);
            ``None``: ``model.joint_names``.
        sites: site or link names to report; ``None``: all of the model's sites, or every
            link when the model has none.
        chunk: configurations evaluated together (keeps the working set in cache). Not
            thread-safe: use one ``NumpyFK`` per thread.

    Attributes:
        joint_order: ``(J,)`` column names of ``q``.
        site_names: ``(S,)`` reported frames, in output order.
        link_names: ``(L,)`` links in :meth:`link_poses` order (the model's tree order).
    """

    def __init__(
        self,
        model: KinematicModel,
        joint_order: Sequence[str] | None = None,
        sites: Sequence[str] | None = None,
        chunk: int = 1024,
    ):
        self.model = model
        self.tree, _ = model.compile()
        # q_tree = q[..., perm] * multiplier + offset (mimic joints follow their actuated joint)
        self._perm = model.resolve_joint_order(joint_order)[self.tree.actuated]
        self._mimic = self.tree.has_mimic
        self.joint_order: tuple[str, ...] = (
            tuple(joint_order) if joint_order is not None else model.joint_names
        )
        if sites is None:
            sites = model.site_names or model.link_names
        self.site_names: tuple[str, ...] = tuple(sites)
        self.link_names: tuple[str, ...] = model.link_names
        self._site_refs = [model.frame(n) for n in self.site_names]
        self._link_refs = [model.frame(n) for n in self.link_names]
        # column of each tree joint in the user's order: q_tree[k] = q[perm[k]], so the
        # Jacobian column of tree joint k is perm[k]
        self._col_of_tree = np.asarray(self._perm, dtype=np.int64)
        self.chunk = chunk
        self._ws: dict[int, tuple[np.ndarray, ...]] = {}
        self._plans: dict[bytes, _Plan] = {}
        self._frame_ws: dict[tuple, np.ndarray] = {}
        K = len(self.tree.joint_names)
        M = np.zeros((K, 4, 4))  # [[R_C, t_C], [0, 1]] per tree joint, tree order
        M[:, :3, :3], M[:, :3, 3], M[:, 3, 3] = self.tree.R_parent_joint, self.tree.t_parent_joint, 1.0
        self._M_parent_joint = M

    @property
    def dof(self) -> int:
        """Columns of ``q`` (actuated joints)."""
        return self.model.dof

    @property
    def tree_dof(self) -> int:
        """Movable joints of the tree, mimic joints included."""
        return len(self.tree.joint_names)

    # --- core --------------------------------------------------------------------------------
    def _needed(self, refs: Sequence[FrameRef]) -> np.ndarray:
        need = np.zeros(self.tree_dof, dtype=bool)
        for r in refs:
            if r.anchor >= 0:
                need |= self.tree.ancestors[r.anchor]
        return need

    def _plan(self, need: np.ndarray) -> _Plan:
        """The level plan for a set of needed joints, with its constants in level order (cached)."""
        key = need.tobytes()
        if key not in self._plans:
            plan = level_plan(self.tree, need)
            pris = self.tree.prismatic[plan.order]
            M = self._M_parent_joint[plan.order]
            self._plans[key] = _Plan(
                plan,
                M,
                np.ascontiguousarray(M[:, None]),
                pris,
                [bool(pris[a:b].any()) for a, b, *_ in plan.levels],
            )
        return self._plans[key]

    def _workspace(self, n: int) -> np.ndarray:
        """Reused pose buffer per chunk size (fresh large allocations page-fault and thrash the cache)."""
        if n not in self._ws:
            if len(self._ws) >= 2:
                self._ws.clear()
            T_all = np.empty((1 + self.tree_dof, 3, n, 4))
            T_all[0] = np.eye(3, 4)[:, None, :]  # slot 0: the root (world) frame
            self._ws[n] = T_all
        return self._ws[n]

    def _joint_frames(self, q_tree: np.ndarray, need: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World poses ``[R_B | p_B]`` of the moved aligned frames.

        Joints are evaluated level by level (all joints at one tree depth together). Per level,
        one stacked GEMM gives rotation and translation of the unmoved frames,
        ``X = [R_p | p_p] @ [[R_C, t_C], [0, 1]]``, then ``Rz(q)`` acts on the rotation's x/y
        columns as one complex product: with ``Z = X_x + i X_y``, ``Z <- exp(-i q) Z`` is
        ``(c X_x + s X_y) + i (c X_y - s X_x)``.

        Args:
            q_tree: ``(n, J)`` in tree order.
            need: ``(J,)`` which joints to evaluate (closed under ancestors).

        Returns:
            ``T_all (1 + J, 3, n, 4)``: ``T_all[slot[j], i, m]`` is row ``i`` of ``[R | p]`` of
            joint ``j`` for configuration ``m`` (a view of a reused workspace, valid until the
            next call); and ``slot (J,)``. Slot 0 is the root (identity).
        """
        n = q_tree.shape[0]
        pl = self._plan(need)
        T_all = self._workspace(n)
        Z_all = T_all[..., :2].view(np.complex128)  # (1 + J, 3, n, 1): x + i y columns
        q_l = np.ascontiguousarray(q_tree[:, pl.plan.order].T)  # (K, n) level order
        # exp(-i q) = (1 - i t) / (1 + i t) with t = tan(q / 2): one tan is ~8x cheaper here than
        # cos + sin, and exact to a few ulp for every finite q; 1 for prismatic joints
        t = np.where(pl.prismatic[:, None], 0.0, np.tan(0.5 * q_l))  # (K, n)
        u = 1.0 / (1.0 + t * t)
        rot_l = np.empty(q_l.shape, dtype=np.complex128)
        rot_l.real = (1.0 - t * t) * u  # cos q
        rot_l.imag = -2.0 * t * u  # -sin q
        levels = zip(pl.plan.levels, pl.plan.parent_slots, strict=True)
        for lv, ((start, stop, kind, p0, p1), par) in enumerate(levels):
            T = T_all[1 + start : 1 + stop]  # (k, 3, n, 4)
            if kind == "root":
                T[...] = pl.M[start:stop, :3, None, :]
            else:
                Tp = T_all[par] if kind == "gather" else T_all[p0:p1]  # (k or 1, 3, n, 4)
                np.matmul(Tp, pl.M4[start:stop], out=T)  # (., 3, n, 4) @ (k, 1, 4, 4)
            Z_all[1 + start : 1 + stop] *= rot_l[start:stop, None, :, None]
            if pl.level_has_prismatic[lv]:
                d = np.where(pl.prismatic[start:stop, None], q_l[start:stop], 0.0)[:, None]  # (k, 1, n)
                T[..., 3] += d * T[..., 2]  # p += q z
        return T_all, pl.plan.slot

    def _frame_poses(
        self, refs: Sequence[FrameRef], T_all: np.ndarray, slot: np.ndarray, n: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``pos (n, S, 3)``, ``rot (n, S, 3, 3)`` of the frames ``refs`` (views of a reused buffer)."""
        key = ("frames", n, len(refs))
        if key not in self._frame_ws:
            if len(self._frame_ws) >= 2:
                self._frame_ws.clear()
            self._frame_ws[key] = np.empty((len(refs), 3, n, 4))
        T = self._frame_ws[key]
        for k, r in enumerate(refs):
            F = np.eye(4)
            F[:3, :3], F[:3, 3] = r.R_anchor_frame, r.t_anchor_frame
            np.matmul(T_all[slot[r.anchor] if r.anchor >= 0 else 0], F, out=T[k])
        return T[..., 3].transpose(2, 0, 1), T[..., :3].transpose(2, 0, 1, 3)

    def _chunks(self, q: np.ndarray) -> tuple[np.ndarray, tuple[int, ...], list[slice]]:
        q_tree, lead = self._prepare(q)
        N = q_tree.shape[0]
        return q_tree, lead, [slice(i, min(i + self.chunk, N)) for i in range(0, N, self.chunk)]

    def _prepare(self, q: np.ndarray) -> tuple[np.ndarray, tuple[int, ...]]:
        q = check_q(q, self.dof)
        lead = q.shape[:-1]
        q_tree = q.reshape(-1, self.dof)[:, self._perm]  # (N, J_tree) tree order
        if self._mimic:
            q_tree = q_tree * self.tree.multiplier + self.tree.offset
        return q_tree, lead

    # --- public ------------------------------------------------------------------------------
    def site_poses(self, q: np.ndarray) -> SitePoses:
        """World poses of the sites.

        Args:
            q: ``(..., J)`` joint positions in :attr:`joint_order` [rad] or [m].

        Returns:
            ``SitePoses(pos (..., S, 3), rot (..., S, 3, 3))``.

        Raises:
            KinematicsError: wrong shape or non-finite ``q``.
        """
        q_tree, lead, chunks = self._chunks(q)
        S = len(self._site_refs)
        pos = np.empty((q_tree.shape[0], S, 3))
        rot = np.empty((q_tree.shape[0], S, 3, 3))
        need = self._needed(self._site_refs)
        for sl in chunks:
            T_all, slot = self._joint_frames(q_tree[sl], need)
            pos[sl], rot[sl] = self._frame_poses(self._site_refs, T_all, slot, sl.stop - sl.start)
        return SitePoses(pos.reshape(lead + (S, 3)), rot.reshape(lead + (S, 3, 3)))

    def link_poses(self, q: np.ndarray) -> np.ndarray:
        """World poses of all links as homogeneous transforms ``T_world_link``.

        Args:
            q: ``(..., J)`` joint positions in :attr:`joint_order`.

        Returns:
            ``(..., L, 4, 4)`` in :attr:`link_names` order.
        """
        q_tree, lead, chunks = self._chunks(q)
        L = len(self._link_refs)
        T = np.zeros((q_tree.shape[0], L, 4, 4))
        T[..., 3, 3] = 1.0
        need = np.ones(self.tree_dof, dtype=bool)
        for sl in chunks:
            T_all, slot = self._joint_frames(q_tree[sl], need)
            T[sl, :, :3, 3], T[sl, :, :3, :3] = self._frame_poses(
                self._link_refs, T_all, slot, sl.stop - sl.start
            )
        return T.reshape(lead + (L, 4, 4))

    def site_jacobians(self, q: np.ndarray, sites: Sequence[str] | None = None) -> np.ndarray:
        """Geometric Jacobians of site frames in the world frame.

        ``J @ dq = [v; w]``: ``v`` the site origin's linear velocity [m/s], ``w`` the angular
        velocity [rad/s], both in world coordinates, for joint velocities ``dq`` in
        :attr:`joint_order`.

        Args:
            q: ``(..., J)`` joint positions in :attr:`joint_order`.
            sites: site/link names (``None``: :attr:`site_names`).

        Returns:
            ``(..., S, 6, J)``: rows ``[linear (3); angular (3)]``, columns in :attr:`joint_order`.
        """
        refs = self._site_refs if sites is None else [self.model.frame(n) for n in sites]
        q_tree, lead, chunks = self._chunks(q)
        J, S = self.dof, len(refs)
        need = self._needed(refs)
        idx = np.flatnonzero(need)
        mask = np.zeros((S, idx.size))
        for k, r in enumerate(refs):
            if r.anchor >= 0:
                mask[k] = self.tree.ancestors[r.anchor][idx]
        pris = self.tree.prismatic[idx]
        cols = self._col_of_tree[idx]
        Jac = np.zeros((q_tree.shape[0], S, 6, J))
        if self._mimic:  # tree columns -> actuated columns: A[k, col(k)] = multiplier(k)
            A = np.zeros((idx.size, J))
            np.add.at(A, (np.arange(idx.size), cols), self.tree.multiplier[idx])
        for sl in chunks:
            n = sl.stop - sl.start
            T_all, slot = self._joint_frames(q_tree[sl], need)
            pos, _ = self._frame_poses(refs, T_all, slot, n)
            z = T_all[slot[idx], :, :, 2].transpose(2, 0, 1)  # (n, K, 3) world joint axes
            o = T_all[slot[idx], :, :, 3].transpose(2, 0, 1)  # (n, K, 3) world joint origins
            lin = np.cross(z[:, None], pos[:, :, None] - o[:, None])  # (n, S, K, 3)
            lin[:, :, pris] = z[:, None, pris]
            ang = np.broadcast_to(z[:, None], (n, S, idx.size, 3)) * (~pris)[:, None]  # (n, S, K, 3)
            if self._mimic:
                Jac[sl, :, :3] = np.swapaxes(lin * mask[None, :, :, None], -1, -2) @ A  # (n, S, 3, J)
                Jac[sl, :, 3:] = np.swapaxes(ang * mask[None, :, :, None], -1, -2) @ A
                continue
            Jac[sl, :, :3, cols] = np.moveaxis(lin * mask[None, :, :, None], -1, -2)
            Jac[sl, :, 3:, cols] = np.moveaxis(ang * mask[None, :, :, None], -1, -2)
        return Jac.reshape(lead + (S, 6, J))
