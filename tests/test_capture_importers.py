"""Calibration importers: Qualisys .qca.txt (real Pose2Sim data + synthetic round trip), Pose2Sim, anipose."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import shared_path
from h2h.capture.calibration import CameraCalibration
from h2h.capture.importers import (
    fit_image_sizes,
    import_anipose,
    import_calibration,
    import_pose2sim,
    import_qualisys,
)
from h2h.errors import CalibrationError, UnknownNameError


def _qca_xml(cams: list[CameraCalibration], distortion_scale=1.0) -> str:
    """Write cameras as a Qualisys .qca.txt, applying the inverse of the documented conversion."""
    flip = np.diag([1.0, -1.0, -1.0])
    parts = ['<?xml version="1.0"?>\n<calibration>\n<cameras>']
    for c in cams:
        M = flip @ c.R_cam_world
        pos_mm = c.position_world_m * 1000.0
        w, h = c.image_size
        rs = " ".join(f'r{i + 1}{j + 1}="{float(M[i, j])!r}"' for i in range(3) for j in range(3))
        d = np.zeros(5)
        d[: c.dist.size] = c.dist
        d *= distortion_scale
        parts.append(
            f'<camera active="1" model="none" serial="{c.name}">'
            f'<fov_video bottom="{h - 1}" left="0" right="{w - 1}" top="0"/>'
            f'<transform {rs} x="{float(pos_mm[0])!r}" y="{float(pos_mm[1])!r}" z="{float(pos_mm[2])!r}"/>'
            f'<intrinsic centerPointU="{float(c.K[0, 2] * 64)!r}" centerPointV="{float(c.K[1, 2] * 64)!r}" '
            f'focalLengthU="{float(c.K[0, 0] * 64)!r}" focalLengthV="{float(c.K[1, 1] * 64)!r}" skew="0" '
            f'radialDistortion1="{float(d[0])!r}" radialDistortion2="{float(d[1])!r}" '
            f'radialDistortion3="{float(d[4])!r}" '
            f'tangentalDistortion1="{float(d[2])!r}" tangentalDistortion2="{float(d[3])!r}"/></camera>'
        )
    parts.append("</cameras>\n</calibration>\n")
    return "\n".join(parts)


def _random_camera(name, seed):
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
    t = rng.normal(0, 2.0, 3)
    K = np.array([[1500.0 + seed, 0, 540.0 - seed], [0, 1501.0, 960.0 + seed], [0, 0, 1]])
    return CameraCalibration(name, (1088, 1920), K, [-0.02, 0.01, 1e-4, -2e-4, 0.0], R, t)


def test_qualisys_synthetic_round_trip(tmp_path):
    cams = [_random_camera(n, i) for i, n in enumerate(["cam10", "cam2", "cam1"])]
    path = tmp_path / "calib.qca.txt"
    path.write_text(_qca_xml(cams))
    calib = import_qualisys(path)
    assert calib.names == ("cam1", "cam2", "cam10")  # natural order, like Pose2Sim
    rng = np.random.default_rng(5)
    for c in cams:
        got = calib[c.name]
        np.testing.assert_allclose(got.K, c.K, atol=1e-9)
        np.testing.assert_allclose(got.R_cam_world, c.R_cam_world, atol=1e-12)
        np.testing.assert_allclose(got.position_world_m, c.position_world_m, atol=1e-12)
        np.testing.assert_allclose(got.dist, c.dist, atol=1e-15)
        Xc = np.column_stack([rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20), rng.uniform(2, 5, 20)])
        Xw = (Xc - c.t_cam_world) @ c.R_cam_world
        np.testing.assert_allclose(got.project(Xw), c.project(Xw), atol=1e-6)


def test_qualisys_pose2sim_single():
    path = shared_path("pose2sim-single", "calibration", "Calib.qca.txt")
    calib = import_qualisys(path)
    assert calib.names == ("cam01", "cam02", "cam03", "cam04")  # = video stems cam01..cam04.mp4
    for name, cam in calib.items():
        assert cam.image_size == (1088, 1920), name  # sensor 69568 x 122816 / 64 (portrait)
        assert 1600 < cam.K[0, 0] < 1750 and abs(cam.K[0, 0] - cam.K[1, 1]) < 2.0
        assert 0 < cam.K[0, 2] < 1088 and 0 < cam.K[1, 2] < 1920
        # Distortion is dimensionless (not in 1/64 units): the file's raw k1, k2 are what a board
        # calibration of these cameras finds (k1 ~ -0.05, k2 ~ 0.1-0.15).
        assert -0.06 < cam.dist[0] < -0.03 and 0.1 < cam.dist[1] < 0.16, (name, cam.dist)
        # Qualisys gives positions in mm: cameras stand 1.5-2.5 m high, 2-4.5 m from the room centre.
        p = cam.position_world_m
        assert 1.5 < p[2] < 2.5 and 2.0 < np.hypot(p[0], p[1]) < 4.5, (name, p)
    # The demonstrator stands near the room centre: points of a standing person (ankles to head
    # of a 1.75 m person at (-1, 0)) must land inside all 4 portrait images, in front of each camera.
    body = np.array([[-1.0, 0.0, z] for z in (0.1, 0.5, 1.0, 1.5, 1.7)])
    for name, cam in calib.items():
        assert np.all(cam.world_to_cam(body)[:, 2] > 1.0), name
        uv = cam.project(body)
        assert cam.in_image(uv, margin_px=20).all(), (name, uv)
        # Z is up in the world: a higher point is higher in the image (smaller v).
        assert np.all(np.diff(uv[:, 1]) < 0), (name, uv)


def test_qualisys_matches_pose2sim_conversion_of_the_same_file():
    """K, R, t equal Pose2Sim's calib_qca_fun output for this file (its Calib_qualisys.toml).

    Reference values (cam01 and cam03) copied from Pose2Sim's conversion of this Calib.qca.txt
    (``Pose2Sim/S00_Demo_Session/S00_Calibration/Calib_qualisys.toml``; Rodrigues rotation,
    translation world -> camera [m]); Pose2Sim's distortion there is the file's / 64.
    """
    calib = import_qualisys(shared_path("pose2sim-single", "calibration", "Calib.qca.txt"))
    ref = {
        "cam01": ([1681.244873046875, 532.97369384375, 948.137390140625],
                  [1.6882754799999993, 1.0483220499999997, -0.41955852000000016],
                  [0.3211048899999996, 0.9563320600000009, 2.8907130499999996]),
        "cam03": ([1681.598388671875, 513.20837403125, 955.005126953125],
                  [0.8109654899999995, -2.1972129299999996, 1.3760277799999996],
                  [-0.7934803899999995, 0.32283594000000126, 4.353514870000001]),
    }
    for name, (k, rvec, t) in ref.items():
        cam = calib[name]
        np.testing.assert_allclose([cam.K[0, 0], cam.K[0, 2], cam.K[1, 2]], k, atol=1e-6)
        np.testing.assert_allclose(cv2.Rodrigues(cam.R_cam_world)[0].ravel(), rvec, atol=1e-6)
        np.testing.assert_allclose(cam.t_cam_world, t, atol=1e-6)
    p2s = import_qualisys(shared_path("pose2sim-single", "calibration", "Calib.qca.txt"), 64.0)
    p2s_dist = [-0.000721609375, 0.002187234375, 9.5e-06, 1.078125e-05]
    np.testing.assert_allclose(p2s["cam01"].dist[:4], p2s_dist)


def test_fit_image_sizes_for_cropped_videos():
    calib = import_qualisys(shared_path("pose2sim-single", "calibration", "Calib.qca.txt"))
    fitted = fit_image_sizes(calib, {"cam01": (1080, 1920), "cam02": (1080, 1920)})
    assert fitted["cam01"].image_size == (1080, 1920) and fitted["cam03"].image_size == (1088, 1920)
    assert np.array_equal(fitted["cam01"].K, calib["cam01"].K)
    with pytest.raises(CalibrationError, match="not a small crop"):
        fit_image_sizes(calib, {"cam01": (540, 960)})


def _write_opencv_toml(path, cams, translation_scale=1.0):
    lines = []
    for i, c in enumerate(cams):
        rvec = cv2.Rodrigues(c.R_cam_world)[0].ravel()
        lines += [
            f"[cam_{i}]",
            f'name = "{c.name}"',
            f"size = [{float(c.image_size[0])}, {float(c.image_size[1])}]",
            "matrix = [" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in c.K) + "]",
            "distortions = [" + ", ".join(repr(float(v)) for v in c.dist[:4]) + "]",
            "rotation = [" + ", ".join(repr(float(v)) for v in rvec) + "]",
            "translation = [" + ", ".join(repr(float(v) / translation_scale) for v in c.t_cam_world) + "]",
            "fisheye = false",
            "",
        ]
    lines += ["[metadata]", "adjusted = false", "error = 0.0"]
    path.write_text("\n".join(lines))


@pytest.mark.parametrize("fmt, scale", [("pose2sim", 1.0), ("anipose", 0.001)])
def test_opencv_toml_importers(tmp_path, fmt, scale):
    cams = [_random_camera(f"cam{i}", i) for i in range(3)]
    path = tmp_path / f"{fmt}.toml"
    _write_opencv_toml(path, cams, scale)
    calib = import_calibration(path, fmt, translation_scale=scale)
    assert calib.names == tuple(c.name for c in cams)
    for c in cams:
        got = calib[c.name]
        np.testing.assert_allclose(got.R_cam_world, c.R_cam_world, atol=1e-9)
        np.testing.assert_allclose(got.t_cam_world, c.t_cam_world, atol=1e-9)
        assert got.image_size == c.image_size
    fn = import_pose2sim if fmt == "pose2sim" else import_anipose
    assert fn(path, translation_scale=scale).names == calib.names


def test_importer_errors(tmp_path):
    with pytest.raises(UnknownNameError, match="qualisys, pose2sim, anipose"):
        import_calibration(tmp_path / "x", "vicon")
    with pytest.raises(CalibrationError, match="not found"):
        import_qualisys(tmp_path / "missing.qca.txt")
    bad = tmp_path / "bad.qca.txt"
    bad.write_text("<calibration><cameras>")
    with pytest.raises(CalibrationError, match="not a Qualisys"):
        import_qualisys(bad)
    rotated = tmp_path / "rotated.qca.txt"
    rotated.write_text(
        _qca_xml([_random_camera("cam1", 0)]).replace('serial="cam1"', 'serial="cam1" viewrotation="90"')
    )
    with pytest.raises(CalibrationError, match="viewrotation=90"):
        import_qualisys(rotated)
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text('[cam_0]\nname = "a"\n')
    with pytest.raises(CalibrationError, match="lacks"):
        import_pose2sim(bad_toml)
