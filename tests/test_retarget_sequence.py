"""The sequence-level arm solve (h2h.retarget.sequence): banded algebra, the QP, the SQP window."""

from __future__ import annotations

import numpy as np

from h2h.retarget.calibration import estimate_calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.retargeter import RetargetConfig, give_way_task, rate_windows
from h2h.retarget.sequence import (
    _band_cholesky,
    _band_solve,
    _normal_band,
    _qp_admm,
    rate_gap,
    solve_arm_window,
)
from h2h.retarget.smooth import _project_window, project_feasible
from h2h.retarget.stages.arm import WRIST
from h2h.retarget.targets import skeleton_targets
from h2h.synthetic.robot_roundtrip import synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

FPS = 30.0


def _dense(ab: np.ndarray) -> np.ndarray:
    kd, N = ab.shape[0] - 1, ab.shape[1]
    H = np.zeros((N, N))
    for d in range(kd + 1):
        idx = np.arange(N - d)
        H[idx + d, idx] = H[idx, idx + d] = ab[d, : N - d]
    return H


def test_band_cholesky_solves_like_a_dense_solve():
    rng = np.random.default_rng(0)
    n, L = 3, 12
    J = rng.normal(size=(L, 4, n))
    ab = _normal_band(np.swapaxes(J, 1, 2) @ J, np.full((L, n), 0.1), 0.5)  # block diagonal + a D2^T D2 band
    H = _dense(ab)
    b = rng.normal(size=n * L)
    x = np.empty_like(b)
    _band_solve(_band_cholesky(ab), b, x)
    np.testing.assert_allclose(x, np.linalg.solve(H, b), rtol=1e-9, atol=1e-12)


def _qp(Pb, qv, n, L, lo, hi, V, A, x0):  # noqa: ANN001, ANN202
    warm = (np.zeros((L, n)), np.zeros((L - 1, n)), np.zeros((L - 2, n)))
    free = np.ones(n * L, bool)
    return _qp_admm(Pb, qv, n, L, lo, hi, V, A, x0, free, 20000, 1e-6, 1e-12, warm, 0.0)


def test_qp_without_active_bounds_is_the_unconstrained_minimum():
    rng = np.random.default_rng(1)
    n, L = 2, 20
    J = rng.normal(size=(L, 3, n))
    Pb = _normal_band(np.swapaxes(J, 1, 2) @ J, np.full((L, n), 0.2), 0.1)
    qv = 0.01 * rng.normal(size=n * L)
    big = np.full(n, 1e3)
    x, _, prim, _, _ = _qp(Pb, qv, n, L, -big, big, big, big, np.zeros(n * L))
    np.testing.assert_allclose(x, np.linalg.solve(_dense(Pb), -qv), atol=1e-6)


def test_qp_matches_the_rate_projection_on_one_joint():
    """With ``P = I`` and ``q = -x`` the QP is the rate-feasible projection of ``x``, which
    :func:`h2h.retarget.smooth._project_window` solves by its own ADMM: both agree."""
    t = np.arange(40) / FPS
    x = 0.6 * np.sin(2 * np.pi * 1.5 * t)  # 5.7 rad/s peak, 53 rad/s^2
    V, A = np.array([3.0 / FPS]), np.array([20.0 / FPS**2])
    lo, hi = np.array([-0.5]), np.array([0.55])
    Pb = np.zeros((3, 40))
    Pb[0] = 1.0
    y, *_ = _qp(Pb, -x, 1, 40, lo, hi, V, A, np.clip(x, lo, hi))
    ref = _project_window(x, np.ones(40), V[0], A[0], lo[0], hi[0], 1.0, 20000, 1e-7)
    assert rate_gap(y[:, None], V, A) < 1e-4
    np.testing.assert_allclose(y, ref, atol=2e-4)


def test_window_solve_beats_the_projection_on_a_swing_beyond_the_bounds():
    """SYNTHETIC right-arm swing at 2x PrimeU's velocity bound: the per-frame solution projected
    onto the rate bounds lags; the window solve starts early, keeps every bound and has a lower
    task error (cost and worst wrist error) than the projection it started from."""
    m = primeu_model()
    T = 60
    t = np.arange(T) / FPS
    cols = m.body_joints(1)
    q = np.tile(m.home, (T, 1))
    q[:, cols[3]] = -0.8  # elbow bent
    q[:, cols[0]] = 0.5 * np.sin(2 * np.pi * 1.5 * t) - 0.3  # shoulder pitch, 4.7 rad/s peak
    skel = synthetic_skeleton_from_robot(m, q, FPS)
    calib = estimate_calibration(skel.positions_m, skel.valid, m)
    tg = skeleton_targets(skel.positions_m, skel.valid, m, calib)
    v, a = m.velocity_limit[cols], m.acceleration_limit[cols]
    proj = project_feasible(q[:, cols], FPS, v, a, m.lower[cols], m.upper[cols])
    task = give_way_task(m, tg, np.arange(T), 1, RetargetConfig().give_way)
    V, A = 0.96 * v / FPS, 0.96 * a / FPS**2
    res = solve_arm_window(task, proj, q[:, cols], V, A, m.lower[cols], m.upper[cols], pin_start=0, pin_end=0)
    assert res.cost < 0.5 * res.cost0
    assert rate_gap(res.q, V, A) < 2e-3 and res.feasible_gap < 2e-3
    assert np.all((res.q >= m.lower[cols]) & (res.q <= m.upper[cols]))
    fk = ChainStack([m.body_chains[1]], repeat=T).fk
    err = lambda x: np.linalg.norm(fk(x).pos[:, WRIST] - tg.wrist[:, 1], axis=-1)  # noqa: E731
    assert err(res.q).max() < err(proj).max()
    # anticipation: the solve leaves the per-frame path before the projection does
    first = lambda x: np.flatnonzero(np.abs(x - q[:, cols]).max(1) > 1e-3)[0]  # noqa: E731
    assert first(res.q) <= first(proj)


def test_rate_windows_pad_and_merge():
    moved = np.zeros(40, bool)
    moved[[5, 12, 30]] = True
    assert rate_windows(moved, 3) == [(2, 16), (27, 34)]
    assert rate_windows(np.zeros(5, bool), 3) == []
