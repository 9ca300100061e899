"""``h2h recover`` end to end on a SYNTHETIC session (videos + precomputed keypoints), bad input."""

from __future__ import annotations

import json

import av
import numpy as np
import pytest

from h2h.cli.main import main
from h2h.recovery.skeleton import Skeleton
from h2h.synthetic.capture import make_synthetic_capture, save_synthetic_session


@pytest.fixture(scope="module")
def synthetic_session(tmp_path_factory):
    cap = make_synthetic_capture("grasp", seconds=1.0, fps=30.0, num_cameras=3, noise_px=2.0, seed=4,
                                 image_size=(320, 240))
    folder = tmp_path_factory.mktemp("synthetic_session")
    return cap, save_synthetic_session(cap, folder)


def test_cli_recover_json_and_overlay(synthetic_session, tmp_path, capsys):
    cap, session_yaml = synthetic_session
    out = tmp_path / "skeleton.npz"
    video = tmp_path / "overlay.mp4"
    rc = main(["recover", str(session_yaml), "-o", str(out), "--overlay", str(video), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 30 and s["views"] == list(cap.camera_names) and s["fps"] == pytest.approx(30.0)
    for key in ("reprojection_px", "loo_reprojection_px"):
        assert {"shoulders", "elbows", "wrists", "left_hand", "right_hand"} <= set(s[key])
        assert s[key]["wrists"] < 10.0
    assert set(s["detection_rate"][cap.camera_names[0]]) == {"body", "left_hand", "right_hand"}
    skel = Skeleton.load(out)
    err = np.linalg.norm(skel.positions_m - cap.positions_gt_m, axis=-1)[skel.valid]
    assert skel.valid.mean() > 0.95 and np.median(err) < 0.02  # metres (small 320x240 images)
    with av.open(str(video)) as c:
        frames = sum(1 for _ in c.decode(video=0))
    assert frames == 30


def test_cli_bad_input_is_one_line_error(synthetic_session, tmp_path, capsys):
    cap, session_yaml = synthetic_session
    from h2h.capture.calibration import Calibration
    from h2h.capture.session import Session

    sess = Session.load(session_yaml)
    # calibration with fewer cameras than exo videos
    small = Calibration.load(sess.calibration_path).subset(cap.camera_names[:2])
    small.save(tmp_path / "small.toml")
    data = sess.to_dict(relative_to=tmp_path)
    data["calibration"] = "small.toml"
    bad = Session.from_dict(data, root=tmp_path).save(tmp_path / "bad.yaml")
    assert main(["recover", str(bad), "-o", str(tmp_path / "s.npz")]) == 1
    err = capsys.readouterr().err
    assert "not calibrated" in err and "Traceback" not in err
    assert not (tmp_path / "s.npz").exists()
    # a video that does not decode
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"garbage" * 100)
    data = sess.to_dict(relative_to=tmp_path)
    data["exo"][0]["path"] = str(broken)
    bad2 = Session.from_dict(data, root=tmp_path).save(tmp_path / "bad2.yaml")
    assert main(["recover", str(bad2), "-o", str(tmp_path / "s.npz")]) == 1
    err = capsys.readouterr().err
    assert "broken.mp4" in err and "Traceback" not in err
