"""FK on a real third-party robot file: Unitree G1 + BrainCo hands (mimic joints, frozen tips).

numpy and torch FK (mimic joints included) against Pinocchio and MuJoCo, each loading the
unmodified URDF and given every tree joint explicitly (mimic joints at ``m q + o``, the
zero-width ``*_tip_joint``s at their one value); finite-difference Jacobians through the mimic
rule. Skips when ``../shared/data/g1-brainco`` is absent.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import shared_path
from h2h.errors import KinematicsError
from h2h.kinematics import KinematicModel, NumpyFK, TorchFK, parse_urdf
from kinematics_helpers import assert_jacobians_match_central_differences, mujoco_from_urdf

N_CONFIGS = 60


@pytest.fixture(scope="module")
def urdf():
    return shared_path("g1-brainco", "g1_29dof_mode_15_brainco_hand.urdf")


@pytest.fixture(scope="module")
def model(urdf):
    return KinematicModel.from_urdf(urdf)


def _random(model, n, seed):
    return np.random.default_rng(seed).uniform(model.lower, model.upper, size=(n, model.dof))


def _tree_values(model, q):
    """name -> value of every movable URDF joint (mimic rule applied, frozen joints at their value)."""
    tree, _ = model.compile()
    vals = dict(zip(tree.joint_names, tree.expand(q), strict=True))
    vals.update({name: value for name, _, value in model.frozen})
    return vals


def test_mimic_and_frozen_joints_are_reported(urdf, model):
    robot = parse_urdf(urdf)
    frozen = {n: v for n, _, v in model.frozen}
    # the real file's quirk: left finger tips sit at 1 rad, right ones (and the left thumb) at 0
    assert len(frozen) == 10
    assert frozen["left_index_tip_joint"] == 1.0 and frozen["right_index_tip_joint"] == 0.0
    assert all(robot_j.type == "fixed" for robot_j in robot.joints if robot_j.name in frozen)
    assert len(robot.mimic_joints) == 10
    assert model.mimic["left_index_distal_joint"] == ("left_index_proximal_joint", 1.155, 0.0)
    assert model.mimic["right_thumb_distal_joint"] == ("right_thumb_proximal_joint", 1.0, 0.0)
    # the action vector holds only actuated joints: 29 body + 2 x 6 hand
    assert model.dof == 41 and len(model.tree_joint_names) == 51
    assert not set(model.mimic) & set(model.joint_names)
    with pytest.raises(KinematicsError, match="mimic joint"):
        NumpyFK(model, joint_order=[*model.joint_names[:-1], "left_index_distal_joint"])


def test_g1_fk_matches_pinocchio(urdf, model):
    import pinocchio as pin

    frames = model.link_names
    Q = _random(model, N_CONFIGS, seed=1)
    pos, rot = NumpyFK(model, sites=frames).site_poses(Q)
    pm = pin.buildModelFromUrdf(str(urdf))
    pd = pm.createData()
    fids = [pm.getFrameId(n, pin.FrameType.BODY) for n in frames]
    err = 0.0
    for i, q in enumerate(Q):
        qp = pin.neutral(pm)
        for name, v in _tree_values(model, q).items():
            qp[pm.joints[pm.getJointId(name)].idx_q] = v
        pin.forwardKinematics(pm, pd, qp)
        pin.updateFramePlacements(pm, pd)
        for k, f in enumerate(fids):
            err = max(err, np.abs(pd.oMf[f].translation - pos[i, k]).max())
            err = max(err, np.abs(pd.oMf[f].rotation - rot[i, k]).max())
    assert err <= 1e-9


def test_g1_fk_matches_mujoco(urdf, model):
    import mujoco

    mjm = mujoco_from_urdf(urdf)
    data = mujoco.MjData(mjm)
    bodies = [n for n in model.link_names if n != model.root_link]
    ids = [mjm.body(n).id for n in bodies]
    Q = _random(model, N_CONFIGS, seed=2)
    pos, rot = NumpyFK(model, sites=bodies).site_poses(Q)
    err = 0.0
    for i, q in enumerate(Q):
        data.qpos[:] = mjm.qpos0
        for name, v in _tree_values(model, q).items():
            data.qpos[mjm.joint(name).qposadr[0]] = v
        mujoco.mj_kinematics(mjm, data)
        err = max(err, np.abs(data.xpos[ids] - pos[i]).max())
        err = max(err, np.abs(data.xmat[ids].reshape(-1, 3, 3) - rot[i]).max())
    assert err <= 1e-9


def test_g1_torch_matches_numpy_and_gradcheck(model):
    sites = [n for n in model.link_names if "tip" in n.lower() or "wrist_yaw" in n]
    Q = _random(model, 24, seed=3)
    pos, rot = NumpyFK(model, sites=sites).site_poses(Q)
    t64 = TorchFK(model, sites=sites, dtype=torch.float64)
    p, r = t64(torch.tensor(Q).reshape(4, 6, -1))
    assert np.abs(p.reshape(24, -1, 3).numpy() - pos).max() <= 1e-9
    assert np.abs(r.reshape(24, -1, 3, 3).numpy() - rot).max() <= 1e-9
    q = torch.tensor(Q[:2], requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: t64(x), (q,), eps=1e-6, atol=1e-7)


def test_g1_jacobians_finite_differences_through_mimic(model):
    sites = [n for n in model.link_names if "tip" in n.lower()] + ["left_wrist_yaw_link"]
    fk = NumpyFK(model, sites=sites)
    q = _random(model, 1, seed=4)[0]
    Jac = assert_jacobians_match_central_differences(fk, q, model.joint_names)  # (S, 6, J)
    # a finger's proximal column carries its distal joint too (multiplier 1.155): it differs
    # from the plain geometric column of the proximal joint alone
    j = model.joint_index("left_index_proximal_joint")
    assert np.abs(Jac[sites.index("left_index_tip_Link"), :3, j]).max() > 0.0


def test_mimic_rule_edge_cases():
    urdf = """<robot name="m"><link name="a"/><link name="b"/><link name="c"/><link name="d"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1"/></joint>
      <joint name="j2" type="revolute"><parent link="b"/><child link="c"/><origin xyz="0.1 0 0"/>
        <axis xyz="0 0 1"/><limit lower="-2" upper="2"/>
        <mimic joint="j1" multiplier="2" offset="0.1"/></joint>
      <joint name="j3" type="revolute"><parent link="c"/><child link="d"/><origin xyz="0.1 0 0"/>
        <axis xyz="0 0 1"/><limit lower="-2" upper="2"/><mimic joint="j2" multiplier="-0.5"/></joint>
    </robot>"""
    m = KinematicModel.from_urdf(urdf)
    assert m.joint_names == ("j1",)
    assert m.mimic["j3"] == ("j1", -1.0, -0.05)  # q3 = -0.5 (2 q1 + 0.1)
    pos = NumpyFK(m, sites=["d"]).site_poses(np.array([0.3])).pos[0]
    a1, a2 = 0.3, 0.3 + 0.7
    expect = [0.1 * np.cos(a1) + 0.1 * np.cos(a2), 0.1 * np.sin(a1) + 0.1 * np.sin(a2), 0.0]
    np.testing.assert_allclose(pos, expect, atol=1e-12)
    from h2h.errors import URDFError

    with pytest.raises(URDFError, match="mimics 'nope'"):
        parse_urdf(urdf.replace('mimic joint="j1"', 'mimic joint="nope"'))
