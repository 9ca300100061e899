"""The bad-input table: each row is one-line error, a non-zero exit code, and nothing left behind.

Every input here is made on the spot (tiny SYNTHETIC videos, text files posing as videos or npz
files, truncated and corrupted MP4s), so the table runs without shared data.
"""

from __future__ import annotations

import av
import numpy as np
import pytest
import yaml

from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.capture.video import encode_mp4
from h2h.cli.main import EXIT_USAGE, EXIT_USER_ERROR, main
from h2h.synthetic.video import write_synthetic_video


def _calib(names, size=(64, 48)) -> Calibration:
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    return Calibration.from_cameras(
        [CameraCalibration(n, size, K, [], np.eye(3), [0.1 * i, 0, 2.0]) for i, n in enumerate(names)]
    )


def _noise_frames(n: int = 60) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(n)]


def _faststart_mp4(path, frames) -> None:
    """H.264 with the index (moov) first: a cut-short copy still opens and probes."""
    c = av.open(str(path), "w", options={"movflags": "faststart"})
    s = c.add_stream("libx264", rate=30)
    s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
    for f in frames:
        for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
            c.mux(p)
    for p in s.encode():
        c.mux(p)
    c.close()


@pytest.fixture()
def inputs(tmp_path):
    """SYNTHETIC inputs in ``tmp_path/in``: good and bad videos, a calibration, bad npz files."""
    d = tmp_path / "in"
    d.mkdir()
    write_synthetic_video(d / "cam01.mp4", 30)
    (d / "text.mp4").write_text("this is a text file, not a video\n")
    encode_mp4(d / "h264.mp4", _noise_frames(), 30)
    data = (d / "h264.mp4").read_bytes()
    (d / "cut.mp4").write_bytes(data[: len(data) // 2])  # index at the end: does not open
    corrupt = bytearray(data)
    mid = len(corrupt) // 2
    corrupt[mid : mid + 400] = bytes((b * 7 + 13) % 256 for b in corrupt[mid : mid + 400])
    (d / "corrupt.mp4").write_bytes(bytes(corrupt))  # opens and probes; frame ~28 does not decode
    _faststart_mp4(d / "fast.mp4", _noise_frames())
    fast = (d / "fast.mp4").read_bytes()
    (d / "fast_cut.mp4").write_bytes(fast[: len(fast) // 2])  # opens and probes; half the frames
    _calib(["cam01", "cam02"]).save(d / "calib.toml")
    (d / "skeleton.npz").write_text("not an npz\n")
    (d / "npz_as_text.npz").write_bytes(b"\x80\x04 pickle-ish bytes")
    return d


def _session(d, cam02: str, name: str, **edit) -> str:
    """A session.yaml written as a user would (unchecked), optionally with edited entries."""
    data = {
        "h2h_session": 1,
        "instruction": "synthetic",
        "calibration": "calib.toml",
        "exo": [{"camera": "cam01", "path": "cam01.mp4", "offset_s": 0.0},
                {"camera": "cam02", "path": cam02, "offset_s": 0.0}],
    }
    for k, v in edit.items():
        data["exo"][1][k] = v
    p = d / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(p)


def _bound_labels(d, session_yaml: str, T: int = 12):
    """labels.npz (PrimeU home pose, 30 Hz) bound to ``session_yaml`` as `h2h retarget` binds them."""
    from h2h.artifacts import Labels, Session, session_fingerprint
    from h2h.embodiment import load_primeu

    emb = load_primeu()
    sess = Session.load(session_yaml)
    labels = Labels(joint_names=emb.action_order, timestamps_s=np.arange(T) / 30.0,
                    q=np.tile(emb.keyframes["home"], (T, 1)), status=np.full(T, "ok"), fps=30.0,
                    session_sha256=session_fingerprint(sess))
    return str(labels.save(d / "labels_a.npz"))


def _export_other_session(d, out):
    a = _session(d, "cam01.mp4", "s_a.yaml")
    labels = _bound_labels(d, a)
    write_synthetic_video(d / "other.mp4", 25)
    b = _session(d, "other.mp4", "s_b.yaml")  # another capture: another cam02 video
    return ["export", labels, "--session", b, "-o", str(out / "dataset")]


def _make(cam02: str):
    return lambda d, out: [
        "session", "make", "--exo", str(d / "cam01.mp4"), "--exo", f"cam02={d / cam02}",
        "--calib", str(d / "calib.toml"), "--instruction", "x", "-o", str(out / "session.yaml"),
    ]


# (id, argv builder (inputs folder, output folder), exit code, text the error line must hold)
ROWS = [
    ("session make: text file as video", _make("text.mp4"), EXIT_USER_ERROR,
     "text.mp4: cannot open as a video"),
    ("session make: truncated MP4", _make("cut.mp4"), EXIT_USER_ERROR, "cut.mp4: cannot open as a video"),
    ("session make: truncated faststart MP4", _make("fast_cut.mp4"), EXIT_USER_ERROR,
     "truncated: the header lists 60 frames, the file holds"),
    ("session check: MP4 corrupted mid-stream",
     lambda d, out: ["session", "check", _session(d, "corrupt.mp4", "s_corrupt.yaml")], EXIT_USER_ERROR,
     "corrupt.mp4: decoding failed at frame"),
    ("session check: nested typo ofset_s",
     lambda d, out: ["session", "check", _session(d, "cam01.mp4", "s_typo.yaml", ofset_s=0.1)],
     EXIT_USER_ERROR, "unknown key 'ofset_s' (did you mean 'offset_s'?)"),
    ("export: labels of another session", _export_other_session, EXIT_USER_ERROR,
     "these labels were made from another session"),
    ("replay --width -100", lambda d, out: ["replay", str(d / "skeleton.npz"), "-o", str(out / "r.mp4"),
                                            "--width", "-100"], EXIT_USAGE, "'--width'"),
    ("tokenizer fit --horizon -3", lambda d, out: ["tokenizer", "fit", "--dataset", str(d), "-o",
                                                   str(out / "tok"), "--horizon", "-3"], EXIT_USAGE,
     "'--horizon'"),
    ("retarget: a text file as skeleton", lambda d, out: ["retarget", str(d / "skeleton.npz"), "-o",
                                                         str(out / "labels.npz")], EXIT_USER_ERROR,
     "is not an .npz file"),
    ("retarget: non-zip bytes as skeleton", lambda d, out: ["retarget", str(d / "npz_as_text.npz"), "-o",
                                                           str(out / "labels.npz")], EXIT_USER_ERROR,
     "is not an .npz file"),
    ("demo --seconds -1", lambda d, out: ["demo", "--seconds", "-1", "-o", str(out / "demo")], EXIT_USAGE,
     "'--seconds'"),
]


def _tree(folder) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_size for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("row", ROWS, ids=[r[0] for r in ROWS])
def test_bad_input_is_one_line_error_nonzero_exit_nothing_left_behind(row, inputs, tmp_path, capsys):
    _, build, code, expected = row
    out = tmp_path / "out"  # every output of a row points in here; nothing may appear
    argv = build(inputs, out)  # (may write its own inputs into `inputs`)
    before = _tree(inputs)
    rc = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert rc == code, captured.err
    assert len(err) == 1, captured.err  # one line, printed once
    prefix = "h2h: usage error:" if code == EXIT_USAGE else "h2h: error:"
    assert err[0].startswith(prefix) and expected in err[0], err[0]
    assert "Traceback" not in captured.err and "allow_pickle" not in captured.err
    assert "internal error" not in captured.err
    assert not out.exists()  # nothing left behind
    assert _tree(inputs) == before  # and nothing written next to the inputs


def test_session_check_quick_says_it_only_probed(inputs, capsys):
    path = _session(inputs, "corrupt.mp4", "s_quick.yaml")
    assert main(["session", "check", path, "--quick", "--json"]) == 0  # the probe cannot see it ...
    out = capsys.readouterr().out
    assert '"decoded_every_frame": false' in out and '"decoded_frames": null' in out  # ... and says so
    assert main(["session", "check", path]) == EXIT_USER_ERROR  # a full check decodes and fails


def test_session_make_writes_after_a_passing_probe_and_says_it_only_probed(inputs, tmp_path, capsys):
    rc = main(_make("corrupt.mp4")(inputs, tmp_path / "ok"))
    err = capsys.readouterr().err
    assert rc == 0 and (tmp_path / "ok" / "session.yaml").is_file()
    assert "probed only" in err and "h2h session check" in err


def test_old_output_option_names_still_work(inputs, tmp_path, capsys):
    argv = _make("cam01.mp4")(inputs, tmp_path / "alias")
    argv[argv.index("-o")] = "--output"
    assert main(argv) == 0, capsys.readouterr().err
    assert (tmp_path / "alias" / "session.yaml").is_file()


def test_export_accepts_the_labels_own_session(inputs, tmp_path, capsys):
    a = _session(inputs, "cam01.mp4", "s_a.yaml")
    labels = _bound_labels(inputs, a)
    rc = main(["export", labels, "--session", a, "-o", str(tmp_path / "dataset"), "--json"])
    assert rc == 0, capsys.readouterr().err
    assert (tmp_path / "dataset" / "meta" / "info.json").is_file()
