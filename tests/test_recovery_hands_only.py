"""Hands-only captures on real data (handpose3d-stereo, skipped when absent): the calibration
importer and MediaPipe Hands on whole frames (a few frames only: MediaPipe is slow here)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from h2h.artifacts import BODY_KEYPOINTS, hand_slice
from h2h.capture.importers import import_calibration
from h2h.capture.video import VideoReader
from h2h.errors import CalibrationError
from h2h.perception.config import PerceptionConfig
from h2h.perception.detect import detect_view

ROOT = Path(__file__).resolve().parents[1]
_CANDIDATES = (ROOT.parent / "shared" / "data", ROOT.parent.parent / "shared" / "data")
DATA = next((p / "handpose3d-stereo" for p in _CANDIDATES if (p / "handpose3d-stereo").is_dir()), None)
needs_data = pytest.mark.skipif(DATA is None, reason="../shared/data/handpose3d-stereo not found")
SIZES = {"cam0": (720, 720), "cam1": (720, 720)}


def test_handpose3d_importer_parses_the_format_and_needs_a_unit(tmp_path):
    (tmp_path / "c0.dat").write_text("intrinsic:\n900 0 360\n0 900 360\n0 0 1\ndistortion:\n0.1 0 0 0 0\n")
    ext = "R:\n1 0 0\n0 1 0\n0 0 1\nT:\n1\n2\n3\n\n#comment\nR:\n9 9 9\n"  # blocks after a comment: ignored
    (tmp_path / "rot_trans_c0.dat").write_text(ext)
    cal = import_calibration(tmp_path, "handpose3d", translation_scale=0.05, image_sizes={"cam0": (720, 720)})
    cam = cal["cam0"]
    np.testing.assert_allclose(cam.t_cam_world, [0.05, 0.10, 0.15])
    assert cam.image_size == (720, 720) and cam.dist[0] == pytest.approx(0.1)
    with pytest.raises(CalibrationError, match="translation_scale"):
        import_calibration(tmp_path, "handpose3d", image_sizes={"cam0": (720, 720)})
    with pytest.raises(CalibrationError, match="image size"):
        import_calibration(tmp_path, "handpose3d", translation_scale=0.05)


@needs_data
def test_real_handpose3d_calibration_is_a_stereo_pair():
    cal = import_calibration(DATA / "calibration", "handpose3d", translation_scale=0.03, image_sizes=SIZES)
    assert cal.names == ("cam0", "cam1")
    # the file's cam0 -> cam1 block must agree with the two world -> camera poses
    R0, t0 = np.asarray(cal["cam0"].R_cam_world), np.asarray(cal["cam0"].t_cam_world)
    R1, t1 = np.asarray(cal["cam1"].R_cam_world), np.asarray(cal["cam1"].t_cam_world)
    R01 = R1 @ R0.T
    lines = (DATA / "calibration" / "rot_trans_c1.dat").read_text().split("#")[1].splitlines()
    nums = [[float(v) for v in ln.split()] for ln in lines if ln.strip() and ln.strip()[0] in "-0123456789"]
    np.testing.assert_allclose(R01, np.array(nums[:3]), atol=2e-3)
    np.testing.assert_allclose((t1 - R01 @ t0) / 0.03, np.array(nums[3:6]).ravel(), atol=0.05)


@needs_data
def test_hands_only_perception_finds_the_right_hand_and_no_body():
    with VideoReader(DATA / "videos" / "cam1.mp4") as r:
        frames = list(itertools.islice(iter(r), 100, 106))
    vk = detect_view(frames, "cam1", SIZES["cam1"], PerceptionConfig(subject="hands"))
    assert vk.source == "mediapipe_hands" and (vk.status == "ok").all()
    assert not (vk.confidence[:, : len(BODY_KEYPOINTS)] > 0).any()  # no bogus body
    right = vk.confidence[:, hand_slice("right")] > 0
    assert right.all(axis=1).mean() == 1.0  # 21 keypoints, the real right hand (label inverted)
    assert not (vk.confidence[:, hand_slice("left")] > 0).any()
