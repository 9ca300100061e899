"""FK on the checked-in PrimeU-compatible model: vs Pinocchio (URDF), MuJoCo (MJCF sites), torch parity.

Skips when ``src/h2h/robots/primeu/`` has not been generated yet.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import REPO_ROOT
from h2h.kinematics import KinematicModel, NumpyFK, TorchFK
from kinematics_helpers import (
    assert_jacobians_match_central_differences,
    mujoco_body_poses,
    pinocchio_frame_poses,
    random_configs,
)

PRIMEU = REPO_ROOT / "src" / "h2h" / "robots" / "primeu"
URDF, MJCF = PRIMEU / "primeu.urdf", PRIMEU / "primeu.xml"
N_CONFIGS = 120


@pytest.fixture(scope="module")
def mjm():
    if not MJCF.exists():
        pytest.skip(f"{MJCF} not generated yet")
    import mujoco

    return mujoco.MjModel.from_xml_path(str(MJCF))


@pytest.fixture(scope="module")
def model():
    if not URDF.exists():
        pytest.skip(f"{URDF} not generated yet")
    return KinematicModel.from_urdf(URDF)


@pytest.fixture(scope="module")
def site_names(mjm):
    import mujoco

    return tuple(mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_SITE, i) for i in range(mjm.nsite))


def test_primeu_has_60_dof(model):
    assert model.dof == 60
    assert np.all(np.isfinite(model.lower)) and np.all(np.isfinite(model.upper))


def test_primeu_fk_matches_pinocchio(model):
    frames = model.link_names  # the site frames are fixed leaf links in the URDF
    fk = NumpyFK(model, sites=frames)
    Q = random_configs(model, N_CONFIGS, seed=21)
    pos, rot = fk.site_poses(Q)
    pos_pin, rot_pin = pinocchio_frame_poses(URDF, model.joint_names, frames, Q)
    assert np.abs(pos - pos_pin).max() <= 1e-9
    assert np.abs(rot - rot_pin).max() <= 1e-9


def test_primeu_sites_match_mujoco(model, mjm, site_names):
    order = tuple(reversed(model.joint_names))
    fk = NumpyFK(model, joint_order=order, sites=site_names)  # URDF site links, by name
    Q = random_configs(model, N_CONFIGS, seed=22)[:, ::-1]
    pos, rot = fk.site_poses(Q)
    pos_mj, rot_mj = mujoco_body_poses(mjm, order, site_names, Q, kind="site")
    assert np.abs(pos - pos_mj).max() <= 1e-9
    assert np.abs(rot - rot_mj).max() <= 1e-9


def test_embodiment_sites_match_mujoco(mjm, site_names):
    """The Embodiment's site attachment (embodiment.yaml) gives the MJCF's site frames."""
    from h2h.embodiment import load_primeu

    emb = load_primeu()
    fk = emb.fk(sites=site_names)
    Q = random_configs(emb.model, 40, seed=23)  # tree order
    Q_action = Q[:, emb.model.resolve_joint_order(emb.action_order).argsort()]
    pos, rot = fk.site_poses(Q_action)
    pos_mj, rot_mj = mujoco_body_poses(mjm, emb.action_order, site_names, Q_action, kind="site")
    assert np.abs(pos - pos_mj).max() <= 1e-9
    assert np.abs(rot - rot_mj).max() <= 1e-9


def test_primeu_jacobians_finite_differences(model, site_names):
    fk = NumpyFK(model, sites=site_names)
    q = random_configs(model, 1, seed=24)[0]
    assert_jacobians_match_central_differences(fk, q, model.joint_names)


def test_primeu_jacobian_columns_follow_the_action_order():
    """Columns are in the caller's joint order (here the action order, a permutation of the
    URDF tree order): finite differences in that order must match."""
    from h2h.embodiment import load_primeu

    emb = load_primeu()
    fk = emb.fk(sites=["left_palm", "right_index_tip", "head"])
    assert tuple(fk.joint_order) != tuple(emb.model.joint_names)  # the order really is permuted
    q = emb.keyframes["home"] + np.random.default_rng(3).uniform(-0.2, 0.2, emb.dof)
    assert_jacobians_match_central_differences(fk, q, emb.action_order, rotations=False)


def test_primeu_torch_parity_and_gradcheck(model, site_names):
    fk = NumpyFK(model, sites=site_names)
    Q = random_configs(model, 32, seed=25)
    pos, rot = fk.site_poses(Q)
    t64 = TorchFK(model, sites=site_names, dtype=torch.float64)
    p64, r64 = t64(torch.tensor(Q).reshape(4, 8, -1))
    assert np.abs(p64.reshape(32, -1, 3).numpy() - pos).max() <= 1e-9
    assert np.abs(r64.reshape(32, -1, 3, 3).numpy() - rot).max() <= 1e-9
    t32 = TorchFK(model, sites=site_names, dtype=torch.float32)
    p32, r32 = t32(torch.tensor(Q, dtype=torch.float32))
    assert np.abs(p32.numpy() - pos).max() <= 1e-5 and np.abs(r32.numpy() - rot).max() <= 1e-5
    q = torch.tensor(Q[:2], requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: t64(x), (q,), eps=1e-6, atol=1e-7)
