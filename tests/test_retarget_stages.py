"""Stage convergence (residuals decrease), guarded acceptance, guard guarantees, smoothing."""

from __future__ import annotations

import gc
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from h2h.retarget.chain import ChainStack
from h2h.retarget.guard import guard_clip
from h2h.retarget.hand_only import retarget_hand_keypoints
from h2h.retarget.lm import solve_lm
from h2h.retarget.smooth import CausalSmoother, smooth_offline
from h2h.retarget.stages import arm as arm_stage
from h2h.retarget.stages.arm import HAND, hand_axes_chain, hand_point_coefficients
from h2h.retarget.stages.hand import (
    FINGERS,
    FINGERTIP_DEGRADED_MM,
    HAND_INDEX,
    THUMB,
    HandTargets,
    HandWeights,
    _aperture_solve,
    aperture_error,
    at_position_limit,
    hand_targets,
    robot_hand_keypoints,
    solve_hand,
)
from h2h.retarget.stages.wrist import guarded_accept
from h2h.retarget.task import PointTask
from h2h.synthetic.robot_roundtrip import robot_keypoints, synthetic_robot_trajectory
from retarget_helpers import primeu_model


def test_hand_lm_residual_decreases_to_zero_from_perturbed_start():
    m = primeu_model()
    hand = m.hands[0]
    T = 40
    stack = ChainStack(list(hand.chains), repeat=T)
    rng = np.random.default_rng(0)
    q_true = rng.uniform(stack.lower, stack.upper)
    pos = stack.fk(q_true).pos.reshape(T, 5, 4, 3)
    seg = np.diff(pos, axis=2)
    tg = HandTargets(
        pos[:, :, 3],
        seg / np.linalg.norm(seg, axis=-1, keepdims=True),
        np.ones((T, 5), bool),
        np.ones(T, bool),
    )
    q0 = np.clip(q_true + rng.normal(0, 0.2, q_true.shape), stack.lower, stack.upper).reshape(T, 5, 4)
    costs = []
    for it in (1, 3, 20):
        sol = solve_hand(
            hand, tg, q_prev=q0, weights=HandWeights(iterations=it, lam=0.0, tolerance_m=1e-9), stack=stack
        )
        costs.append(np.median(sol.cost))
        assert np.all(sol.cost <= sol.seed_cost + 1e-15)  # LM never accepts an increase
    assert costs[0] > costs[1] > costs[2]
    assert np.median(sol.tip_error_m) < 1e-6


def test_body_lm_converges_for_arms_neck_waist():
    m = primeu_model()
    T = 30
    q = synthetic_robot_trajectory(m, T, 30.0, seed=3)
    stack = ChainStack(list(m.body_chains), repeat=T)
    idx = m.body_index
    qb = np.where(idx[None] >= 0, q[:, np.maximum(idx, 0)], 0.0).reshape(T * 4, 7)
    fk = stack.fk(qb)
    task = PointTask.empty(stack, rows=2, ori_point=0)
    arm = np.arange(T * 4).reshape(T, 4)[:, :2].ravel()
    task.C[arm, 0, 1] = 1.0
    task.C[arm, 1, 2] = 1.0
    task.t[arm, 0], task.t[arm, 1] = fk.pos[arm, 1], fk.pos[arm, 2]
    task.w[arm] = [1.0, 0.3]
    task.w_ori[:] = 0.05
    task.R_target[:] = fk.rot[:, 0]
    rng = np.random.default_rng(1)
    q0 = np.clip(qb + rng.normal(0, 0.15, qb.shape), stack.lower, stack.upper)
    res = solve_lm(task.residual, q0, stack.lower, stack.upper, iterations=40)
    assert np.all(res.cost <= res.cost0)
    assert np.median(res.cost) < 1e-14
    assert np.all(res.q >= stack.lower) and np.all(res.q <= stack.upper)


def test_guarded_accept_keeps_baseline_when_refinement_is_worse():
    q_base, q_new = np.zeros((3, 3)), np.ones((3, 3))
    q, acc = guarded_accept(
        q_base, q_new, E_base=np.array([1.0, 1.0, 1.0]), E_new=np.array([2.0, 0.5, 0.9999]), eps=1e-3
    )
    assert acc.tolist() == [False, True, False]
    assert np.all(q[0] == 0) and np.all(q[1] == 1) and np.all(q[2] == 0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(5.0, 120.0))
def test_guard_guarantees_limits_velocity_acceleration(seed, fps):
    m = primeu_model()
    rng = np.random.default_rng(seed)
    T = 40
    q = rng.uniform(m.lower - 1.0, m.upper + 1.0, (T, m.dof))  # wild, out-of-range targets
    q[rng.random(T) < 0.2] = np.nan_to_num(q[0])
    dt = 1.0 / fps
    out, lim, vel, acc = guard_clip(q, m.lower, m.upper, m.velocity_limit, m.acceleration_limit, dt)
    assert np.all(out >= m.lower) and np.all(out <= m.upper)
    u = np.diff(out, axis=0)
    assert np.all(np.abs(u) <= m.velocity_limit * dt * (1 + 1e-9) + 1e-12)
    a = np.diff(u, axis=0)
    assert np.all(np.abs(a) <= m.acceleration_limit * dt * dt * (1 + 1e-6) + 1e-12)
    assert vel.any() and acc.any()


def test_zero_phase_smoothing_has_no_lag_and_causal_has_some():
    fps, f = 100.0, 0.5
    t = np.arange(400) / fps
    x = np.sin(2 * np.pi * f * t)[:, None]
    y = smooth_offline(x, fps, cutoff_hz=5.0)
    assert np.abs(y - x)[50:-50].max() < 2e-3  # zero phase: no lag in the passband
    s = CausalSmoother(fps, 5.0)
    yc = np.array([s.step(v) for v in x])
    lag = np.argmax(np.correlate(yc[:, 0], x[:, 0], "full")) - (len(x) - 1)
    assert lag >= 1
    s.reset()
    assert np.allclose(s.step(np.array([2.0])), 2.0)  # starts at steady state


def test_offline_smoothing_matches_scipy_butter_filtfilt():
    """The written-out Butterworth + filtfilt (no scipy.signal import) equals scipy's."""
    signal = pytest.importorskip("scipy.signal")
    from h2h.retarget.smooth import butter2

    rng = np.random.default_rng(0)
    for fps, fc in ((30.0, 8.0), (30.0, 14.9), (15.0, 2.0), (60.0, 0.5), (100.0, 49.0)):
        b0, a0 = signal.butter(2, min(fc / (0.5 * fps), 0.99))
        b, a = butter2(fc, fps)
        assert np.allclose(b, b0, rtol=0, atol=1e-15) and np.allclose(a, a0, rtol=0, atol=1e-15)
        for T in (10, 11, 57, 600):
            q = np.cumsum(rng.normal(size=(T, 5)), axis=0)
            ref = signal.filtfilt(b0, a0, q, axis=0, padtype="odd", padlen=min(9, T - 1))
            assert np.abs(smooth_offline(q, fps, fc) - ref).max() <= 1e-12 * (1 + np.abs(ref).max())


def test_window_filters_match_scipy_ndimage():
    """The rate-feasible smoother's window max / mean (no scipy.ndimage import) equal scipy's."""
    ndimage = pytest.importorskip("scipy.ndimage")
    from h2h.retarget.smooth import _window_max, _window_mean

    rng = np.random.default_rng(1)
    for T, w in ((10, 8), (30, 3), (600, 8), (3, 4)):
        bad = rng.random((T, 6)) > 0.9
        need = rng.integers(0, 6, (T, 6))
        ref = ndimage.maximum_filter1d(need, 2 * w + 1, axis=0, mode="nearest")
        ref_bad = ndimage.maximum_filter1d(bad, 2 * w + 1, axis=0, mode="nearest")
        assert np.array_equal(_window_max(bad, w), ref_bad)
        assert np.array_equal(_window_max(need, w), ref)
        mean = ndimage.uniform_filter1d(ref.astype(float), 2 * w + 1, axis=0, mode="nearest")
        assert np.array_equal(_window_mean(ref.astype(float), w), mean)


def test_robot_keypoints_match_sites_of_full_fk():
    """The chain-based robot keypoints equal the full-tree FK sites of the embodiment."""
    from h2h.embodiment import load_primeu

    m = primeu_model()
    emb = load_primeu()
    q = synthetic_robot_trajectory(m, 5, 30.0, seed=7)
    kp = robot_keypoints(m, q)
    sites = ("left_elbow", "right_wrist", "left_shoulder")
    fk = emb.fk()
    pos, _ = fk.site_poses(q)
    from h2h.synthetic.robot_roundtrip import PELVIS_IN_WORLD_M

    for name in sites:
        s = list(fk.sites).index(name) if hasattr(fk, "sites") else list(emb.sites).index(name)
        assert np.allclose(kp[name] - PELVIS_IN_WORLD_M, pos[:, s], atol=1e-9), name


def test_aperture_resolve_keeps_what_the_plain_solve_kept():
    """The keep_aperture regression (PrimeU demo, ok 95.8% -> 87.5%): a thumb target beyond the
    thumb's hyper-extension limits, 14 mm off after the plain solve (within the 15 mm
    threshold), fingers curled near their limits. The unconditional aperture re-solve pushes the
    thumb past 15 mm (the block passes of session 5 also put finger joints at limits); the hand
    stage keeps it only where it breaks neither, so the hand-only status and the limits stay
    those of the plain solve."""
    hand = primeu_model().hands[1]
    T = 12
    stack = ChainStack(list(hand.chains), repeat=T)
    lo, hi = stack.lower.reshape(T, 5, -1), stack.upper.reshape(T, 5, -1)
    q = lo + np.random.default_rng(0).uniform(0.8, 0.95, lo.shape) * (hi - lo)  # (T, 5, nv) curled
    q[:, FINGERS.index("thumb"), 1:] = lo[:, 0, 1:]  # the thumb at its extension limits
    kp = robot_hand_keypoints(hand, stack.fk(q.reshape(T * 5, -1)).pos.reshape(T, 5, hand.n_points, 3))
    ip, tip = HAND_INDEX["thumb_ip"], HAND_INDEX["thumb_tip"]
    out = kp[:, tip] - kp[:, ip]
    kp[:, tip] += 0.021 * out / np.linalg.norm(out, axis=-1, keepdims=True)  # beyond the limits
    tg = hand_targets(kp, hand, 1.0, frame="given")
    plain = solve_hand(hand, tg, weights=HandWeights(aperture=0.0))
    tip0 = stack.fk(plain.q.reshape(T * 5, -1)).pos[:, hand.tip_point].reshape(T, 5, 3)
    thr = FINGERTIP_DEGRADED_MM * 1e-3
    assert np.nanmax(plain.tip_error_m) < thr and aperture_error(tip0, tg.tip, tg.valid).max() > 0.01
    pair = tg.valid & tg.valid[:, THUMB : THUMB + 1]  # finger and thumb seen
    _, tip1 = _aperture_solve(hand, tg, pair, plain.q, plain.q, HandWeights())  # the bare re-solve
    new_limit = lambda q1: at_position_limit(q1, lo, hi) & ~at_position_limit(plain.q, lo, hi)  # noqa: E731
    assert (np.linalg.norm(tip1 - tg.tip, axis=-1) > thr).any()  # the failure: tips pushed past 15 mm
    kept = solve_hand(hand, tg)
    assert np.nanmax(kept.tip_error_m) <= thr and not new_limit(kept.q).any()
    tip2 = stack.fk(kept.q.reshape(T * 5, -1)).pos[:, hand.tip_point].reshape(T, 5, 3)
    assert aperture_error(tip2, tg.tip, tg.valid).max() <= aperture_error(tip0, tg.tip, tg.valid).max()
    on = retarget_hand_keypoints(kp, hand, scale=1.0, frame="given")  # the hand-only status
    off = retarget_hand_keypoints(kp, hand, scale=1.0, frame="given", weights=HandWeights(aperture=0.0))
    assert (on.status == "ok").all() and (off.status == "ok").all()


def test_hand_axes_chain_carries_points_fixed_in_the_hand_frame():
    """A point fixed in the hand frame is an affine combination of the hand point and the three
    axis points of :func:`hand_axes_chain` (the give-way's fingertip rows): FK identity, and the
    original points unchanged."""
    m = primeu_model()
    arm = m.body_chains[1]
    ext = hand_axes_chain(arm)
    assert hand_axes_chain(arm) is ext and len(ext.point_names) == len(arm.point_names) + 3
    rng = np.random.default_rng(4)
    F = 16
    stack, base = ChainStack([ext], repeat=F), ChainStack([arm], repeat=F)
    q = rng.uniform(stack.lower, stack.upper)
    fk, fk0 = stack.fk(q), base.fk(q)
    assert np.allclose(fk.pos[:, : len(arm.point_names)], fk0.pos, atol=1e-12)
    t_hand = rng.normal(0, 0.08, (F, 5, 3))  # fingertips in the hand frame
    want = fk.pos[:, HAND, None] + np.einsum("fab,fkb->fka", fk.rot[:, HAND], t_hand)
    c = hand_point_coefficients(t_hand, len(arm.point_names))  # (F, 5, M)
    assert np.allclose(np.einsum("fkm,fma->fka", c, fk.pos), want, atol=1e-12)


def test_hand_axes_chains_are_cached_for_the_chains_alive_only():
    """One extended chain per arm chain, kept only while that chain lives (a process that builds
    many robot models does not keep every arm chain it has seen: the cache held them all)."""
    arm = replace(primeu_model().body_chains[1])  # a chain no model holds
    key = id(arm)
    ext = hand_axes_chain(arm)
    assert hand_axes_chain(arm) is ext and key in arm_stage._HAND_AXES
    del arm, ext
    gc.collect()
    assert key not in arm_stage._HAND_AXES  # (other entries may go too: chains other tests dropped)
