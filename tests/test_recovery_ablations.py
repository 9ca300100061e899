"""``benchmarks/ablate_recovery.py``: every 3D-side variant is a valid RecoveryConfig, and rows differ."""

from __future__ import annotations

import pytest

from h2h.recovery.config import RecoveryConfig
from h2h.synthetic.capture import make_synthetic_capture
from script_helpers import load_script


@pytest.fixture(scope="module")
def mod():
    return load_script("benchmarks/ablate_recovery.py")


def test_every_variant_is_a_config(mod):
    for kw in mod.VARIANTS_3D.values():
        RecoveryConfig(**kw)


def test_rows_on_a_synthetic_capture(mod):
    cap = make_synthetic_capture("reach", seconds=1.0, fps=30.0, num_cameras=4, noise_px=2.0, seed=3)
    names = ("default", "no_smoothing", "body_model_wrists_only")
    # the rows, not the model fit, are under test: the per-keypoint path (each LOO refits 12 times)
    rows = mod.run_variants(cap.keypoints_2d, cap.calibration,
                            {k: {**mod.VARIANTS_3D[k], "model_fit": False} for k in names})
    for row in rows.values():
        assert all(0.3 < v < 10.0 for v in row["loo_px"].values()), row  # ~2 px noise
        assert row["elbows_over_target_10px"] == pytest.approx(row["loo_px"]["elbows"] / 10.0)
    assert rows["body_model_wrists_only"]["wrists_by_source"]["hand_model"] is None
    assert rows["default"]["wrists_by_source"]["hand_model_fraction"] > 0.5
    assert rows["no_smoothing"]["loo_px"] != rows["default"]["loo_px"]
