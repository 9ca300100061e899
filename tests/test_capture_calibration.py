"""CameraCalibration / Calibration: projection vs OpenCV, undistortion round trip, TOML read-back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.errors import CalibrationError, UnknownNameError


def _camera(name="cam0", seed=0, dist=(-0.12, 0.05, 0.001, -0.0015, 0.01), size=(640, 480), skew=0.0):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.5, 3)).as_matrix()
    t = rng.normal(0, 0.3, 3) + np.array([0, 0, 3.0])
    K = np.array([[610.0, skew, 322.0], [0.0, 605.0, 241.0], [0.0, 0.0, 1.0]])
    return CameraCalibration(name, size, K, np.array(dist), R, t)


def _points_in_front(cam, n=200, seed=1):
    rng = np.random.default_rng(seed)
    pc = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-0.8, 0.8, n), rng.uniform(1.5, 4.0, n)])
    return (pc - cam.t_cam_world) @ cam.R_cam_world  # camera -> world


def test_project_matches_cv2_projectPoints():
    cam = _camera()
    Xw = _points_in_front(cam)
    uv = cam.project(Xw)
    rvec = cv2.Rodrigues(cam.R_cam_world)[0]
    ref, _ = cv2.projectPoints(Xw, rvec, cam.t_cam_world, cam.K, cam.dist)
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)


def test_project_batched_shapes_and_behind_camera_is_nan():
    cam = _camera()
    Xw = _points_in_front(cam, 12).reshape(3, 4, 3)
    assert cam.project(Xw).shape == (3, 4, 2)
    behind = cam.position_world_m - cam.R_cam_world[2]  # one metre behind the optical centre
    assert np.all(np.isnan(cam.project(behind)))


@pytest.mark.parametrize("skew", [0.0, 2.5])
def test_undistort_points_inverts_projection(skew):
    cam = _camera(skew=skew)
    Xw = _points_in_front(cam)
    pc = cam.world_to_cam(Xw)
    xy_true = pc[:, :2] / pc[:, 2:]
    xy = cam.undistort_points(cam.project(Xw))
    np.testing.assert_allclose(xy, xy_true, atol=1e-9)
    nan_in = np.array([[np.nan, 1.0], [320.0, 240.0]])
    out = cam.undistort_points(nan_in)
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()


def test_pose_properties_are_consistent():
    cam = _camera()
    T = cam.T_world_cam
    np.testing.assert_allclose(T[:3, 3], cam.position_world_m, atol=1e-12)
    np.testing.assert_allclose(cam.world_to_cam(cam.position_world_m), 0.0, atol=1e-12)
    Xw = _points_in_front(cam, 5)
    Xh = np.column_stack([Xw, np.ones(5)])
    uvw = Xh @ cam.P.T
    ideal = CameraCalibration("ideal", cam.image_size, cam.K, [], cam.R_cam_world, cam.t_cam_world)
    np.testing.assert_allclose(uvw[:, :2] / uvw[:, 2:], ideal.project(Xw), atol=1e-9)
    Xc = (np.linalg.inv(T) @ Xh.T).T[:, :3]
    np.testing.assert_allclose(Xc, cam.world_to_cam(Xw), atol=1e-12)


def test_toml_round_trip_is_exact(tmp_path):
    calib = Calibration.from_cameras([_camera("cam01", 0), _camera("cam-02", 1, dist=(0.1, 0, 0, 0))])
    path = calib.save(tmp_path / "calib.toml")
    text = path.read_text()
    assert "x_cam = R @ x_world + t" in text and "Z up" in text  # convention written in the header
    back = Calibration.load(path)
    assert back.names == calib.names
    for n in calib:
        a, b = calib[n], back[n]
        assert a.image_size == b.image_size
        for attr in ("K", "dist", "R_cam_world", "t_cam_world"):
            assert np.array_equal(getattr(a, attr), getattr(b, attr)), attr


def test_subset_and_unknown_camera():
    calib = Calibration.from_cameras([_camera("a", 0), _camera("b", 1), _camera("c", 2)])
    assert calib.subset(["c", "a"]).names == ("c", "a")
    with pytest.raises(UnknownNameError, match="valid camera names are: a, b, c"):
        calib["d"]
    assert calib.projection_matrices().shape == (3, 3, 4)


def test_check_covers_messages():
    calib = Calibration.from_cameras([_camera("cam01", 0), _camera("cam02", 1)])
    calib.check_covers(["cam01", "cam02"], {"cam01": (640, 480)})
    with pytest.raises(CalibrationError, match=r"has 2 camera\(s\).*needs 3: \['cam03'\] not calibrated"):
        calib.check_covers(["cam01", "cam02", "cam03"])
    with pytest.raises(CalibrationError, match="cam02: video 1080x1920 vs calibration 640x480"):
        calib.check_covers(["cam01", "cam02"], {"cam02": (1080, 1920)})


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"K": np.eye(3) * [1, 1, 0]}, "K must be"),
        ({"R_cam_world": np.diag([1.0, 1.0, -1.0])}, "not a rotation"),
        ({"dist": [0.1, 0.2, 0.3]}, "dist must hold"),
        ({"t_cam_world": [0.0, np.nan, 1.0]}, "NaN"),
        ({"image_size": (0, 480)}, "positive"),
    ],
)
def test_invalid_camera_is_rejected(kwargs, match):
    base = dict(
        name="x", image_size=(640, 480), K=np.eye(3), dist=[], R_cam_world=np.eye(3), t_cam_world=[0, 0, 1]
    )
    base.update(kwargs)
    with pytest.raises(CalibrationError, match=match):
        CameraCalibration(**base)


def test_load_errors(tmp_path):
    with pytest.raises(CalibrationError, match="not found"):
        Calibration.load(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("this is = = not toml")
    with pytest.raises(CalibrationError, match="not valid TOML"):
        Calibration.load(bad)
    p2s = tmp_path / "p2s.toml"
    p2s.write_text('[cam_01]\nname = "cam01"\nsize = [640.0, 480.0]\n')
    with pytest.raises(CalibrationError, match="h2h calib import"):
        Calibration.load(p2s)
    missing = tmp_path / "missing.toml"
    missing.write_text("h2h_calibration = 1\n[cameras.a]\nimage_size = [640, 480]\n")
    with pytest.raises(CalibrationError, match="missing keys"):
        Calibration.load(missing)
