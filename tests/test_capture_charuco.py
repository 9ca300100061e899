"""ChArUco calibration on SYNTHETIC board images rendered with known cameras.

Targets (issue 3): focal length within 1 %, camera positions within 5 mm.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.capture.charuco import (
    T_WORLD_BOARD_FLOOR,
    CharucoBoard,
    calibrate_charuco,
    detect_charuco,
    render_board_views,
)
from h2h.errors import CalibrationError

BOARD = CharucoBoard(squares_x=8, squares_y=6, square_length_m=0.08, marker_length_m=0.06)


def _look_at(name, pos, target, f, c, dist, size=(640, 480)):
    z = np.asarray(target, float) - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])  # rows: camera axes in the world
    K = np.array([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1.0]])
    return CameraCalibration(name, size, K, dist, R, -R @ pos)


@pytest.fixture(scope="module")
def synthetic_rig():
    """SYNTHETIC: 3 cameras around a board area; frame 0 = board face up on the floor (the world)."""
    rng = np.random.default_rng(0)
    c_board = np.array([BOARD.size_m[0] / 2, BOARD.size_m[1] / 2, 0.0])
    centre = T_WORLD_BOARD_FLOOR[:3, :3] @ c_board
    cams = []
    for i, az in enumerate(np.deg2rad([-60.0, 20.0, 100.0])):
        pos = centre + np.array([1.4 * np.cos(az), 1.4 * np.sin(az), 1.2])
        dist = [-0.05 * (i % 2), 0.01, 0.0, 0.0, 0.0]
        cams.append(
            _look_at(
                f"synthetic_cam{i}",
                pos,
                centre + [0, 0, 0.3],
                600.0 + 20 * i,
                (320 + 3 * i, 240 - 2 * i),
                dist,
            )
        )
    truth = Calibration.from_cameras(cams)
    poses = [T_WORLD_BOARD_FLOOR.copy()]
    for k in range(24):  # each pose faces one camera, tilted by up to 35 deg
        cam = cams[k % 3]
        p = centre + np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.1, 0.6)])
        zb = p - cam.position_world_m
        zb /= np.linalg.norm(zb)
        xb = np.cross([0.0, 0.0, 1.0], zb)
        xb /= np.linalg.norm(xb)
        tilt = Rotation.from_rotvec(np.r_[rng.uniform(-1, 1, 2) * np.deg2rad(35), rng.uniform(-0.3, 0.3)])
        R = np.stack([xb, np.cross(zb, xb), zb], axis=1) @ tilt.as_matrix()
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p - R @ c_board
        poses.append(T)
    views = render_board_views(BOARD, truth, poses)
    return truth, poses, views


def test_rendered_board_matches_projection(synthetic_rig):
    truth, poses, views = synthetic_rig
    for name, cam in truth.items():
        det = detect_charuco(views[name][0], BOARD)
        assert det.ids.size == len(BOARD.corners_board_m)  # the floor board is fully visible
        X = BOARD.corners_board_m[det.ids] @ poses[0][:3, :3].T + poses[0][:3, 3]
        err = np.linalg.norm(cam.project(X) - det.uv, axis=1)
        assert np.median(err) < 0.3, (name, err)


def test_calibrate_charuco_recovers_known_cameras(synthetic_rig):
    truth, _, views = synthetic_rig
    calib, report = calibrate_charuco(views, BOARD)
    assert report.reference_frame == 0 and report.rms_px < 0.5
    assert set(report.per_camera_rms_px) == set(truth.names)
    for name, cam in truth.items():
        got = calib[name]
        assert got.image_size == cam.image_size
        assert abs(got.K[0, 0] / cam.K[0, 0] - 1) < 0.01 and abs(got.K[1, 1] / cam.K[1, 1] - 1) < 0.01
        pos_err_mm = 1000 * np.linalg.norm(got.position_world_m - cam.position_world_m)
        assert pos_err_mm < 5.0, (name, pos_err_mm)
        rot_err_deg = np.rad2deg(Rotation.from_matrix(got.R_cam_world @ cam.R_cam_world.T).magnitude())
        assert rot_err_deg < 0.5, (name, rot_err_deg)


def test_calibrate_charuco_needs_board_views(synthetic_rig):
    _, _, views = synthetic_rig
    blank = [np.full((480, 640), 90, np.uint8)] * 4
    with pytest.raises(CalibrationError, match="found .* in 0 of 4 frames"):
        calibrate_charuco({"synthetic_cam0": views["synthetic_cam0"], "empty": blank}, BOARD)
    with pytest.raises(CalibrationError, match="marker_length_m"):
        CharucoBoard(5, 5, 0.04, 0.05)


def test_cli_calib_charuco_from_image_folders(synthetic_rig, tmp_path, capsys):
    import json

    import cv2

    from h2h.cli.main import main

    truth, _, views = synthetic_rig
    argv = [
        "calib",
        "charuco",
        "-o",
        str(tmp_path / "calib.toml"),
        "--squares-x",
        "8",
        "--squares-y",
        "6",
        "--square-m",
        "0.08",
        "--marker-m",
        "0.06",
        "--json",
    ]
    for name, frames in views.items():
        folder = tmp_path / name
        folder.mkdir()
        for k, img in enumerate(frames):
            cv2.imwrite(str(folder / f"{k:03d}.png"), img)
        argv += ["--view", f"{name}={folder}"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rms_px"] < 0.5 and report["reference_frame"] == 0
    calib = Calibration.load(tmp_path / "calib.toml")
    for name, cam in truth.items():
        assert 1000 * np.linalg.norm(calib[name].position_world_m - cam.position_world_m) < 5.0


def test_calibrate_charuco_reads_a_board_video(synthetic_rig, tmp_path):
    """One camera's views as an (MPEG-4 compressed) video, the others as image lists."""
    from h2h.synthetic.video import write_synthetic_video

    truth, _, views = synthetic_rig
    frames = np.stack([np.repeat(v[..., None], 3, axis=2) for v in views["synthetic_cam0"]])  # (N, H, W, 3)
    video = write_synthetic_video(tmp_path / "synthetic_cam0.mp4", len(frames), 640, 480, frames_rgb=frames)
    calib, report = calibrate_charuco({**views, "synthetic_cam0": video}, BOARD)
    assert report.frames_used["synthetic_cam0"] >= 8 and report.rms_px < 1.0
    got, cam = calib["synthetic_cam0"], truth["synthetic_cam0"]
    assert abs(got.K[0, 0] / cam.K[0, 0] - 1) < 0.01
    # compression blurs the corners: a looser bound than the 5 mm on lossless images
    assert 1000 * np.linalg.norm(got.position_world_m - cam.position_world_m) < 20.0
