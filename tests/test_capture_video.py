"""Video probing/decoding (PyAV) on synthetic and real files, and timestamp alignment."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path
from h2h.capture.timeline import align_streams, nominal_fps
from h2h.capture.video import VideoReader, decode_frames, encode_mp4, probe, timestamps
from h2h.errors import UnknownNameError, VideoError
from h2h.synthetic.video import write_synthetic_video


def test_synthetic_video_round_trip_with_dropped_frame(tmp_path):
    pts = [0, 1, 2, 4, 5, 6, 7, 8]  # frame at pts 3 dropped
    path = write_synthetic_video(tmp_path / "synthetic.mp4", pts, width=64, height=48, rate=30)
    info = probe(path)
    assert (info.width, info.height, info.codec) == (64, 48, "mpeg4")
    np.testing.assert_allclose(timestamps(path), np.array(pts) / 30.0, atol=1e-9)
    frames = list(VideoReader(path))
    assert [f[0] for f in frames] == list(range(len(pts)))
    np.testing.assert_allclose([f[1] for f in frames], np.array(pts) / 30.0, atol=1e-9)
    for i, _, rgb in frames:
        assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
        # frame i is gray (20 i) outside the white marker: decoded content is the right frame
        assert abs(int(np.median(rgb[30:, :, 0])) - (20 * i) % 256) <= 3
    assert nominal_fps(timestamps(path)) == pytest.approx(30.0)


def test_reader_decodes_once(tmp_path):
    path = write_synthetic_video(tmp_path / "synthetic.mp4", 3)
    reader = VideoReader(path)
    assert len(list(reader)) == 3
    with pytest.raises(VideoError, match="iterates once"):
        list(reader)


def test_bad_videos_raise_video_error(tmp_path):
    with pytest.raises(VideoError, match="not found"):
        probe(tmp_path / "missing.mp4")
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(VideoError, match="garbage.mp4"):
        probe(garbage)
    # A valid header with a truncated body: the first frame cannot be decoded.
    good = write_synthetic_video(tmp_path / "good.mp4", 5)
    data = good.read_bytes()
    trunc = tmp_path / "truncated.mp4"
    trunc.write_bytes(data[: len(data) // 8])
    with pytest.raises(VideoError, match="truncated.mp4"):
        probe(trunc)  # either the probe or the decoding must fail, naming the file
        list(VideoReader(trunc))


def test_real_videos_probe_and_timestamps():
    sizes = {}
    for cam in ("cam01", "cam02", "cam03", "cam04"):
        path = shared_path("pose2sim-single", "videos", f"{cam}.mp4")
        info = probe(path)
        sizes[cam] = (info.width, info.height)
        assert info.rotation_deg == 0.0
        assert info.fps == pytest.approx(60.0) and info.num_frames == 100
        t = timestamps(path)
        assert t.size == 100 and t[0] == 0.0
        np.testing.assert_allclose(np.diff(t), 1 / 60, atol=1e-6)
    # Portrait; cam01/cam02 are cropped to 1080 px wide, cam03/cam04 keep the 1088 px sensor width.
    assert sizes == {
        "cam01": (1080, 1920),
        "cam02": (1080, 1920),
        "cam03": (1088, 1920),
        "cam04": (1088, 1920),
    }
    assert probe(shared_path("pose2sim-single", "videos", "cam02.mp4")).codec == "vp9"


def test_reader_real_video_first_frames():
    path = shared_path("pose2sim-single", "videos", "cam02.mp4")  # VP9
    with VideoReader(path) as reader:
        it = iter(reader)
        for k in range(3):
            i, t, rgb = next(it)
            assert i == k and t == pytest.approx(k / 60) and rgb.shape == (1920, 1080, 3)


def test_align_equal_rates_identity():
    t = np.arange(10) / 30.0
    al = align_streams({"a": t, "b": t.copy()})
    assert al.fps == pytest.approx(30.0) and al.t_out.size == 10
    np.testing.assert_array_equal(al.index("a"), np.arange(10))
    np.testing.assert_array_equal(al.index("b"), np.arange(10))
    rep = al.report()
    a = rep["streams"]["a"]
    assert (a["dropped"], a["duplicated"], a["skipped"], a["gaps_s"]) == (0, 0, 0, [])
    assert a["max_error_ms"] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(UnknownNameError):
        al.index("c")


def test_align_dropped_duplicated_and_offset():
    ref = np.arange(12) / 30.0  # 30 Hz reference
    dropped = np.delete(np.arange(12), [4, 5]) / 30.0  # two consecutive frames missing
    slow = np.arange(6) / 15.0  # 15 Hz: every frame used twice
    shifted = np.arange(12) / 30.0 - 0.1  # its clock is 0.1 s early
    al = align_streams(
        {"ref": ref, "drop": dropped, "slow": slow, "shift": shifted},
        offsets_s={"shift": 0.1},
        tolerance_s=0.02,
    )
    assert al.fps == pytest.approx(30.0)
    drop = al.streams["drop"]
    assert (
        drop.num_dropped == 2 and np.all(drop.index[[4, 5]] == -1) and np.all(np.isnan(drop.error_s[[4, 5]]))
    )
    assert drop.gaps == [(pytest.approx(4 / 30), pytest.approx(5 / 30))]
    assert np.array_equal(drop.index[6:], np.arange(4, 9))
    slow_al = al.streams["slow"]
    # output times 1/30, 3/30 ... are 1/30 s from the nearest 15 Hz frame: beyond 20 ms -> gaps
    assert slow_al.num_dropped == 5 and slow_al.num_duplicated == 0
    np.testing.assert_array_equal(al.index("shift"), np.arange(11))
    # With a tolerance above 1/30 s the 15 Hz stream duplicates frames instead.
    al2 = align_streams({"ref": ref, "slow": slow}, tolerance_s=0.04)
    assert al2.streams["slow"].num_dropped == 0 and al2.streams["slow"].num_duplicated == 5


def test_align_output_fps_and_errors():
    t = np.arange(60) / 60.0
    al = align_streams({"a": t}, output_fps=20.0)
    np.testing.assert_array_equal(al.index("a"), np.arange(0, 60, 3))
    # 59 frames lie within the output span (+- tolerance 25 ms); 20 are used
    assert al.streams["a"].num_skipped == 39
    with pytest.raises(VideoError, match="do not overlap"):
        align_streams({"a": t, "b": t + 5.0})
    with pytest.raises(VideoError, match="strictly increasing"):
        align_streams({"a": np.array([0.0, 0.1, 0.1])})
    with pytest.raises(VideoError, match="no streams"):
        align_streams({})


def test_rotation_metadata_is_reported(tmp_path):
    path = write_synthetic_video(tmp_path / "rotated.mp4", 3, rotation_deg=90)
    info = probe(path)
    assert info.rotation_deg == pytest.approx(90.0)
    assert (info.width, info.height) == (64, 48)  # frames are decoded as stored
    assert next(iter(VideoReader(path)))[2].shape == (48, 64, 3)
    assert probe(write_synthetic_video(tmp_path / "plain.mp4", 3)).rotation_deg == 0.0


def test_reader_pixel_formats(tmp_path):
    path = write_synthetic_video(tmp_path / "synthetic.mp4", 2)
    rgb = next(iter(VideoReader(path)))[2]
    bgr = next(iter(VideoReader(path, format="bgr24")))[2]
    gray = next(iter(VideoReader(path, format="gray")))[2]
    np.testing.assert_array_equal(bgr, rgb[..., ::-1])
    assert gray.shape == (48, 64) and gray.dtype == np.uint8
    with pytest.raises(UnknownNameError, match="rgb24"):
        VideoReader(path, format="yuv")


def test_decode_frames_seeks_to_keyframes(tmp_path):
    """decode_frames matches VideoReader exactly on a video with keyframes every 6 frames and B-frames,
    while decoding from the keyframe before each wanted frame instead of from the start."""
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    frames = [np.roll(base, 3 * i, axis=1) for i in range(48)]  # moving texture: B-frames predict it
    path, n, _ = encode_mp4(tmp_path / "gop.mp4", frames, 30, crf=30, gop=6, b_frames=2)
    every = [rgb for _, _, rgb in VideoReader(path)]
    wanted = [3, 4, 13, 31, 30, 44]
    counts: dict[str, int] = {}
    got = list(decode_frames(path, wanted, counts=counts))
    assert [i for i, _ in got] == sorted(wanted)
    for i, rgb in got:
        np.testing.assert_array_equal(rgb, every[i])
    assert counts["decoded"] < 30  # 44 + 1 frames from the start
    with pytest.raises(VideoError, match="48 frames; frame 60"):
        list(decode_frames(path, [2, 60]))
