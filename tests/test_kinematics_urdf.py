"""URDF parsing, KinematicModel names/limits/sites, and rejection of bad input."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import shared_path
from h2h.errors import EmbodimentError, KinematicsError, UnknownNameError, URDFError
from h2h.kinematics import KinematicModel, NumpyFK, parse_urdf
from kinematics_helpers import SYNTHETIC_URDF

_REV = "<robot name='x'><link name='a'/><link name='b'/><joint name='j' type='revolute'><parent link='a'/>"
_REV += "<child link='b'/>"


def _robot(joint_type: str) -> str:
    return f"""<robot name="bad">
      <link name="world"/><link name="body"/>
      <joint name="free" type="{joint_type}"><parent link="world"/><child link="body"/></joint>
    </robot>"""


def test_parse_synthetic_tree():
    model = KinematicModel.from_urdf(SYNTHETIC_URDF)
    assert model.name == "synthetic_test_tree"
    assert model.root_link == "base"
    # movable joints in depth-first tree order, fixed joints excluded
    assert model.joint_names == ("j_a1", "j_a2", "j_a3", "j_b1", "j_b2")
    assert model.link_names[0] == "base" and set(model.link_names) == {
        "base", "a1", "a2", "a2_fixed", "a3", "a3_tip", "a3_tip2", "b1", "b2", "b_tip"
    }  # fmt: skip
    np.testing.assert_array_equal(model.lower, [-2.0, -0.1, -np.inf, -1.5, -1.5])
    np.testing.assert_array_equal(model.upper, [2.0, 0.2, np.inf, 1.5, 1.5])
    np.testing.assert_array_equal(model.velocity_limit, [3.0, 0.5, np.inf, 3.0, 3.0])
    np.testing.assert_array_equal(model.effort_limit, [10.0, 50.0, np.inf, 10.0, 10.0])
    j = model.joint("j_a3")
    np.testing.assert_allclose(np.linalg.norm(j.axis), 1.0)  # axis normalized
    np.testing.assert_allclose(j.axis, np.array([1, 2, -2]) / 3.0)
    assert model.joint("j_a3_tip").type == "fixed"
    assert model.parent_link("a3_tip2") == "a3_tip" and model.parent_link("base") is None


def test_parse_wuji_hand():
    model = KinematicModel.from_urdf(shared_path("wuji-hand", "urdf", "right.urdf"))
    assert model.dof == 20
    assert model.joint_names[:4] == tuple(f"right_finger1_joint{i}" for i in range(1, 5))
    assert "right_finger5_tip_link" in model.link_names
    np.testing.assert_allclose(model.lower[0], 0.0475)
    np.testing.assert_allclose(model.upper[0], 1.6033)
    np.testing.assert_allclose(model.velocity_limit[0], 8.587)


@pytest.mark.parametrize("joint_type", ["floating", "planar"])
def test_floating_and_planar_joints_are_rejected(tmp_path, joint_type):
    path = tmp_path / "bad.urdf"
    path.write_text(_robot(joint_type))
    with pytest.raises(URDFError, match=f"'{joint_type}'.*not support"):
        KinematicModel.from_urdf(path)


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (_robot("screw"), "unknown type"),
        (
            "<robot name='x'><link name='a'/><joint name='j' type='fixed'><parent link='a'/>"
            "<child link='b'/></joint></robot>",
            "not defined",
        ),
        ("<robot name='x'><link name='a'/><link name='b'/></robot>", "exactly one root"),
        ("<robot name='x'><link name='a'/><link name='a'/></robot>", "duplicate link"),
        (
            _REV + "<origin xyz='0 0'/></joint></robot>",
            "3 finite numbers",
        ),
        (
            _REV + "<axis xyz='0 0 0'/></joint></robot>",
            "zero length",
        ),
        (
            _REV + "<limit lower='1' upper='-1'/></joint></robot>",
            "lower",
        ),
        ("<notarobot/>", "expected <robot>"),
        ("<robot", "not valid XML"),
    ],
)
def test_malformed_urdf_is_rejected(text, pattern):
    with pytest.raises(URDFError, match=pattern):
        KinematicModel.from_urdf(text)


def test_missing_file(tmp_path):
    with pytest.raises(URDFError, match="not found"):
        parse_urdf(tmp_path / "nope.urdf")


def test_unknown_names_list_valid_names():
    model = KinematicModel.from_urdf(SYNTHETIC_URDF)
    with pytest.raises(UnknownNameError, match="valid joint names are: j_a1, j_a2") as e:
        NumpyFK(model, joint_order=["j_a1", "j_a2", "j_a3", "j_b1", "j_typo"])
    assert e.value.name == "j_typo" and "j_b2" in e.value.valid
    with pytest.raises(UnknownNameError, match="b_tip"):
        NumpyFK(model, sites=["no_such_site"])
    with pytest.raises(UnknownNameError, match="a2_fixed"):
        model.add_site("s", "no_such_link")
    with pytest.raises(UnknownNameError):
        model.joint_index("j_a2_fixed")  # fixed joints are not movable joints
    fk = NumpyFK(model)
    with pytest.raises(UnknownNameError):
        fk.site_jacobians(np.zeros(5), sites=["nope"])


def test_incomplete_or_repeated_joint_order():
    model = KinematicModel.from_urdf(SYNTHETIC_URDF)
    with pytest.raises(KinematicsError, match="missing.*j_b2"):
        NumpyFK(model, joint_order=["j_a1", "j_a2", "j_a3", "j_b1"])
    with pytest.raises(KinematicsError, match="repeats"):
        NumpyFK(model, joint_order=["j_a1", "j_a2", "j_a3", "j_b1", "j_b2", "j_a1"])


def test_nan_and_wrong_shape_q_are_rejected():
    fk = NumpyFK(KinematicModel.from_urdf(SYNTHETIC_URDF))
    q = np.zeros((4, 5))
    q[2, 3] = np.nan
    for call in (fk.site_poses, fk.link_poses, fk.site_jacobians):
        with pytest.raises(KinematicsError, match="NaN.*1 of 4.*row 2"):
            call(q)
        with pytest.raises(KinematicsError, match=r"shape \(\.\.\., 5\)"):
            call(np.zeros((4, 6)))
        with pytest.raises(KinematicsError, match="shape"):
            call(np.float64(0.0))


def test_sites_default_and_add_site_rules():
    model = KinematicModel.from_urdf(SYNTHETIC_URDF)
    assert NumpyFK(model).site_names == model.link_names  # no sites yet: every link
    model.add_site("tool", "a3_tip2", pos=(0.0, 0.0, 0.05), quat_wxyz=(2.0, 0.0, 0.0, 0.0))
    assert model.sites["tool"].quat_wxyz == (1.0, 0.0, 0.0, 0.0)  # normalized
    assert model.site_names == ("tool",)
    assert NumpyFK(model).site_names == ("tool",)
    assert model.frame_names[0] == "tool" and "b_tip" in model.frame_names
    with pytest.raises(EmbodimentError, match="already used"):
        model.add_site("tool", "a1")
    with pytest.raises(EmbodimentError, match="already used by a link"):
        model.add_site("b_tip", "a1")
    with pytest.raises(EmbodimentError, match="zero norm"):
        model.add_site("z", "a1", quat_wxyz=(0, 0, 0, 0))
    with pytest.raises(EmbodimentError, match="finite"):
        model.add_site("z", "a1", pos=(0, np.nan, 0))


def test_import_is_light():
    code = (
        "import sys, h2h.kinematics as k; k.lie, k.KinematicModel, k.NumpyFK; print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
