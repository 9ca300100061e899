"""Lie-group axioms for SO(3) and unit quaternions (numpy and torch)."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.errors import KinematicsError
from h2h.kinematics import lie

RNG = np.random.default_rng(7)


def _random_rotvecs(n: int, max_angle: float = np.pi) -> np.ndarray:
    axis = RNG.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * RNG.uniform(0.0, max_angle, size=(n, 1))


def test_exp_is_a_rotation_and_matches_rodrigues_series():
    w = _random_rotvecs(200)
    R = lie.so3_exp(w)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # the rotation axis is a fixed point
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, w), w, atol=1e-12)
    # exp(w) = sum_k K^k / k! (matrix exponential series)
    from scipy.linalg import expm

    for k in range(5):
        np.testing.assert_allclose(R[k], expm(lie.skew(w[k])), atol=1e-12)


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e-7, 1e-12, 0.0])
def test_log_exp_round_trip_near_zero(scale):
    w = _random_rotvecs(100, max_angle=np.pi * 0.999) * scale
    np.testing.assert_allclose(lie.so3_log(lie.so3_exp(w)), w, atol=1e-12)


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-9, 1e-6, 1e-3])
def test_exp_log_round_trip_near_pi(eps):
    w = _random_rotvecs(100)
    w = w / np.linalg.norm(w, axis=-1, keepdims=True) * (np.pi - eps)
    R = lie.so3_exp(w)
    R_back = lie.so3_exp(lie.so3_log(R))
    np.testing.assert_allclose(R_back, R, atol=1e-9)
    # the angle is recovered; at exactly pi the axis sign is ambiguous (w and -w are the same)
    np.testing.assert_allclose(np.linalg.norm(lie.so3_log(R), axis=-1), np.pi - eps, atol=1e-9)


def test_exp_of_log_is_identity_on_random_rotations():
    R = lie.random_rotations(300, RNG)
    np.testing.assert_allclose(lie.so3_exp(lie.so3_log(R)), R, atol=1e-12)


def test_exp_homomorphism_on_a_common_axis():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    a, b = 0.7, -1.9
    np.testing.assert_allclose(
        lie.so3_exp(a * axis) @ lie.so3_exp(b * axis), lie.so3_exp((a + b) * axis), atol=1e-14
    )


def test_quaternion_matrix_round_trip_and_double_cover():
    q = lie.quat_normalize(RNG.normal(size=(300, 4)))
    R = lie.quat_to_matrix(q)
    np.testing.assert_allclose(lie.quat_to_matrix(-q), R, atol=1e-14)  # q and -q: same rotation
    q_back = lie.matrix_to_quat(R)
    assert np.all(q_back[:, 0] >= 0.0)
    sign = np.sign(np.sum(q_back * q, axis=-1, keepdims=True))
    np.testing.assert_allclose(q_back, sign * q, atol=1e-12)


def test_matrix_to_quat_at_180_degrees():
    for axis in np.eye(3):
        R = lie.so3_exp(np.pi * axis)
        q = lie.matrix_to_quat(R)
        np.testing.assert_allclose(np.abs(q), np.concatenate([[0.0], axis]), atol=1e-15)


def test_quaternion_product_is_rotation_composition():
    a = lie.quat_normalize(RNG.normal(size=(100, 4)))
    b = lie.quat_normalize(RNG.normal(size=(100, 4)))
    c = lie.quat_normalize(RNG.normal(size=(100, 4)))
    Ra, Rb = lie.quat_to_matrix(a), lie.quat_to_matrix(b)
    np.testing.assert_allclose(lie.quat_to_matrix(lie.quat_mul(a, b)), Ra @ Rb, atol=1e-12)
    # associativity, identity, inverse
    np.testing.assert_allclose(
        lie.quat_mul(lie.quat_mul(a, b), c), lie.quat_mul(a, lie.quat_mul(b, c)), atol=1e-12
    )
    one = np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(lie.quat_mul(a, one), a, atol=1e-15)
    np.testing.assert_allclose(lie.quat_mul(a, lie.quat_conj(a)), np.broadcast_to(one, a.shape), atol=1e-12)


def test_rotvec_quat_round_trip():
    w = _random_rotvecs(100, max_angle=np.pi * 0.99)
    q = lie.rotvec_to_quat(w)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(lie.quat_to_matrix(q), lie.so3_exp(w), atol=1e-12)
    np.testing.assert_allclose(lie.quat_to_rotvec(q), w, atol=1e-12)


def test_rpy_matches_urdf_convention_and_round_trips():
    rpy = np.column_stack(
        [
            RNG.uniform(-np.pi, np.pi, 200),
            RNG.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, 200),
            RNG.uniform(-np.pi, np.pi, 200),
        ]
    )
    R = lie.rpy_to_matrix(rpy)
    ex, ey, ez = np.eye(3)
    expect = lie.so3_exp(rpy[:, 2:3] * ez) @ lie.so3_exp(rpy[:, 1:2] * ey) @ lie.so3_exp(rpy[:, 0:1] * ex)
    np.testing.assert_allclose(R, expect, atol=1e-12)
    np.testing.assert_allclose(lie.matrix_to_rpy(R), rpy, atol=1e-9)


def test_quat_normalize_rejects_zero():
    with pytest.raises(KinematicsError):
        lie.quat_normalize(np.zeros(4))


def test_torch_exp_log_match_numpy_and_are_differentiable():
    torch = pytest.importorskip("torch")
    w = np.concatenate([_random_rotvecs(50), _random_rotvecs(5) * 1e-9, _random_rotvecs(5) * (np.pi - 1e-7)])
    wt = torch.tensor(w, dtype=torch.float64)
    R = lie.torch_so3_exp(wt)
    np.testing.assert_allclose(R.numpy(), lie.so3_exp(w), atol=1e-12)
    np.testing.assert_allclose(lie.torch_so3_log(R).numpy(), lie.so3_log(lie.so3_exp(w)), atol=1e-9)
    x = torch.tensor(_random_rotvecs(4, max_angle=2.5), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lie.torch_so3_exp, (x,))
    assert torch.autograd.gradcheck(lambda v: lie.torch_so3_log(lie.torch_so3_exp(v)), (x,))
