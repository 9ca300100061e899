"""``benchmarks/ablate_loo_decomposition.py`` on a SYNTHETIC capture: the LOO split adds up."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.recovery.config import RecoveryConfig
from h2h.synthetic.capture import make_synthetic_capture
from script_helpers import load_script

NOISE_PX = 2.0
#: the per-keypoint path: the decomposition, not the model fit, is under test
CONFIG = RecoveryConfig(model_fit=False)


@pytest.fixture(scope="module")
def mod():
    return load_script("benchmarks/ablate_loo_decomposition.py")


@pytest.fixture(scope="module")
def capture_parts(mod):
    cap = make_synthetic_capture("reach", seconds=1.0, fps=30.0, num_cameras=4, noise_px=NOISE_PX, seed=3)
    return cap, mod.cross_fitted_residuals(cap.keypoints_2d, cap.calibration, CONFIG)


def test_real_side_on_a_synthetic_capture(mod, capture_parts):
    cap, parts = capture_parts
    C, T, K = parts["rec"].stack.confidence.shape
    assert parts["loo"].shape == parts["in_sample"].shape == (C, T, K, 2)
    out = mod.real_decomposition(parts)
    for part in ("shoulders", "elbows", "wrists"):
        row = out[part]
        # a view that takes part in the fit agrees with it better than one held out
        assert row["in_sample_px"] < row["loo_px"], row
        # Gaussian noise of 2 px per coordinate: median detection error 1.18 * 2 = 2.4 px
        assert 1.2 < row["detector_error_px_estimate"] < 4.0, row
        assert abs(row["lag1_autocorrelation"]) < 0.5, row  # white synthetic noise
        assert set(row["per_camera"]) == set(cap.camera_names)


def test_twin_recovers_the_noise_it_was_given(mod, capture_parts):
    cap, parts = capture_parts
    white = mod.twin_decomposition(cap.keypoints_2d, cap.calibration, parts, correlated=False, config=CONFIG)
    est = mod.real_decomposition(parts)
    for part in ("shoulders", "elbows", "wrists"):
        row = white[part]
        # the twin's detections carry an error of the estimated size, and the 3D error is the smaller part
        assert row["detection_error_px"] == pytest.approx(est[part]["detector_error_px_estimate"], rel=0.35)
        assert row["3d_error_px"] < row["detection_error_px"] < row["loo_px"] * 1.2, row
    assert white["noise"]["lag1_median"] == 0.0


def test_ar1_noise_has_the_asked_size_and_correlation(mod):
    e = mod._ar1(np.random.default_rng(0), 20000, 3.0, 0.8)
    assert e.std(0) == pytest.approx([3.0, 3.0], rel=0.1)
    assert np.corrcoef(e[:-1, 0], e[1:, 0])[0, 1] == pytest.approx(0.8, abs=0.03)
