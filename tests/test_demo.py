"""``h2h demo --json``: a SYNTHETIC session rendered, probed with the real detector, converted."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from h2h.capture.video import VideoReader, probe


def test_demo_json_reports_everything(tmp_path, capsys):
    from h2h.cli.main import main

    out = tmp_path / "demo"
    assert main(["demo", "--fast", "-o", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["synthetic"] is True
    for key in ("dataset", "replay_video", "side_by_side_video", "recording", "report", "labels", "skeleton"):
        assert Path(d[key]).exists(), key
    # rendered inputs: ego + 3 exo views, all decodable, exo at the calibrated image size
    assert set(d["videos"]) == {"ego", "synthetic_cam0", "synthetic_cam1", "synthetic_cam2"}
    from h2h.capture.calibration import Calibration

    calib = Calibration.load(Path(d["session"]).parent / "calib.toml")
    for cam, path in d["videos"].items():
        info = probe(path)
        assert info.fps == 15
        if cam != "ego":
            assert (info.width, info.height) == tuple(calib[cam].image_size)
        with VideoReader(path) as r:
            assert sum(1 for _ in r) == 15
    # the detector was really tried; its measured rates decide, and the session says which input was used
    p = d["detector_probe"]
    assert set(p["views"]) == {"synthetic_cam0", "synthetic_cam1", "synthetic_cam2"}
    assert p["frames_per_view"] == 6
    assert all(0.0 <= r["body"] <= 1.0 for r in p["views"].values())
    sess = yaml.safe_load(Path(d["session"]).read_text())
    if p["reliable"]:
        assert d["keypoint_source"] == "mediapipe" and not sess.get("keypoints")
    else:
        assert d["keypoint_source"] == "precomputed_synthetic"
        assert set(sess["keypoints"]) == {"synthetic_cam0", "synthetic_cam1", "synthetic_cam2"}
    # summary numbers
    s = d["summary"]
    assert s["run"] == "completed" and s["frames"] == 15
    assert s["status"] == s["label_verdict"]["verdict"]  # "ok" only when every label frame is ok
    assert set(d["stages"]) == {"recover", "retarget", "export", "replay", "recording", "report"}
    assert all(v["frames"] > 0 for v in d["stages"].values())
    assert d["timings_s"]["total_s"] > 0
    assert (out / "demo_synthetic.json").is_file()
    assert "synthetic" in s["instruction"]
