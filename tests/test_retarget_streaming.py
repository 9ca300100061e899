"""Streaming quality: the fixed-lag zero-phase smoother in front of the causal guard."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.retarget.calibration import Calibration
from h2h.retarget.retargeter import RetargetConfig, Retargeter
from h2h.retarget.smooth import FixedLagSmoother, fixed_lag_weights
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

FPS = 30.0


@pytest.mark.parametrize(("k", "fc"), [(1, 5.0), (4, 2.5), (6, 3.0)])
def test_weights_are_symmetric_unit_gain_and_pass_ramps_with_exactly_k_frames_delay(k, fc):
    w = fixed_lag_weights(k, FPS, fc)
    assert w.shape == (2 * k + 1,)
    np.testing.assert_allclose(w, w[::-1], atol=1e-15)
    np.testing.assert_allclose(w.sum(), 1.0, atol=1e-12)
    t = np.arange(40)
    x = np.stack([0.3 + 0.02 * t, -0.1 * t], axis=1)  # (T, 2) ramps: zero phase = pure delay
    s = FixedLagSmoother(k, FPS, fc)
    y = np.array([s.push(xt) for xt in x])
    np.testing.assert_allclose(y[2 * k :], x[k:-k], atol=1e-12)  # y_t = x_{t-k} once the buffer is full
    tail = s.flush()
    assert tail.shape == (k, 2)


def test_smoother_removes_jitter_a_causal_butterworth_of_equal_delay_cannot():
    from h2h.retarget.smooth import CausalSmoother

    rng = np.random.default_rng(1)
    T, k = 300, 4
    t = np.arange(T) / FPS
    clean = 0.4 * np.sin(2 * np.pi * 0.5 * t)
    x = clean + rng.normal(0.0, 0.02, T)
    s = FixedLagSmoother(k, FPS, 2.5)
    y = np.array([s.push(np.array([v])) for v in x])[:, 0]
    err = y[2 * k :] - clean[k:-k]  # against the frame each output belongs to
    assert np.sqrt(np.mean(err**2)) < 0.5 * 0.02
    acc_in, acc_out = np.abs(np.diff(x, 2)).mean(), np.abs(np.diff(y, 2)).mean()
    assert acc_out < 0.1 * acc_in
    # a causal Butterworth at the same cutoff lags the frame it is reported for
    b = CausalSmoother(FPS, 2.5)
    yb = np.array([b.step(np.array([v])) for v in x])[:, 0]
    assert np.sqrt(np.mean((yb[k:] - clean[k:]) ** 2)) > 2 * np.sqrt(np.mean(err**2))


def _clip(T: int = 60, noise_m: float = 0.0):
    m = primeu_model()
    q = synthetic_robot_trajectory(m, T, FPS, seed=7)
    skel = synthetic_skeleton_from_robot(m, q, FPS)
    P = skel.positions_m + np.random.default_rng(2).normal(0.0, noise_m, skel.positions_m.shape)
    return m, skel, P


def _run(m, skel, P, cfg):  # noqa: ANN001, ANN202
    r = Retargeter(m, Calibration(np.ones(2), np.ones(2), "given"), FPS, cfg)
    rows = [(r.step(P[t], skel.valid[t]), r.last_status, r.last_diagnostics) for t in range(len(P))]
    while (q := r.flush_step()) is not None:
        rows.append((q, r.last_status, r.last_diagnostics))
    k = r.latency_frames
    return rows[min(k, len(P) - 1) :], k  # steps 0..k all return frame 0


def test_fixed_lag_step_returns_the_frame_k_steps_back_and_flush_returns_the_rest():
    m, skel, P = _clip(30)
    # the smoother pads the past with frame 0 (a start at rest): start the clip at rest for both
    P = np.concatenate([np.repeat(P[:1], 6, axis=0), P[:24]])  # (30, K, 3); all keypoints valid
    ref, k0 = _run(m, skel, P, RetargetConfig(stream_lag_frames=0))
    # identity weights (cutoff 0): the pipeline is the lag-0 one, delayed by exactly k frames
    lag, k = _run(m, skel, P, RetargetConfig(stream_lag_frames=3, stream_lag_cutoff_hz=0.0))
    assert (k0, k) == (0, 3) and len(lag) == len(ref) == 30
    for (qa, sa, da), (qb, sb, db) in zip(ref, lag, strict=True):
        np.testing.assert_allclose(qb, qa, atol=1e-12)
        assert sa == sb
        np.testing.assert_allclose(db["wrist_error_mm"], da["wrist_error_mm"], atol=1e-3)


def test_default_streaming_smooths_keypoint_jitter_instead_of_clamping_it():
    m, skel, P = _clip(90, noise_m=0.004)  # 4 mm keypoint jitter
    plain, _ = _run(m, skel, P, RetargetConfig(stream_lag_frames=0))
    rows, k = _run(m, skel, P, RetargetConfig())
    assert k == RetargetConfig().stream_lag_frames > 0
    q = np.array([r[0] for r in rows])
    assert np.all(q >= m.lower) and np.all(q <= m.upper)
    dt = 1.0 / FPS
    assert np.all(np.abs(np.diff(q, axis=0)) <= m.velocity_limit * dt * (1 + 1e-9) + 1e-12)
    assert np.all(np.abs(np.diff(q, 2, axis=0)[1:]) <= m.acceleration_limit * dt**2 * (1 + 1e-6) + 1e-12)

    def corr(rs):  # noqa: ANN001, ANN202 - per-frame max guard correction [rad]
        return np.array([r[2]["guard_correction_rad"].max() for r in rs])

    def bound(rs):  # noqa: ANN001, ANN202 - frames degraded by a rate bound
        return sum(r[1] == "degraded" and r[2]["guard_correction_rad"].max() > 0.05 for r in rs)

    assert np.median(corr(rows)) < 0.5 * np.median(corr(plain))
    assert bound(rows) < bound(plain)

    def wrist(rs):  # noqa: ANN001, ANN202 - median wrist error [mm] against each output's own frame
        return np.nanmedian(np.concatenate([r[2]["wrist_error_mm"].ravel() for r in rs]))

    assert wrist(rows) < 0.75 * wrist(plain)


@pytest.mark.parametrize("T", [1, 2, 5])
def test_streams_shorter_than_the_lag_emit_every_frame_once(T):
    m, skel, P = _clip(T)
    rows, k = _run(m, skel, P, RetargetConfig(stream_lag_frames=4))
    assert k == 4 and len(rows) == T  # steps k.. plus the flushed frames: each frame once
    q = np.array([r[0] for r in rows])
    assert np.all(q >= m.lower) and np.all(q <= m.upper)
