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

Mimic joints (URDF ``<mimic>``): a chain's *variables* are its actuated joints; internal joint
``i`` moves by ``q_i = m_i x[v_i] + o_i`` (``v_i`` its variable, ``m_i = 1, o_i = 0`` for an
actuated joint), so a finger whose distal joint follows its proximal one has one variable and
two internal joints. The Jacobian column of variable ``v`` is ``sum_{i: v_i = v} m_i J[:, i]``.
"""

from __future__ import annotations

import functools
import os
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, TypeVar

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
    mimic: tuple[str, float, float] | None = None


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
            mimic=kin.mimic.get(j.name),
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
        joint_names: the ``n`` variables (actuated joints), base to tip.
        T_fixed: ``(nj, 4, 4)`` fixed transform from frame ``F_i`` to internal joint ``i``'s frame.
        axis: ``(nj, 3)`` unit joint axes in their joint frames.
        lower, upper: ``(n,)`` position limits [rad] of the variables.
        point_names: names of attached points (links or sites).
        point_link: ``(M,)`` int, number of internal joints upstream of each point (``k_m``).
        T_point: ``(M, 4, 4)`` pose of each point in frame ``F_{k_m}``.
        joint_var, joint_mult, joint_off: ``(nj,)`` the rule ``q_i = m_i x[v_i] + o_i`` of each
            internal joint (module docstring); ``None`` when every joint is its own variable.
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
    joint_var: np.ndarray | None = None
    joint_mult: np.ndarray | None = None
    joint_off: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of variables (actuated joints)."""
        return len(self.joint_names)

    @property
    def nj(self) -> int:
        """Number of internal (moving) joints, mimic joints included."""
        return int(self.T_fixed.shape[0])

    def coupling(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(joint_var, joint_mult, joint_off)`` (identity when the chain has no mimic joint)."""
        if self.joint_var is None:
            return np.arange(self.nj), np.ones(self.nj), np.zeros(self.nj)
        return self.joint_var, self.joint_mult, self.joint_off

    def point(self, name: str) -> int:
        """Index of a point by name (raises ``UnknownNameError``)."""
        if name not in self.point_names:
            raise UnknownNameError("chain point", name, self.point_names)
        return self.point_names.index(name)


def chain_from_urdf(  # noqa: C901 - one walk from the base link to the tip, a short branch per joint kind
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
    rules: list[tuple[str, float, float]] = []  # per internal joint: (variable name, mult, offset)
    acc = np.eye(4)
    # For every prefix length of `full`, record (#movable joints so far, accumulated fixed transform).
    prefix = [(0, np.eye(4))]
    for j in full:
        if j.type == "fixed":
            acc = acc @ j.T_parent_joint
        elif j.type in ("revolute", "continuous"):
            T_fixed.append(acc @ j.T_parent_joint)
            axes.append(j.axis)
            if j.mimic is None:
                lo.append(j.lower)
                hi.append(j.upper)
                names.append(j.name)
                rules.append((j.name, 1.0, 0.0))
            else:
                rules.append(j.mimic)
            acc = np.eye(4)
        else:
            raise URDFError(f"joint {j.name!r} has unsupported type {j.type!r} for a retargeting chain")
        prefix.append((len(rules), acc.copy()))
    for var, _, _ in rules:
        if var not in names:
            raise URDFError(
                f"a mimic joint of the chain {base_link!r} -> {points[tip][0]!r} follows {var!r}, "
                "which is not on the chain"
            )
    var = np.array([names.index(v) for v, _, _ in rules], dtype=np.int64)
    mult = np.array([m for _, m, _ in rules], dtype=float)
    off = np.array([o for _, _, o in rules], dtype=float)
    coupled = len(rules) != len(names) or bool(np.any(mult != 1.0) or np.any(off != 0.0))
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
        joint_var=var if coupled else None,
        joint_mult=mult if coupled else None,
        joint_off=off if coupled else None,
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
    ``n`` is the (padded) number of variables, ``nj`` of internal joints (``nj > n`` with mimic
    joints); ``chain_var``, ``chain_mult``, ``chain_off`` ``(C, nj)`` hold each internal joint's rule.

    Args:
        chains: the chains (any mix of lengths and point layouts).
        repeat: tile the stack this many times (e.g. one copy per frame for offline batches);
            element ``b`` of the stack is chain ``b % len(chains)`` of frame ``b // len(chains)``.
    """

    def __init__(self, chains: list[Chain], repeat: int = 1):
        self.chains = list(chains)
        self.__dict__.update(_chain_arrays(self.chains))
        self.B, self.repeat = self.C * repeat, repeat
        self.lower, self.upper = self._tile(self.chain_lower), self._tile(self.chain_upper)  # (B, n)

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
    def mask(self) -> np.ndarray:  # (B, M, nj)
        return (np.arange(self.nj)[None, None, :] < self.point_link[..., None]).astype(float)

    @functools.cached_property
    def coupling_matrix(self) -> np.ndarray:  # (B, nj, n): A[b, i, v] = m_i [v_i == v]
        A = np.zeros((self.C, self.nj, self.n))
        c, i = np.meshgrid(np.arange(self.C), np.arange(self.nj), indexing="ij")
        A[c, i, self.chain_var] = self.chain_mult
        return self._tile(A)

    def joint_angles(self, q: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Internal joint angles ``(B, nj)`` of variables ``q (B, n)`` (the mimic rules)."""
        if not self.coupled:
            return q
        var, mult, off = (self._tile(a) for a in (self.chain_var, self.chain_mult, self.chain_off))
        if rows is not None:
            var, mult, off = var[rows], mult[rows], off[rows]
        return np.take_along_axis(q, var, axis=1) * mult + off

    @functools.cached_property
    def _joint_major(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``T0, T1, T2 (n, B, 4, 4)`` and ``z (n, B, 3)``: joint-major, each ``[i]`` contiguous."""
        t = lambda a: np.ascontiguousarray(np.swapaxes(self._tile(a), 0, 1))  # noqa: E731
        return t(self.chain_T0), t(self.chain_T1), t(self.chain_T2), t(self.chain_z)

    def _kernel_args(self, q: np.ndarray) -> tuple:
        """``q (K, n)`` as the compiled kernels take it and the per-chain arrays after it (the
        kernels' element ``b`` is chain ``b % C``, so any whole number of stack copies works)."""
        q = np.ascontiguousarray(q, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.n:
            raise RetargetError(f"chain stack FK needs q of shape (B, {self.n}), got {q.shape}")
        return (
            q, self.chain_T0, self.chain_T1, self.chain_T2, self.chain_link, self.chain_T_point,
            self.chain_var, self.chain_mult, self.chain_off,
        )  # fmt: skip

    def fk(self, q: np.ndarray, jacobian: bool = False, rows: np.ndarray | None = None) -> ChainFK:
        """Point poses (and Jacobians) for variables ``q (B, n)`` [rad], in the chain base frame.

        ``rows`` evaluates only those stack elements (then ``q`` is ``(len(rows), n)``).
        """
        if rows is None and not jacobian and fast.enabled():
            return ChainFK(*fast.fk_points(*self._kernel_args(q)), None)
        return self.fk_numpy(q, jacobian, rows)

    def point_positions(self, q: np.ndarray, point: int, rows: np.ndarray | None = None) -> np.ndarray:
        """``(B, 3)`` position of point ``point`` at ``q (B, n)``: ``fk(q).pos[:, point]`` (the same
        values, bit for bit), without the other points and the rotations. ``rows``: only those
        stack elements (``q (len(rows), n)``), e.g. the elements of some frames."""
        whole = rows is None or np.array_equal(np.asarray(rows) % self.C, np.arange(len(rows)) % self.C)
        if fast.enabled() and whole:
            return fast.point_positions(*self._kernel_args(q), int(point))
        return self.fk_numpy(q, rows=rows).pos[:, point]

    def fk_numpy(self, q: np.ndarray, jacobian: bool = False, rows: np.ndarray | None = None) -> ChainFK:
        """:meth:`fk` on the pure-numpy reference path (the definition the kernels are tested against)."""
        n = self.nj
        q = self.joint_angles(q, rows)  # (B, nj) internal joint angles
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
        jac = jac.transpose(2, 3, 0, 1) * mask[:, :, None, :]  # (B, M, 6, nj)
        if self.coupled:  # chain rule through the mimic rules: (B, M, 6, nj) @ (B, 1, nj, n)
            A = self.coupling_matrix if rows is None else self.coupling_matrix[rows]
            jac = jac @ A[:, None]
        return ChainFK(pos, rot, jac)


_V = TypeVar("_V")


def per_object(cache: dict, obj: object, build: Callable[[], _V]) -> _V:
    """``build()`` once per ``obj`` (a frozen value: what is built from it cannot change), kept in
    ``cache`` by its identity for as long as ``obj`` lives: the entry refers to it weakly and goes
    when it is collected, so the cache holds no more than the objects alive (a process that builds
    many robot models does not keep them all) and an id is never reused while its entry lives.
    What ``build`` returns must not refer to ``obj`` (it would keep it alive)."""
    key = id(obj)
    hit = cache.get(key)
    if hit is not None and hit[0]() is obj:
        return hit[1]
    value = build()
    cache[key] = (weakref.ref(obj), value)
    weakref.finalize(obj, cache.pop, key, None)
    return value


#: Per-chain arrays of :class:`ChainStack`, by the chains' identities (the chains are frozen and
#: held by the entry, so an id is never reused while its entry lives); bounded, oldest out first.
#: Not :func:`per_object`: the key is a stack's several chains, no one object whose life the entry
#: could follow, so the entry holds them and the size bound keeps the cache from growing.
_CHAIN_ARRAYS: dict[tuple[int, ...], tuple[list[Chain], dict]] = {}
_CHAIN_ARRAYS_MAX = 256


def _chain_arrays(chains: list[Chain]) -> dict:
    """The per-chain (``C, ...``) arrays of a :class:`ChainStack` of ``chains`` (cached: building
    them costs more than a batched FK of a few hundred frames). They are shared between stacks
    and read-only."""
    key = tuple(id(c) for c in chains)
    hit = _CHAIN_ARRAYS.get(key)
    if hit is not None:
        return hit[1]
    n = max(c.n for c in chains)
    nj = max(c.nj for c in chains)
    M = max(len(c.point_names) for c in chains)
    C = len(chains)
    T_fixed = np.tile(np.eye(4), (C, nj, 1, 1))
    axis = np.zeros((C, nj, 3))
    lower, upper = np.zeros((C, n)), np.zeros((C, n))
    T_point = np.tile(np.eye(4), (C, M, 1, 1))
    link = np.zeros((C, M), np.int64)
    var = np.zeros((C, nj), np.int64)
    mult, off = np.zeros((C, nj)), np.zeros((C, nj))
    for b, c in enumerate(chains):
        T_fixed[b, : c.nj], axis[b, : c.nj] = c.T_fixed, c.axis
        lower[b, : c.n], upper[b, : c.n] = c.lower, c.upper
        k = len(c.point_names)
        T_point[b, :k], link[b, :k] = c.T_point, c.point_link
        var[b, : c.nj], mult[b, : c.nj], off[b, : c.nj] = c.coupling()
    #: True when some chain has a mimic joint (else the variables are the joints, ``nj == n``)
    coupled = any(c.joint_var is not None for c in chains)
    if not coupled:  # padding joints are their own (zero-axis) variables
        var = np.tile(np.arange(nj), (C, 1))
        mult = np.ones((C, nj))
    K = np.zeros((C, nj, 4, 4))  # skew(axis) padded to 4x4
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = axis[..., 2], -axis[..., 1], axis[..., 0]
    # Per chain (C, ...): T_fixed @ Rot(a, q) = T0 + sin q T1 + (1 - cos q) T2  (Rodrigues,
    # all elementwise in q). The compiled kernels index chain b % C; the numpy path tiles.
    out = dict(
        n=n, nj=nj, M=M, C=C, coupled=coupled,
        chain_var=var, chain_mult=mult, chain_off=off,
        chain_T0=np.ascontiguousarray(T_fixed),
        chain_T1=np.ascontiguousarray(T_fixed @ K),
        chain_T2=np.ascontiguousarray(T_fixed @ (K @ K)),
        chain_z=np.ascontiguousarray(np.einsum("cnij,cnj->cni", T_fixed[..., :3, :3], axis)),
        chain_link=link,
        chain_T_point=np.ascontiguousarray(T_point),
        chain_lower=lower,
        chain_upper=upper,
        chain_nvar=np.array([c.n for c in chains], np.int64),  # (C,) each chain's own counts
        chain_njoint=np.array([c.nj for c in chains], np.int64),
        _points_identity=bool(np.allclose(T_point, np.eye(4), atol=0.0)),
    )  # fmt: skip
    for a in out.values():
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    if len(_CHAIN_ARRAYS) >= _CHAIN_ARRAYS_MAX:
        _CHAIN_ARRAYS.pop(next(iter(_CHAIN_ARRAYS)))
    _CHAIN_ARRAYS[key] = (list(chains), out)
    return out
