"""TorchFK: parity with NumpyFK (float64 / float32), gradcheck of the analytic backward, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import shared_path
from h2h.errors import KinematicsError
from h2h.kinematics import KinematicModel, NumpyFK, TorchFK
from kinematics_helpers import SLIDER_URDF, random_configs, write_synthetic_urdf


@pytest.fixture(scope="module", params=["wuji", "synthetic", "slider"])
def model(request, tmp_path_factory):
    if request.param == "slider":
        return KinematicModel.from_urdf(SLIDER_URDF)
    if request.param == "wuji":
        m = KinematicModel.from_urdf(shared_path("wuji-hand", "urdf", "right.urdf"))
        m.add_site(
            "thumb_pad", "right_finger1_link4", pos=(0.005, 0.0, 0.012), quat_wxyz=(0.8, 0.2, 0.3, -0.1)
        )
        return m
    return KinematicModel.from_urdf(write_synthetic_urdf(tmp_path_factory.mktemp("kin")))


def _sites(model):
    return model.site_names + model.link_names


def test_numpy_torch_parity_float64_and_float32(model):
    order = list(reversed(model.joint_names))
    sites = _sites(model)
    fk = NumpyFK(model, joint_order=order, sites=sites)
    Q = random_configs(model, 64, seed=11)
    pos, rot = fk.site_poses(Q)
    t64 = TorchFK(model, joint_order=order, sites=sites, dtype=torch.float64)
    p64, r64 = t64(torch.tensor(Q))
    assert p64.dtype == torch.float64
    assert np.abs(p64.numpy() - pos).max() <= 1e-9 and np.abs(r64.numpy() - rot).max() <= 1e-9
    t32 = TorchFK(model, joint_order=order, sites=sites, dtype=torch.float32)
    p32, r32 = t32(torch.tensor(Q, dtype=torch.float32))
    assert p32.dtype == torch.float32
    assert np.abs(p32.numpy() - pos).max() <= 1e-5 and np.abs(r32.numpy() - rot).max() <= 1e-5


def test_any_leading_shape(model):
    tfk = TorchFK(model, dtype=torch.float64)
    Q = torch.tensor(random_configs(model, 24, seed=12))
    pos, rot = tfk(Q)
    S = len(tfk.site_names)
    pos3, rot3 = tfk(Q.reshape(2, 3, 4, model.dof))
    assert pos3.shape == (2, 3, 4, S, 3) and rot3.shape == (2, 3, 4, S, 3, 3)
    torch.testing.assert_close(pos3.reshape(24, S, 3), pos, rtol=0, atol=1e-15)
    pos1, _ = tfk(Q[7])
    assert pos1.shape == (S, 3)
    torch.testing.assert_close(pos1, pos[7], rtol=0, atol=1e-15)


def test_gradcheck_small_batch(model):
    order = list(reversed(model.joint_names))
    tfk = TorchFK(model, joint_order=order, sites=_sites(model), dtype=torch.float64)
    q = torch.tensor(random_configs(model, 3, seed=13), requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: tfk(x), (q,), eps=1e-6, atol=1e-7)
    # position-only and rotation-only losses (the other output gets no gradient)
    assert torch.autograd.gradcheck(lambda x: tfk(x)[0], (q,), eps=1e-6, atol=1e-7)
    assert torch.autograd.gradcheck(lambda x: tfk(x)[1], (q,), eps=1e-6, atol=1e-7)


def test_position_gradient_equals_jacobian_transpose(model):
    """d/dq sum_s v_s . p_s = sum_s v_s^T J_lin,s (the numpy geometric Jacobian)."""
    sites = _sites(model)
    fk = NumpyFK(model, sites=sites)
    tfk = TorchFK(model, sites=sites, dtype=torch.float64)
    Q = random_configs(model, 4, seed=14)
    v = np.random.default_rng(0).normal(size=(4, len(sites), 3))
    q = torch.tensor(Q, requires_grad=True)
    (tfk(q)[0] * torch.tensor(v)).sum().backward()
    expect = np.einsum("nsc,nscj->nj", v, fk.site_jacobians(Q)[:, :, :3])
    np.testing.assert_allclose(q.grad.numpy(), expect, atol=1e-12)


def test_float32_gradients_close_to_float64(model):
    tfk64 = TorchFK(model, dtype=torch.float64)
    tfk32 = TorchFK(model, dtype=torch.float32)
    Q = random_configs(model, 16, seed=15)
    grads = []
    for tfk, dt in ((tfk64, torch.float64), (tfk32, torch.float32)):
        q = torch.tensor(Q, dtype=dt, requires_grad=True)
        pos, rot = tfk(q)
        (pos.square().sum() + rot[..., 0, :].sum()).backward()
        grads.append(q.grad.double().numpy())
    np.testing.assert_allclose(grads[1], grads[0], atol=1e-5)


def test_only_requested_sites_are_evaluated(model):
    site = model.link_names[-1]
    one = TorchFK(model, sites=[site], dtype=torch.float64)
    full = TorchFK(model, dtype=torch.float64, sites=_sites(model))
    q = torch.tensor(random_configs(model, 5, seed=16), requires_grad=True)
    torch.testing.assert_close(one(q)[0][:, 0], full(q)[0][:, _sites(model).index(site)], rtol=0, atol=1e-15)
    one(q)[0].sum().backward()
    up = model.compile()[0].ancestors[model.frame(site).anchor]
    unrelated = [model.joint_names[j] for j in np.flatnonzero(~up)]
    for name in unrelated:
        assert q.grad[:, model.joint_index(name)].abs().max() == 0.0


def test_bad_input_is_rejected(model):
    tfk = TorchFK(model, dtype=torch.float64)
    with pytest.raises(KinematicsError, match="shape"):
        tfk(torch.zeros(3, model.dof + 1, dtype=torch.float64))
    with pytest.raises(KinematicsError, match="dtype"):
        tfk(torch.zeros(3, model.dof, dtype=torch.float32))
    q = torch.zeros(3, model.dof, dtype=torch.float64)
    q[1, 0] = float("nan")
    with pytest.raises(KinematicsError, match="NaN"):
        tfk(q)
    with pytest.raises(KinematicsError, match="dtype"):
        TorchFK(model, dtype=torch.float16)


def test_double_backward_is_refused_not_wrong(model):
    tfk = TorchFK(model, dtype=torch.float64)
    q = torch.tensor(random_configs(model, 2, seed=17), requires_grad=True)
    (g,) = torch.autograd.grad(tfk(q)[0].sum(), q, create_graph=True)
    with pytest.raises(RuntimeError):
        g.sum().backward()


def test_module_moves_with_to(model):
    tfk = TorchFK(model, dtype=torch.float64)
    moved = tfk.to(torch.float32)
    assert moved.dtype == torch.float32
    pos, _ = moved(torch.zeros(2, model.dof))
    assert pos.dtype == torch.float32
    if torch.cuda.is_available():
        cu = TorchFK(model, dtype=torch.float64, device="cuda")
        q = torch.tensor(random_configs(model, 8, seed=18))
        torch.testing.assert_close(
            cu(q.cuda())[0].cpu(), TorchFK(model, dtype=torch.float64)(q)[0], atol=1e-12, rtol=0
        )
