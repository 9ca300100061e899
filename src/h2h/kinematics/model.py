"""``KinematicModel``: a URDF kinematic tree plus named sites, compiled once for fast FK.

The model is data: links, joints (with limits) and sites (fixed frames on links). Frames are
addressed by name: every site and every link (fixed child links such as fingertips included)
is a frame.

Compilation (:meth:`KinematicModel.compile`) turns the tree into the form both FK back ends
use. Each movable joint ``j`` gets an *aligned frame* whose +z is the joint axis
(``P_j e_z = axis_j``), so its motion is ``Rz(q_j)`` (revolute) or ``Tz(q_j)`` (prismatic).
Chains of fixed joints are folded into constants, so that for movable joints in tree order::

    T_world_A[j] = T_world_B[parent(j)] @ C_j          # C_j constant (4x4)
    T_world_B[j] = T_world_A[j] @ Mz(q_j)              # moved aligned frame
    T_world_frame = T_world_B[anchor(frame)] @ F_frame  # F constant; B[-1] = identity (root)

where ``parent(j)`` is the nearest movable ancestor joint (``-1``: the root link, which is the
world frame) and ``anchor(frame)`` is the nearest movable joint above the frame's link.

Mimic joints (URDF ``<mimic>``) are tree joints but not actuated: :attr:`KinematicModel.joint_names`
(the columns of every ``q``) lists only the actuated ones, and tree joint ``k`` moves by

    q_tree[k] = multiplier[k] * q[actuated[k]] + offset[k]        (1, 0 for an actuated joint)

(:class:`CompiledTree`), so FK follows each mimic rule exactly, and a Jacobian column of an
actuated joint is the sum of its tree joints' columns times their multipliers (chain rule).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

import h2h.kinematics.lie as lie
from h2h.errors import EmbodimentError, KinematicsError, UnknownNameError, URDFError
from h2h.kinematics.urdf import URDFJoint, URDFRobot, parse_urdf


@dataclass(frozen=True)
class Site:
    """A named fixed frame on a link.

    Attributes:
        name: site name.
        link: the link it is attached to.
        pos: ``(3,)`` position in the link frame [m].
        quat_wxyz: ``(4,)`` orientation in the link frame (unit quaternion, wxyz).
    """

    name: str
    link: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


class CompiledTree(NamedTuple):
    """The tree in the form FK needs (see the module docstring). ``J`` movable joints, tree order.

    Attributes:
        joint_names: ``(J,)`` movable joint names, tree order.
        parent: ``(J,)`` int, index of the nearest movable ancestor joint, ``-1`` for the root.
        prismatic: ``(J,)`` bool, True for prismatic joints (else revolute/continuous).
        R_parent_joint: ``(J, 3, 3)`` rotation of ``C_j``.
        t_parent_joint: ``(J, 3)`` translation of ``C_j`` [m].
        ancestors: ``(J, J)`` bool, ``ancestors[a, b]``: joint ``b`` is ``a`` or above it.
        actuated: ``(J,)`` int, the actuated joint (index into ``KinematicModel.joint_names``)
            that drives tree joint ``k`` (itself unless it is a mimic joint).
        multiplier, offset: ``(J,)`` the mimic rule ``q_tree = multiplier q[actuated] + offset``.
    """

    joint_names: tuple[str, ...]
    parent: np.ndarray
    prismatic: np.ndarray
    R_parent_joint: np.ndarray
    t_parent_joint: np.ndarray
    ancestors: np.ndarray
    actuated: np.ndarray
    multiplier: np.ndarray
    offset: np.ndarray

    @property
    def has_mimic(self) -> bool:
        """True when some tree joint is not its own actuated joint with multiplier 1, offset 0."""
        return bool(
            self.actuated.size != np.unique(self.actuated).size
            or np.any(self.multiplier != 1.0)
            or np.any(self.offset != 0.0)
        )

    def expand(self, q: np.ndarray) -> np.ndarray:
        """Tree joint positions ``(..., J_tree)`` from actuated ``q (..., J)`` (model order)."""
        q = np.asarray(q, dtype=float)
        if not self.has_mimic:
            return q[..., self.actuated]
        return q[..., self.actuated] * self.multiplier + self.offset


class FrameRef(NamedTuple):
    """Where a frame (site or link) sits: ``T_world_frame = T_world_B[anchor] @ [R | t]``.

    Attributes:
        name: frame name.
        link: the link it belongs to (itself for a link).
        anchor: index of the nearest movable joint above it (tree order), ``-1`` for the root.
        R_anchor_frame: ``(3, 3)`` constant rotation.
        t_anchor_frame: ``(3,)`` constant translation [m].
    """

    name: str
    link: str
    anchor: int
    R_anchor_frame: np.ndarray
    t_anchor_frame: np.ndarray


class LevelPlan(NamedTuple):
    """Joints grouped by tree depth, so a whole level is evaluated at once.

    Poses live in "slots": slot 0 is the root (world) frame, slot ``1 + i`` the joint
    ``order[i]``. A level's joints occupy consecutive slots.

    Attributes:
        order: ``(K,)`` tree indices of the evaluated joints, level-major (stable within a level).
        slot: ``(J,)`` slot of each tree joint (``-1`` when not evaluated).
        levels: per level ``(start, stop, kind, p0, p1)``: joints ``order[start:stop]``; ``kind``
            ``"root"`` (all parents are the root), ``"slice"`` (joint ``i``'s parent is slot
            ``p0 + i``), ``"broadcast"`` (one parent, slot ``p0``) or ``"gather"``.
        parent_slots: per level, ``(k,)`` parent slots of its joints.
    """

    order: np.ndarray
    slot: np.ndarray
    levels: tuple[tuple[int, int, str, int, int], ...]
    parent_slots: tuple[np.ndarray, ...]


def level_plan(tree: CompiledTree, need: np.ndarray) -> LevelPlan:
    """Group the needed joints of ``tree`` by depth (see :class:`LevelPlan`).

    Args:
        tree: the compiled tree.
        need: ``(J,)`` bool, joints to evaluate; must be closed under ancestors.
    """
    J = len(tree.joint_names)
    sub_tree = np.flatnonzero(need)
    depth = np.full(J, -1, dtype=np.int64)
    for j in sub_tree:  # tree order: parents first
        depth[j] = 0 if tree.parent[j] < 0 else depth[tree.parent[j]] + 1
    order = sub_tree[np.argsort(depth[sub_tree], kind="stable")] if sub_tree.size else sub_tree
    slot = np.full(J, -1, dtype=np.int64)
    slot[order] = np.arange(1, order.size + 1)
    levels: list[tuple[int, int, str, int, int]] = []
    parents: list[np.ndarray] = []
    start = 0
    for lv in range(int(depth[order].max()) + 1 if order.size else 0):
        ks = order[depth[order] == lv]
        stop = start + ks.size
        par = np.array([slot[tree.parent[j]] if tree.parent[j] >= 0 else 0 for j in ks], dtype=np.int64)
        if lv == 0:
            kind, p0, p1 = "root", 0, 1
        else:
            p0, p1 = levels[-1][0] + 1, levels[-1][1] + 1  # the previous level's slots
            if np.array_equal(par, np.arange(p0, p1)):
                kind = "slice"
            elif p1 - p0 == 1:
                kind = "broadcast"
            else:
                kind = "gather"
        levels.append((start, stop, kind, p0, p1))
        parents.append(par)
        start = stop
    return LevelPlan(order, slot, tuple(levels), tuple(parents))


def _aligning_rotation(axis: np.ndarray) -> np.ndarray:
    """A rotation ``P`` with ``P @ e_z = axis``, exact (a signed permutation) for coordinate axes."""
    z = np.asarray(axis, dtype=float)
    z = z / np.linalg.norm(z)
    helper = np.zeros(3)
    helper[int(np.argmin(np.abs(z)))] = 1.0
    x = helper - (helper @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _resolve_mimic(robot: URDFRobot) -> dict[str, tuple[str, float, float]]:
    """Mimic joint -> (actuated joint, multiplier, offset), following mimics of mimics."""
    by_name = {j.name: j for j in robot.joints}
    out: dict[str, tuple[str, float, float]] = {}
    for j in robot.joints:
        if j.mimic is None:
            continue
        m, o, target, seen = 1.0, 0.0, j, {j.name}
        while target.mimic is not None:
            src, mult, off = target.mimic
            m, o = m * mult, m * off + o  # q = m (mult q_src + off) + o
            target = by_name[src]
            if target.name in seen:
                raise URDFError(f"{robot.source}: mimic joints form a cycle through {sorted(seen)}")
            seen.add(target.name)
        out[j.name] = (target.name, m, o)
    return out


def _origin_T(joint: URDFJoint) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = lie.rpy_to_matrix(np.array(joint.origin_rpy))
    T[:3, 3] = joint.origin_xyz
    return T


class KinematicModel:
    """A kinematic tree (from a URDF) with named sites.

    Attributes:
        name: robot name.
        root_link: the link with no parent; its frame is the world (base) frame.
        link_names: all links in tree order (depth first, children in file order).
        joint_names: actuated movable joints (revolute, continuous, prismatic; not mimic) in
            tree order: the columns of ``q``.
        tree_joint_names: every movable joint, mimic joints included, in tree order.
        mimic: mimic joint name -> ``(actuated joint, multiplier, offset)`` (resolved through
            mimics of mimics).
        frozen: zero-width-range joints treated as fixed, ``(name, type, value)``
            (:attr:`h2h.kinematics.urdf.URDFRobot.frozen`).
        site_names: explicitly added sites, in insertion order.
        lower, upper: ``(J,)`` position limits in ``joint_names`` order (``-inf``/``inf`` when
            unlimited) [rad] or [m].
        velocity_limit, effort_limit: ``(J,)`` [rad/s] / [N m] (``inf`` when absent).
    """

    def __init__(self, robot: URDFRobot):
        self.urdf = robot
        self.name = robot.name
        children: dict[str, list[URDFJoint]] = {n: [] for n in robot.links}
        parent_joint: dict[str, URDFJoint] = {}
        for j in robot.joints:
            if j.child in parent_joint:
                raise URDFError(
                    f"{robot.source}: link {j.child!r} is the child of two joints "
                    f"({parent_joint[j.child].name!r}, {j.name!r}); a URDF must be a tree"
                )
            parent_joint[j.child] = j
            children[j.parent].append(j)
        roots = [n for n in robot.links if n not in parent_joint]
        if len(roots) != 1:
            raise URDFError(
                f"{robot.source}: expected exactly one root link (a link that is no joint's child), "
                f"found {roots or 'none (the joints form a cycle)'}"
            )
        self.root_link = roots[0]
        order_links: list[str] = []
        order_joints: list[URDFJoint] = []
        stack = [self.root_link]
        while stack:
            link = stack.pop()
            order_links.append(link)
            if link in parent_joint:
                order_joints.append(parent_joint[link])
            stack.extend(j.child for j in reversed(children[link]))
        if len(order_links) != len(robot.links):
            missing = sorted(set(robot.links) - set(order_links))
            raise URDFError(f"{robot.source}: links not connected to the root {self.root_link!r}: {missing}")
        self.link_names: tuple[str, ...] = tuple(order_links)
        self._joints_tree: tuple[URDFJoint, ...] = tuple(order_joints)  # all joints, tree order
        self._joint_by_name = {j.name: j for j in robot.joints}
        self._parent_joint = parent_joint
        tree_joints = [j for j in order_joints if j.movable]
        self.tree_joint_names: tuple[str, ...] = tuple(j.name for j in tree_joints)
        movable = [j for j in tree_joints if j.mimic is None]
        self.joint_names: tuple[str, ...] = tuple(j.name for j in movable)
        self._joint_index = {n: i for i, n in enumerate(self.joint_names)}
        self.mimic: dict[str, tuple[str, float, float]] = _resolve_mimic(robot)
        self.frozen: tuple[tuple[str, str, float], ...] = robot.frozen
        self.lower = np.array([j.lower for j in movable], dtype=float)
        self.upper = np.array([j.upper for j in movable], dtype=float)
        self.velocity_limit = np.array([j.velocity for j in movable], dtype=float)
        self.effort_limit = np.array([j.effort for j in movable], dtype=float)
        self._sites: dict[str, Site] = {}
        self._compiled: tuple[CompiledTree, dict[str, FrameRef]] | None = None

    # --- construction ------------------------------------------------------------------------
    @classmethod
    def from_urdf(cls, path: str | os.PathLike) -> KinematicModel:
        """Parse a URDF file (or URDF text) into a model. See :func:`h2h.kinematics.urdf.parse_urdf`."""
        return cls(parse_urdf(path))

    def add_site(
        self,
        name: str,
        link: str,
        pos: Sequence[float] = (0.0, 0.0, 0.0),
        quat_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    ) -> Site:
        """Attach a named fixed frame to ``link``.

        Args:
            name: site name; must not clash with another site or a link name.
            link: link name (unknown -> :class:`UnknownNameError`).
            pos: ``(3,)`` position in the link frame [m].
            quat_wxyz: ``(4,)`` orientation in the link frame; normalized here.

        Returns:
            The :class:`Site`.
        """
        if link not in self._parent_joint and link != self.root_link:
            raise UnknownNameError("link", link, self.link_names)
        if name in self._sites or name in self.link_names:
            raise EmbodimentError(
                f"site name {name!r} is already used by a {'site' if name in self._sites else 'link'}; "
                "pick a unique site name"
            )
        p = np.asarray(pos, dtype=float).reshape(-1)
        q = np.asarray(quat_wxyz, dtype=float).reshape(-1)
        if p.shape != (3,) or q.shape != (4,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise EmbodimentError(
                f"site {name!r}: pos must be 3 finite numbers and quat_wxyz 4 finite numbers"
            )
        if np.linalg.norm(q) < 1e-9:
            raise EmbodimentError(f"site {name!r}: quat_wxyz {tuple(q)} has zero norm")
        site = Site(name, link, tuple(p.tolist()), tuple(lie.quat_normalize(q).tolist()))  # type: ignore[arg-type]
        self._sites[name] = site
        self._compiled = None
        return site

    # --- names -------------------------------------------------------------------------------
    @property
    def site_names(self) -> tuple[str, ...]:
        return tuple(self._sites)

    @property
    def sites(self) -> dict[str, Site]:
        """Explicitly added sites by name (a copy)."""
        return dict(self._sites)

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Every addressable frame: sites first, then links."""
        return self.site_names + self.link_names

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    def joint(self, name: str) -> URDFJoint:
        """The URDF joint called ``name`` (fixed joints included)."""
        if name not in self._joint_by_name:
            raise UnknownNameError("joint", name, [j.name for j in self._joints_tree])
        return self._joint_by_name[name]

    def joint_index(self, name: str) -> int:
        """Index of an actuated joint in :attr:`joint_names` (a mimic joint is not one)."""
        if name not in self._joint_index:
            raise UnknownNameError("joint", name, self.joint_names)
        return self._joint_index[name]

    def parent_link(self, link: str) -> str | None:
        """Parent link of ``link`` (``None`` for the root)."""
        if link == self.root_link:
            return None
        if link not in self._parent_joint:
            raise UnknownNameError("link", link, self.link_names)
        return self._parent_joint[link].parent

    def resolve_joint_order(self, joint_order: Sequence[str] | None) -> np.ndarray:
        """Indices ``perm`` with ``q_model = q_user[..., perm]`` (:attr:`joint_names` order; tree
        joints then follow :meth:`CompiledTree.expand`).

        Args:
            joint_order: names of all movable joints in the order of the user's ``q`` columns
                (``None``: :attr:`joint_names`).

        Raises:
            UnknownNameError: a name is not a movable joint.
            KinematicsError: a joint is missing or repeated.
        """

        if joint_order is None:
            return np.arange(self.dof)
        order = list(joint_order)
        for n in order:
            if n in self.mimic:
                raise KinematicsError(
                    f"joint_order lists {n!r}, a mimic joint (it follows {self.mimic[n][0]!r}); "
                    "list only actuated joints"
                )
            if n not in self._joint_index:
                raise UnknownNameError("joint", n, self.joint_names)
        if len(set(order)) != len(order):
            rep = sorted({n for n in order if order.count(n) > 1})
            raise KinematicsError(f"joint_order repeats joints {rep}; each movable joint must appear once")
        missing = [n for n in self.joint_names if n not in set(order)]
        if missing:
            raise KinematicsError(
                f"joint_order is missing movable joints {missing}; it must list all {self.dof} joints"
            )
        pos_of = {n: i for i, n in enumerate(order)}
        return np.array([pos_of[n] for n in self.joint_names], dtype=np.int64)

    # --- compilation -------------------------------------------------------------------------
    def compile(self) -> tuple[CompiledTree, dict[str, FrameRef]]:
        """The compiled tree and a :class:`FrameRef` for every frame (sites and links). Cached."""
        if self._compiled is not None:
            return self._compiled
        J = len(self.tree_joint_names)
        tree_index = {n: i for i, n in enumerate(self.tree_joint_names)}
        actuated = np.empty(J, dtype=np.int64)
        multiplier, offset = np.ones(J), np.zeros(J)
        for k, n in enumerate(self.tree_joint_names):
            src, m, o = self.mimic.get(n, (n, 1.0, 0.0))
            actuated[k], multiplier[k], offset[k] = self._joint_index[src], m, o
        parent = np.full(J, -1, dtype=np.int64)
        prismatic = np.zeros(J, dtype=bool)
        R_pj = np.zeros((J, 3, 3))
        t_pj = np.zeros((J, 3))
        # for each link: (anchor joint index, T_anchorB_link constant)
        link_ref: dict[str, tuple[int, np.ndarray]] = {self.root_link: (-1, np.eye(4))}
        for jt in self._joints_tree:  # parents before children
            anchor, T_B_parent = link_ref[jt.parent]
            T_B_joint = T_B_parent @ _origin_T(jt)
            if not jt.movable:
                link_ref[jt.child] = (anchor, T_B_joint)
                continue
            i = tree_index[jt.name]
            P = np.eye(4)
            P[:3, :3] = _aligning_rotation(np.array(jt.axis))
            C = T_B_joint @ P
            parent[i] = anchor
            prismatic[i] = jt.type == "prismatic"
            R_pj[i], t_pj[i] = C[:3, :3], C[:3, 3]
            link_ref[jt.child] = (i, P.T)  # child link = B_j @ P^T
        ancestors = np.eye(J, dtype=bool)
        for i in range(J):  # tree order: parent rows are complete before children
            if parent[i] >= 0:
                ancestors[i] |= ancestors[parent[i]]
        tree = CompiledTree(
            self.tree_joint_names, parent, prismatic, R_pj, t_pj, ancestors, actuated, multiplier, offset
        )
        frames: dict[str, FrameRef] = {}
        for name, site in self._sites.items():
            anchor, T = link_ref[site.link]
            T_ls = np.eye(4)
            T_ls[:3, :3] = lie.quat_to_matrix(np.array(site.quat_wxyz))
            T_ls[:3, 3] = site.pos
            T = T @ T_ls
            frames[name] = FrameRef(name, site.link, anchor, T[:3, :3].copy(), T[:3, 3].copy())
        for link in self.link_names:
            anchor, T = link_ref[link]
            frames[link] = FrameRef(link, link, anchor, T[:3, :3].copy(), T[:3, 3].copy())
        self._compiled = (tree, frames)
        return self._compiled

    def frame(self, name: str) -> FrameRef:
        """The :class:`FrameRef` of a site or link name (unknown -> :class:`UnknownNameError`)."""
        frames = self.compile()[1]
        if name not in frames:
            raise UnknownNameError("site", name, self.frame_names)
        return frames[name]

    def __repr__(self) -> str:
        return (
            f"KinematicModel({self.name!r}, dof={self.dof}, links={len(self.link_names)}, "
            f"sites={len(self._sites)})"
        )
