"""FK -> human skeleton (inverse calibration) -> retarget round trips, offline and streaming."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.retarget.calibration import Calibration
from h2h.retarget.retargeter import RetargetConfig, Retargeter, retarget_skeleton
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

FPS = 30.0


@pytest.fixture(scope="module")
def clip():
    m = primeu_model()
    q = synthetic_robot_trajectory(m, 150, FPS, seed=11)
    skel = synthetic_skeleton_from_robot(m, q, FPS, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    return m, q, skel


def _check_targets(diag: dict[str, np.ndarray]) -> None:
    assert np.nanmedian(diag["fingertip_error_mm"]) <= 2.0
    assert np.nanmedian(diag["wrist_error_mm"]) <= 1.0
    assert np.nanmedian(diag["palm_orientation_error_deg"]) <= 1.0


def test_offline_round_trip_meets_targets_and_recovers_calibration(clip):
    m, q, skel = clip
    labels = retarget_skeleton(skel, m)
    _check_targets(labels.diagnostics)
    assert np.nanmedian(labels.diagnostics["elbow_error_mm"]) <= 1.0
    assert np.nanmedian(labels.diagnostics["head_orientation_error_deg"]) <= 1.0
    assert np.allclose(labels.calibration["arm_scale"], [1.06, 0.94], rtol=1e-6)
    assert np.allclose(labels.calibration["hand_scale"], [0.92, 1.08], rtol=2e-3)
    assert (labels.status == "ok").mean() > 0.95
    assert np.all(labels.q >= m.lower) and np.all(labels.q <= m.upper)
    labels.check_joint_order(m.action_order)


def test_offline_round_trip_from_perturbed_arm_seed_converges(clip, monkeypatch):
    """The arm LM, not the analytic seed, does the work: a seed perturbed by 0.1 rad still converges."""
    import h2h.retarget.retargeter as rt

    m, q, skel = clip
    rng = np.random.default_rng(5)
    seed = rt.arm_seed

    def noisy(*a, **k):
        s = seed(*a, **k)
        return s + rng.normal(0, 0.1, s.shape)

    monkeypatch.setattr(rt, "arm_seed", noisy)
    labels = retarget_skeleton(skel, m, RetargetConfig(smooth_cutoff_hz=0.0))
    _check_targets(labels.diagnostics)


def test_streaming_round_trip_meets_targets(clip):
    m, q, skel = clip
    cal = Calibration(np.array([0.92, 1.08]), np.array([1.06, 0.94]), "given")
    r = Retargeter(m, cal, FPS)
    out, diags = [], []
    for t in range(skel.num_frames):
        out.append(r.step(skel.positions_m[t], skel.valid[t]))
        diags.append(r.last_diagnostics)
    diag = {k: np.concatenate([d[k] for d in diags]) for k in diags[0]}
    _check_targets(diag)
    qs = np.array(out)
    assert np.all(qs >= m.lower) and np.all(qs <= m.upper)
    r.reset()
    assert np.allclose(r.step(skel.positions_m[0], skel.valid[0]), out[0])  # reset forgets the sequence
