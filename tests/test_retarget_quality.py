"""Retarget quality: rate-feasible offline smoothing and the guard's degraded-status rule."""

from __future__ import annotations

import numpy as np

from h2h.artifacts import Skeleton
from h2h.retarget.guard import guard_clip
from h2h.retarget.retargeter import RetargetConfig, frame_status, retarget_skeleton
from h2h.retarget.smooth import smooth_feasible, smooth_offline
from h2h.retarget.targets import skeleton_targets
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

FPS = 30.0


def _bounds(J: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full(J, 2.0), np.full(J, 20.0)  # rad/s, rad/s^2


def test_feasible_trajectory_is_plain_zero_phase_smoothing():
    t = np.arange(120) / FPS
    q = np.stack([0.3 * np.sin(2 * np.pi * 0.5 * t), 0.2 * np.cos(2 * np.pi * 0.3 * t)], axis=1)
    v, a = _bounds(2)
    fs = smooth_feasible(q, FPS, 8.0, 1.0, v, a)
    assert np.array_equal(fs.q, smooth_offline(q, FPS, 8.0))
    assert np.array_equal(fs.q, fs.base)
    assert not fs.level.any()


def test_jitter_burst_is_smoothed_locally_to_meet_the_bounds():
    rng = np.random.default_rng(3)
    T = 150
    t = np.arange(T) / FPS
    q = np.stack([0.3 * np.sin(2 * np.pi * 0.4 * t), 0.1 * t], axis=1)
    q[60:80, 0] += rng.normal(0.0, 0.08, 20)  # a burst of jitter the robot cannot follow
    v, a = _bounds(2)
    dt = 1.0 / FPS
    base = smooth_offline(q, FPS, 8.0)
    assert np.abs(np.diff(base[:, 0], 2)).max() > 2 * a[0] * dt * dt  # the plain smoothing breaks it
    fs = smooth_feasible(q, FPS, 8.0, 1.0, v, a)
    g, _, vel, acc = guard_clip(fs.q, np.full(2, -5.0), np.full(2, 5.0), v, a, dt)
    assert np.abs(g - fs.q).max() < RetargetConfig().guard_degraded_rad  # the guard has ~nothing left
    assert np.abs(np.diff(fs.q[:, 0], 2)).max() <= 1.05 * a[0] * dt * dt
    # far from the burst, and on the clean joint, the output is the plain smoothing
    far = np.r_[0:25, 115:T]
    assert np.array_equal(fs.q[far, 0], base[far, 0])
    assert np.array_equal(fs.q[:, 1], base[:, 1])
    assert fs.level[65:75, 0].min() > 0


def _clip(T: int = 90):
    m = primeu_model()
    q = synthetic_robot_trajectory(m, T, FPS, seed=5)
    return m, synthetic_skeleton_from_robot(m, q, FPS)


def test_a_bound_merely_touched_leaves_the_frame_ok():
    m, skel = _clip(20)
    valid = skel.valid
    from h2h.retarget.calibration import estimate_calibration

    tg = skeleton_targets(skel.positions_m, valid, m, estimate_calibration(skel.positions_m, valid, m))
    T, J = 20, m.dof
    cfg = RetargetConfig()
    z = np.zeros((T, 2), np.float32)
    diag = {
        "wrist_error_mm": z,
        "fingertip_error_mm": np.zeros((T, 2, 5), np.float32),
        "palm_orientation_error_deg": z,
        "velocity_clamped": np.zeros((T, J), bool),
        "acceleration_clamped": np.zeros((T, J), bool),
        "limit_active": np.zeros((T, J), bool),
        "guard_correction_rad": np.zeros((T, J), np.float32),
    }
    diag["acceleration_clamped"][3:6, 2] = True
    diag["guard_correction_rad"][3:6, 2] = 0.2 * cfg.guard_degraded_rad  # touched: small clamp
    diag["velocity_clamped"][10, 5] = True
    diag["guard_correction_rad"][10:13, 5] = 3.0 * cfg.guard_degraded_rad  # material, then catching up
    status, reason, _ = frame_status(diag, tg, skel.frame_status, cfg)
    assert np.all(status[3:6] == "ok"), reason[3:6]
    assert status[10] == "degraded" and "velocity bound active" in reason[10]
    assert np.all(status[11:13] == "degraded") and all("catching up" in r for r in reason[11:13])
    assert np.all(status[13:] == "ok")


def test_keypoint_jitter_is_smoothed_not_clamped_and_frames_stay_ok():
    m, skel = _clip()
    rng = np.random.default_rng(0)
    P = skel.positions_m + rng.normal(0.0, 0.001, skel.positions_m.shape)  # 1 mm keypoint noise
    noisy = Skeleton(
        timestamps_s=skel.timestamps_s,
        positions_m=P,
        valid=skel.valid,
        confidence=skel.confidence,
        frame_status=skel.frame_status,
        fps=skel.fps,
        source="synthetic",
    )
    plain = retarget_skeleton(noisy, m, RetargetConfig(smooth_min_cutoff_hz=0.0, rate_projection=False))
    labels = retarget_skeleton(noisy, m)
    corr = labels.diagnostics["guard_correction_rad"]
    # the plain 8 Hz smoothing leaves jitter that the guard clamps materially
    assert (plain.diagnostics["guard_correction_rad"] > 0.05).any(axis=1).sum() >= 3
    assert corr.max() < RetargetConfig().guard_degraded_rad
    assert not any("bound active" in r for r in labels.status_reason)
    assert np.nanmedian(labels.diagnostics["wrist_error_mm"]) < 5.0


def test_guard_tracks_a_step_without_overshoot_fast_equals_numpy():
    from h2h.retarget.guard import guard_clip_numpy

    T, J = 60, 3
    q = np.zeros((T, J))
    q[5:] = [1.0, -0.6, 0.02]  # a teleport, another, and one the bounds allow
    v, a = _bounds(J)
    lo, hi = np.full(J, -2.0), np.full(J, 2.0)
    g, _, vel, acc = guard_clip(q, lo, hi, v, a, 1.0 / FPS)
    g_np, *_ = guard_clip_numpy(q, lo, hi, v, a, 1.0 / FPS)
    np.testing.assert_allclose(g, g_np, atol=1e-12)
    target = q[-1]
    assert np.all(np.diff(g * np.sign(target), axis=0) >= -1e-12)  # monotone approach
    assert np.all(np.abs(g) <= np.abs(target) + 1e-12)  # never past the target
    np.testing.assert_allclose(g[-1], target, atol=1e-9)
    np.testing.assert_allclose(g[:, 2], q[:, 2], atol=1e-15)  # feasible: passes unchanged
    assert vel[:, 0].any() and not (vel[:, 2].any() or acc[:, 2].any())
