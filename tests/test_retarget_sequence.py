"""The sequence-level arm solve (h2h.retarget.sequence): banded algebra, the QP, the SQP window."""

from __future__ import annotations

import numpy as np

from h2h.retarget.calibration import estimate_calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.retargeter import (
    RetargetConfig,
    give_way_task,
    rate_windows,
    retarget_skeleton,
    target_jitter_mm,
)
from h2h.retarget.sequence import (
    SequenceWeights,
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
from h2h.synthetic.robot_roundtrip import synthetic_recovery_glitch, synthetic_skeleton_from_robot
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
    ref = _project_window(x, np.ones(40), V[0], A[0], lo[0], hi[0], (1.0, 1.0, 1.0), 20000, 1e-7)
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


def _gimbal_swing(m, T: int = 90):  # noqa: ANN001, ANN202
    """SYNTHETIC right arm raised ~75 deg swinging in pitch at 3.5 rad/s, beyond PrimeU's bounds
    (the swing of test_rate_passes_take_up_the_lag_near_a_shoulder_gimbal)."""
    t = np.arange(T) / FPS
    cols = m.body_joints(1)
    q = np.tile(m.home, (T, 1))
    q[:, cols[1]], q[:, cols[3]], q[:, cols[4]] = -1.3, -0.6, 0.8
    q[:, cols[0]] = 0.35 * np.sin(2 * np.pi * 1.6 * t)
    return q


def test_a_recovery_glitch_does_not_drag_its_neighbours_off_target():
    """SYNTHETIC gimbal swing beyond the rate bounds with a recovery glitch: the right wrist and
    hand zig-zag by +-120 mm on frames 40-45 (pose2sim-single's poorly seen left hand does the
    same). No label can meet those frames. Under least squares the window solve spends the
    arm's rate budget on them and drags the frames around them off target; with the Huber loss
    (the default) they pull with a bounded force: every other frame stays ok, and the glitch
    frames say that the target jitters (recovery noise), besides what the robot could not do."""
    m = primeu_model()
    glitch = np.arange(40, 46)
    skel = synthetic_skeleton_from_robot(m, _gimbal_swing(m), FPS)
    skel = synthetic_recovery_glitch(skel, "right", glitch, 0.12)
    ls = retarget_skeleton(skel, m, RetargetConfig(sequence=SequenceWeights(robust=0.0)))
    lab = retarget_skeleton(skel, m)
    rest = np.setdiff1d(np.arange(90), glitch)
    w_ls, w = (x.diagnostics["wrist_error_mm"][rest, 1] for x in (ls, lab))
    assert (ls.status[rest] != "ok").any() and w_ls.max() > 20.0
    assert (lab.status[rest] == "ok").all() and w.max() < 15.0
    assert (lab.status[glitch] != "ok").all()
    assert all("target_jitter" in c.split(",") for c in lab.reason_codes[glitch])
    assert "target_jitter" not in ",".join(lab.reason_codes[rest])
    dt = 1.0 / FPS
    assert np.all(np.abs(np.diff(lab.q, axis=0)) <= m.velocity_limit * dt * (1 + 1e-9))
    assert np.all(np.abs(np.diff(lab.q, 2, axis=0)) <= m.acceleration_limit * dt * dt * (1 + 1e-9))


def test_target_jitter_is_measured_against_the_human_band():
    """At 60 fps (pose2sim-single's rate): a smooth fast move (a 3 Hz, 15 cm swing: 2.8 m/s) is no
    jitter, nor is a 2 m step away from its edges; a zig-zag of +-30 mm on 4 frames is (the
    recovered left wrist of pose2sim-single, frames 88-93, has second differences of 31-57 mm).
    At 15 fps the band is beyond Nyquist and nothing is flagged (no evidence either way)."""
    fps, T = 60.0, 120
    t = np.arange(T) / fps
    ones = np.ones((T, 1), bool)
    x = np.zeros((T, 1, 3))
    x[:, 0, 0] = 0.15 * np.sin(2 * np.pi * 3.0 * t)
    assert target_jitter_mm(x, ones, fps).max() < 7.0
    x[60:64, 0, 2] += 0.03 * np.array([1, -1, 1, -1])
    j = target_jitter_mm(x, ones, fps)[:, 0]
    assert j[60:64].min() > 20.0 and np.delete(j, range(58, 66)).max() < 7.0
    assert not target_jitter_mm(x, ones, 15.0).any()
    step = np.zeros((T, 1, 3))
    step[40:, 0, 0] = 2.0
    js = target_jitter_mm(step, ones, fps)[:, 0]
    assert js[38:42].max() > 100.0 and np.delete(js, range(37, 43)).max() < 1.0


def test_finger_window_solve_keeps_a_fast_finger_nearer_its_target():
    """SYNTHETIC right index finger curling (its three flexion joints, 0.5 rad at 3.4 Hz) at 1.3x
    its velocity bound, arm still: the joint-space projection keeps the nearest feasible joint
    path, which leaves the tip off its target (pose2sim-single: hand-frame tip errors 0-3 mm per
    frame, 16-30 mm after the projection); the per-finger window solve
    (``SequenceWeights.fingers``) keeps the feasible path nearest the tip target instead (mean
    5.7 -> 1.2 mm, worst 11.5 -> 2.1 mm when written), every bound held."""
    m = primeu_model()
    T = 90
    t = np.arange(T) / FPS
    q = np.tile(m.home, (T, 1))
    cols = m.hand_index[1].reshape(5, -1)[1][[0, 2, 3]]  # right index finger, flexion joints
    amp = 0.5
    f = 1.3 * m.velocity_limit[cols].min() / (2 * np.pi * amp)
    q[:, cols] = m.lower[cols] + 0.5 + amp * (1 - np.cos(2 * np.pi * f * t))[:, None]
    assert np.all(q[:, cols] <= m.upper[cols])
    skel = synthetic_skeleton_from_robot(m, q, FPS)
    off = retarget_skeleton(skel, m, RetargetConfig(sequence=SequenceWeights(fingers=False)))
    lab = retarget_skeleton(skel, m)
    e_off, e = (x.diagnostics["fingertip_hand_error_mm"][:, 1, 1] for x in (off, lab))
    assert e.mean() < 0.5 * e_off.mean() and e.max() < 0.5 * e_off.max()
    assert (lab.status != "ok").sum() <= (off.status != "ok").sum()
    dt = 1.0 / FPS
    assert np.all(np.abs(np.diff(lab.q, axis=0)) <= m.velocity_limit * dt * (1 + 1e-9))
    assert np.all(np.abs(np.diff(lab.q, 2, axis=0)) <= m.acceleration_limit * dt * dt * (1 + 1e-9))
    assert np.all((lab.q >= m.lower - 1e-12) & (lab.q <= m.upper + 1e-12))
