"""The PrimeU robot folder: required files, freshness, MuJoCo compile/step, yaml <-> URDF <-> MJCF."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from h2h.embodiment.generate import GENERATED_FILES, PRIMEU_DIR, render_all
from h2h.kinematics.lie import matrix_to_quat, rpy_to_matrix

REQUIRED = (*GENERATED_FILES, "README.md", "CHANGELOG.md", "LICENSE")


def test_robot_folder_has_required_files():
    missing = [f for f in REQUIRED if not (PRIMEU_DIR / f).is_file()]
    assert not missing, f"robot folder lacks {missing}"


def test_checked_in_files_match_a_fresh_build():
    """Regenerate with `h2h robot build` when this fails after a spec change."""
    for name, text in render_all().items():
        on_disk = (PRIMEU_DIR / name).read_text()
        assert on_disk == text, f"{name} differs from a fresh build; run `h2h robot build`"


@pytest.fixture(scope="module")
def yml():
    return yaml.safe_load((PRIMEU_DIR / "embodiment.yaml").read_text())


@pytest.mark.parametrize("model_file", ["primeu.xml", "scene.xml"])
def test_mjcf_compiles_and_steps_with_random_controls_without_warnings(model_file):
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(PRIMEU_DIR / model_file))
    d = mujoco.MjData(m)
    assert m.nu == 60 and m.nq == 60
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    for step in range(600):
        if step % 100 == 0:
            d.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(m, d)
    warnings = {mujoco.mjtWarning(i).name: int(d.warning[i].number) for i in range(len(d.warning))}
    assert all(v == 0 for v in warnings.values()), warnings
    assert np.all(np.isfinite(d.qpos))


def test_yaml_matches_urdf_and_mjcf(yml):
    import mujoco

    urdf = ET.parse(PRIMEU_DIR / yml["files"]["urdf"]).getroot()
    joints = {j.get("name"): j for j in urdf.findall("joint")}
    movable = [n for n, j in joints.items() if j.get("type") != "fixed"]
    order = yml["action_order"]
    assert len(order) == 60 and sorted(order) == sorted(movable)
    assert [
        n
        for g in ("left_arm", "left_hand", "neck", "waist", "right_arm", "right_hand")
        for n in yml["groups"][g]
    ] == order
    m = mujoco.MjModel.from_xml_path(str(PRIMEU_DIR / yml["files"]["mjcf"]))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    assert [m.actuator(i).name for i in range(m.nu)] == order  # ctrl is in action order
    for n in order:
        lim = joints[n].find("limit")
        y = yml["limits"][n]
        assert float(lim.get("lower")) == y["lower"] and float(lim.get("upper")) == y["upper"]
        assert float(lim.get("velocity")) == y["velocity"] > 0 and y["acceleration"] > 0
        np.testing.assert_allclose(m.joint(n).range, [y["lower"], y["upper"]], rtol=0, atol=1e-12)
    home = np.array(yml["keyframes"]["home"])
    lower = np.array([yml["limits"][n]["lower"] for n in order])
    upper = np.array([yml["limits"][n]["upper"] for n in order])
    assert np.all(home >= lower) and np.all(home <= upper)
    key = m.key("home")
    for i, n in enumerate(order):
        assert key.qpos[m.jnt_qposadr[m.joint(n).id]] == pytest.approx(home[i], abs=1e-12)
    assert len(yml["sites"]) == m.nsite == 24
    for name, s in yml["sites"].items():
        fixed = joints[f"{name}_site_fixed"]  # URDF: fixed child link named like the site
        assert fixed.find("child").get("link") == name and fixed.find("parent").get("link") == s["link"]
        xyz = np.array(fixed.find("origin").get("xyz").split(), float)
        q_urdf = matrix_to_quat(rpy_to_matrix(np.array(fixed.find("origin").get("rpy").split(), float)))
        site = m.site(name)
        assert m.body(site.bodyid[0]).name == s["link"]
        np.testing.assert_allclose(site.pos, s["pos"], atol=1e-12)
        np.testing.assert_allclose(xyz, s["pos"], atol=1e-12)
        np.testing.assert_allclose(np.abs(np.dot(site.quat, q_urdf)), 1.0, atol=1e-10)
        np.testing.assert_allclose(np.abs(np.dot(site.quat, s["quat_wxyz"])), 1.0, atol=1e-10)


def test_hand_joints_are_the_wuji_numbers():
    """Origins, axes and limits of our hands equal the Wuji URDF's (skips without ../shared)."""
    from conftest import shared_path

    ours = {j.get("name"): j for j in ET.parse(PRIMEU_DIR / "primeu.urdf").getroot().findall("joint")}
    for side in ("left", "right"):
        wuji = ET.parse(shared_path("wuji-hand", "urdf", f"{side}.urdf")).getroot()
        n = 0
        for j in wuji.findall("joint"):
            o = ours[j.get("name")]
            for tag, attr in (("origin", "xyz"), ("origin", "rpy"), ("axis", "xyz")):
                if j.find(tag) is not None:
                    a = np.array(j.find(tag).get(attr).split(), float)
                    np.testing.assert_allclose(
                        np.array(o.find(tag).get(attr, "0 0 0").split(), float), a, atol=1e-12
                    )
            if j.find("limit") is not None:
                for k in ("lower", "upper", "velocity", "effort"):
                    assert float(o.find("limit").get(k)) == pytest.approx(
                        float(j.find("limit").get(k)), abs=1e-12
                    )
            n += 1
        assert n == 25


def test_urdf_site_links_match_mjcf_sites_in_pinocchio(yml):
    """Pinocchio on primeu.urdf and MuJoCo on primeu.xml put every site at the same pose (1e-9)."""
    import mujoco
    import pinocchio as pin

    order = yml["action_order"]
    pm = pin.buildModelFromUrdf(str(PRIMEU_DIR / yml["files"]["urdf"]))
    pd = pm.createData()
    m = mujoco.MjModel.from_xml_path(str(PRIMEU_DIR / yml["files"]["mjcf"]))
    d = mujoco.MjData(m)
    q_pin = np.array([pm.joints[pm.getJointId(n)].idx_q for n in order])
    q_mj = np.array([m.jnt_qposadr[m.joint(n).id] for n in order])
    lower = np.array([yml["limits"][n]["lower"] for n in order])
    upper = np.array([yml["limits"][n]["upper"] for n in order])
    for q in np.random.default_rng(2).uniform(lower, upper, (8, 60)):
        qp = np.zeros(pm.nq)
        qp[q_pin] = q
        pin.framesForwardKinematics(pm, pd, qp)
        d.qpos[q_mj] = q
        mujoco.mj_kinematics(m, d)
        for name in yml["sites"]:
            T = pd.oMf[pm.getFrameId(name)]
            np.testing.assert_allclose(T.translation, d.site(name).xpos, atol=1e-9)
            np.testing.assert_allclose(T.rotation, d.site(name).xmat.reshape(3, 3), atol=1e-9)
