"""The robot registry on a real third-party robot: Unitree G1 + BrainCo hands built from the
unmodified URDF + our mapping (MJCF by MuJoCo), then info / measure / render through the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from h2h.cli.main import app, main
from h2h.embodiment.registry import load_robot
from h2h.errors import ConfigError


@pytest.fixture(scope="module")
def emb(g1_robot):
    return load_robot(g1_robot)


def test_g1_folder_is_built_without_copying_meshes(g1_robot, emb):
    assert (g1_robot / "meshes").is_symlink()  # 38 MB of BSD-3 meshes stay where they are
    assert {p.name for p in g1_robot.iterdir()} >= {
        "embodiment.yaml",
        "g1_brainco.xml",
        "scene.xml",
        "README.md",
    }
    assert emb.name == "g1_brainco" and emb.dof == 29  # waist 3 + arms 2 x 7 + hands 2 x 6
    assert emb.action_order[:7] == tuple(emb.groups["left_arm"])
    assert not any("distal" in n or "hip" in n or "tip" in n for n in emb.action_order)
    assert load_robot("g1_brainco") is emb  # by name through $H2H_ROBOTS, cached
    assert {n for n, _, _ in emb.frozen_joints} >= {"left_index_tip_joint", "right_knee_joint"}
    # velocity limits from the URDF, acceleration assumed v / 0.1 s (README)
    i = emb.joint_index("left_index_proximal_joint")
    assert emb.velocity_limit[i] == pytest.approx(2.2685)
    assert emb.acceleration_limit[i] == pytest.approx(22.685)


def test_g1_scene_renders_decimated_meshes_and_mjcf_keeps_the_originals(g1_robot, emb):
    """0.65 M triangles of STL cost ~1 s per software-rendered frame: the scene includes a render
    copy with decimated meshes; the MJCF (FK checks, measurements) keeps the original files."""
    import xml.etree.ElementTree as ET
    from pathlib import Path

    from h2h.embodiment.importer import RENDER_MESH_FACES, _read_binary_stl
    from h2h.replay.render import SceneRenderer

    assert 'include file="g1_brainco_render.xml"' in (g1_robot / "scene.xml").read_text()
    files = [m.get("file") for m in ET.parse(g1_robot / "g1_brainco.xml").getroot().iter("mesh")]
    assert files and all(f.startswith("meshes/") for f in files)
    faces = lambda p: len(_read_binary_stl(p)[1])  # noqa: E731
    dense = list((g1_robot / "meshes_render").glob("*.stl"))
    src = {Path(f).stem: g1_robot / f for f in files}
    assert dense and all(RENDER_MESH_FACES < faces(src[p.stem]) > faces(p) for p in dense)
    r = SceneRenderer(emb.scene_path, emb.action_order, 32, 24)
    assert r.model.nmeshface < 0.25 * sum(faces(g1_robot / f) for f in files)


def test_g1_mjcf_sites_match_our_fk_with_mimic_rule(emb):
    import mujoco

    rng = np.random.default_rng(0)
    Q = rng.uniform(emb.lower, emb.upper, size=(20, emb.dof))
    pos, rot = emb.fk().site_poses(Q)
    m = mujoco.MjModel.from_xml_path(str(emb.mjcf_path))
    assert m.nu == emb.dof and m.neq == 10  # one equality per mimic joint
    d = mujoco.MjData(m)
    ids = [m.site(n).id for n in emb.sites]
    mimic = emb.model.mimic
    for k, q in enumerate(Q):
        d.qpos[:] = m.qpos0
        vals = dict(zip(emb.action_order, q, strict=True))
        vals.update({n: mult * vals[a] + o for n, (a, mult, o) in mimic.items()})
        for n, v in vals.items():
            d.qpos[m.joint(n).qposadr[0]] = v
        mujoco.mj_kinematics(m, d)
        assert np.abs(d.site_xpos[ids] - pos[k]).max() <= 1e-9
        assert np.abs(d.site_xmat[ids].reshape(-1, 3, 3) - rot[k]).max() <= 1e-9


def test_g1_render_applies_mimic_equalities(emb):
    from h2h.replay.render import SceneRenderer

    with SceneRenderer(emb.scene_path, emb.action_order, 64, 48) as r:
        q = emb.keyframes["home"].copy()
        q[emb.joint_index("left_index_proximal_joint")] = 1.0
        img = r.render(q, "front")
        j = r.model.joint("left_index_distal_joint").qposadr[0]
        assert r.data.qpos[j] == pytest.approx(1.155)
    assert img.shape == (48, 64, 3) and img.std() > 5


def test_robot_cli_info_measure_for_g1(g1_robot):
    runner = CliRunner()
    res = runner.invoke(app, ["robot", "info", "--robot", "g1_brainco", "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert info["dof"] == 29 and info["mimic_joints"]["left_index_distal_joint"]["multiplier"] == 1.155
    res = runner.invoke(app, ["robot", "measure", "--robot", str(g1_robot), "--json"])
    assert res.exit_code == 0, res.output
    meas = json.loads(res.stdout)
    # Table 1's four measures for the G1 (measured; README): arms straight at keyframe 'measure'
    assert meas["robot"] == "g1_brainco"
    assert meas["shoulder_breadth_cm"] == pytest.approx(28.1, abs=0.1)
    assert meas["reach_cm"] == pytest.approx(59.0, abs=0.2)
    assert meas["hand_length_cm"] == pytest.approx(16.1, abs=0.2)
    assert meas["shoulder_to_head_cm"] == pytest.approx(24.2, abs=0.2)


def test_unknown_robot_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(ConfigError, match="unknown robot 'nope'.*primeu"):
        load_robot("nope")
    with pytest.raises(ConfigError, match="not a robot folder"):
        load_robot(tmp_path)
    assert main(["robot", "info", "--robot", "nope"]) == 1
    assert "unknown robot 'nope'" in capsys.readouterr().err


def test_mujoco_imported_for_a_robot_build_still_renders_headless(tmp_path):
    """MuJoCo picks its GL backend on first import. A fresh process that first compiles/measures
    a robot (as `--robot g1_brainco` does on first use) and then renders a replay frame must not
    be left on GLFW (no display here): every MuJoCo import defaults MUJOCO_GL to egl."""
    import os
    import subprocess
    import sys

    code = (
        "from h2h.embodiment import load_primeu\n"
        "from h2h.embodiment.measure import measure_mjcf\n"
        "from h2h.replay.render import SceneRenderer\n"
        "emb = load_primeu()\n"
        "measure_mjcf(emb.mjcf_path)\n"  # MuJoCo's first import: not from the renderer
        "rgb = SceneRenderer(emb.scene_path, emb.action_order, 64, 48).render(emb.keyframes[\"home\"])\n"
        "print(rgb.shape, int(rgb.max()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-800:]
    assert out.stdout.split("\n")[0].startswith("(48, 64, 3)") and int(out.stdout.split()[-1]) > 0
