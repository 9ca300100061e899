"""session.yaml make/load/check, and the `h2h session` / `h2h calib` commands (bad input included)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from conftest import shared_path
from h2h.artifacts import Session, make_session
from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.capture.session import align_session, check_session
from h2h.cli.main import main
from h2h.errors import SessionError
from h2h.synthetic.video import write_synthetic_video


def _calib(names, size=(64, 48)):
    cams = []
    for i, n in enumerate(names):
        K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
        cams.append(CameraCalibration(n, size, K, [], np.eye(3), [0.1 * i, 0, 2.0]))
    return Calibration.from_cameras(cams)


@pytest.fixture()
def capture_dir(tmp_path):
    """SYNTHETIC session folder: two exo videos (64x48, 30 Hz), an ego video, a calibration."""
    write_synthetic_video(tmp_path / "cam01.mp4", 10)
    write_synthetic_video(tmp_path / "cam02.mp4", [0, 1, 2, 3, 5, 6, 7, 8, 9])  # one dropped frame
    write_synthetic_video(tmp_path / "ego.mp4", 10, width=32, height=32)
    _calib(["cam01", "cam02"]).save(tmp_path / "calib.toml")
    return tmp_path


def test_make_save_load_round_trip(capture_dir):
    d = capture_dir
    sess = make_session(
        [d / "cam01.mp4", d / "cam02.mp4"],
        d / "calib.toml",
        "pour water",
        ego=d / "ego.mp4",
        offsets_s={"cam02": 0.01},
        output_fps=30.0,
        root=d,
    )
    path = sess.save(d / "session.yaml")
    raw = yaml.safe_load(path.read_text())
    assert raw["calibration"] == "calib.toml" and raw["exo"][1] == {
        "camera": "cam02",
        "path": "cam02.mp4",
        "offset_s": 0.01,
    }
    back = Session.load(path)
    assert back.exo_cameras == ("cam01", "cam02") and back.instruction == "pour water"
    assert back.exo_stream("cam02").path == (d / "cam02.mp4").resolve() and back.ego.path.name == "ego.mp4"
    assert back.output_fps == 30.0 and back.exo_stream("cam02").offset_s == 0.01
    # Relative paths resolve against the yaml's folder, not the working directory.
    moved = d / "sub"
    moved.mkdir()
    (moved / "session.yaml").write_text(path.read_text().replace("cam01.mp4", "../cam01.mp4"))
    assert Session.load(moved / "session.yaml").exo_stream("cam01").path == (d / "cam01.mp4").resolve()


def test_check_session_ok_and_alignment(capture_dir):
    d = capture_dir
    make_session([d / "cam01.mp4", d / "cam02.mp4"], d / "calib.toml", "x", ego=d / "ego.mp4", root=d).save(
        d / "session.yaml"
    )
    report = check_session(Session.load(d / "session.yaml"))
    assert report.ok, report.errors
    assert report.output_fps == pytest.approx(30.0)  # the ego rate
    by_name = {s.name: s for s in report.streams}
    assert by_name["cam02"].num_frames == 9 and by_name["cam01"].calibrated is True
    assert by_name["ego"].calibrated is None and (by_name["ego"].width, by_name["ego"].height) == (32, 32)
    al = align_session(Session.load(d / "session.yaml"))
    assert al.t_out.size == 10 and al.streams["cam02"].num_dropped == 1 and al.index("cam02")[4] == -1
    json.dumps(report.to_dict())


def test_check_session_reports_every_problem(capture_dir):
    d = capture_dir
    (d / "broken.mp4").write_bytes(b"\x00not a video" * 100)
    _calib(["cam01"], size=(640, 480)).save(d / "small_calib.toml")
    sess = make_session(
        {"cam01": d / "cam01.mp4", "cam02": d / "broken.mp4", "cam03": d / "missing.mp4"},
        d / "small_calib.toml",
        "x",
        root=d,
    )
    report = check_session(sess)
    text = "\n".join(report.errors)
    assert not report.ok
    assert "broken.mp4" in text and "missing.mp4" in text and "not found" in text
    assert "needs 3" in text and "['cam02', 'cam03'] not calibrated" in text
    with pytest.raises(SessionError, match="broken.mp4"):
        report.raise_for_errors()
    # Size mismatch alone.
    sess2 = make_session({"cam01": d / "cam01.mp4"}, d / "small_calib.toml", "x", root=d)
    with pytest.raises(SessionError, match="cam01: video 64x48 vs calibration 640x480"):
        check_session(sess2, raise_on_error=True)


@pytest.mark.parametrize(
    "data, match",
    [
        ({"calibration": "c.toml", "exo": [{"path": "a.mp4"}]}, "instruction"),
        ({"instruction": "x", "exo": [{"path": "a.mp4"}]}, "calibration"),
        ({"instruction": "x", "calibration": "c.toml", "exo": []}, "at least one"),
        (
            {
                "instruction": "x",
                "calibration": "c.toml",
                "exo": [{"camera": "a", "path": "a.mp4"}, {"camera": "a", "path": "b.mp4"}],
            },
            "unique",
        ),
        ({"instruction": "x", "calibration": "c.toml", "exo": ["a.mp4"], "output_fps": -1}, "output_fps"),
        (
            {"instruction": "x", "calibration": "c.toml", "exo": ["a.mp4"], "keypoints": {"b": "k.npz"}},
            "unknown exo",
        ),
        (
            {"instruction": "x", "calibration": "c.toml", "exo": ["a.mp4"], "exos": []},
            "unknown key 'exos' .did you mean 'exo'",
        ),
    ],
)
def test_session_yaml_errors(tmp_path, data, match):
    p = tmp_path / "session.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(SessionError, match=match):
        Session.load(p)


# --- CLI -----------------------------------------------------------------------------------
def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_session_make_and_check(capture_dir, capsys):
    d = capture_dir
    rc, out, err = _run(
        [
            "session",
            "make",
            "--exo",
            d / "cam01.mp4",
            "--exo",
            f"cam02={d / 'cam02.mp4'}",
            "--calib",
            d / "calib.toml",
            "--ego",
            d / "ego.mp4",
            "--offset",
            "cam02=0.005",
            "--instruction",
            "pour",
            "-o",
            d / "s" / "session.yaml",
        ],
        capsys,
    )
    assert rc == 0, err
    rc, out, err = _run(["session", "check", d / "s" / "session.yaml", "--json"], capsys)
    assert rc == 0, err
    payload = json.loads(out)
    assert payload["ok"] and [s["name"] for s in payload["streams"]] == ["ego", "cam01", "cam02"]
    assert payload["streams"][2]["offset_s"] == 0.005


@pytest.mark.parametrize("case", ["undecodable", "fewer_cameras", "size_mismatch", "missing_file"])
def test_cli_bad_input_is_one_line_error(capture_dir, capsys, case):
    d = capture_dir
    (d / "broken.mp4").write_bytes(b"\x00" * 1000)
    _calib(["cam01"]).save(d / "one_cam.toml")
    _calib(["cam01", "cam02"], size=(1920, 1080)).save(d / "big.toml")
    exo, calib = {
        "undecodable": (["cam01.mp4", "cam02=broken.mp4"], "calib.toml"),
        "fewer_cameras": (["cam01.mp4", "cam02.mp4"], "one_cam.toml"),
        "size_mismatch": (["cam01.mp4", "cam02.mp4"], "big.toml"),
        "missing_file": (["cam01.mp4", "cam02=nope.mp4"], "calib.toml"),
    }[case]
    argv = ["session", "make", "--calib", d / calib, "--instruction", "x", "-o", d / "session.yaml"]
    for e in exo:
        name, _, f = e.rpartition("=")
        argv += ["--exo", f"{name}={d / f}" if name else d / f]
    rc, out, err = _run(argv, capsys)
    assert rc == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("h2h: error: ") and "Traceback" not in err
    expected = {
        "undecodable": "broken.mp4",
        "fewer_cameras": "not calibrated",
        "size_mismatch": "64x48 vs",
        "missing_file": "nope.mp4",
    }[case]
    assert expected in last
    assert len(err.strip().splitlines()) == 1  # the error once, no table
    assert not (d / "session.yaml").exists()  # a failed check writes nothing
    rc, _, err = _run([*argv, "--no-check"], capsys)  # written unchecked, then checked on its own
    assert rc == 0 and (d / "session.yaml").is_file(), err
    rc2, _, err2 = _run(["session", "check", d / "session.yaml"], capsys)
    assert rc2 == 1 and expected in err2.strip().splitlines()[-1]


def test_cli_calib_import_qualisys_and_session_check_on_real_data(tmp_path, capsys):
    qca = shared_path("pose2sim-single", "calibration", "Calib.qca.txt")
    videos = [shared_path("pose2sim-single", "videos", f"cam0{i}.mp4") for i in range(1, 5)]
    # Without fitting, cam01/cam02 (1080 px wide, an encoder crop of the 1088 px sensor) mismatch.
    rc, out, err = _run(["calib", "import", qca, "--format", "qualisys", "-o", tmp_path / "raw.toml"], capsys)
    assert rc == 0, err
    argv = [
        "session",
        "make",
        *sum((["--exo", v] for v in videos), []),
        "--instruction",
        "lunge",
        "-o",
        tmp_path / "s.yaml",
    ]
    rc, _, err = _run([*argv, "--calib", tmp_path / "raw.toml"], capsys)
    assert rc == 1 and "cam01: video 1080x1920 vs calibration 1088x1920" in err
    rc, out, err = _run(
        [
            "calib",
            "import",
            qca,
            "-f",
            "qualisys",
            "-o",
            tmp_path / "calib.toml",
            "--json",
            *sum((["--video", v] for v in videos), []),
        ],
        capsys,
    )
    assert rc == 0, err
    cams = json.loads(out)["cameras"]
    assert cams["cam01"]["image_size"] == [1080, 1920] and cams["cam03"]["image_size"] == [1088, 1920]
    rc, _, err = _run([*argv, "--calib", tmp_path / "calib.toml"], capsys)
    assert rc == 0, err
    rc, out, err = _run(["session", "check", tmp_path / "s.yaml", "--json"], capsys)
    assert rc == 0 and json.loads(out)["output_fps"] == pytest.approx(60.0)


def test_cli_calib_import_errors(tmp_path, capsys):
    rc, _, err = _run(
        ["calib", "import", tmp_path / "x.qca.txt", "--format", "vicon", "-o", tmp_path / "c.toml"], capsys
    )
    assert rc == 1 and "unknown calibration format 'vicon'" in err
    rc, _, err = _run(
        ["calib", "import", tmp_path / "x.qca.txt", "--format", "qualisys", "-o", tmp_path / "c.toml"], capsys
    )
    assert rc == 1 and "not found" in err and not (tmp_path / "c.toml").exists()
