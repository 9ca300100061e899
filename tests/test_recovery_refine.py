"""Extrinsic refinement from keypoints (h2h.recovery.refine) on SYNTHETIC captures with known cameras."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.artifacts import KEYPOINT_NAMES
from h2h.capture.calibration import Calibration
from h2h.errors import RecoveryError
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.pipeline import recover_from_views
from h2h.recovery.refine import apply_delta, refine_extrinsics
from h2h.synthetic.capture import make_synthetic_capture

ARM = [KEYPOINT_NAMES.index(f"{s}_{j}") for s in ("left", "right") for j in ("shoulder", "elbow", "wrist")]


@pytest.fixture(scope="module")
def capture():
    return make_synthetic_capture("bimanual", seconds=2.0, fps=30.0, num_cameras=4, noise_px=2.0, seed=3)


def _angle_deg(Ra, Rb):
    c = (np.trace(np.asarray(Ra) @ np.asarray(Rb).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _perturbed(calib: Calibration, deg: dict[str, np.ndarray]) -> Calibration:
    cams = [apply_delta(calib[n], np.radians(deg[n]) if n in deg else np.zeros(3), np.zeros(3))
            for n in calib.names]
    return Calibration.from_cameras(cams, source="synthetic perturbed")


def _stack(capture, calib):
    names = list(calib.names)
    uv = np.stack([capture.keypoints_2d[n].uv_px for n in names])  # (C, T, K, 2)
    conf = np.stack([capture.keypoints_2d[n].confidence for n in names])  # (C, T, K)
    uv = np.where(conf[..., None] > 0, uv, np.nan)
    return [calib[n] for n in names], uv, conf


def test_apply_delta_rotates_about_the_optical_centre(capture):
    cam = capture.calibration[capture.camera_names[0]]
    w_deg = np.array([0.5, -1.0, 0.3])
    moved = apply_delta(cam, np.radians(w_deg), np.zeros(3))
    np.testing.assert_allclose(moved.position_world_m, cam.position_world_m, atol=1e-12)
    assert _angle_deg(moved.R_cam_world, cam.R_cam_world) == pytest.approx(np.linalg.norm(w_deg), abs=1e-6)
    # a translation delta is applied in the camera frame
    shifted = apply_delta(cam, np.zeros(3), np.array([0.0, 0.0, 0.1]))
    np.testing.assert_allclose(shifted.t_cam_world - cam.t_cam_world, [0.0, 0.0, 0.1], atol=1e-12)


def test_refinement_recovers_perturbed_rotations(capture):
    true = capture.calibration
    names = list(true.names)
    bad = _perturbed(true, {names[1]: np.array([1.0, -0.8, 0.4]), names[3]: np.array([-0.6, 0.9, 0.0])})
    cams, uv, conf = _stack(capture, bad)
    before = [_angle_deg(bad[n].R_cam_world, true[n].R_cam_world) for n in names]
    ref = refine_extrinsics(cams, uv, conf, ARM, sigma_deg=2.0)
    after = [_angle_deg(c.R_cam_world, true[c.name].R_cam_world) for c in ref.cameras]
    assert max(before) > 1.0
    assert max(after) < 0.25, (before, after)  # the data pulls each camera back to the truth
    assert ref.median_after_px < ref.median_before_px
    assert ref.median_after_px < 3.0  # ~2 px noise
    for c, cam in zip(ref.cameras, cams, strict=True):  # intrinsics and optical centres untouched
        np.testing.assert_array_equal(c.K, cam.K)
        np.testing.assert_allclose(c.position_world_m, cam.position_world_m, atol=1e-9)


def test_refinement_keeps_a_correct_calibration(capture):
    cams, uv, conf = _stack(capture, capture.calibration)
    ref = refine_extrinsics(cams, uv, conf, ARM)
    assert ref.rotation_deg.max() < 0.1, ref.rotation_deg


def test_refinement_errors(capture):
    cams, uv, conf = _stack(capture, capture.calibration)
    with pytest.raises(RecoveryError, match=">= 3 cameras"):
        refine_extrinsics(cams[:2], uv[:2], conf[:2], ARM)
    with pytest.raises(RecoveryError, match=">= 20 points"):
        refine_extrinsics(cams, uv, conf, ARM, frames=np.arange(2))


def test_pipeline_refines_and_cross_fits_loo(capture):
    names = list(capture.calibration.names)
    bad = _perturbed(capture.calibration, {names[0]: np.array([0.0, 1.2, -0.5])})
    views = capture.keypoints_2d
    # refinement and cross-fitted LOO on the per-keypoint path (the model fit is not what is tested
    # here, and each LOO refits it 12 times)
    on = recover_from_views(views, bad, RecoveryConfig(model_fit=False)).summary
    # unrefined, cam 0 is ~30 px off: the model fit refuses such views
    with pytest.raises(RecoveryError, match="cannot explain the views"):
        recover_from_views(views, bad, RecoveryConfig(refine_extrinsics=False), evaluate=False)
    off = recover_from_views(views, bad, RecoveryConfig(refine_extrinsics=False, model_fit=False)).summary
    assert on["extrinsic_refinement"]["applied"] and not off["extrinsic_refinement"]["applied"]
    assert "cross-fitting" in on["loo_protocol"]
    assert on["extrinsic_refinement"]["rotation_deg"][names[0]] > 0.8
    for part in ("shoulders", "elbows", "wrists"):
        # the 1.3 deg error costs ~30 px in cam 0; refinement (scored on held-out halves) removes it
        assert off["loo_reprojection_px_per_camera"][names[0]][part] > 10.0
        assert on["loo_reprojection_px_per_camera"][names[0]][part] < 6.0
        assert on["loo_reprojection_px_unrefined_calibration"][part] == pytest.approx(
            off["loo_reprojection_px"][part])
    # two views: nothing to refine against, recorded as such
    two = recover_from_views({n: views[n] for n in names[:2]}, bad.subset(names[:2]), evaluate=False)
    assert not two.summary["extrinsic_refinement"]["applied"]
