"""Embodiment: names -> indices, bad names, limits, FK against MuJoCo, and from_urdf on the Wuji hand."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.embodiment import Embodiment, load_primeu
from h2h.errors import UnknownNameError


@pytest.fixture(scope="module")
def emb() -> Embodiment:
    return load_primeu()


def test_primeu_names_groups_and_limits(emb):
    assert emb.name == "primeu" and emb.dof == 60 and len(emb.action_order) == 60
    sizes = {g: len(emb.group_indices(g)) for g in emb.groups}
    assert sizes == {"left_arm": 7, "left_hand": 20, "neck": 3, "waist": 3, "right_arm": 7, "right_hand": 20}
    assert np.array_equal(np.concatenate([emb.group_indices(g) for g in emb.groups]), np.arange(60))
    assert emb.action_order[emb.joint_index("left_elbow_pitch_joint")] == "left_elbow_pitch_joint"
    assert emb.joint_index("right_finger1_joint1") == 40
    assert np.all(emb.lower < emb.upper)
    assert np.all(emb.velocity_limit > 0) and np.all(np.isfinite(emb.acceleration_limit))
    assert emb.keyframes["home"].shape == (60,)
    expected_sites = {"pelvis", "torso", "head", "ego_camera"} | {
        f"{s}_{n}"
        for s in ("left", "right")
        for n in (
            "shoulder",
            "elbow",
            "wrist",
            "palm",
            "wrist_camera",
            "thumb_tip",
            "index_tip",
            "middle_tip",
            "ring_tip",
            "little_tip",
        )
    }
    assert set(emb.sites) == expected_sites
    for p in (emb.urdf_path, emb.mjcf_path, emb.scene_path):
        assert p.is_file()


@pytest.mark.parametrize(
    ("call", "kind"),
    [
        (lambda e: e.joint_index("left_elbow_joint"), "joint"),
        (lambda e: e.group_indices("left_leg"), "group"),
        (lambda e: e.site("left_fingertip"), "site"),
    ],
)
def test_unknown_names_list_valid_names(emb, call, kind):
    with pytest.raises(UnknownNameError) as info:
        call(emb)
    msg = str(info.value)
    assert f"unknown {kind}" in msg
    valid = {"joint": "left_elbow_pitch_joint", "group": "left_arm", "site": "left_middle_tip"}[kind]
    assert valid in msg


def test_palm_site_convention(emb):
    """Palm +z out of the palm (towards the body at q=0), +x towards the middle fingertip."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(emb.mjcf_path))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    for side, inward in (("left", -1.0), ("right", 1.0)):
        R = d.site(f"{side}_palm").xmat.reshape(3, 3)
        to_tip = d.site(f"{side}_middle_tip").xpos - d.site(f"{side}_palm").xpos
        assert R[:, 2] @ np.array([0.0, inward, 0.0]) > 0.99  # palm normal points medially
        assert R[:, 0] @ to_tip / np.linalg.norm(to_tip) > 0.95
    ego = d.site("ego_camera").xmat.reshape(3, 3)
    look = -ego[:, 2]
    assert look[0] > 0.5 and look[2] < -0.3  # forward and down


def test_numpy_fk_matches_mujoco_sites(emb):
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(emb.mjcf_path))
    d = mujoco.MjData(m)
    adr = np.array([m.jnt_qposadr[m.joint(n).id] for n in emb.action_order])
    Q = np.random.default_rng(1).uniform(emb.lower, emb.upper, (10, 60))
    pos, rot = emb.fk().site_poses(Q)
    for t in range(len(Q)):
        d.qpos[adr] = Q[t]
        mujoco.mj_kinematics(m, d)
        for k, s in enumerate(emb.sites):
            np.testing.assert_allclose(pos[t, k], d.site(s).xpos, atol=1e-9)
            np.testing.assert_allclose(rot[t, k], d.site(s).xmat.reshape(3, 3), atol=1e-9)


def test_from_urdf_on_the_wuji_hand(tmp_path):
    from conftest import shared_path

    urdf = shared_path("wuji-hand", "urdf", "right.urdf")
    mapping = tmp_path / "wuji_right.yaml"
    mapping.write_text(
        "robot: wuji_right\n"
        "groups:\n"
        + "".join(
            f"  finger{f}: [{', '.join(f'right_finger{f}_joint{k}' for k in range(1, 5))}]\n"
            for f in range(1, 6)
        )
        + "sites:\n"
        "  thumb_tip: {link: right_finger1_tip_link}\n"
        "  middle_tip: {link: right_finger3_tip_link, pos: [0, 0, 0], quat_wxyz: [1, 0, 0, 0]}\n"
        "acceleration: 150.0\n"
        "keyframes:\n  open: {right_finger3_joint1: 0.2}\n"
    )
    emb = Embodiment.from_urdf(urdf, mapping)
    assert emb.name == "wuji_right" and emb.dof == 20
    assert emb.action_order[4] == "right_finger2_joint1"
    assert list(emb.group_indices("finger3")) == [8, 9, 10, 11]
    assert emb.lower[0] == pytest.approx(0.0475) and emb.upper[0] == pytest.approx(1.6033)
    assert emb.velocity_limit[0] == pytest.approx(8.587) and np.all(emb.acceleration_limit == 150.0)
    assert emb.keyframes["open"][emb.joint_index("right_finger3_joint1")] == pytest.approx(0.2)
    pos, _ = emb.fk().site_poses(np.zeros(20))
    # middle tip of the straight Wuji hand: 19.42 cm from the palm-link origin (measured, README)
    assert np.linalg.norm(pos[emb.sites.index("middle_tip")]) == pytest.approx(0.19418, abs=2e-4)
    with pytest.raises(UnknownNameError, match="right_finger1_joint1"):
        emb.joint_index("finger1_joint1")


def test_site_mismatch_between_yaml_and_urdf_is_rejected(tmp_path):
    """A hand-edited embodiment.yaml whose site disagrees with the URDF's site link fails loudly."""
    import shutil

    import yaml

    from h2h.embodiment.generate import PRIMEU_DIR
    from h2h.errors import EmbodimentError

    for name in ("primeu.urdf", "embodiment.yaml"):
        shutil.copy(PRIMEU_DIR / name, tmp_path / name)
    data = yaml.safe_load((tmp_path / "embodiment.yaml").read_text())
    data["sites"]["left_palm"]["pos"][2] += 0.01
    data["files"] = {"urdf": "primeu.urdf"}
    (tmp_path / "embodiment.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    emb = Embodiment.from_yaml(tmp_path / "embodiment.yaml")
    assert emb.mjcf_path is None
    with pytest.raises(EmbodimentError, match="left_palm"):
        _ = emb.model
