"""Build a robot folder from a third-party URDF and an h2h mapping YAML (no hand edits).

``h2h robot install NAME --from DIR`` (and the registry on first use) runs :func:`install_robot`:

1. **URDF**: the description's URDF is copied unchanged; its ``meshes/`` folder is linked (or
   copied with ``copy_meshes``), so mesh paths relative to the URDF keep working.
2. **MJCF** (``NAME.xml``): MuJoCo compiles a *derived* URDF in which the mapping's
   ``fixed_joints`` (e.g. legs at a standing posture) and the parser's frozen zero-width joints are
   ``fixed`` with the motion folded into the origin, mesh paths kept relative; the result is saved
   with ``mj_saveLastXML`` and then given the mapping's sites (``<site>``; camera-like sites also
   a ``<camera>``), one position actuator per action joint (ctrlrange = joint range), one joint
   equality per mimic joint (``q = m q_src + o``), and the ``home`` keyframe.
3. **scene.xml**: includes the robot and adds a floor at the lowest geom point of the standing
   posture, lights and the ``front``/``side`` cameras. When the robot's meshes are dense (the G1's
   STL files hold 0.65 M triangles: about 1 s of CPU per software-rendered frame), the scene
   includes a render copy ``NAME_render.xml`` whose meshes are decimated into ``meshes_render/``
   (:func:`render_meshes`, at most ``RENDER_MESH_FACES`` triangles each); ``NAME.xml`` keeps the
   original meshes (measurements, floor height).
4. **embodiment.yaml**: action order (the mapping's ``action_groups`` concatenated), groups,
   sites, fixed joints, limits (URDF position/velocity/effort; acceleration from the mapping) with
   their source, keyframes. :meth:`h2h.embodiment.Embodiment.from_yaml` loads it.

Everything is written into a temporary folder and renamed into place (:func:`h2h.atomic.atomic_dir`).
"""

from __future__ import annotations

import math
import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import fast_simplification
import numpy as np

from h2h.atomic import atomic_dir
from h2h.embodiment.embodiment import Embodiment, _load_yaml, _parse_sites
from h2h.embodiment.generate import scene_xml
from h2h.errors import ConfigError, EmbodimentError
from h2h.kinematics.urdf import freeze_joint, parse_urdf
from h2h.mujoco_env import import_mujoco

MAPPING_FILE = "mapping.yaml"
CAMERA_SITES = ("ego_camera", "left_wrist_camera", "right_wrist_camera")


def _f(x: float) -> str:
    s = f"{float(x):.12g}"
    return "0" if s in ("-0", "0") else s


def load_mapping(path: str | os.PathLike) -> dict:
    """Read and check a mapping YAML (``robot``, ``source.urdf``, ``groups``, ``sites`` required)."""

    path = Path(path)
    data = _load_yaml(path)
    for key in ("robot", "source", "groups", "sites"):
        if key not in data:
            raise ConfigError(f"{path}: mapping needs '{key}'")
    if not isinstance(data["source"], dict) or "urdf" not in data["source"]:
        raise ConfigError(f"{path}: 'source: {{urdf: FILE}}' is required")
    return data


def _action_order(mapping: dict) -> list[str]:
    groups = mapping["groups"]
    names = mapping.get("action_groups") or list(groups)
    for g in names:
        if g not in groups:
            raise ConfigError(f"mapping {mapping['robot']!r}: action_groups names unknown group {g!r}")
    return [j for g in names for j in groups[g]]


def _derived_urdf(urdf_path: Path, fixed: dict[str, float]) -> ET.ElementTree:
    """The URDF XML with ``fixed`` joints and zero-width joints turned fixed (origins folded)."""
    robot = parse_urdf(urdf_path)
    frozen = {n: v for n, _, v in robot.frozen}
    by_name = {j.name: j for j in robot.joints}
    for n in fixed:
        if n not in by_name or not by_name[n].movable:
            raise ConfigError(f"{urdf_path}: fixed_joints names {n!r}, which is not a movable joint")
    tree = ET.parse(urdf_path)
    raw = {el.get("name"): el for el in tree.getroot().findall("joint")}
    for name, value in {**frozen, **fixed}.items():
        el = raw[name]
        j = by_name[name]
        if name in frozen:  # the parser already folded it
            xyz, rpy = j.origin_xyz, j.origin_rpy
        else:
            fj = freeze_joint(j, float(value))
            xyz, rpy = fj.origin_xyz, fj.origin_rpy
        el.set("type", "fixed")
        for tag in ("limit", "mimic", "axis", "dynamics"):
            for sub in el.findall(tag):
                el.remove(sub)
        origin = el.find("origin")
        if origin is None:
            origin = ET.SubElement(el, "origin")
        origin.set("xyz", " ".join(repr(float(v)) for v in xyz))
        origin.set("rpy", " ".join(repr(float(v)) for v in rpy))
    for mj in tree.getroot().findall("mujoco"):
        tree.getroot().remove(mj)
    mj = ET.SubElement(tree.getroot(), "mujoco")
    ET.SubElement(
        mj, "compiler", strippath="false", fusestatic="false", discardvisual="false", balanceinertia="true"
    )
    return tree


def _full_precision(root: ET.Element, m) -> None:  # noqa: ANN001 - mujoco.MjModel
    """Rewrite body poses and joint axes from the compiled model in full precision
    (``mj_saveLastXML`` rounds them to ~7 digits, which moves a fingertip by ~1e-7 m)."""
    r = lambda v: " ".join(repr(float(x)) for x in v)  # noqa: E731
    for el in root.iter("body"):
        b = m.body(el.get("name"))
        el.set("pos", r(b.pos))
        el.set("quat", r(b.quat))
    for el in root.iter("joint"):
        if el.get("name") and el.get("joint1") is None and el.get("type") != "free":
            j = m.joint(el.get("name"))
            el.set("pos", r(j.pos))
            el.set("axis", r(j.axis))


def _body_map(root: ET.Element) -> dict[str, ET.Element]:
    return {b.get("name"): b for b in root.iter("body")}


def _add_sites(mj_root: ET.Element, emb) -> None:  # noqa: ANN001 - Embodiment
    bodies = _body_map(mj_root)
    world = mj_root.find("worldbody")
    for s in emb.site_defs.values():
        parent = bodies.get(s.link)
        if parent is None:
            if s.link != emb.model.root_link:
                raise EmbodimentError(f"MJCF has no body {s.link!r} for site {s.name!r}")
            parent = world
        attrs = {
            "name": s.name,
            "pos": " ".join(_f(x) for x in s.pos),
            "quat": " ".join(_f(x) for x in s.quat_wxyz),
        }
        ET.SubElement(parent, "site", size="0.005", rgba="1 0.4 0 0.5", group="4", **attrs)
        if s.name in CAMERA_SITES:
            ET.SubElement(parent, "camera", fovy="58", **attrs)


def _add_actuators_equalities_key(mj_root: ET.Element, emb, mimic: dict) -> None:  # noqa: ANN001
    act = ET.SubElement(mj_root, "actuator")
    for i, n in enumerate(emb.action_order):
        lo, hi = emb.lower[i], emb.upper[i]
        eff = emb.effort_limit[i]
        attrs = {"name": n, "joint": n, "kp": "50", "ctrlrange": f"{_f(lo)} {_f(hi)}"}
        if math.isfinite(eff):
            attrs["forcerange"] = f"{_f(-eff)} {_f(eff)}"
        ET.SubElement(act, "position", **attrs)
    # MuJoCo's URDF import already writes <mimic> as joint equalities; add the ones it did not
    have = {el.get("joint1") for el in mj_root.iter("joint") if el.get("joint2")}
    missing = {n: v for n, v in mimic.items() if n not in have}
    if missing:
        eq = mj_root.find("equality")
        eq = ET.SubElement(mj_root, "equality") if eq is None else eq
        for n, (src, m, o) in missing.items():
            ET.SubElement(
                eq, "joint", name=f"{n}_mimic", joint1=n, joint2=src, polycoef=f"{_f(o)} {_f(m)} 0 0 0"
            )


def _write_keyframes(mj_path: Path, emb, mimic: dict) -> None:  # noqa: ANN001
    """Append ``<keyframe>`` with full qpos vectors (mimic joints at their rule)."""
    mujoco = import_mujoco()

    m = mujoco.MjModel.from_xml_path(str(mj_path))
    root = ET.parse(mj_path).getroot()
    kf = ET.SubElement(root, "keyframe")
    for name, q in emb.keyframes.items():
        qpos = m.qpos0.copy()
        vals = dict(zip(emb.action_order, q, strict=True))
        for n, (src, mult, off) in mimic.items():
            vals[n] = mult * vals[src] + off
        for n, v in vals.items():
            qpos[m.joint(n).qposadr[0]] = v
        ctrl = np.asarray(q, float)
        ET.SubElement(
            kf, "key", name=name, qpos=" ".join(_f(v) for v in qpos), ctrl=" ".join(_f(v) for v in ctrl)
        )
    ET.indent(root)
    mj_path.write_text(ET.tostring(root, encoding="unicode") + "\n")


def _floor_z(mj_path: Path) -> float:
    """Lowest geom point of the robot at its compiled posture (legs standing) [m]."""
    mujoco = import_mujoco()

    m = mujoco.MjModel.from_xml_path(str(mj_path))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    z = math.inf
    for g in range(m.ngeom):
        if int(m.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_MESH):
            mid = int(m.geom_dataid[g])
            a, k = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
            v = m.mesh_vert[a : a + k] @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
            z = min(z, float(v[:, 2].min()))
        else:
            z = min(z, float(d.geom_xpos[g][2] - m.geom_rbound[g]))
    return z


#: Triangles per mesh in the render copy (``meshes_render/``); denser meshes are decimated.
RENDER_MESH_FACES = 1500
_STL_FACET = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _read_binary_stl(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """``(vertices (V, 3), faces (F, 3))`` of a binary STL, or ``None`` for an ASCII/odd file."""
    b = path.read_bytes()
    if len(b) < 84:
        return None
    n = int(np.frombuffer(b, np.uint32, 1, 80)[0])
    if len(b) != 84 + 50 * n:  # ASCII STL (or a truncated file): left as it is
        return None
    tri = np.frombuffer(b, _STL_FACET, n, 84)["v"].reshape(-1, 3).astype(np.float64)
    v, inv = np.unique(tri, axis=0, return_inverse=True)
    return v, inv.reshape(-1, 3)


def _write_binary_stl(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    tri = v[f]  # (F, 3, 3)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    rec = np.zeros(len(f), _STL_FACET)
    rec["n"], rec["v"] = nrm, tri
    header = b"h2h render mesh (decimated)".ljust(80, b" ")
    path.write_bytes(header + np.uint32(len(f)).tobytes() + rec.tobytes())


def render_meshes(folder: Path, mj_path: Path, max_faces: int = RENDER_MESH_FACES) -> str:
    """Write ``NAME_render.xml``: ``mj_path`` with every mesh over ``max_faces`` triangles replaced
    by a quadric-decimated copy in ``folder/meshes_render/`` (visual only: the robot's geometry for
    FK, sites and measurements stays in ``mj_path``). Returns the file the scene includes (the
    MJCF itself when no mesh needed it)."""
    root = ET.parse(mj_path).getroot()
    out = folder / "meshes_render"
    changed = False
    for mesh in root.iter("mesh"):
        file = mesh.get("file")
        src = folder / file if file else None
        mesh_data = _read_binary_stl(src) if src is not None and src.suffix.lower() == ".stl" else None
        if mesh_data is None or len(mesh_data[1]) <= max_faces:
            continue
        v, f = mesh_data
        v2, f2 = fast_simplification.simplify(
            v.astype(np.float32), f.astype(np.int32), target_reduction=1.0 - max_faces / len(f)
        )
        out.mkdir(exist_ok=True)
        dst = out / (Path(file).stem + ".stl")
        _write_binary_stl(dst, np.asarray(v2, float), np.asarray(f2, np.int64))
        mesh.set("file", str(dst.relative_to(folder)))
        changed = True
    if not changed:
        return mj_path.name
    name = f"{mj_path.stem}_render.xml"
    ET.indent(root)
    (folder / name).write_text(ET.tostring(root, encoding="unicode") + "\n")
    return name


def render_scene(name: str, floor_z: float, include: str | None = None) -> str:
    """scene.xml: the robot (``include``, default ``NAME.xml``), a floor under its feet, lights
    and the ``front``/``side`` cameras."""
    mid = 0.5 * (floor_z + 0.5)
    return scene_xml(name, "generated by `h2h robot install`; do not edit by hand", center_z=_f(mid),
                     extent="1.6", floor_z=_f(floor_z), camera_z="0.6", include=include)


def embodiment_dict(mapping: dict, urdf_name: str, emb) -> dict:  # noqa: ANN001 - Embodiment
    """The content of the generated embodiment.yaml."""
    src = mapping.get("limits_source", "URDF <limit>")
    return {
        "h2h_embodiment": 1,
        "robot": mapping["robot"],
        "comment": "generated by `h2h robot install` from the mapping YAML and the URDF; do not edit by hand",
        "files": {"urdf": urdf_name, "mjcf": f"{mapping['robot']}.xml", "scene": "scene.xml"},
        "base_frame": mapping.get("base_frame", ""),
        "source": dict(mapping["source"]),
        "dof": emb.dof,
        "action_order": list(emb.action_order),
        "groups": {g: list(v) for g, v in emb.groups.items()},
        "fixed_joints": {k: float(v) for k, v in (mapping.get("fixed_joints") or {}).items()},
        "sites": {
            s.name: {
                "link": s.link,
                "pos": [float(x) for x in s.pos],
                "quat_wxyz": [float(x) for x in s.quat_wxyz],
            }
            for s in emb.site_defs.values()
        },
        "limits": {
            n: {
                "lower": float(emb.lower[i]),
                "upper": float(emb.upper[i]),
                "velocity": float(emb.velocity_limit[i]),
                "acceleration": float(emb.acceleration_limit[i]),
                "effort": float(emb.effort_limit[i]),
                "source": src,
            }
            for i, n in enumerate(emb.action_order)
        },
        "keyframes": {k: [float(x) for x in v] for k, v in emb.keyframes.items()},
    }


def _acceleration(mapping: dict, urdf_path: Path, order: list[str], fixed: dict) -> dict[str, float]:
    robot = parse_urdf(urdf_path).with_frozen(fixed)
    vel = {j.name: j.velocity for j in robot.joints}
    t = mapping.get("acceleration_time_s")
    if t is None:
        acc = mapping.get("acceleration", math.inf)
        return dict(acc) if isinstance(acc, dict) else {n: float(acc) for n in order}
    return {n: float(vel[n]) / float(t) for n in order}


def install_robot(
    mapping_path: str | os.PathLike,
    source_dir: str | os.PathLike,
    dest_root: str | os.PathLike,
    copy_meshes: bool = False,
) -> Path:
    """Build ``dest_root/<robot>/`` from a mapping YAML and a description folder (module docstring).

    Returns:
        The robot folder (holding ``embodiment.yaml``).

    Raises:
        ConfigError: the mapping or source folder is incomplete.
    """
    mujoco = import_mujoco()
    import yaml

    mapping_path = Path(mapping_path)
    mapping = load_mapping(mapping_path)
    name = str(mapping["robot"])
    src = Path(source_dir)
    urdf_src = src / mapping["source"]["urdf"]
    if not urdf_src.is_file():
        raise ConfigError(
            f"{urdf_src} does not exist; pass the folder that holds {mapping['source']['urdf']} (--from)"
        )
    meshes = src / mapping["source"].get("meshes", "meshes")
    fixed = {k: float(v) for k, v in (mapping.get("fixed_joints") or {}).items()}
    order = _action_order(mapping)
    dest = Path(dest_root) / name
    dest.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(dest) as tmp:
        urdf_name = urdf_src.name
        shutil.copyfile(urdf_src, tmp / urdf_name)
        if meshes.is_dir():
            if copy_meshes:
                shutil.copytree(meshes, tmp / meshes.name)
            else:
                (tmp / meshes.name).symlink_to(meshes.resolve(), target_is_directory=True)
        emb = Embodiment(
            name=name,
            urdf_path=tmp / urdf_name,
            action_order=order,
            groups=mapping["groups"],
            site_defs=_parse_sites(mapping["sites"], mapping_path),
            acceleration=_acceleration(mapping, urdf_src, order, fixed),
            keyframes=mapping.get("keyframes") or {},
            fixed_joints=fixed,
        )
        derived = _derived_urdf(tmp / urdf_name, fixed)
        derived_path = tmp / f".{name}.derived.urdf"
        derived.write(derived_path)
        m = mujoco.MjModel.from_xml_path(str(derived_path))
        mj_path = tmp / f"{name}.xml"
        mujoco.mj_saveLastXML(str(mj_path), m)
        derived_path.unlink()
        root = ET.parse(mj_path).getroot()
        root.set("model", name)
        _full_precision(root, m)
        _add_sites(root, emb)
        _add_actuators_equalities_key(root, emb, emb.model.mimic)
        ET.indent(root)
        mj_path.write_text(ET.tostring(root, encoding="unicode") + "\n")
        _write_keyframes(mj_path, emb, emb.model.mimic)
        (tmp / "scene.xml").write_text(render_scene(name, _floor_z(mj_path), render_meshes(tmp, mj_path)))
        text = yaml.safe_dump(embodiment_dict(mapping, urdf_name, emb), sort_keys=False, width=100)
        (tmp / "embodiment.yaml").write_text(
            "# generated by `h2h robot install`; do not edit by hand\n" + text
        )
        readme = mapping_path.parent / "README.md"
        if readme.is_file():
            shutil.copyfile(readme, tmp / "README.md")
        lic = mapping_path.parent / "LICENSE"
        if lic.is_file():
            shutil.copyfile(lic, tmp / "LICENSE")
    return dest
