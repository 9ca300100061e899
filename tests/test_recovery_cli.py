"""``h2h recover`` end to end on a SYNTHETIC session (videos + precomputed keypoints), bad input."""

from __future__ import annotations

import json

import av
import numpy as np
import pytest

from h2h.artifacts import Skeleton
from h2h.cli.main import main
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
    from h2h.artifacts import Session
    from h2h.capture.calibration import Calibration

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
    # a backend that needs a model file, without one; an unknown backend
    assert main(["recover", str(session_yaml), "-o", str(tmp_path / "s.npz"), "--backend", "onnx_simcc"]) == 1
    err = capsys.readouterr().err
    assert "backend_model" in err and "Traceback" not in err
    assert main(["recover", str(session_yaml), "-o", str(tmp_path / "s.npz"), "--backend", "openpose"]) == 1
    assert "unknown keypoint backend 'openpose'" in capsys.readouterr().err
    assert main(["recover", str(session_yaml), "-o", str(tmp_path / "s.npz"), "--detector-mode", "fast"]) == 2
    assert "--detector-mode" in capsys.readouterr().err


def test_cli_image_size_mismatch(synthetic_session, tmp_path, capsys):
    cap, session_yaml = synthetic_session
    from h2h.artifacts import Session
    from h2h.capture.calibration import Calibration

    sess = Session.load(session_yaml)
    cal = Calibration.load(sess.calibration_path)
    first = cap.camera_names[0]
    cams = [cal[n].with_image_size((640, 480)) if n == first else cal[n] for n in cal]
    wrong = Calibration.from_cameras(cams)
    wrong.save(tmp_path / "wrong.toml")
    data = sess.to_dict(relative_to=tmp_path)
    data["calibration"] = "wrong.toml"
    bad = Session.from_dict(data, root=tmp_path).save(tmp_path / "bad.yaml")
    assert main(["recover", str(bad), "-o", str(tmp_path / "s.npz")]) == 1
    err = capsys.readouterr().err
    assert "image sizes do not match" in err and first in err and "Traceback" not in err


def test_recover_session_on_real_frames(tmp_path):
    """A few real pose2sim-single frames, all 4 views, detection in 2 worker processes."""
    from conftest import shared_path
    from h2h.artifacts import make_session
    from h2h.capture.importers import fit_image_sizes, import_calibration
    from h2h.capture.video import VideoReader, probe
    from h2h.recovery.pipeline import recover_session

    root = shared_path("pose2sim-single")
    videos = {}
    for i in range(1, 5):  # re-encode the first 8 frames of each view (keeps the test short)
        src, dst = root / "videos" / f"cam0{i}.mp4", tmp_path / f"cam0{i}.mp4"
        with VideoReader(src) as r, av.open(str(dst), "w") as out:
            st = out.add_stream("libx264", rate=60)
            st.width, st.height, st.pix_fmt = r.info.width, r.info.height, "yuv420p"
            st.options = {"preset": "ultrafast", "crf": "12"}
            for k, _t, rgb in r:
                if k >= 8:
                    break
                for p in st.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                    out.mux(p)
            for p in st.encode():
                out.mux(p)
        videos[f"cam0{i}"] = dst
    cal = import_calibration(root / "calibration" / "Calib.qca.txt", "qualisys")
    cal = fit_image_sizes(cal, {n: (probe(p).width, probe(p).height) for n, p in videos.items()})
    session = make_session(videos, cal.save(tmp_path / "calib.toml"), "lunge and reach", root=tmp_path)
    res = recover_session(session, tmp_path / "skeleton.npz", workers=2)
    s, skel = res.summary, res.skeleton
    assert s["frames"] == 8 and s["views"] == ["cam01", "cam02", "cam03", "cam04"]
    assert all(r["body"] >= 0.5 for r in s["detection_rate"].values())
    assert s["loo_reprojection_px"]["shoulders"] is not None
    idx = {n: i for i, n in enumerate(skel.keypoint_names)}
    P = skel.positions_m
    upper_arm = np.nanmedian(np.linalg.norm(P[:, idx["left_shoulder"]] - P[:, idx["left_elbow"]], axis=-1))
    hip_z = np.nanmedian(P[:, idx["left_hip"], 2])
    assert 0.2 < upper_arm < 0.4 and 0.6 < hip_z < 1.2  # metres, world Z up
    assert Skeleton.load(res.path).num_frames == 8


def test_ego_stream_sets_timeline_and_ego_index(synthetic_session, tmp_path):
    cap, session_yaml = synthetic_session
    from h2h.artifacts import Session
    from h2h.recovery.pipeline import recover_session

    sess = Session.load(session_yaml)
    data = sess.to_dict(relative_to=tmp_path)
    data["ego"] = {"path": str(sess.exo[0].path), "offset_s": 2.0 / 30.0}  # ego starts 2 frames later
    ego_session = Session.from_dict(data, root=tmp_path)
    res = recover_session(ego_session, tmp_path / "skeleton.npz", workers=1)
    skel = res.skeleton
    # the output timeline is the overlap of ego and exo: 28 frames, ego index 0..27
    assert skel.num_frames == 28
    np.testing.assert_array_equal(skel.ego_frame_index, np.arange(28))
    assert skel.timestamps_s[0] == pytest.approx(2.0 / 30.0)
