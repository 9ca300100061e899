"""``Embodiment``: a robot as data (names -> indices, limits, sites, keyframes) plus its FK.

Names are resolved once here; code downstream indexes 60-vectors through
:meth:`Embodiment.joint_index` / :meth:`Embodiment.group_indices` instead of hard-coded numbers.

Two ways in:

* :func:`load_primeu` / :meth:`Embodiment.from_yaml`: a robot folder with ``embodiment.yaml``
  (action order, groups, sites, limits incl. acceleration, keyframes) next to its URDF/MJCF.
* :meth:`Embodiment.from_urdf`: any URDF plus a small mapping YAML::

      robot: wuji_right                  # optional, default: the URDF robot name
      action_order: [j1, j2, ...]        # optional, default: groups concatenated, else URDF order
      groups: {hand: [j1, j2, ...]}      # optional
      sites:                             # name -> fixed frame on a link
        thumb_tip: {link: right_finger1_tip_link, pos: [0, 0, 0], quat_wxyz: [1, 0, 0, 0]}
      acceleration: 100.0                # rad/s^2, one number or {joint: value}; default inf
      keyframes: {home: {j1: 0.1}}       # a full vector in action order or a partial {joint: value}
      fixed_joints: {knee: 0.3}          # optional: movable joints held fixed (not in the action)
      mjcf: robot.xml                    # optional, relative to the mapping file
      scene: scene.xml                   # optional

Mimic joints (URDF ``<mimic>``) are not actuated: they are never in ``action_order`` and follow
their rule in FK. Zero-width-range joints are fixed (:attr:`Embodiment.frozen_joints`).

Position and velocity limits always come from the URDF ``<limit>`` tags.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from h2h.embodiment.generate import PRIMEU_DIR
from h2h.errors import ConfigError, EmbodimentError, UnknownNameError
from h2h.kinematics import NumpyFK, lie
from h2h.kinematics.model import KinematicModel
from h2h.kinematics.urdf import URDFRobot, parse_urdf

if TYPE_CHECKING:
    import torch

    from h2h.kinematics.torch_fk import TorchFK


@dataclass(frozen=True)
class SiteDef:
    """A named fixed frame on a link: ``pos`` [m] and ``quat_wxyz`` in the link frame."""

    name: str
    link: str
    pos: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]


def _load_yaml(path: Path) -> dict:
    import yaml

    if not path.is_file():
        raise ConfigError(f"{path} does not exist")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path} is not valid YAML: {err}") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a mapping at the top level")
    return data


def _vec(value: Any, n: int, what: str) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{what} must be {n} numbers, got {value!r}") from err
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ConfigError(f"{what} must be {n} finite numbers, got {value!r}")
    return v


class Embodiment:
    """A robot: action order, groups, sites, limits and keyframes, plus FK constructors.

    Attributes:
        name: robot name.
        dof: number of actuated joints (length of the action vector).
        action_order: joint names, one per action dimension.
        groups: group name -> joint names (each a subsequence of :attr:`action_order`).
        sites: site names.
        site_defs: site name -> :class:`SiteDef`.
        lower, upper: ``(dof,)`` position limits [rad].
        velocity_limit: ``(dof,)`` [rad/s]; acceleration_limit: ``(dof,)`` [rad/s^2];
        effort_limit: ``(dof,)`` [N m].
        keyframes: name -> ``(dof,)`` posture in action order.
        urdf_path, mjcf_path, scene_path: model files (``mjcf``/``scene`` may be ``None``).
    """

    def __init__(
        self,
        name: str,
        urdf_path: Path,
        action_order: Sequence[str],
        groups: Mapping[str, Sequence[str]],
        site_defs: Sequence[SiteDef],
        acceleration: Mapping[str, float] | float = math.inf,
        keyframes: Mapping[str, Any] | None = None,
        mjcf_path: Path | None = None,
        scene_path: Path | None = None,
        fixed_joints: Mapping[str, float] | None = None,
    ):
        self.name = name
        self.urdf_path = Path(urdf_path)
        self.mjcf_path = None if mjcf_path is None else Path(mjcf_path)
        self.scene_path = None if scene_path is None else Path(scene_path)
        self.fixed_joints = {str(k): float(v) for k, v in (fixed_joints or {}).items()}
        self._urdf = parse_urdf(self.urdf_path).with_frozen(self.fixed_joints)
        #: joints that do not move: ``(name, URDF type, value)`` (zero-width ranges, fixed_joints)
        self.frozen_joints: tuple[tuple[str, str, float], ...] = self._urdf.frozen
        # actuated joints only: mimic joints follow their rule (h2h.kinematics.model), and
        # zero-width-range joints were frozen to fixed ones by the URDF parser
        movable = {j.name: j for j in self._urdf.joints if j.movable and j.mimic is None}
        order = tuple(action_order)
        for n in order:
            if n not in movable:
                raise UnknownNameError("joint", n, movable)
        if len(set(order)) != len(order):
            raise EmbodimentError(f"{name}: action_order repeats joints")
        missing = [n for n in movable if n not in set(order)]
        if missing:
            raise EmbodimentError(f"{name}: action_order is missing movable URDF joints {missing}")
        self.action_order: tuple[str, ...] = order
        self.dof = len(order)
        self._index = {n: i for i, n in enumerate(order)}
        self.groups: dict[str, tuple[str, ...]] = {}
        for g, names in groups.items():
            for n in names:
                if n not in self._index:
                    raise UnknownNameError("joint", n, order)
            self.groups[str(g)] = tuple(names)
        links = set(self._urdf.links)
        self.site_defs: dict[str, SiteDef] = {}
        for s in site_defs:
            if s.link not in links:
                raise UnknownNameError("link", s.link, self._urdf.links)
            self.site_defs[s.name] = s
        self.sites: tuple[str, ...] = tuple(self.site_defs)
        self.lower = np.array([movable[n].lower for n in order], dtype=float)
        self.upper = np.array([movable[n].upper for n in order], dtype=float)
        self.velocity_limit = np.array([movable[n].velocity for n in order], dtype=float)
        self.effort_limit = np.array([movable[n].effort for n in order], dtype=float)
        if isinstance(acceleration, Mapping):
            for n in acceleration:
                if n not in self._index:
                    raise UnknownNameError("joint", n, order)
            acc = [float(acceleration.get(n, math.inf)) for n in order]
        else:
            acc = [float(acceleration)] * self.dof
        self.acceleration_limit = np.array(acc, dtype=float)
        self.keyframes: dict[str, np.ndarray] = {}
        for k, v in (keyframes or {}).items():
            self.keyframes[str(k)] = self._keyframe(str(k), v)
        for a in (self.lower, self.upper, self.velocity_limit, self.acceleration_limit, self.effort_limit):
            a.setflags(write=False)

    def _keyframe(self, key: str, value: Any) -> np.ndarray:
        if isinstance(value, Mapping):
            q = np.clip(np.zeros(self.dof), self.lower, self.upper)
            for n, x in value.items():
                q[self.joint_index(n)] = float(x)
        else:
            q = np.array(_vec(value, self.dof, f"keyframe {key!r}"))
        q.setflags(write=False)
        return q

    # --- names -> indices ----------------------------------------------------------------------
    def joint_index(self, name: str) -> int:
        """Index of joint ``name`` in the action vector (unknown -> :class:`UnknownNameError`)."""
        if name not in self._index:
            raise UnknownNameError("joint", name, self.action_order)
        return self._index[name]

    def group_indices(self, group: str) -> np.ndarray:
        """``(n,)`` int indices of ``group``'s joints in the action vector."""
        if group not in self.groups:
            raise UnknownNameError("group", group, self.groups)
        return np.array([self._index[n] for n in self.groups[group]], dtype=np.int64)

    def site(self, name: str) -> SiteDef:
        """The :class:`SiteDef` called ``name`` (unknown -> :class:`UnknownNameError`)."""
        if name not in self.site_defs:
            raise UnknownNameError("site", name, self.sites)
        return self.site_defs[name]

    # --- kinematics ----------------------------------------------------------------------------
    @functools.cached_property
    def model(self) -> KinematicModel:
        """The URDF as a :class:`h2h.kinematics.KinematicModel` with this embodiment's sites.

        Where the URDF already carries a site as a massless fixed leaf link of the same name (the
        PrimeU files do, so Pinocchio sees the frames), that link is dropped and the site is
        attached to its parent link with the pose from the embodiment file.
        """

        robot = self._urdf
        site_links = {
            j.child
            for j in robot.joints
            if j.type == "fixed"
            and j.child in self.site_defs
            and not any(k.parent == j.child for k in robot.joints)
        }
        for j in robot.joints:
            if j.child in site_links:
                self._check_site_link(j)
        if site_links:
            robot = URDFRobot(
                robot.name,
                tuple(n for n in robot.links if n not in site_links),
                tuple(j for j in robot.joints if j.child not in site_links),
                robot.source,
            )
        model = KinematicModel(robot)
        for s in self.site_defs.values():
            if s.name == s.link and s.pos == (0.0, 0.0, 0.0) and s.quat_wxyz == (1.0, 0.0, 0.0, 0.0):
                continue  # the site is the link frame of the same name (e.g. G1's `pelvis`)
            model.add_site(s.name, s.link, s.pos, s.quat_wxyz)
        return model

    def _check_site_link(self, joint) -> None:  # noqa: ANN001 - h2h.kinematics.urdf.URDFJoint
        """The URDF's fixed site link must sit where the embodiment file puts the site."""

        s = self.site_defs[joint.child]
        R_urdf = lie.rpy_to_matrix(np.array(joint.origin_rpy))
        R_yaml = lie.quat_to_matrix(lie.quat_normalize(np.array(s.quat_wxyz)))
        if (
            joint.parent != s.link
            or np.abs(np.array(joint.origin_xyz) - s.pos).max() > 1e-9
            or np.abs(R_urdf - R_yaml).max() > 1e-9
        ):
            raise EmbodimentError(
                f"{self.urdf_path}: site link {s.name!r} (on {joint.parent!r}) does not match the embodiment "
                f"file's site (on {s.link!r}, pos {s.pos}, quat_wxyz {s.quat_wxyz}); regenerate the files "
                "(`h2h robot build`) or fix the mapping"
            )

    def fk(self, sites: Sequence[str] | None = None) -> NumpyFK:
        """Batched numpy FK over ``q`` in :attr:`action_order` (all sites by default)."""

        return NumpyFK(
            self.model, joint_order=self.action_order, sites=self.sites if sites is None else sites
        )

    def torch_fk(
        self,
        dtype: torch.dtype | None = None,
        device: str | torch.device = "cpu",
        sites: Sequence[str] | None = None,
    ) -> TorchFK:
        """Differentiable torch FK over ``q`` in :attr:`action_order` (float64 by default)."""
        import torch

        from h2h.kinematics.torch_fk import TorchFK  # lazy: torch

        return TorchFK(
            self.model,
            joint_order=self.action_order,
            sites=self.sites if sites is None else sites,
            dtype=torch.float64 if dtype is None else dtype,
            device=device,
        )

    # --- summaries -----------------------------------------------------------------------------
    def info(self) -> dict:
        """The payload of ``h2h robot info --json``."""
        return {
            "name": self.name,
            "dof": self.dof,
            "action_order": list(self.action_order),
            "groups": {g: list(n) for g, n in self.groups.items()},
            "sites": list(self.sites),
            "files": {
                "urdf": str(self.urdf_path),
                "mjcf": None if self.mjcf_path is None else str(self.mjcf_path),
                "scene": None if self.scene_path is None else str(self.scene_path),
            },
            "keyframes": list(self.keyframes),
            "mimic_joints": {
                n: {"follows": a, "multiplier": m, "offset": o} for n, (a, m, o) in self.model.mimic.items()
            },
            "frozen_joints": {n: {"type": t, "value": v} for n, t, v in self.frozen_joints},
        }

    def __repr__(self) -> str:
        return (
            f"Embodiment({self.name!r}, dof={self.dof}, groups={list(self.groups)}, sites={len(self.sites)})"
        )

    # --- constructors --------------------------------------------------------------------------
    @classmethod
    def from_yaml(cls, embodiment_yaml: str | os.PathLike) -> Embodiment:
        """Load a robot folder's ``embodiment.yaml`` (files relative to it)."""
        path = Path(embodiment_yaml)
        data = _load_yaml(path)
        files = data.get("files") or {}
        if "urdf" not in files:
            raise ConfigError(f"{path}: 'files: {{urdf: ...}}' is required")
        root = path.parent
        limits = data.get("limits") or {}
        return cls(
            name=str(data.get("robot", root.name)),
            urdf_path=root / files["urdf"],
            action_order=list(data.get("action_order") or []),
            groups=data.get("groups") or {},
            site_defs=_parse_sites(data.get("sites") or {}, path),
            acceleration={n: float(v["acceleration"]) for n, v in limits.items() if "acceleration" in v},
            keyframes=data.get("keyframes") or {},
            mjcf_path=root / files["mjcf"] if files.get("mjcf") else None,
            scene_path=root / files["scene"] if files.get("scene") else None,
            fixed_joints=data.get("fixed_joints") or {},
        )

    @classmethod
    def from_urdf(cls, urdf_path: str | os.PathLike, mapping_yaml: str | os.PathLike) -> Embodiment:
        """Any robot: a URDF plus a mapping YAML of groups and sites (module docstring)."""

        mpath = Path(mapping_yaml)
        data = _load_yaml(mpath)
        urdf = parse_urdf(urdf_path).with_frozen(data.get("fixed_joints") or {})
        groups = data.get("groups") or {}
        if not isinstance(groups, Mapping):
            raise ConfigError(f"{mpath}: 'groups' must map group names to joint lists")
        order = data.get("action_order")
        if order is None:
            order = (
                [n for names in groups.values() for n in names]
                if groups
                else [j.name for j in urdf.joints if j.movable and j.mimic is None]
            )
        acc = data.get("acceleration", math.inf)
        root = mpath.parent
        return cls(
            name=str(data.get("robot", urdf.name)),
            urdf_path=Path(urdf_path),
            action_order=list(order),
            groups=groups,
            site_defs=_parse_sites(data.get("sites") or {}, mpath),
            acceleration=acc if isinstance(acc, Mapping) else float(acc),
            keyframes=data.get("keyframes") or {},
            mjcf_path=root / data["mjcf"] if data.get("mjcf") else None,
            scene_path=root / data["scene"] if data.get("scene") else None,
            fixed_joints=data.get("fixed_joints") or {},
        )


def _parse_sites(raw: Mapping, where: Path) -> list[SiteDef]:
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: 'sites' must map site names to {{link, pos, quat_wxyz}}")
    out = []
    for name, s in raw.items():
        if not isinstance(s, Mapping) or "link" not in s:
            raise ConfigError(f"{where}: site {name!r} needs at least 'link'")
        pos = _vec(s.get("pos", (0.0, 0.0, 0.0)), 3, f"{where}: site {name!r} pos")
        quat = _vec(s.get("quat_wxyz", (1.0, 0.0, 0.0, 0.0)), 4, f"{where}: site {name!r} quat_wxyz")
        out.append(SiteDef(str(name), str(s["link"]), pos, quat))  # type: ignore[arg-type]
    return out


@functools.cache
def load_primeu() -> Embodiment:
    """The checked-in PrimeU-compatible 60-DoF model (``h2h/robots/primeu``), cached."""

    path = PRIMEU_DIR / "embodiment.yaml"
    if not path.is_file():
        raise EmbodimentError(f"{path} is missing; run `h2h robot build` to generate the PrimeU files")
    return Embodiment.from_yaml(path)
