"""Fast batched forward kinematics of short serial chains (fingers, arms, neck, waist).

The full-tree FK of :mod:`h2h.kinematics` evaluates all 60 joints; each IK stage only needs one
short chain (a 4-joint finger, a 7-joint arm, a 3-joint neck), many times, for many frames or
many fingers at once. A :class:`ChainStack` stacks ``B`` chains with the same joint count ``n``
and the same point layout, and evaluates all of them in a handful of numpy calls.

Maths (frames ``F`` are 4x4 ``base <- link``):

    F_0 = I,    F_{i+1} = F_i  T_i  Rot(a_i, q_i),        i = 0..n-1

where ``T_i`` is the fixed URDF origin of joint ``i`` and ``a_i`` its unit axis in the joint
frame. A point ``m`` rigidly attached to link ``k_m`` has pose ``P_m = F_{k_m} S_m``. Its
geometric Jacobian column for joint ``i < k_m`` is

    J_lin[:, i] = z_i x (p_m - o_i),   J_ang[:, i] = z_i,

with ``z_i = R(F_{i+1}) a_i`` the joint axis and ``o_i = p(F_{i+1})`` the joint origin in the
chain base frame; columns ``i >= k_m`` are zero.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.errors import RetargetError, UnknownNameError, URDFError
from h2h.kinematics import lie
from h2h.kinematics.model import KinematicModel
from h2h.retarget import fast


@dataclass(frozen=True)
class URDFJoint:
    """One URDF joint: name, type, parent/child link, origin ``T_parent_joint`` (4x4), axis, limits."""

    name: str
    type: str
    parent: str
    child: str
    T_parent_joint: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float


def joints_from_model(kin) -> dict[str, URDFJoint]:  # noqa: ANN001 - h2h.kinematics.KinematicModel
    """The joints of a :class:`h2h.kinematics.KinematicModel`, keyed by child link name.

    The robot is parsed once, by KIN (``emb.model``); this only re-expresses its joints as
    ``T_parent_joint`` 4x4 origins. Every site of the model becomes a fixed pseudo-joint from
    its link to a child "link" named as the site, so chain points can name links and sites alike.
    """

    joints: dict[str, URDFJoint] = {}
    for j in kin.urdf.joints:
        T = np.eye(4)
        T[:3, :3] = lie.rpy_to_matrix(np.asarray(j.origin_rpy, float))
        T[:3, 3] = j.origin_xyz
        a = np.asarray(j.axis, float)
        joints[j.child] = URDFJoint(
            name=j.name,
            type=j.type,
            parent=j.parent,
            child=j.child,
            T_parent_joint=T,
            axis=a / max(np.linalg.norm(a), 1e-12),
            lower=float(j.lower),
            upper=float(j.upper),
            velocity=float(j.velocity),
        )
    for name, site in kin.sites.items():
        T = np.eye(4)
        T[:3, :3] = lie.quat_to_matrix(np.asarray(site.quat_wxyz, float))
        T[:3, 3] = site.pos
        joints[name] = URDFJoint(name, "fixed", site.link, name, T, np.array([1.0, 0, 0]), 0.0, 0.0, 0.0)
    return joints


def read_urdf_joints(path: str | os.PathLike) -> dict[str, URDFJoint]:
    """:func:`joints_from_model` of ``KinematicModel.from_urdf(path)`` (a bare URDF, no sites).

    Raises:
        URDFError: the file cannot be parsed (raised by :mod:`h2h.kinematics.urdf`).
    """

    return joints_from_model(KinematicModel.from_urdf(Path(path)))


@dataclass(frozen=True)
class Chain:
    """A serial chain from ``base_link`` with ``n`` movable joints and named attached points.

    Attributes:
        base_link: link whose frame is the chain's base frame.
        joint_names: the ``n`` movable joints, base to tip.
        T_fixed: ``(n, 4, 4)`` fixed transform from frame ``F_i`` to joint ``i``'s frame.
        axis: ``(n, 3)`` unit joint axes in their joint frames.
        lower, upper: ``(n,)`` position limits [rad].
        point_names: names of attached points (links or sites).
        point_link: ``(M,)`` int, number of joints upstream of each point (``k_m``).
        T_point: ``(M, 4, 4)`` pose of each point in frame ``F_{k_m}``.
    """

    base_link: str
    joint_names: tuple[str, ...]
    T_fixed: np.ndarray
    axis: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    point_names: tuple[str, ...]
    point_link: np.ndarray
    T_point: np.ndarray

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def point(self, name: str) -> int:
        """Index of a point by name (raises ``UnknownNameError``)."""
        if name not in self.point_names:
            raise UnknownNameError("chain point", name, self.point_names)
        return self.point_names.index(name)


def chain_from_urdf(
    joints: dict[str, URDFJoint],
    base_link: str,
    points: dict[str, tuple[str, np.ndarray]],
) -> Chain:
    """Build a :class:`Chain` from parsed URDF joints.

    Args:
        joints: :func:`read_urdf_joints` output (keyed by child link).
        base_link: the chain base link.
        points: point name -> (link name, ``T_link_point`` 4x4). The deepest point defines the
            chain tip; every point's link must lie on the path from ``base_link`` to that tip.

    Raises:
        UnknownNameError: a point link is not in the URDF.
        URDFError: a point is not downstream of ``base_link`` on one serial path.
    """
    links = set(joints) | {j.parent for j in joints.values()}

    def path_to(link: str) -> list[URDFJoint]:
        if link not in links:
            raise UnknownNameError("link", link, sorted(links))
        out = []
        while link != base_link:
            if link not in joints:
                raise URDFError(f"link {link!r} is not downstream of chain base {base_link!r}")
            out.append(joints[link])
            link = joints[link].parent
        return out[::-1]

    # A point on a side branch of fixed joints (a site link) hangs from its nearest ancestor that
    # is the base or the child of a movable joint.
    anchored = {}
    for name, (link, T_lp) in points.items():
        path_to(link)  # validates the name
        T_acc = np.asarray(T_lp, float)
        while link != base_link and joints[link].type == "fixed":
            T_acc = joints[link].T_parent_joint @ T_acc
            link = joints[link].parent
        anchored[name] = (link, T_acc)
    points = anchored
    paths = {name: path_to(link) for name, (link, _) in points.items()}
    tip = max(paths, key=lambda k: len(paths[k]))
    full = paths[tip]
    for name, p in paths.items():
        if [j.name for j in p] != [j.name for j in full[: len(p)]]:
            raise URDFError(f"point {name!r} is not on the serial path {base_link!r} -> {points[tip][0]!r}")
    # Fold fixed joints: walk the path accumulating fixed transforms into the next movable joint.
    T_fixed, axes, lo, hi, names = [], [], [], [], []
    acc = np.eye(4)
    # For every prefix length of `full`, record (#movable joints so far, accumulated fixed transform).
    prefix = [(0, np.eye(4))]
    for j in full:
        if j.type == "fixed":
            acc = acc @ j.T_parent_joint
        elif j.type in ("revolute", "continuous"):
            T_fixed.append(acc @ j.T_parent_joint)
            axes.append(j.axis)
            lo.append(j.lower)
            hi.append(j.upper)
            names.append(j.name)
            acc = np.eye(4)
        else:
            raise URDFError(f"joint {j.name!r} has unsupported type {j.type!r} for a retargeting chain")
        prefix.append((len(names), acc.copy()))
    point_link, T_point = [], []
    for name, (_, T_lp) in points.items():
        k, T_acc = prefix[len(paths[name])]
        point_link.append(k)
        T_point.append(T_acc @ np.asarray(T_lp, float))
    return Chain(
        base_link=base_link,
        joint_names=tuple(names),
        T_fixed=np.array(T_fixed).reshape(-1, 4, 4),
        axis=np.array(axes).reshape(-1, 3),
        lower=np.array(lo),
        upper=np.array(hi),
        point_names=tuple(points),
        point_link=np.array(point_link, int),
        T_point=np.array(T_point),
    )


class ChainFK(NamedTuple):
    """FK of a chain stack. ``pos (B, M, 3)``, ``rot (B, M, 3, 3)`` in the chain base frame;
    ``jac (B, M, 6, n)`` geometric Jacobians ``[linear; angular]`` (None unless requested)."""

    pos: np.ndarray
    rot: np.ndarray
    jac: np.ndarray | None


class ChainStack:
    """``B`` chains padded to a common joint count and point count, evaluated together.

    Chains shorter than the longest get padding joints with a zero axis (identity motion, zero
    Jacobian column, limits ``[0, 0]``); missing points are padded at the base with identity.

    Args:
        chains: the chains (any mix of lengths and point layouts).
        repeat: tile the stack this many times (e.g. one copy per frame for offline batches);
            element ``b`` of the stack is chain ``b % len(chains)`` of frame ``b // len(chains)``.
    """

    def __init__(self, chains: list[Chain], repeat: int = 1):
        self.chains = list(chains)
        n = max(c.n for c in chains)
        M = max(len(c.point_names) for c in chains)
        C = len(chains)
        T_fixed = np.tile(np.eye(4), (C, n, 1, 1))
        axis = np.zeros((C, n, 3))
        lower, upper = np.zeros((C, n)), np.zeros((C, n))
        T_point = np.tile(np.eye(4), (C, M, 1, 1))
        link = np.zeros((C, M), np.int64)
        for b, c in enumerate(chains):
            T_fixed[b, : c.n], axis[b, : c.n] = c.T_fixed, c.axis
            lower[b, : c.n], upper[b, : c.n] = c.lower, c.upper
            k = len(c.point_names)
            T_point[b, :k], link[b, :k] = c.T_point, c.point_link
        self.n, self.M, self.B, self.C, self.repeat = n, M, C * repeat, C, repeat
        K = np.zeros((C, n, 4, 4))  # skew(axis) padded to 4x4
        K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
        K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = axis[..., 2], -axis[..., 1], axis[..., 0]
        # Per chain (C, ...): T_fixed @ Rot(a, q) = T0 + sin q T1 + (1 - cos q) T2  (Rodrigues,
        # all elementwise in q). The compiled kernels index chain b % C; the numpy path tiles.
        self.chain_T0 = np.ascontiguousarray(T_fixed)
        self.chain_T1 = np.ascontiguousarray(T_fixed @ K)
        self.chain_T2 = np.ascontiguousarray(T_fixed @ (K @ K))
        self.chain_z = np.ascontiguousarray(np.einsum("cnij,cnj->cni", T_fixed[..., :3, :3], axis))
        self.chain_link = link
        self.chain_T_point = np.ascontiguousarray(T_point)
        self._points_identity = bool(np.allclose(T_point, np.eye(4), atol=0.0))
        self.lower, self.upper = self._tile(lower), self._tile(upper)  # (B, n)

    def _tile(self, a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.tile(a, (self.repeat,) + (1,) * (a.ndim - 1)))

    # tiled (B, ...) arrays of the numpy reference path, built on first use
    @functools.cached_property
    def point_link(self) -> np.ndarray:  # (B, M)
        return self._tile(self.chain_link)

    @functools.cached_property
    def T_point(self) -> np.ndarray:  # (B, M, 4, 4)
        return self._tile(self.chain_T_point)

    @functools.cached_property
    def mask(self) -> np.ndarray:  # (B, M, n)
        return (np.arange(self.n)[None, None, :] < self.point_link[..., None]).astype(float)

    @functools.cached_property
    def _joint_major(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``T0, T1, T2 (n, B, 4, 4)`` and ``z (n, B, 3)``: joint-major, each ``[i]`` contiguous."""
        t = lambda a: np.ascontiguousarray(np.swapaxes(self._tile(a), 0, 1))  # noqa: E731
        return t(self.chain_T0), t(self.chain_T1), t(self.chain_T2), t(self.chain_z)

    def fk(self, q: np.ndarray, jacobian: bool = False, rows: np.ndarray | None = None) -> ChainFK:
        """Point poses (and Jacobians) for joint angles ``q (B, n)`` [rad], in the chain base frame.

        ``rows`` evaluates only those stack elements (then ``q`` is ``(len(rows), n)``).
        """
        if rows is None and not jacobian:
            if fast.enabled():
                q = np.ascontiguousarray(q, dtype=float)
                if q.ndim != 2 or q.shape[1] != self.n:
                    raise RetargetError(f"chain stack FK needs q of shape (B, {self.n}), got {q.shape}")
                pos, rot = fast.fk_points(
                    q, self.chain_T0, self.chain_T1, self.chain_T2, self.chain_link, self.chain_T_point
                )
                return ChainFK(pos, rot, None)
        return self.fk_numpy(q, jacobian, rows)

    def fk_numpy(self, q: np.ndarray, jacobian: bool = False, rows: np.ndarray | None = None) -> ChainFK:
        """:meth:`fk` on the pure-numpy reference path (the definition the kernels are tested against)."""
        n = self.n
        T0t, T1t, T2t, z_t = self._joint_major
        if rows is None:
            T0, T1, T2, zt, link, Tp, mask = T0t, T1t, T2t, z_t, self.point_link, self.T_point, self.mask
        else:
            T0, T1, T2, zt = T0t[:, rows], T1t[:, rows], T2t[:, rows], z_t[:, rows]
            link, Tp, mask = self.point_link[rows], self.T_point[rows], self.mask[rows]
        F = np.empty((n + 1, q.shape[0], 4, 4))
        F[0] = np.eye(4)
        qt = q.T  # (n, B)
        s, c = np.sin(qt)[..., None, None], np.cos(qt)[..., None, None]
        A = T0 + s * T1 + (1.0 - c) * T2  # (n, B, 4, 4) T_fixed @ Rot(a, q)
        for i in range(n):
            np.matmul(F[i], A[i], out=F[i + 1])
        P = F[link, np.arange(q.shape[0])[:, None]]  # (B, M, 4, 4)
        if not self._points_identity:
            P = P @ Tp
        pos, rot = P[..., :3, 3], P[..., :3, :3]
        if not jacobian:
            return ChainFK(pos, rot, None)
        z = np.matmul(F[:n, :, :3, :3], zt[..., None])[..., 0]  # (n, B, 3) joint axes
        o = F[1:, :, :3, 3]  # (n, B, 3) joint origins
        d = pos[None] - o[:, :, None, :]  # (n, B, M, 3) point - joint origin
        zb = z[:, :, None, :]  # (n, B, 1, 3)
        jac = np.empty((6, n) + d.shape[1:3])  # (6, n, B, M)
        jac[0] = zb[..., 1] * d[..., 2] - zb[..., 2] * d[..., 1]
        jac[1] = zb[..., 2] * d[..., 0] - zb[..., 0] * d[..., 2]
        jac[2] = zb[..., 0] * d[..., 1] - zb[..., 1] * d[..., 0]
        jac[3:] = z.transpose(2, 0, 1)[..., None]
        jac = jac.transpose(2, 3, 0, 1) * mask[:, :, None, :]  # (B, M, 6, n)
        return ChainFK(pos, rot, jac)
