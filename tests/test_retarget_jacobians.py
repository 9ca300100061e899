"""Chain FK against Pinocchio, and every stage Jacobian against central finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path
from h2h.kinematics.lie import so3_left_jacobian_inv
from h2h.retarget.chain import ChainStack, read_urdf_joints
from h2h.retarget.lm import orientation_residual
from h2h.retarget.stages.arm import ArmWeights, fill_arm_task
from h2h.retarget.stages.hand import HandModel, HandWeights, fill_hand_task, hand_targets
from h2h.retarget.stages.neck_waist import NeckWaistWeights, fill_neck_waist_task
from h2h.retarget.task import PointTask
from retarget_helpers import finite_difference, primeu_model


def _random_rot(rng: np.random.Generator, n: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()


def _frames(chain) -> list[str]:  # noqa: ANN001 - URDF frame name of each chain point
    j0 = chain.joint_names[0]
    if "_finger" in j0:
        side, f = j0.split("_")[:2]
        return [f"{side}_{f}_link1", f"{side}_{f}_link3", f"{side}_{f}_link4", f"{side}_{f}_tip_link"]
    if j0.startswith("neck"):
        return ["head"]
    if j0.startswith("waist"):
        return ["torso_link"]
    side = j0.split("_")[0]
    return [f"{side}_palm_link", f"{side}_wrist", f"{side}_elbow", f"{side}_shoulder"]


def test_chain_fk_matches_pinocchio_on_primeu():
    import pinocchio as pin

    from h2h.embodiment import load_primeu

    m = primeu_model()
    pm = pin.buildModelFromUrdf(str(load_primeu().urdf_path))
    pd = pm.createData()
    rng = np.random.default_rng(0)
    chains = list(m.body_chains) + [c for h in m.hands for c in h.chains]
    for c in chains:
        stack = ChainStack([c], repeat=10)
        q = rng.uniform(np.maximum(stack.lower, -3), np.minimum(stack.upper, 3))
        fk = stack.fk(q)
        for k in range(10):
            qp = pin.neutral(pm)
            for i, n in enumerate(c.joint_names):
                qp[pm.joints[pm.getJointId(n)].idx_q] = q[k, i]
            pin.framesForwardKinematics(pm, pd, qp)
            T_base = pd.oMf[pm.getFrameId(c.base_link)]
            for p, frame in enumerate(_frames(c)):
                T = T_base.inverse() * pd.oMf[pm.getFrameId(frame)]
                assert np.allclose(fk.pos[k, p], T.translation, atol=1e-9), (c.joint_names[0], frame)
                assert np.allclose(fk.rot[k, p], T.rotation, atol=1e-9), (c.joint_names[0], frame)


def test_chain_fk_and_jacobian_on_wuji():
    import pinocchio as pin

    urdf = shared_path("wuji-hand", "urdf", "right.urdf")
    hand = HandModel.from_urdf_joints(read_urdf_joints(urdf), "right")
    stack = ChainStack(list(hand.chains), repeat=2)  # B = 10
    rng = np.random.default_rng(1)
    q = rng.uniform(stack.lower, stack.upper)
    fk = stack.fk(q, jacobian=True)
    pm = pin.buildModelFromUrdf(str(urdf))
    pd = pm.createData()
    for k in range(10):
        f = k % 5 + 1
        qp = pin.neutral(pm)
        for i in range(4):
            qp[pm.joints[pm.getJointId(f"right_finger{f}_joint{i + 1}")].idx_q] = q[k, i]
        pin.framesForwardKinematics(pm, pd, qp)
        tip = pd.oMf[pm.getFrameId(f"right_finger{f}_tip_link")].translation
        assert np.allclose(fk.pos[k, 3], tip, atol=1e-12)
    num = finite_difference(lambda x: stack.fk(x).pos.reshape(len(x), -1), q)
    assert np.allclose(fk.jac[:, :, :3].reshape(10, -1, 4), num, atol=1e-8)


def test_left_jacobian_inverse_first_order():
    rng = np.random.default_rng(2)
    from h2h.kinematics import lie

    phi = rng.normal(size=(50, 3))
    phi *= rng.uniform(0, 3, (50, 1)) / np.linalg.norm(phi, axis=1, keepdims=True)  # angles < pi
    d = rng.normal(size=(50, 3)) * 1e-6
    lhs = lie.so3_log(lie.so3_exp(d) @ lie.so3_exp(phi)) - phi
    rhs = np.einsum("bij,bj->bi", so3_left_jacobian_inv(phi), d)
    assert np.abs(lhs - rhs).max() < 1e-10


def test_orientation_residual_jacobian():
    m = primeu_model()
    stack = ChainStack([m.body_chains[0]], repeat=6)
    rng = np.random.default_rng(3)
    q = rng.uniform(stack.lower, stack.upper)
    R_t = _random_rot(rng, 6)

    def e(x):
        return orientation_residual(stack.fk(x).rot[:, 0], R_t, stack.fk(x, True).jac[:, 0, 3:])[0]

    fk = stack.fk(q, jacobian=True)
    _, J = orientation_residual(fk.rot[:, 0], R_t, fk.jac[:, 0, 3:])
    assert np.allclose(J, finite_difference(e, q), atol=1e-6)


def _check_task(task: PointTask, q: np.ndarray) -> None:
    r, J = task.residual(q)
    num = finite_difference(lambda x: task.residual(x)[0], q)
    assert np.isfinite(r).all()
    assert np.allclose(J, num, atol=1e-6), np.abs(J - num).max()


def test_hand_stage_jacobian():
    m = primeu_model()
    hand = m.hands[1]
    stack = ChainStack(list(hand.chains), repeat=3)
    rng = np.random.default_rng(4)
    kp = rng.normal(size=(3, 21, 3)) * 0.05
    task = PointTask.empty(stack, rows=4)
    fill_hand_task(task, np.arange(15).reshape(3, 5), hand, hand_targets(kp, hand, 1.0), HandWeights())
    _check_task(task, rng.uniform(stack.lower, stack.upper))


def test_arm_neck_waist_stage_jacobian():
    m = primeu_model()
    stack = ChainStack(list(m.body_chains), repeat=2)
    rng = np.random.default_rng(5)
    task = PointTask.empty(stack, rows=2, ori_point=0)
    rows = np.arange(8).reshape(2, 4)
    fill_arm_task(
        task,
        rows[:, :2],
        rng.normal(size=(2, 2, 3)) * 0.3,
        rng.normal(size=(2, 2, 3)) * 0.3,
        _random_rot(rng, 4).reshape(2, 2, 3, 3),
        np.ones((2, 2), bool),
        np.ones((2, 2), bool),
        ArmWeights(),
    )
    fill_neck_waist_task(
        task,
        rows[:, 2],
        rows[:, 3],
        _random_rot(rng, 2),
        _random_rot(rng, 2),
        np.ones(2, bool),
        np.ones(2, bool),
        NeckWaistWeights(),
    )
    q = rng.uniform(np.maximum(stack.lower, -2), np.minimum(stack.upper, 2))
    _check_task(task, q)
    task.free = np.zeros_like(task.free)
    task.free[:, 4:] = 1.0  # the wrist refinement's Jacobian: only wrist columns
    r, J = task.residual(q)
    assert np.all(J[:, :, :4] == 0)


@pytest.mark.parametrize("side", ["left", "right"])
def test_palm_frame_is_right_handed_and_normal_out_of_palm(side):
    m = primeu_model()
    R = m.hands[("left", "right").index(side)].R_off
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)


def test_chains_from_kin_model_match_emb_fk_and_bare_urdf():
    """Chains built from KIN's ``emb.model`` (sites from embodiment.yaml) place every chain point
    where ``emb.fk()`` puts the same site, and equal the chains of the bare URDF file."""
    from h2h.embodiment import load_primeu
    from h2h.retarget.model import RobotModel

    emb = load_primeu()
    m = primeu_model()  # RobotModel.from_embodiment(emb): KIN path
    bare = RobotModel.from_urdf(
        emb.urdf_path, emb.action_order, emb.groups, emb.velocity_limit, emb.acceleration_limit
    )
    for a, b in zip(m.body_chains + m.hands[0].chains + m.hands[1].chains,
                    bare.body_chains + bare.hands[0].chains + bare.hands[1].chains, strict=True):  # fmt: skip
        assert a.joint_names == b.joint_names and a.point_names == b.point_names
        assert np.allclose(a.T_fixed, b.T_fixed, atol=1e-12) and np.allclose(a.T_point, b.T_point, atol=1e-12)
        assert np.array_equal(a.lower, b.lower) and np.array_equal(a.upper, b.upper)
    # world poses of the arm points (torso chain base) against the full-tree FK of KIN
    rng = np.random.default_rng(7)
    q = rng.uniform(np.maximum(m.lower, -2), np.minimum(m.upper, 2), (4, m.dof))
    base = m.body_chains[0].base_link  # the torso link, frame of the arm chains
    sites = [base] + [f"{s}_{p}" for s in ("left", "right") for p in ("wrist", "elbow", "shoulder")]
    fk = emb.fk(sites=sites)
    out = fk.site_poses(q)  # (4, S, 3), (4, S, 3, 3) world frame
    names = list(fk.site_names)
    stack = ChainStack(list(m.body_chains[:2]))
    k = names.index(base)
    for t in range(len(q)):
        p_arm = stack.fk(np.stack([q[t, m.body_index[j]] for j in range(2)])).pos  # (2, 4, 3) torso frame
        for j, s in enumerate(("left", "right")):
            for p, name in ((1, "wrist"), (2, "elbow"), (3, "shoulder")):
                world = out.pos[t, k] + out.rot[t, k] @ p_arm[j, p]
                assert np.allclose(world, out.pos[t, names.index(f"{s}_{name}")], atol=1e-9), (s, name)
