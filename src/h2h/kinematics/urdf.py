"""Minimal URDF parser: the kinematic tree only (links, joints, origins, axes, limits).

Supported joint types: ``revolute``, ``continuous``, ``prismatic``, ``fixed``. ``floating`` and
``planar`` joints are rejected with :class:`~h2h.errors.URDFError` (model a free base as a
fixed base plus explicit joints instead). Visuals, collisions, inertials, transmissions and
``<mujoco>`` extensions are ignored.

Two real-file conventions are handled here, once, so every consumer sees a plain tree:

- ``<mimic joint=J multiplier=m offset=o>``: the joint follows ``q = m q_J + o`` (kept as a
  movable joint with :attr:`URDFJoint.mimic` set; the kinematic model removes it from the
  actuated joints and applies the rule; mimics of mimics are resolved transitively there).
- a revolute/prismatic joint with a zero-width range (``lower == upper``, e.g. the
  ``*_tip_joint``s of the Unitree G1/BrainCo description) cannot move: it is turned into a
  ``fixed`` joint whose origin includes the motion at that value, and listed in
  :attr:`URDFRobot.frozen` (name, original type, value) so tools can report it.

Frames: a joint's ``origin`` is the pose of the joint frame in the parent link frame,
``T_parent_joint = [R(rpy) | xyz]`` with ``R(rpy) = Rz(yaw) Ry(pitch) Rx(roll)``. The child link
frame equals the joint frame moved by the joint: ``T_joint_child(q) = Rot(axis, q)`` (revolute)
or ``Trans(axis * q)`` (prismatic), ``axis`` given in the joint frame.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import h2h.kinematics.lie as lie
from h2h.errors import URDFError

SUPPORTED_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed")
MOVABLE_JOINT_TYPES = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class URDFJoint:
    """One URDF joint.

    Attributes:
        name: joint name.
        type: one of :data:`SUPPORTED_JOINT_TYPES`.
        parent, child: link names.
        origin_xyz: ``(3,)`` position of the joint frame in the parent link frame [m].
        origin_rpy: ``(3,)`` URDF roll-pitch-yaw of the joint frame [rad].
        axis: ``(3,)`` unit joint axis in the joint frame (``(1, 0, 0)`` when absent).
        lower, upper: position limits [rad] or [m]; ``-inf``/``inf`` for continuous joints or
            when the URDF gives none.
        velocity: velocity limit [rad/s] or [m/s]; ``inf`` when absent.
        effort: effort limit [N m] or [N]; ``inf`` when absent.
        mimic: ``(joint, multiplier, offset)`` when the joint follows ``q = m q_joint + o``.
    """

    name: str
    type: str
    parent: str
    child: str
    origin_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    origin_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    effort: float = math.inf
    mimic: tuple[str, float, float] | None = None

    @property
    def movable(self) -> bool:
        """True for revolute, continuous and prismatic joints."""
        return self.type in MOVABLE_JOINT_TYPES


@dataclass(frozen=True)
class URDFRobot:
    """The parsed kinematic content of a URDF.

    Attributes:
        name: the ``<robot name=...>``.
        links: link names in file order.
        joints: joints in file order.
        source: the file it came from (``"<string>"`` when parsed from text).
        frozen: ``(name, original type, value)`` of zero-width-range joints turned into fixed
            joints (module docstring).
    """

    name: str
    links: tuple[str, ...]
    joints: tuple[URDFJoint, ...]
    source: str = "<string>"
    frozen: tuple[tuple[str, str, float], ...] = ()

    def with_frozen(self, values: dict[str, float]) -> URDFRobot:
        """This robot with the movable joints ``values`` (name -> position) made fixed there.

        Raises:
            URDFError: a name is not a movable joint, or another joint mimics it.
        """
        by_name = {j.name: j for j in self.joints}
        for n in values:
            if n not in by_name or not by_name[n].movable:
                raise URDFError(f"{self.source}: cannot fix {n!r}: not a movable joint")
            users = [j.name for j in self.joints if j.mimic is not None and j.mimic[0] == n]
            if users:
                raise URDFError(f"{self.source}: cannot fix {n!r}: joints {users} mimic it")
        if not values:
            return self
        joints = tuple(freeze_joint(j, float(values[j.name])) if j.name in values else j for j in self.joints)
        frozen = self.frozen + tuple((n, by_name[n].type, float(v)) for n, v in values.items())
        return URDFRobot(self.name, self.links, joints, self.source, frozen)

    @property
    def mimic_joints(self) -> tuple[URDFJoint, ...]:
        """The joints with a ``<mimic>`` rule, file order."""
        return tuple(j for j in self.joints if j.mimic is not None)


def _floats(text: str | None, n: int, default: tuple[float, ...], what: str, src: str) -> tuple[float, ...]:
    if text is None:
        return default
    parts = text.split()
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise URDFError(f"{src}: {what}={text!r} is not {n} numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise URDFError(f"{src}: {what}={text!r} must be {n} finite numbers")
    return vals


def _limit(el: ET.Element | None, key: str, default: float, what: str, src: str) -> float:
    if el is None or el.get(key) is None:
        return default
    try:
        return float(el.get(key))
    except ValueError:
        raise URDFError(f"{src}: {what} {key}={el.get(key)!r} is not a number") from None


def parse_urdf(source: str | os.PathLike) -> URDFRobot:  # noqa: C901 - one pass over the URDF elements, a short branch per element kind
    """Parse a URDF file (a path) or URDF text (a string starting with ``<``).

    Args:
        source: path to a ``.urdf`` file, or the XML text itself.

    Returns:
        The :class:`URDFRobot`.

    Raises:
        URDFError: the file is missing or not XML, a joint type is unsupported (floating,
            planar) or unknown, a joint references an undefined link, or numbers are malformed.
    """
    text_given = isinstance(source, str) and source.lstrip().startswith("<")
    src = "<string>" if text_given else str(source)
    try:
        root = ET.fromstring(source) if text_given else ET.parse(Path(source)).getroot()
    except FileNotFoundError:
        raise URDFError(f"URDF file not found: {src}") from None
    except ET.ParseError as e:
        raise URDFError(f"{src} is not valid XML: {e}") from None
    if root.tag != "robot":
        raise URDFError(f"{src}: root element is <{root.tag}>, expected <robot>")

    links = tuple(el.get("name", "") for el in root.findall("link"))
    if any(not n for n in links):
        raise URDFError(f"{src}: a <link> has no name")
    dup = {n for n in links if links.count(n) > 1}
    if dup:
        raise URDFError(f"{src}: duplicate link names {sorted(dup)}")
    link_set = set(links)

    joints: list[URDFJoint] = []
    frozen: list[tuple[str, str, float]] = []
    for el in root.findall("joint"):
        name = el.get("name", "")
        jtype = el.get("type", "")
        where = f"{src}: joint {name!r}"
        if not name:
            raise URDFError(f"{src}: a <joint> has no name")
        if jtype in ("floating", "planar"):
            raise URDFError(
                f"{where} has type {jtype!r}, which h2h does not support; supported types are "
                f"{', '.join(SUPPORTED_JOINT_TYPES)} (model a free base as a fixed base, and a planar "
                "joint as two prismatic + one revolute joint)"
            )
        if jtype not in SUPPORTED_JOINT_TYPES:
            raise URDFError(
                f"{where} has unknown type {jtype!r}; supported: {', '.join(SUPPORTED_JOINT_TYPES)}"
            )
        parent_el, child_el = el.find("parent"), el.find("child")
        if parent_el is None or child_el is None:
            raise URDFError(f"{where} needs both <parent link=...> and <child link=...>")
        parent, child = parent_el.get("link", ""), child_el.get("link", "")
        for role, ln in (("parent", parent), ("child", child)):
            if ln not in link_set:
                raise URDFError(f"{where}: {role} link {ln!r} is not defined by any <link>")
        origin = el.find("origin")
        xyz = _floats(
            origin.get("xyz") if origin is not None else None, 3, (0.0, 0.0, 0.0), "origin xyz", where
        )
        rpy = _floats(
            origin.get("rpy") if origin is not None else None, 3, (0.0, 0.0, 0.0), "origin rpy", where
        )
        axis_el = el.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else None, 3, (1.0, 0.0, 0.0), "axis", where)
        norm = math.sqrt(sum(a * a for a in axis))
        if jtype != "fixed" and norm < 1e-12:
            raise URDFError(f"{where}: axis {axis} has zero length")
        axis = tuple(a / norm for a in axis) if norm > 0 else axis
        lim = el.find("limit")
        lower, upper = -math.inf, math.inf
        if jtype in ("revolute", "prismatic"):
            lower = _limit(lim, "lower", -math.inf, "limit", where)
            upper = _limit(lim, "upper", math.inf, "limit", where)
            if lower > upper:
                raise URDFError(f"{where}: limit lower={lower} > upper={upper}")
        joint = URDFJoint(
            name=name,
            type=jtype,
            parent=parent,
            child=child,
            origin_xyz=xyz,  # type: ignore[arg-type]
            origin_rpy=rpy,  # type: ignore[arg-type]
            axis=axis,  # type: ignore[arg-type]
            lower=lower,
            upper=upper,
            velocity=_limit(lim, "velocity", math.inf, "limit", where),
            effort=_limit(lim, "effort", math.inf, "limit", where),
            mimic=_mimic(el.find("mimic"), where) if jtype != "fixed" else None,
        )
        if joint.movable and math.isfinite(lower) and lower == upper:
            frozen.append((name, jtype, lower))
            joint = freeze_joint(joint, lower)
        joints.append(joint)
    names = [j.name for j in joints]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise URDFError(f"{src}: duplicate joint names {sorted(dup)}")
    by_name = {j.name: j for j in joints}
    for j in joints:
        if j.mimic is None:
            continue
        if j.mimic[0] not in by_name or not by_name[j.mimic[0]].movable:
            raise URDFError(
                f"{src}: joint {j.name!r} mimics {j.mimic[0]!r}, which is not a movable joint of this URDF"
            )
        if by_name[j.mimic[0]].type != j.type and "prismatic" in (j.type, by_name[j.mimic[0]].type):
            raise URDFError(f"{src}: joint {j.name!r} ({j.type}) mimics {j.mimic[0]!r} of another kind")
    return URDFRobot(
        name=root.get("name", ""), links=links, joints=tuple(joints), source=src, frozen=tuple(frozen)
    )


def _mimic(el: ET.Element | None, where: str) -> tuple[str, float, float] | None:
    """``(joint, multiplier, offset)`` of a ``<mimic>`` element (URDF defaults 1 and 0)."""
    if el is None:
        return None
    target = el.get("joint", "")
    if not target:
        raise URDFError(f"{where}: <mimic> needs joint=...")
    m = _limit(el, "multiplier", 1.0, "mimic", where)
    o = _limit(el, "offset", 0.0, "mimic", where)
    if not (math.isfinite(m) and math.isfinite(o)):
        raise URDFError(f"{where}: mimic multiplier/offset must be finite")
    return (target, m, o)


def freeze_joint(joint: URDFJoint, value: float) -> URDFJoint:
    """A fixed joint whose origin is ``joint``'s origin moved by ``value`` about/along its axis."""
    R = lie.rpy_to_matrix(np.array(joint.origin_rpy))
    a = np.array(joint.axis)
    xyz = np.array(joint.origin_xyz)
    if joint.type == "prismatic":
        xyz = xyz + R @ (a * value)
    else:
        R = R @ lie.so3_exp(a * value)
    return URDFJoint(
        name=joint.name,
        type="fixed",
        parent=joint.parent,
        child=joint.child,
        origin_xyz=tuple(float(v) for v in xyz),  # type: ignore[arg-type]
        origin_rpy=tuple(float(v) for v in lie.matrix_to_rpy(R)),  # type: ignore[arg-type]
        axis=joint.axis,
    )
