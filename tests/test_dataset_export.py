"""LeRobot v3.0 export: exact round trips (pyarrow + PyAV), append, atomicity, bad input, lerobot-doctor.

Everything here is synthetic: synthetic joint trajectories and a synthetic ego video
(a gradient with a per-frame intensity code), written to tmp_path.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from h2h.artifacts import Labels, Session, future_relative_chunks
from h2h.artifacts.chunk import next_target_actions
from h2h.capture.video import encode_mp4, read_all_frames
from h2h.dataset.features import EGO_IMAGE, QUALITY_STATUS_NAMES, build_features
from h2h.dataset.lerobot_v3 import EpisodeData, read_episodes, read_info, write_lerobot_v3
from h2h.errors import DatasetError, FeatureMismatchError, LabelsFormatError

J = 60
NAMES = [f"synthetic_joint_{i}" for i in range(J)]
H, W = 48, 64


def synthetic_frames(T: int, seed: int) -> np.ndarray:
    """(T, H, W, 3) smooth synthetic frames whose brightness encodes the frame number."""
    yy, xx = np.mgrid[0:H, 0:W]
    out = np.empty((T, H, W, 3), np.uint8)
    for t in range(T):
        out[t, ..., 0] = 20 + 2 * xx + min(t, 90)
        out[t, ..., 1] = 20 + 3 * yy + seed % 30
        out[t, ..., 2] = 30 + 2 * min(t, 90)
    return out


def synthetic_q(T: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(scale=0.01, size=(T, J)), axis=0)  # (T, J) synthetic random walk


def _episode(T: int, seed: int, task: str, with_video: bool = True) -> tuple[EpisodeData, np.ndarray]:
    frames = synthetic_frames(T, seed)
    status = np.array(["ok"] * T, dtype=object)
    status[T // 2 : T // 2 + 3] = "degraded"
    status[-1] = "failed"
    ep = EpisodeData(
        synthetic_q(T, seed), task, status.astype(str), {EGO_IMAGE: iter(frames)} if with_video else {}
    )
    return ep, frames


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _read_data(root: Path) -> dict[str, np.ndarray]:
    import pyarrow as pa

    t = pa.concat_tables([pq.read_table(f) for f in sorted((root / "data").glob("chunk-*/file-*.parquet"))])
    return {k: np.asarray(t.column(k).to_pylist()) for k in t.column_names}


def test_future_relative_chunks_and_padding():
    q = synthetic_q(7, 0)
    ch = future_relative_chunks(q, horizon=4)
    assert ch.actions.shape == (7, 4, J) and ch.is_pad.shape == (7, 4)
    for t in range(7):
        for h in range(1, 5):
            j = min(t + h, 6)
            np.testing.assert_array_equal(q[t] + ch.actions[t, h - 1], q[t] + (q[j] - q[t]))
            assert ch.is_pad[t, h - 1] == (t + h > 6)
    assert not ch.is_pad[:3].any() and ch.is_pad[6].all()
    np.testing.assert_array_equal(next_target_actions(q)[:-1], q[1:])
    np.testing.assert_array_equal(next_target_actions(q)[-1], q[-1])


def test_round_trip_exact(tmp_path):
    ep0, frames0 = _episode(40, 1, "pour water (synthetic)")
    ep1, frames1 = _episode(25, 2, "place ring (synthetic)")
    q0, q1 = ep0.q.copy(), ep1.q.copy()
    root = tmp_path / "ds"
    res = write_lerobot_v3(root, [ep0, ep1], NAMES, 30, video_hw={EGO_IMAGE: (H, W)})
    assert res.episode_indices == [0, 1] and res.total_frames == 65

    info = read_info(root)
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["robot_type"] == "primeu"
    assert info["features"]["observation.state"]["names"] == NAMES
    assert info["features"][EGO_IMAGE]["info"]["video.codec"] == "h264"
    assert info["total_episodes"] == 2 and info["total_frames"] == 65 and info["total_tasks"] == 2
    for rel in (
        "meta/stats.json",
        "meta/tasks.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
        "videos/observation.images.ego/chunk-000/file-000.mp4",
    ):
        assert (root / rel).is_file(), rel

    d = _read_data(root)
    q = np.concatenate([q0, q1]).astype(np.float32)
    np.testing.assert_array_equal(d["observation.state"].astype(np.float32), q)
    np.testing.assert_array_equal(
        d["action"][:40].astype(np.float32), next_target_actions(q0.astype(np.float32))
    )
    np.testing.assert_array_equal(d["index"], np.arange(65))
    np.testing.assert_array_equal(d["episode_index"], [0] * 40 + [1] * 25)
    np.testing.assert_array_equal(d["frame_index"], list(range(40)) + list(range(25)))
    np.testing.assert_array_equal(
        d["timestamp"], np.concatenate([np.arange(40), np.arange(25)]).astype(np.float32) / np.float32(30)
    )
    np.testing.assert_array_equal(d["task_index"], [0] * 40 + [1] * 25)
    status0 = [QUALITY_STATUS_NAMES[i] for i in d["quality.status"][:40]]
    assert status0 == list(ep0.status)

    eps = read_episodes(root)
    assert [e["length"] for e in eps] == [40, 25]
    assert eps[1]["dataset_from_index"] == 40 and eps[1]["dataset_to_index"] == 65
    assert eps[1]["videos/observation.images.ego/from_timestamp"] == pytest.approx(40 / 30)
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pydict()
    assert tasks == {"task_index": [0, 1], "task": ["pour water (synthetic)", "place ring (synthetic)"]}
    assert json.loads(pq.read_schema(root / "meta/tasks.parquet").metadata[b"pandas"])["index_columns"] == [
        "task"
    ]

    stats = json.loads((root / "meta/stats.json").read_text())
    np.testing.assert_allclose(
        stats["observation.state"]["mean"], q.astype(np.float64).mean(0), rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        stats["observation.state"]["std"], q.astype(np.float64).std(0), rtol=0, atol=1e-12
    )
    np.testing.assert_array_equal(stats["observation.state"]["max"], q.max(0).astype(np.float64))
    assert stats["observation.state"]["count"] == [65]
    assert np.asarray(stats[EGO_IMAGE]["mean"]).shape == (3, 1, 1)

    # video: PyAV read-back, frame k at k / fps, within codec tolerance
    pts, rgb = read_all_frames(root / "videos/observation.images.ego/chunk-000/file-000.mp4")
    np.testing.assert_allclose(pts, np.arange(65) / 30, atol=1e-6)
    err = np.abs(rgb.astype(int) - np.concatenate([frames0, frames1]).astype(int))
    assert err.mean() < 2.0 and np.percentile(err, 99) < 12, (err.mean(), np.percentile(err, 99))


def test_append_updates_stats_and_keeps_old_files(tmp_path):
    root = tmp_path / "ds"
    ep0, _ = _episode(30, 3, "pour water (synthetic)")
    q0 = ep0.q.copy()
    write_lerobot_v3(root, [ep0], NAMES, 30, video_hw={EGO_IMAGE: (H, W)})
    old_video = (root / "videos/observation.images.ego/chunk-000/file-000.mp4").read_bytes()
    ep1, frames1 = _episode(20, 4, "pour water (synthetic)")
    ep2, _ = _episode(15, 5, "wipe table (synthetic)")
    q1, q2 = ep1.q.copy(), ep2.q.copy()
    res = write_lerobot_v3(root, [ep1, ep2], NAMES, 30, video_hw={EGO_IMAGE: (H, W)}, append=True)
    assert res.episode_indices == [1, 2] and res.total_episodes == 3 and res.total_frames == 65
    assert (root / "videos/observation.images.ego/chunk-000/file-000.mp4").read_bytes() == old_video
    eps = read_episodes(root)
    assert [e["data/file_index"] for e in eps] == [0, 0, 0]  # several episodes per data file
    assert [e["videos/observation.images.ego/file_index"] for e in eps] == [0, 1, 1]
    assert eps[2]["videos/observation.images.ego/from_timestamp"] == pytest.approx(20 / 30)
    d = _read_data(root)
    q = np.concatenate([q0, q1, q2]).astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(d["index"], np.arange(65))
    stats = json.loads((root / "meta/stats.json").read_text())
    np.testing.assert_allclose(stats["observation.state"]["mean"], q.mean(0), atol=1e-12)
    np.testing.assert_allclose(stats["observation.state"]["std"], q.std(0), atol=1e-12)
    np.testing.assert_array_equal(stats["observation.state"]["min"], q.min(0))
    assert stats["index"]["max"] == [64.0] and stats["index"]["count"] == [65]
    assert pq.read_table(root / "meta/tasks.parquet").to_pydict()["task"] == [
        "pour water (synthetic)",
        "wipe table (synthetic)",
    ]
    info = read_info(root)
    assert info["total_tasks"] == 2 and info["splits"] == {"train": "0:3"}
    # the appended episode's frames come back from the new video file
    pts, rgb = read_all_frames(root / "videos/observation.images.ego/chunk-000/file-001.mp4")
    assert len(pts) == 35
    assert np.abs(rgb[:20].astype(int) - frames1.astype(int)).mean() < 2.0


def test_append_with_different_features_leaves_dataset_untouched(tmp_path):
    root = tmp_path / "ds"
    ep0, _ = _episode(20, 6, "t (synthetic)")
    write_lerobot_v3(root, [ep0], NAMES, 30, video_hw={EGO_IMAGE: (H, W)})
    before = _tree_digest(root)
    ep1, _ = _episode(20, 7, "t (synthetic)", with_video=False)
    with pytest.raises(FeatureMismatchError, match="feature keys differ"):
        write_lerobot_v3(root, [ep1], NAMES, 30, append=True)
    swapped = NAMES[1:2] + NAMES[:1] + NAMES[2:]
    ep2, _ = _episode(20, 8, "t (synthetic)")
    with pytest.raises(FeatureMismatchError, match="names differ"):
        write_lerobot_v3(root, [ep2], swapped, 30, video_hw={EGO_IMAGE: (H, W)}, append=True)
    ep3, _ = _episode(20, 9, "t (synthetic)")
    with pytest.raises(FeatureMismatchError, match="fps"):
        write_lerobot_v3(root, [ep3], NAMES, 15, video_hw={EGO_IMAGE: (H, W)}, append=True)
    with pytest.raises(DatasetError, match="already exists"):
        write_lerobot_v3(root, [_episode(20, 1, "t")[0]], NAMES, 30, video_hw={EGO_IMAGE: (H, W)})
    assert _tree_digest(root) == before


def test_failure_mid_export_leaves_no_partial_files(tmp_path):
    root = tmp_path / "ds"
    ep0, _ = _episode(20, 10, "t (synthetic)")
    write_lerobot_v3(root, [ep0], NAMES, 30, video_hw={EGO_IMAGE: (H, W)})
    before = _tree_digest(root)
    short = EpisodeData(
        synthetic_q(20, 11), "t (synthetic)", ["ok"] * 20, {EGO_IMAGE: iter(synthetic_frames(12, 0))}
    )  # video runs out mid-export
    with pytest.raises(DatasetError, match="12 frames, the labels have 20"):
        write_lerobot_v3(root, [short], NAMES, 30, video_hw={EGO_IMAGE: (H, W)}, append=True)
    assert _tree_digest(root) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no temp folders left
    new = tmp_path / "new"
    with pytest.raises(DatasetError):
        write_lerobot_v3(
            new,
            [EpisodeData(synthetic_q(20, 11), "t", ["ok"] * 20, {EGO_IMAGE: iter(synthetic_frames(25, 0))})],
            NAMES,
            30,
            video_hw={EGO_IMAGE: (H, W)},
        )
    assert not new.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_no_ego_means_no_image_feature(tmp_path):
    ep, _ = _episode(20, 12, "t (synthetic)", with_video=False)
    res = write_lerobot_v3(tmp_path / "ds", [ep], NAMES, 30)
    info = read_info(tmp_path / "ds")
    assert not any(ft["dtype"] == "video" for ft in info["features"].values())
    assert info["video_path"] is None and not (tmp_path / "ds" / "videos").exists()
    assert set(res.features) == set(build_features(NAMES))


def test_lerobot_doctor_reports_no_errors(tmp_path):
    root = tmp_path / "ds"
    eps = [_episode(90, s, "pour water (synthetic)")[0] for s in (13, 14)]
    write_lerobot_v3(root, eps, NAMES, 30, video_hw={EGO_IMAGE: (H, W)})
    exe = Path(sys.executable).with_name("lerobot-doctor")
    if not exe.exists():
        pytest.skip("lerobot-doctor is not installed (pip install -e .[dev])")
    out = subprocess.run(
        [str(exe), "check", str(root), "--json"], capture_output=True, text=True, timeout=120
    )
    report = json.loads(out.stdout)
    assert report["codebase_version"] == "v3.0" and report["total_frames"] == 180
    fails = [
        (c["name"], m["message"]) for c in report["checks"] for m in c["messages"] if m["severity"] == "FAIL"
    ]
    assert not fails, fails
    assert report["overall_severity"] in ("PASS", "WARN")


# --- labels + session -> dataset, and the CLI ----------------------------------------------------
@pytest.fixture()
def synthetic_session(tmp_path):
    """A synthetic session: ego.mp4 (30 fps, 45 frames), labels.npz on the PrimeU joint order."""
    import yaml

    from h2h.artifacts import Labels
    from h2h.dataset.features import embodiment_joint_names

    names = embodiment_joint_names()
    T = 45
    frames = synthetic_frames(T, 20)
    encode_mp4(tmp_path / "ego.mp4", iter(frames), 30, 18, gop=10, b_frames=0, size=(W, H))
    (tmp_path / "calib.toml").write_text("")
    (tmp_path / "session.yaml").write_text(
        yaml.safe_dump(
            {
                "h2h_session": 1,
                "instruction": "pour water into the cup (synthetic)",
                "calibration": "calib.toml",
                "ego": {"path": "ego.mp4", "offset_s": 0.5},
                "exo": [{"camera": "cam01", "path": "ego.mp4"}],
            }
        )
    )
    status = np.array(["ok"] * T, dtype="<U8")
    status[10] = "failed"
    labels = Labels(
        joint_names=names,
        timestamps_s=0.5 + np.arange(T) / 30,
        q=synthetic_q(T, 21)[:, : len(names)],
        status=status,
        fps=30.0,
        ego_frame_index=np.arange(T),
    )
    labels.save(tmp_path / "labels.npz")
    return tmp_path, labels, frames


def test_export_labels_with_ego(synthetic_session):
    from h2h.dataset.export import export_labels

    d, labels, frames = synthetic_session
    res = export_labels(Labels.load(d / "labels.npz"), Session.load(d / "session.yaml"), d / "out",
                        image_size=(24, 32))
    info = read_info(d / "out")
    assert info["features"][EGO_IMAGE]["shape"] == [24, 32, 3]
    assert info["features"]["action"]["names"] == list(labels.joint_names)
    assert res.frames_added == 45
    data = _read_data(d / "out")
    np.testing.assert_array_equal(data["observation.state"].astype(np.float32), labels.q.astype(np.float32))
    assert QUALITY_STATUS_NAMES[data["quality.status"][10]] == "failed"
    _, rgb = read_all_frames(d / "out/videos/observation.images.ego/chunk-000/file-000.mp4")
    import cv2

    ref = np.stack([cv2.resize(f, (32, 24), interpolation=cv2.INTER_AREA) for f in frames])
    assert np.abs(rgb.astype(int) - ref.astype(int)).mean() < 4.0


def test_export_bad_inputs(synthetic_session):
    from h2h.artifacts import Labels
    from h2h.dataset.export import export_labels

    d, labels, _ = synthetic_session
    export_labels(Labels.load(d / "labels.npz"), Session.load(d / "session.yaml"), d / "out")
    before = _tree_digest(d / "out")
    # labels timestamps that do not match the ego video (shifted by 0.2 s)
    shifted = Labels(
        joint_names=labels.joint_names,
        timestamps_s=labels.timestamps_s + 0.2,
        q=labels.q,
        status=labels.status,
        fps=30.0,
        ego_frame_index=labels.ego_frame_index,
    )
    with pytest.raises(DatasetError, match="labels timestamps do not match the ego video"):
        export_labels(shifted, Session.load(d / "session.yaml"), d / "out", append=True)
    # labels referring to frames the video does not have
    beyond = Labels(
        joint_names=labels.joint_names,
        timestamps_s=labels.timestamps_s,
        q=labels.q,
        status=labels.status,
        fps=30.0,
        ego_frame_index=labels.ego_frame_index + 5,
    )
    with pytest.raises(DatasetError, match="only 45 frames"):
        export_labels(beyond, Session.load(d / "session.yaml"), d / "out", append=True)
    # mismatched joint order
    names = list(labels.joint_names)
    names[0], names[1] = names[1], names[0]
    swapped = Labels(
        joint_names=names,
        timestamps_s=labels.timestamps_s,
        q=labels.q,
        status=labels.status,
        fps=30.0,
        ego_frame_index=labels.ego_frame_index,
    )
    with pytest.raises(LabelsFormatError, match="joint order"):
        export_labels(swapped, Session.load(d / "session.yaml"), d / "out", append=True)
    # existing dataset with different features (this one has no ego image)
    with pytest.raises(FeatureMismatchError):
        export_labels(labels, Session.load(d / "session.yaml"), d / "out", append=True, include_ego=False)
    assert _tree_digest(d / "out") == before


def test_cli_export_json_and_errors(synthetic_session, capsys):
    from h2h.cli.main import main

    d, _, _ = synthetic_session
    argv = [
        "export",
        str(d / "labels.npz"),
        "--session",
        str(d / "session.yaml"),
        "--lerobot",
        str(d / "cli"),
        "--json",
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == [0] and out["frames"] == 45 and EGO_IMAGE in out["features"]
    assert "data/chunk-000/file-000.parquet" in out["paths"]
    assert main(argv + ["--append"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == [1] and out["total_frames"] == 90
    assert main(argv) == 1  # exists without --append
    assert "already exists" in capsys.readouterr().err
    shutil.rmtree(d / "cli")


def test_export_matches_ego_frames_by_time_when_labels_have_no_index(synthetic_session):
    from h2h.artifacts import Labels
    from h2h.dataset.export import export_labels, match_stream_frames

    d, labels, frames = synthetic_session
    no_index = Labels(
        joint_names=labels.joint_names,
        timestamps_s=labels.timestamps_s[5:30],
        q=labels.q[5:30],
        status=labels.status[5:30],
        fps=30.0,
    )  # ego_frame_index = -1 everywhere
    export_labels(no_index, Session.load(d / "session.yaml"), d / "byt")
    _, rgb = read_all_frames(d / "byt/videos/observation.images.ego/chunk-000/file-000.mp4")
    assert len(rgb) == 25
    assert np.abs(rgb.astype(int) - frames[5:30].astype(int)).mean() < 4.0  # re-encoded
    with_index = Labels(
        joint_names=labels.joint_names,
        timestamps_s=labels.timestamps_s[5:30],
        q=labels.q[5:30],
        status=labels.status[5:30],
        fps=30.0,
        ego_frame_index=np.arange(5, 30),
    )
    export_labels(with_index, Session.load(d / "session.yaml"), d / "byi")
    _, rgb_i = read_all_frames(d / "byi/videos/observation.images.ego/chunk-000/file-000.mp4")
    # Same ego frames as the explicit indices 5..29. The two files are separate encodes; in rare full-suite
    # runs they differed by <= 4 grey levels on < 1% of pixels, so compare within codec noise. Neighbouring
    # synthetic frames differ by >= 1.0 grey level on average, so a wrong frame would still fail here.
    per_frame = np.abs(rgb.astype(int) - rgb_i.astype(int)).mean(axis=(1, 2, 3))  # (25,)
    assert per_frame.max() < 0.25
    # nearest frame within half a period; beyond that a clear error
    pts = np.arange(10) / 30
    np.testing.assert_array_equal(match_stream_frames(pts + 0.01, pts, 0.0), np.arange(10))
    with pytest.raises(DatasetError, match="do not match"):
        match_stream_frames(np.array([0.5]), pts, 0.0)
