"""Gap filling, zero-phase low-pass, bone lengths, skeleton round trip and unit checks."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.artifacts import KEYPOINT_NAMES, Skeleton
from h2h.errors import SkeletonFormatError
from h2h.numeric.filters import butter2, filtfilt_biquad
from h2h.recovery.bones import BONES, bone_lengths, correct_bone_lengths
from h2h.recovery.temporal import fill_gaps, lowpass
from h2h.synthetic.capture import synthetic_keypoints


def test_fill_gaps_short_only():
    T = 40
    x = np.linspace(0, 1, T)[:, None, None] * np.ones((1, 2, 3))  # (T, 2, 3) linear tracks
    valid = np.ones((T, 2), bool)
    valid[10:15, 0] = False  # 5-frame gap: filled
    valid[20:26, 1] = False  # 6-frame gap: kept
    valid[:2, 1] = False  # gap at the start: kept
    pos = np.where(valid[..., None], x, np.nan)
    gf = fill_gaps(pos, valid, max_gap=5)
    assert gf.filled[10:15, 0].all() and gf.filled.sum() == 5
    np.testing.assert_allclose(gf.positions[10:15, 0], x[10:15, 0], atol=1e-12)  # linear is exact
    assert np.isnan(gf.positions[20:26, 1]).all() and not gf.valid[20:26, 1].any()
    assert not gf.valid[:2, 1].any()


def test_lowpass_removes_noise_keeps_motion_zero_phase():
    fps = 60.0
    t = np.arange(240) / fps
    slow = np.sin(2 * np.pi * 1.0 * t)  # 1 Hz motion (kept)
    fast = 0.2 * np.sin(2 * np.pi * 20.0 * t)  # 20 Hz jitter (removed)
    x = np.stack([slow + fast] * 3, -1)[:, None]  # (T, 1, 3)
    valid = np.ones((len(t), 1), bool)
    y = lowpass(x, valid, fps, cutoff_hz=6.0)
    inner = slice(30, -30)
    assert np.abs(y[inner, 0, 0] - slow[inner]).max() < 0.02  # jitter gone, no phase lag
    # the filter scales with fps: at 240 Hz the same 6 Hz cutoff still keeps 1 Hz and kills 20 Hz
    t4 = np.arange(960) / 240.0
    x4 = (np.sin(2 * np.pi * t4) + 0.2 * np.sin(2 * np.pi * 20 * t4))[:, None, None] * np.ones((1, 1, 3))
    y4 = lowpass(x4, np.ones((960, 1), bool), 240.0, 6.0)
    assert np.abs(y4[120:-120, 0, 0] - np.sin(2 * np.pi * t4[120:-120])).max() < 0.02


def test_lowpass_respects_gaps():
    T = 60
    x = np.ones((T, 1, 3))
    x[30:] = 5.0
    valid = np.ones((T, 1), bool)
    valid[28:32] = False  # a gap separates two constant segments: no ringing across it
    y = lowpass(np.where(valid[..., None], x, np.nan), valid, 30.0, 6.0)
    np.testing.assert_allclose(y[:28, 0], 1.0, atol=1e-9)
    np.testing.assert_allclose(y[32:, 0], 5.0, atol=1e-9)
    assert np.isnan(y[28:32]).all()


def test_lowpass_equals_scipy_butter_filtfilt_per_segment():
    """Order 2 (the default, the biquad of retarget.smooth) and order 4 (scipy) both equal
    scipy's butter + filtfilt per valid segment, short segments with a shorter pad included."""
    signal = pytest.importorskip("scipy.signal")
    rng = np.random.default_rng(3)
    T, fps = 90, 30.0
    x = np.cumsum(rng.normal(size=(T, 3, 3)), axis=0)  # (T, K, 3) random walks
    valid = np.ones((T, 3), bool)
    valid[40:43, 0] = False  # two segments (40 and 47 frames)
    valid[6:, 2] = False  # one 6-frame segment: pad 5 instead of 9
    cut = np.array([6.0, 8.0, 6.0])
    for order in (2, 4):
        y = lowpass(np.where(valid[..., None], x, np.nan), valid, fps, cut, order)
        for k, (s, e) in ((0, (0, 40)), (0, (43, T)), (1, (0, T)), (2, (0, 6))):
            b, a = signal.butter(order, cut[k] / (0.5 * fps))
            ref = signal.filtfilt(b, a, x[s:e, k], axis=0, padlen=min(3 * (order + 1), e - s - 1))
            np.testing.assert_allclose(y[s:e, k], ref, rtol=0, atol=1e-10 * (1 + np.abs(ref).max()))
        assert np.isnan(y[40:43, 0]).all() and np.isnan(y[6:, 2]).all()


def test_lowpass_groups_equal_one_call_per_keypoint_run():
    """Keypoints filtered together (same cutoff, same run) give the bits of each run filtered alone."""
    rng = np.random.default_rng(5)
    T, K, fps = 70, 6, 60.0
    x = np.cumsum(rng.normal(size=(T, K, 3)), axis=0)
    valid = np.ones((T, K), bool)
    valid[20:24, 1] = False  # keypoint 1: two runs of its own
    valid[:3, 4] = False  # keypoint 4: a shorter run
    cut = np.array([6.0, 6.0, 6.0, 8.0, 6.0, 8.0])
    y = lowpass(np.where(valid[..., None], x, np.nan), valid, fps, cut)
    for k in range(K):
        d = np.diff(np.concatenate([[0], valid[:, k].astype(int), [0]]))
        for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
            b, a = butter2(float(cut[k]), fps)
            ref = filtfilt_biquad(b, a, x[s:e, k], padlen=min(9, e - s - 1))
            assert np.array_equal(y[s:e, k], ref)


def test_bone_length_correction():
    ts = np.arange(30) / 30.0
    X = synthetic_keypoints("grasp", ts)
    valid = np.ones(X.shape[:2], bool)
    true_len = bone_lengths(X, valid)
    rng = np.random.default_rng(0)
    noisy = X + rng.normal(0, 0.004, X.shape)
    est = bone_lengths(noisy, valid)
    assert np.nanmax(np.abs(est - true_len)) < 0.006  # the median is robust
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    bi = np.array([(idx[a], idx[b]) for a, b in BONES])

    def spread(P):
        d = np.linalg.norm(P[:, bi[:, 1]] - P[:, bi[:, 0]], axis=-1)
        return np.abs(d - true_len).mean()

    half = correct_bone_lengths(noisy, valid, true_len, alpha=0.5)
    rigid = correct_bone_lengths(noisy, valid, true_len, alpha=1.0)
    assert spread(rigid) < 1e-9  # alpha = 1: every bone has exactly the target length
    assert spread(half) == pytest.approx(0.5 * spread(noisy), rel=1e-6)  # soft: half-way
    roots = [idx["left_shoulder"], idx["right_shoulder"], idx["left_hand_wrist"], idx["right_hand_wrist"]]
    np.testing.assert_array_equal(half[:, roots], noisy[:, roots])  # roots stay


def _skeleton(scale: float = 1.0) -> Skeleton:
    ts = np.arange(10) / 30.0
    X = synthetic_keypoints("reach", ts) * scale
    T, K = X.shape[:2]
    valid = np.ones((T, K), bool)
    valid[3, 20:] = False
    X[3, 20:] = np.nan
    status = np.array(["ok"] * 3 + ["partial"] + ["ok"] * 6)
    return Skeleton(timestamps_s=ts, positions_m=X, valid=valid, confidence=np.ones((T, K)) * 0.5,
                    frame_status=status, fps=30.0, camera_names=("a", "b"),
                    views_used=np.full((T, K), 3, np.uint32), source="synthetic")


def test_skeleton_round_trip(tmp_path):
    s = _skeleton()
    p = s.save(tmp_path / "skeleton.npz")
    r = Skeleton.load(p)
    np.testing.assert_array_equal(r.positions_m, s.positions_m)
    np.testing.assert_array_equal(r.valid, s.valid)
    np.testing.assert_array_equal(r.views_used, s.views_used)
    assert list(r.frame_status) == list(s.frame_status) and r.camera_names == ("a", "b")
    assert r.source == "synthetic" and r.keypoint_names == KEYPOINT_NAMES


def test_millimetre_input_rejected():
    with pytest.raises(SkeletonFormatError, match="millimetres"):
        _skeleton(scale=1000.0)


def test_time_offset_is_estimated_on_synthetic_views():
    from h2h.recovery.sync import estimate_time_offsets
    from h2h.synthetic.capture import make_synthetic_capture

    cap = make_synthetic_capture("grasp", seconds=3.0, fps=30.0, num_cameras=4, noise_px=1.0, seed=3)
    views = dict(cap.keypoints_2d)
    late = cap.camera_names[2]
    v = views[late]
    shift = 3  # this camera's frame i shows the scene at i + 3: it needs offset +3 frames

    def roll(a):
        out = np.full_like(a, np.nan if a.dtype.kind == "f" else 0)
        out[:-shift] = a[shift:]
        return out

    conf = roll(v.confidence)
    conf[-shift:] = 0.0
    views[late] = type(v)(camera=v.camera, image_size=v.image_size, frame_index=v.frame_index,
                          timestamps_s=v.timestamps_s, uv_px=roll(v.uv_px), confidence=conf,
                          world_landmarks_m=roll(v.world_landmarks_m), box_xyxy=v.box_xyxy, status=v.status,
                          source="synthetic")
    est = estimate_time_offsets(views, cap.calibration, max_offset_frames=6)
    assert est.offsets_s[late] * 30.0 == pytest.approx(shift, abs=0.3)
    for n in cap.camera_names:
        if n != late:
            assert abs(est.offsets_s[n] * 30.0) < 0.3
    assert est.cost_px[late] < 0.7 * est.cost_unshifted_px[late]


def test_reject_spikes_flags_isolated_jumps_only():
    from h2h.recovery.temporal import reject_spikes

    rng = np.random.default_rng(0)
    T = 80
    t = np.arange(T) / 30.0
    pos = np.stack([np.sin(2 * t), np.cos(1.5 * t), 0.2 * t], -1)[:, None, :].repeat(2, 1)  # (T, 2, 3) smooth
    pos = pos + rng.normal(0, 0.003, pos.shape)  # 3 mm jitter
    valid = np.ones((T, 2), bool)
    valid[40:44, 1] = False  # a gap must not create spikes
    bad = pos.copy()
    bad[[10, 25, 26, 60], 0] += np.array([0.0, 0.2, 0.0])  # 20 cm jumps (two adjacent at 25, 26)
    spikes = reject_spikes(bad, valid)
    assert set(np.flatnonzero(spikes[:, 0])) == {10, 25, 26, 60}
    assert not spikes[:, 1].any()
    assert not reject_spikes(pos, valid).any()  # clean tracks: nothing flagged
    assert not (spikes & ~valid).any()
