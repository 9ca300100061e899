"""The compiled SO(3) kernels of the retargeter equal the one numpy implementation, h2h.kinematics.lie."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.kinematics import lie
from h2h.retarget import fast

pytestmark = pytest.mark.skipif(not fast.HAVE_NUMBA, reason="numba not installed")


def _rotations(rng: np.random.Generator) -> np.ndarray:
    """Random axes at angles from 0 to pi, crowded near 0, at the 3 rad switch and near pi."""
    angles = np.concatenate([
        [0.0, 1e-9, 1e-6, 1e-4, 1e-3], rng.uniform(0, np.pi, 40), [2.999, 3.0, 3.001, np.pi - 1e-6, np.pi],
    ])
    axes = rng.standard_normal((angles.size, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return lie.so3_exp(axes * angles[:, None])  # (N, 3, 3)


def test_compiled_so3_log_matches_lie():
    for R in _rotations(np.random.default_rng(0)):
        out = np.empty(3)
        fast._so3_log(np.ascontiguousarray(R), out)
        want = lie.so3_log(R[None])[0]
        if np.linalg.norm(want) > np.pi - 1e-5:  # at pi, w and -w are the same rotation
            assert np.allclose(lie.so3_exp(out), R, atol=1e-9)
        else:
            np.testing.assert_allclose(out, want, atol=1e-10)


def test_compiled_left_jacobian_inverse_matches_lie():
    rng = np.random.default_rng(1)
    tiny = 1e-5 * rng.standard_normal((3, 3))
    phis = np.concatenate([np.zeros((1, 3)), tiny, rng.standard_normal((20, 3))])  # (24, 3)
    for w in phis:
        out = np.empty((3, 3))
        fast._jl_inv(w, out, np.empty((3, 3)))  # K (3, 3) scratch
        np.testing.assert_allclose(out, lie.so3_left_jacobian_inv(w), atol=1e-12)


def test_lie_so3_log_inverts_exp_across_the_route_switch():
    R = _rotations(np.random.default_rng(2))
    w = lie.so3_log(R)  # one batch with angles >= 3 rad: the quaternion route for all
    np.testing.assert_allclose(lie.so3_exp(w), R, atol=1e-9)
    small = R[np.linalg.norm(lie.so3_log(R), axis=-1) < 2.9]  # the arccos route
    np.testing.assert_allclose(lie.so3_exp(lie.so3_log(small)), small, atol=1e-12)
