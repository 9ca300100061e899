"""Adversarial targets: unreachable points, NaN keypoints, missing hands, a teleporting wrist."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.artifacts import Skeleton, hand_slice, keypoint_index
from h2h.retarget.calibration import Calibration
from h2h.retarget.retargeter import RetargetConfig, Retargeter, retarget_skeleton
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

FPS = 30.0


def _clip(T: int = 90):
    m = primeu_model()
    q = synthetic_robot_trajectory(m, T, FPS, seed=21)
    return m, synthetic_skeleton_from_robot(m, q, FPS)


def _edit(skel: Skeleton, positions: np.ndarray) -> Skeleton:
    valid = np.isfinite(positions).all(-1)
    return Skeleton(
        timestamps_s=skel.timestamps_s,
        positions_m=positions,
        valid=valid,
        confidence=valid.astype(np.float32),
        frame_status=skel.frame_status,
        fps=skel.fps,
        source="synthetic",
    )


def _assert_within_limits(m, q: np.ndarray) -> None:  # noqa: ANN001
    dt = 1.0 / FPS
    assert np.isfinite(q).all()
    assert np.all(q >= m.lower) and np.all(q <= m.upper)
    u = np.diff(q, axis=0)
    assert np.all(np.abs(u) <= m.velocity_limit * dt * (1 + 1e-9) + 1e-12)
    a = np.diff(u, axis=0)[1:]  # from the 2nd step on (the 1st may start in motion)
    assert np.all(np.abs(a) <= m.acceleration_limit * dt * dt * (1 + 1e-6) + 1e-12)


def _reasons(labels, frames) -> str:  # noqa: ANN001
    return " | ".join(labels.status_reason[frames])


def test_unreachable_wrist_is_degraded_and_within_limits():
    m, skel = _clip()
    P = skel.positions_m.copy()
    w = keypoint_index("right_wrist")
    P[30:60, w] += [2.0, 0.0, 0.0]  # 2 m beyond reach
    P[30:60, hand_slice("right")] += [2.0, 0.0, 0.0]
    labels = retarget_skeleton(_edit(skel, P), m)
    _assert_within_limits(m, labels.q)
    assert np.all(labels.status[35:60] == "degraded")
    assert "right wrist target off by > 20 mm: target unreachable" in _reasons(labels, slice(35, 60))
    assert all("reach" in c.split(",") for c in labels.reason_codes[35:60])


def test_nan_keypoints_and_missing_hands_hold_and_say_why():
    m, skel = _clip()
    P = skel.positions_m.copy()
    P[20:40, hand_slice("left")] = np.nan  # left hand lost
    P[50:55, :] = np.nan  # everything lost
    P[60:70, keypoint_index("nose")] = np.nan
    P[60:70, keypoint_index("left_ear")] = np.nan
    P[60:70, keypoint_index("left_eye")] = np.nan
    labels = retarget_skeleton(_edit(skel, P), m)
    _assert_within_limits(m, labels.q)
    assert np.all(labels.status[20:40] == "degraded")
    assert "left hand keypoints missing" in _reasons(labels, slice(20, 40))
    assert np.all(labels.status[50:55] == "failed")
    assert "shoulders missing" in _reasons(labels, slice(50, 55))
    assert "head keypoints missing" in _reasons(labels, slice(60, 70))
    assert np.isnan(labels.diagnostics["fingertip_error_mm"][20:40, 0]).all()
    assert (labels.status == "ok").sum() > 30


def test_teleporting_wrist_is_rate_limited():
    m, skel = _clip()
    P = skel.positions_m.copy()
    sl = [keypoint_index("left_wrist"), keypoint_index("left_elbow")] + list(range(57))[hand_slice("left")]
    P[45:, sl] += [0.0, 0.0, 0.35]  # the left arm jumps 35 cm up in one frame
    labels = retarget_skeleton(_edit(skel, P), m)
    _assert_within_limits(m, labels.q)
    # the jump is made rate-feasible (the nearest feasible trajectory, before the guard) and the
    # frames it moves off target say so
    assert labels.diagnostics["feasibility_correction_rad"][40:52].max() > 0.1
    assert np.all(labels.status[44:48] == "degraded")
    assert all("rate_limits" in c.split(",") for c in labels.reason_codes[44:48])
    assert "rate bounds" in _reasons(labels, slice(44, 48))
    # the ladder (smoothing harder instead) leaves it to the guard: clamped, and said so
    ladder = retarget_skeleton(_edit(skel, P), m, RetargetConfig(rate_projection=False))
    _assert_within_limits(m, ladder.q)
    assert "bound active" in _reasons(ladder, slice(44, 52))


def test_streaming_adversarial_stays_within_limits():
    m, skel = _clip(60)
    r = Retargeter(m, Calibration(np.ones(2), np.ones(2), "given"), FPS)
    P = skel.positions_m.copy()
    P[20:30] = np.nan
    P[40:, keypoint_index("right_wrist")] += [3.0, 3.0, 3.0]
    qs, st = [], []
    for t in range(len(P)):
        qs.append(r.step(P[t]))
        st.append((r.last_status, r.last_reason))
    while (q := r.flush_step()) is not None:  # the frames still in the fixed-lag buffer
        qs.append(q)
        st.append((r.last_status, r.last_reason))
    k = r.latency_frames  # step t returns frame t - k (the first k steps: frame 0)
    qs, st = qs[k:], st[k:]
    assert len(qs) == len(P)
    _assert_within_limits(m, np.array(qs))
    assert all(s == "failed" for s, _ in st[20:30])
    assert any("unreachable" in why for _, why in st[42:])


@pytest.mark.parametrize("T", [1, 2])
def test_very_short_clips(T):
    m, skel = _clip(T)
    labels = retarget_skeleton(skel, m)
    assert labels.q.shape == (T, m.dof)
