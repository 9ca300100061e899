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

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.errors import UnknownNameError, URDFError


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF rpy -> rotation, ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(el: ET.Element | None) -> np.ndarray:
    T = np.eye(4)
    if el is None:
        return T
    T[:3, :3] = _rpy_matrix(np.array([float(v) for v in el.get("rpy", "0 0 0").split()]))
    T[:3, 3] = [float(v) for v in el.get("xyz", "0 0 0").split()]
    return T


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


def read_urdf_joints(path: str | os.PathLike) -> dict[str, URDFJoint]:
    """Parse the joints of a URDF (fixed, revolute, continuous) keyed by child link name.

    Raises:
        URDFError: the file cannot be parsed or holds unsupported joint types in the chain.
    """
    try:
        root = ET.parse(Path(path)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise URDFError(f"cannot read URDF {path}: {exc}") from exc
    joints = {}
    for j in root.findall("joint"):
        lim = j.find("limit")
        axis = j.find("axis")
        a = (
            np.array([float(v) for v in axis.get("xyz").split()])
            if axis is not None
            else np.array([1.0, 0, 0])
        )
        jt = j.get("type")
        lo = float(lim.get("lower", "-inf")) if lim is not None else -np.inf
        hi = float(lim.get("upper", "inf")) if lim is not None else np.inf
        if jt == "continuous":
            lo, hi = -np.inf, np.inf
        joints[j.find("child").get("link")] = URDFJoint(
            name=j.get("name"),
            type=jt,
            parent=j.find("parent").get("link"),
            child=j.find("child").get("link"),
            T_parent_joint=_origin(j.find("origin")),
            axis=a / max(np.linalg.norm(a), 1e-12),
            lower=lo,
            upper=hi,
            velocity=float(lim.get("velocity", "inf")) if lim is not None else np.inf,
        )
    return joints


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
        link = np.zeros((C, M), int)
        for b, c in enumerate(chains):
            T_fixed[b, : c.n], axis[b, : c.n] = c.T_fixed, c.axis
            lower[b, : c.n], upper[b, : c.n] = c.lower, c.upper
            k = len(c.point_names)
            T_point[b, :k], link[b, :k] = c.T_point, c.point_link
        tile = lambda a: np.ascontiguousarray(np.tile(a, (repeat,) + (1,) * (a.ndim - 1)))  # noqa: E731
        self.n, self.M, self.B = n, M, C * repeat
        K = np.zeros((C, n, 4, 4))  # skew(axis) padded to 4x4
        K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
        K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = axis[..., 2], -axis[..., 1], axis[..., 0]
        # T_fixed @ Rot(a, q) = T0 + sin q T1 + (1 - cos q) T2  (Rodrigues, all elementwise in q)
        self.T0 = tile(T_fixed)
        self.T1 = tile(T_fixed @ K)
        self.T2 = tile(T_fixed @ (K @ K))
        self.z_local = tile(np.einsum("cnij,cnj->cni", T_fixed[..., :3, :3], axis))  # axis in F_i coords
        self.T_point = tile(T_point)
        self.point_link = tile(link)  # (B, M)
        self.lower, self.upper = tile(lower), tile(upper)
        self.mask = (np.arange(n)[None, None, :] < self.point_link[..., None]).astype(float)  # (B, M, n)
        self._rows = np.arange(self.B)[:, None]
        self._F = np.zeros((n + 1, self.B, 4, 4))  # joint-major: each F[i] is contiguous
        self._F[0] = np.eye(4)
        self._T0t = np.ascontiguousarray(np.swapaxes(self.T0, 0, 1))  # (n, B, 4, 4)
        self._T1t = np.ascontiguousarray(np.swapaxes(self.T1, 0, 1))
        self._T2t = np.ascontiguousarray(np.swapaxes(self.T2, 0, 1))
        self._zt = np.ascontiguousarray(np.swapaxes(self.z_local, 0, 1))  # (n, B, 3)

    def fk(self, q: np.ndarray, jacobian: bool = False, rows: np.ndarray | None = None) -> ChainFK:
        """Point poses (and Jacobians) for joint angles ``q (B, n)`` [rad], in the chain base frame.

        ``rows`` evaluates only those stack elements (then ``q`` is ``(len(rows), n)``).
        """
        n = self.n
        if rows is None:
            T0, T1, T2, zt, link, Tp, mask = (
                self._T0t,
                self._T1t,
                self._T2t,
                self._zt,
                self.point_link,
                self.T_point,
                self.mask,
            )
            F = self._F.copy()  # (n+1, B, 4, 4)
        else:
            T0, T1, T2, zt = self._T0t[:, rows], self._T1t[:, rows], self._T2t[:, rows], self._zt[:, rows]
            link, Tp, mask = self.point_link[rows], self.T_point[rows], self.mask[rows]
            F = np.empty((n + 1, len(rows), 4, 4))
            F[0] = np.eye(4)
        qt = q.T  # (n, B)
        s, c = np.sin(qt)[..., None, None], np.cos(qt)[..., None, None]
        A = T0 + s * T1 + (1.0 - c) * T2  # (n, B, 4, 4) T_fixed @ Rot(a, q)
        for i in range(n):
            np.matmul(F[i], A[i], out=F[i + 1])
        P = F[link, np.arange(q.shape[0])[:, None]] @ Tp  # (B, M, 4, 4)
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
        jac[3:] = np.moveaxis(z, 2, 0)[..., None]
        jac = jac.transpose(2, 3, 0, 1) * mask[:, :, None, :]  # (B, M, 6, n)
        return ChainFK(pos, rot, jac)
