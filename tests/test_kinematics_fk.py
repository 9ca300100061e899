"""numpy FK and site Jacobians: cross-checked with Pinocchio and MuJoCo, Jacobians by finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path
from h2h.kinematics import KinematicModel, NumpyFK, lie
from kinematics_helpers import (
    SLIDER_URDF,
    mujoco_body_poses,
    mujoco_from_urdf,
    pinocchio_frame_poses,
    random_configs,
    write_synthetic_urdf,
)

N_CONFIGS = 120


@pytest.fixture(scope="module")
def wuji_urdf():
    return shared_path("wuji-hand", "urdf", "right.urdf")


@pytest.fixture(scope="module")
def synthetic_urdf(tmp_path_factory):
    return write_synthetic_urdf(tmp_path_factory.mktemp("kin"))


def _urdf(request, which):
    return request.getfixturevalue(which)


@pytest.mark.parametrize("which", ["wuji_urdf", "synthetic_urdf"])
def test_fk_matches_pinocchio(request, which):
    urdf = _urdf(request, which)
    model = KinematicModel.from_urdf(urdf)
    order = list(reversed(model.joint_names))  # a non-trivial joint order
    fk = NumpyFK(model, joint_order=order, sites=model.link_names)
    Q = random_configs(model, N_CONFIGS, seed=1)[:, ::-1]
    pos, rot = fk.site_poses(Q)
    pos_pin, rot_pin = pinocchio_frame_poses(urdf, order, model.link_names, Q)
    assert pos.shape == (N_CONFIGS, len(model.link_names), 3)
    assert np.abs(pos - pos_pin).max() <= 1e-9
    assert np.abs(rot - rot_pin).max() <= 1e-9


@pytest.mark.parametrize("which", ["wuji_urdf", "synthetic_urdf"])
def test_fk_matches_mujoco(request, which):
    urdf = _urdf(request, which)
    model = KinematicModel.from_urdf(urdf)
    mjm = mujoco_from_urdf(urdf)
    fk = NumpyFK(model, sites=model.link_names)
    Q = random_configs(model, N_CONFIGS, seed=2)
    pos, rot = fk.site_poses(Q)
    pos_mj, rot_mj = mujoco_body_poses(mjm, model.joint_names, model.link_names, Q)
    assert np.abs(pos - pos_mj).max() <= 1e-9
    assert np.abs(rot - rot_mj).max() <= 1e-9


def test_sites_and_link_poses_are_consistent(wuji_urdf):
    model = KinematicModel.from_urdf(wuji_urdf)
    quat = lie.quat_normalize(np.array([0.9, 0.1, -0.3, 0.2]))
    model.add_site("index_pad", "right_finger2_link4", pos=(0.01, -0.004, 0.02), quat_wxyz=quat)
    fk = NumpyFK(model, sites=("index_pad", "right_finger2_tip_link"))
    assert fk.site_names == ("index_pad", "right_finger2_tip_link")
    Q = random_configs(model, 30, seed=3)
    pos, rot = fk.site_poses(Q)
    T = fk.link_poses(Q)  # (N, L, 4, 4)
    assert T.shape == (30, len(model.link_names), 4, 4)
    np.testing.assert_array_equal(T[:, :, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], T[:, :, 3].shape))
    T_link = T[:, model.link_names.index("right_finger2_link4")]
    expect_pos = T_link[:, :3, 3] + T_link[:, :3, :3] @ np.array([0.01, -0.004, 0.02])
    np.testing.assert_allclose(pos[:, 0], expect_pos, atol=1e-12)
    np.testing.assert_allclose(rot[:, 0], T_link[:, :3, :3] @ lie.quat_to_matrix(quat), atol=1e-12)
    np.testing.assert_allclose(
        pos[:, 1], T[:, model.link_names.index("right_finger2_tip_link"), :3, 3], atol=1e-12
    )


def test_leading_shapes(wuji_urdf):
    model = KinematicModel.from_urdf(wuji_urdf)
    fk = NumpyFK(model)
    Q = random_configs(model, 12, seed=4)
    pos, rot = fk.site_poses(Q)
    pos1, rot1 = fk.site_poses(Q[5])  # (J,) -> (S, 3)
    assert pos1.shape == (len(fk.site_names), 3) and rot1.shape == (len(fk.site_names), 3, 3)
    np.testing.assert_allclose(pos1, pos[5], rtol=0, atol=1e-15)
    pos3, _ = fk.site_poses(Q.reshape(3, 4, -1))
    np.testing.assert_allclose(pos3.reshape(12, -1, 3), pos, rtol=0, atol=1e-15)
    assert fk.site_jacobians(Q.reshape(3, 4, -1)).shape == (3, 4, len(fk.site_names), 6, model.dof)


def _numeric_jacobian(fk: NumpyFK, q: np.ndarray, sites, h: float = 1e-6) -> np.ndarray:
    """Central differences: linear rows from positions, angular rows from log(R+ R-^T) / 2h."""
    S, J = len(sites), q.shape[-1]
    sub = NumpyFK(fk.model, joint_order=fk.joint_order, sites=sites)
    Jn = np.zeros((S, 6, J))
    for j in range(J):
        dq = np.zeros(J)
        dq[j] = h
        (p_plus, R_plus), (p_minus, R_minus) = sub.site_poses(q + dq), sub.site_poses(q - dq)
        Jn[:, :3, j] = (p_plus - p_minus) / (2 * h)
        Jn[:, 3:, j] = lie.so3_log(R_plus @ np.swapaxes(R_minus, -1, -2)) / (2 * h)  # world-frame omega
    return Jn


@pytest.mark.parametrize("which", ["wuji_urdf", "synthetic_urdf"])
def test_jacobians_match_finite_differences(request, which):
    model = KinematicModel.from_urdf(_urdf(request, which))
    order = list(reversed(model.joint_names))
    fk = NumpyFK(model, joint_order=order, sites=model.link_names)
    Q = random_configs(model, 5, seed=5)[:, ::-1]
    Jac = fk.site_jacobians(Q)
    assert Jac.shape == (5, len(model.link_names), 6, model.dof)
    for i in range(5):
        Jn = _numeric_jacobian(fk, Q[i], model.link_names)
        np.testing.assert_allclose(Jac[i], Jn, atol=1e-7)
    # a subset of sites gives the same rows
    sub = fk.site_jacobians(Q, sites=[model.link_names[-1], model.link_names[2]])
    np.testing.assert_array_equal(sub[:, 0], Jac[:, -1])
    np.testing.assert_array_equal(sub[:, 1], Jac[:, 2])


def test_jacobians_match_pinocchio(wuji_urdf):
    import pinocchio as pin

    model = KinematicModel.from_urdf(wuji_urdf)
    fk = NumpyFK(model, sites=["right_finger3_tip_link", "right_finger1_link3"])
    pm = pin.buildModelFromUrdf(str(wuji_urdf))
    pd = pm.createData()
    vidx = [pm.joints[pm.getJointId(n)].idx_v for n in model.joint_names]
    Q = random_configs(model, 10, seed=6)
    Jac = fk.site_jacobians(Q)
    for i, q in enumerate(Q):
        qp = pin.neutral(pm)
        qp[vidx] = q
        pin.computeJointJacobians(pm, pd, qp)
        pin.updateFramePlacements(pm, pd)
        for k, name in enumerate(fk.site_names):
            fid = pm.getFrameId(name, pin.FrameType.BODY)
            Jp = pin.getFrameJacobian(pm, pd, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:, vidx]
            np.testing.assert_allclose(Jac[i, k], Jp, atol=1e-12)


def test_only_needed_joints_are_evaluated_but_results_equal(wuji_urdf):
    model = KinematicModel.from_urdf(wuji_urdf)
    full = NumpyFK(model, sites=model.link_names)
    thumb = NumpyFK(model, sites=["right_finger1_tip_link"])
    Q = random_configs(model, 20, seed=7)
    k = model.link_names.index("right_finger1_tip_link")
    np.testing.assert_array_equal(thumb.site_poses(Q).pos[:, 0], full.site_poses(Q).pos[:, k])
    # a joint of another finger does not move the thumb tip; its Jacobian column is zero
    J = thumb.site_jacobians(Q)
    np.testing.assert_array_equal(J[..., model.joint_index("right_finger3_joint2")], 0.0)


def test_chunked_evaluation_matches_one_chunk(synthetic_urdf):
    model = KinematicModel.from_urdf(synthetic_urdf)
    Q = random_configs(model, 30, seed=8)
    one = NumpyFK(model, sites=model.link_names, chunk=1000)
    small = NumpyFK(model, sites=model.link_names, chunk=7)  # 4 full chunks and a tail of 2
    for a, b in zip(one.site_poses(Q), small.site_poses(Q), strict=True):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-15)
    np.testing.assert_allclose(small.link_poses(Q), one.link_poses(Q), rtol=0, atol=1e-15)
    np.testing.assert_allclose(small.site_jacobians(Q), one.site_jacobians(Q), rtol=0, atol=1e-15)
    # repeated calls reuse buffers without leaking state between calls
    np.testing.assert_array_equal(small.site_poses(Q[:5]).pos, small.site_poses(Q[:5]).pos)


def test_prismatic_root_joint_matches_pinocchio(tmp_path):
    urdf = tmp_path / "slider.urdf"
    urdf.write_text(SLIDER_URDF)
    model = KinematicModel.from_urdf(urdf)
    fk = NumpyFK(model, sites=model.link_names)
    Q = random_configs(model, 100, seed=9)
    pos, rot = fk.site_poses(Q)
    pos_pin, rot_pin = pinocchio_frame_poses(urdf, model.joint_names, model.link_names, Q)
    assert np.abs(pos - pos_pin).max() <= 1e-9 and np.abs(rot - rot_pin).max() <= 1e-9
    Jn = _numeric_jacobian(fk, Q[0], model.link_names)
    np.testing.assert_allclose(fk.site_jacobians(Q[0]), Jn, atol=1e-7)
