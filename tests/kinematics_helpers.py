"""Helpers shared by tests/test_kinematics_*.py: cross-check models built from the same URDF."""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from h2h.kinematics import lie

# A small synthetic test robot: a branch, chains of fixed joints, unaligned axes, a prismatic
# and a continuous joint, non-trivial origins everywhere.
SYNTHETIC_URDF = """<?xml version="1.0"?>
<robot name="synthetic_test_tree">
  <link name="base"/> <link name="a1"/> <link name="a2"/> <link name="a2_fixed"/> <link name="a3"/>
  <link name="a3_tip"/> <link name="a3_tip2"/> <link name="b1"/> <link name="b2"/> <link name="b_tip"/>
  <joint name="j_a1" type="revolute">
    <parent link="base"/><child link="a1"/>
    <origin xyz="0.1 -0.05 0.2" rpy="0.3 -0.2 0.5"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" velocity="3" effort="10"/>
  </joint>
  <joint name="j_a2" type="prismatic">
    <parent link="a1"/><child link="a2"/>
    <origin xyz="0.0 0.12 0.03" rpy="-0.4 0.1 0.0"/><axis xyz="0.6 0.0 0.8"/>
    <limit lower="-0.1" upper="0.2" velocity="0.5" effort="50"/>
  </joint>
  <joint name="j_a2_fixed" type="fixed">
    <parent link="a2"/><child link="a2_fixed"/><origin xyz="0.05 0.0 -0.02" rpy="0.0 0.7 0.0"/>
  </joint>
  <joint name="j_a3" type="continuous">
    <parent link="a2_fixed"/><child link="a3"/>
    <origin xyz="0.0 0.0 0.15" rpy="0.1 0.2 0.3"/><axis xyz="1 2 -2"/>
  </joint>
  <joint name="j_a3_tip" type="fixed">
    <parent link="a3"/><child link="a3_tip"/><origin xyz="0.07 0.01 0.0" rpy="1.0 0.0 -0.5"/>
  </joint>
  <joint name="j_a3_tip2" type="fixed">
    <parent link="a3_tip"/><child link="a3_tip2"/><origin xyz="0.0 0.02 0.03" rpy="0.0 0.0 1.2"/>
  </joint>
  <joint name="j_b1" type="revolute">
    <parent link="base"/><child link="b1"/>
    <origin xyz="-0.1 0.2 0.0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-1.5" upper="1.5" velocity="3" effort="10"/>
  </joint>
  <joint name="j_b2" type="revolute">
    <parent link="b1"/><child link="b2"/>
    <origin xyz="0.0 0.0 0.25" rpy="0 0.3 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.5" upper="1.5" velocity="3" effort="10"/>
  </joint>
  <joint name="j_b_tip" type="fixed">
    <parent link="b2"/><child link="b_tip"/><origin xyz="0.0 0.0 0.1" rpy="0 0 0"/>
  </joint>
</robot>
"""


# A prismatic joint at the root, then a revolute joint and a fixed tip.
SLIDER_URDF = """<robot name="slider">
        <link name="base"/><link name="cart"/><link name="pole"/><link name="tip"/>
        <joint name="slide" type="prismatic"><parent link="base"/><child link="cart"/>
          <origin xyz="0.1 0.2 0.3" rpy="0.2 0.1 -0.3"/><axis xyz="0.3 -0.4 0.5"/>
          <limit lower="-0.5" upper="0.5" velocity="1" effort="1"/></joint>
        <joint name="hinge" type="revolute"><parent link="cart"/><child link="pole"/>
          <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>
          <limit lower="-2" upper="2" velocity="1" effort="1"/></joint>
        <joint name="tip_fixed" type="fixed"><parent link="pole"/><child link="tip"/>
          <origin xyz="0 0 0.4" rpy="0 0 0"/></joint></robot>"""


def write_synthetic_urdf(folder: Path) -> Path:
    """Write :data:`SYNTHETIC_URDF` with inertials added (MuJoCo needs masses) and return its path."""
    root = ET.fromstring(SYNTHETIC_URDF)
    for link in root.findall("link"):
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "mass", value="0.1")
        ET.SubElement(inertial, "inertia", ixx="1e-4", iyy="1e-4", izz="1e-4", ixy="0", ixz="0", iyz="0")
    path = Path(folder) / "synthetic_test_tree.urdf"
    ET.ElementTree(root).write(path)
    return path


def mujoco_from_urdf(urdf_path: Path):
    """Load a URDF into MuJoCo with meshes stripped and fixed-joint links kept as bodies."""
    import mujoco

    root = ET.parse(urdf_path).getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    for mj in root.findall("mujoco"):
        root.remove(mj)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", fusestatic="false", balanceinertia="true", discardvisual="true")
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "stripped.urdf"
        ET.ElementTree(root).write(f)
        return mujoco.MjModel.from_xml_path(str(f))


def random_configs(model, n: int, seed: int = 0) -> np.ndarray:
    """``(n, J)`` uniform within limits (``[-pi, pi]`` where unlimited)."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(model.lower), model.lower, -np.pi)
    hi = np.where(np.isfinite(model.upper), model.upper, np.pi)
    return rng.uniform(lo, hi, size=(n, model.dof))


def pinocchio_frame_poses(urdf_path: Path, joint_names, frames, Q: np.ndarray):
    """Pinocchio FK of body frames ``frames`` for ``Q (N, J)`` in ``joint_names`` order."""
    import pinocchio as pin

    pm = pin.buildModelFromUrdf(str(urdf_path))
    pd = pm.createData()
    joints = [pm.joints[pm.getJointId(n)] for n in joint_names]
    fids = [pm.getFrameId(n, pin.FrameType.BODY) for n in frames]
    pos = np.empty((len(Q), len(frames), 3))
    rot = np.empty((len(Q), len(frames), 3, 3))
    for i, q in enumerate(Q):
        qp = pin.neutral(pm)
        for jm, qj in zip(joints, q, strict=True):
            if jm.nq == 2:  # continuous joint: (cos q, sin q)
                qp[jm.idx_q : jm.idx_q + 2] = np.cos(qj), np.sin(qj)
            else:
                qp[jm.idx_q] = qj
        pin.forwardKinematics(pm, pd, qp)
        pin.updateFramePlacements(pm, pd)
        for k, f in enumerate(fids):
            pos[i, k] = pd.oMf[f].translation
            rot[i, k] = pd.oMf[f].rotation
    return pos, rot


def mujoco_body_poses(mjm, joint_names, bodies, Q: np.ndarray, kind: str = "body"):
    """MuJoCo world poses of ``bodies`` (or sites, ``kind="site"``) for ``Q (N, J)``.

    qpos is mapped by joint name; returns ``xpos``/``xmat`` (or ``site_xpos``/``site_xmat``).
    """
    import mujoco

    data = mujoco.MjData(mjm)
    adr = [mjm.joint(n).qposadr[0] for n in joint_names]
    lookup = mjm.site if kind == "site" else mjm.body
    ids = [lookup(n).id for n in bodies]
    pos = np.empty((len(Q), len(bodies), 3))
    rot = np.empty((len(Q), len(bodies), 3, 3))
    for i, q in enumerate(Q):
        data.qpos[:] = mjm.qpos0
        data.qpos[adr] = q
        mujoco.mj_kinematics(mjm, data)
        xpos, xmat = (data.site_xpos, data.site_xmat) if kind == "site" else (data.xpos, data.xmat)
        pos[i] = xpos[ids]
        rot[i] = xmat[ids].reshape(-1, 3, 3)
    return pos, rot


def assert_jacobians_match_central_differences(
    fk, q: np.ndarray, names, h: float = 1e-6, atol: float = 1e-7, rotations: bool = True
) -> np.ndarray:
    """Each column ``j`` of ``fk.site_jacobians(q)`` (S, 6, J) equals the central difference of the
    site poses in ``q_j``: positions directly, rotations through ``so3_log(R(q + h) R(q - h)^T)``.
    ``names[j]`` labels a failing column; returns the Jacobians."""
    Jac = fk.site_jacobians(q)  # (S, 6, J)
    for j in range(q.size):
        dq = np.zeros(q.size)
        dq[j] = h
        (pp, Rp), (pm, Rm) = fk.site_poses(q + dq), fk.site_poses(q - dq)
        np.testing.assert_allclose(Jac[:, :3, j], (pp - pm) / (2 * h), atol=atol, err_msg=names[j])
        if rotations:
            w = lie.so3_log(Rp @ np.swapaxes(Rm, -1, -2)) / (2 * h)  # (S, 3) angular velocity
            np.testing.assert_allclose(Jac[:, 3:, j], w, atol=atol, err_msg=names[j])
    return Jac
