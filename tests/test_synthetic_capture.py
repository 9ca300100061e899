"""The synthetic capture generator: proportions, smoothness, cameras, 2D projections."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.artifacts import KEYPOINT_NAMES, hand_slice
from h2h.errors import UnknownNameError
from h2h.synthetic.capture import MOTIONS, NATURAL_SECONDS, BodyProportions, make_synthetic_capture


@pytest.mark.parametrize("motion", MOTIONS)
def test_motion_is_plausible_and_smooth(motion):
    cap = make_synthetic_capture(motion, fps=30.0, num_cameras=3, seed=2)  # natural duration
    X = cap.positions_gt_m
    assert X.shape == (round(30 * NATURAL_SECONDS[motion]), len(KEYPOINT_NAMES), 3) and np.isfinite(X).all()
    assert cap.skeleton_gt.source == "synthetic" and "synthetic" in cap.instruction
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    body = BodyProportions()
    for side in ("left", "right"):
        d = np.linalg.norm(X[:, idx[f"{side}_shoulder"]] - X[:, idx[f"{side}_elbow"]], axis=-1)
        np.testing.assert_allclose(d, body.upper_arm_m, atol=1e-9)  # rigid segments
        hand = X[:, hand_slice(side)]
        span = np.linalg.norm(hand[:, 12] - hand[:, 0], axis=-1)  # wrist -> middle tip
        assert 0.08 < span.min() and span.max() <= body.hand_length_m + 1e-9
    # smooth and human-like: bounded speeds and accelerations (no jumps between keyframes)
    vel = np.linalg.norm(np.diff(X, axis=0), axis=-1) * 30.0  # (T-1, K) m/s
    acc = np.diff(X, n=2, axis=0) * 30.0**2  # (T-2, K, 3) m/s^2
    assert vel.max() < 3.5 and np.abs(acc).max() < 20.0
    assert X[..., 2].min() > 0.5 and X[..., 2].max() < body.stature_m


def test_grasp_closes_fingers():
    cap = make_synthetic_capture("grasp", seconds=3.0, fps=30.0, num_cameras=2)
    hand = cap.positions_gt_m[:, hand_slice("right")]
    span = np.linalg.norm(hand[:, 8] - hand[:, 0], axis=-1)  # wrist -> index tip
    assert span.max() - span.min() > 0.05  # fingers flex during the grasp


def test_projections_noise_and_dropouts():
    cap = make_synthetic_capture("bimanual", seconds=2.0, fps=30.0, num_cameras=4, noise_px=2.0, seed=0)
    assert len(cap.calibration) == 4 and cap.calibration.source == "synthetic"
    for name, vk in cap.keypoints_2d.items():
        cam = cap.calibration[name]
        clean = cam.project(cap.positions_gt_m)
        det = vk.confidence > 0
        resid = (vk.uv_px - clean)[det]
        assert 1.7 < resid.std() < 2.3  # the requested noise level
        assert 0.8 < det.mean() < 0.99  # some dropouts, mostly detected
        assert cam.in_image(vk.uv_px[det]).all()
        assert vk.source == "synthetic"
    zero = make_synthetic_capture("bimanual", seconds=1.0, fps=30.0, noise_px=0.0, body_dropout=0.0,
                                  hand_dropout=0.0)
    vk = next(iter(zero.keypoints_2d.values()))
    cam = zero.calibration[vk.camera]
    np.testing.assert_allclose(vk.uv_px, cam.project(zero.positions_gt_m), atol=1e-3)


def test_reproducible_and_unknown_motion():
    a = make_synthetic_capture("pour", seconds=1.0, seed=5)
    b = make_synthetic_capture("pour", seconds=1.0, seed=5)
    cam = "synthetic_cam0"
    np.testing.assert_array_equal(a.keypoints_2d[cam].uv_px, b.keypoints_2d[cam].uv_px)
    with pytest.raises(UnknownNameError, match="reach"):
        make_synthetic_capture("dance")
