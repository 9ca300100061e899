"""Merging LeRobot v3.0 datasets (SYNTHETIC episodes): renumbering, task dedup, stats, remuxed videos
read back frame-exactly, file rolling at the size limits, dropped video keys, lerobot-doctor."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from h2h.capture.video import VideoFrameReader
from h2h.dataset.features import EGO_IMAGE
from h2h.dataset.lerobot_v3 import (
    EpisodeData,
    aggregate_stats,
    feature_stats,
    read_episodes,
    read_info,
    write_lerobot_v3,
)
from h2h.dataset.merge import EXTRAS_PATH, merge_lerobot_v3
from h2h.errors import FeatureMismatchError

J = 6
NAMES = [f"synthetic_joint_{i}" for i in range(J)]
H, W = 32, 48


def _frames(T: int, seed: int) -> np.ndarray:
    out = np.zeros((T, H, W, 3), np.uint8)
    for t in range(T):
        out[t, :, :, 0] = 10 + 4 * t
        out[t, :, :, 1] = 10 + 40 * seed
    return out


def _dataset(root: Path, specs, video=True) -> dict:
    eps, frames = [], {}
    for i, (T, seed, task) in enumerate(specs):
        f = _frames(T, seed)
        q = np.cumsum(np.random.default_rng(seed).normal(0, 0.01, (T, J)), axis=0)
        eps.append(EpisodeData(q, task, np.array(["ok"] * T), {EGO_IMAGE: iter(f)} if video else {}))
        frames[i] = (f, q)
    write_lerobot_v3(root, eps, NAMES, 30, video_hw={EGO_IMAGE: (H, W)} if video else None)
    return frames


def test_merge_renumbers_dedups_tasks_and_remuxes_videos(tmp_path):
    a = _dataset(tmp_path / "a", [(20, 1, "pour (synthetic)"), (15, 2, "stir (synthetic)")])
    b = _dataset(tmp_path / "b", [(25, 3, "stir (synthetic)")])
    c = _dataset(tmp_path / "c", [(10, 4, "wipe (synthetic)")])
    res = merge_lerobot_v3(
        [tmp_path / "a", tmp_path / "b", tmp_path / "c"],
        tmp_path / "m",
        episode_extras=[{"session": "a"}, {"session": "b"}, {"session": "c"}],
    )
    assert (res.total_episodes, res.total_frames, res.total_tasks) == (4, 70, 3)
    assert res.episode_ranges == [(0, 2), (2, 3), (3, 4)] and not res.dropped_video_keys
    info = read_info(tmp_path / "m")
    assert info["total_episodes"] == 4 and info["total_frames"] == 70
    eps = read_episodes(tmp_path / "m")
    assert [e["dataset_from_index"] for e in eps] == [0, 20, 35, 60]
    tasks = pq.read_table(tmp_path / "m" / "meta/tasks.parquet").to_pydict()
    assert tasks["task"] == ["pour (synthetic)", "stir (synthetic)", "wipe (synthetic)"]
    data = pq.read_table(tmp_path / "m" / "data/chunk-000/file-000.parquet").to_pydict()
    assert data["index"] == list(range(70))
    assert data["task_index"][35:60] == [1] * 25 and data["episode_index"][60:] == [3] * 10
    # every frame of every episode decodes to the source frame at its merged timestamp
    sources = [a[0], a[1], b[0], c[0]]
    for e, (frames, q) in zip(eps, sources, strict=True):
        c, f = e[f"videos/{EGO_IMAGE}/chunk_index"], e[f"videos/{EGO_IMAGE}/file_index"]
        rel = f"videos/{EGO_IMAGE}/chunk-{c:03d}/file-{f:03d}.mp4"
        reader = VideoFrameReader(tmp_path / "m" / rel, 0.5 / 30)
        for t in range(len(frames)):
            got = reader.frame_at(e[f"videos/{EGO_IMAGE}/from_timestamp"] + t / 30)
            assert np.abs(got.astype(int) - frames[t].astype(int)).mean() < 3.0
        reader.close()
        rows = slice(e["dataset_from_index"], e["dataset_to_index"])
        np.testing.assert_allclose(np.array(data["observation.state"][rows]), q, atol=1e-6)
        assert e["stats/episode_index/min"] == [e["episode_index"]]
        assert e["stats/index/min"] == [e["dataset_from_index"]]
    # dataset stats = aggregate of the merged episodes' rows, recomputed from the data
    stats = json.loads((tmp_path / "m" / "meta/stats.json").read_text())
    per_ep = [
        feature_stats(np.array(data["observation.state"][e["dataset_from_index"] : e["dataset_to_index"]]))
        for e in eps
    ]
    np.testing.assert_allclose(stats["observation.state"]["mean"], aggregate_stats(per_ep)["mean"], atol=1e-6)
    np.testing.assert_allclose(
        stats["observation.state"]["mean"], np.mean(data["observation.state"], 0), atol=1e-6
    )
    np.testing.assert_allclose(stats["index"]["max"], [69])
    extras = [json.loads(x) for x in (tmp_path / "m" / EXTRAS_PATH).read_text().splitlines()]
    assert [x["session"] for x in extras] == ["a", "a", "b", "c"]


def test_merge_rolls_video_files_and_drops_keys_not_everywhere(tmp_path):
    for i in range(3):
        _dataset(tmp_path / f"s{i}", [(12, i, "pour (synthetic)")])
    res = merge_lerobot_v3(
        [tmp_path / f"s{i}" for i in range(3)], tmp_path / "m", video_files_size_in_mb=1e-6
    )
    assert res.video_files == [f"videos/{EGO_IMAGE}/chunk-000/file-{i:03d}.mp4" for i in range(3)]
    eps = read_episodes(tmp_path / "m")
    assert [e[f"videos/{EGO_IMAGE}/file_index"] for e in eps] == [0, 1, 2]
    assert all(e[f"videos/{EGO_IMAGE}/from_timestamp"] == 0.0 for e in eps)
    _dataset(tmp_path / "nov", [(12, 5, "pour (synthetic)")], video=False)
    res = merge_lerobot_v3([tmp_path / "s0", tmp_path / "nov"], tmp_path / "m2")
    assert EGO_IMAGE in res.dropped_video_keys and res.total_episodes == 2
    assert EGO_IMAGE not in read_info(tmp_path / "m2")["features"]
    assert not any(k.startswith(f"videos/{EGO_IMAGE}") for k in read_episodes(tmp_path / "m2")[0])


def test_merge_refuses_different_fps(tmp_path):
    _dataset(tmp_path / "a", [(12, 1, "pour")])
    q = np.zeros((12, J))
    write_lerobot_v3(tmp_path / "b", [EpisodeData(q, "pour", np.array(["ok"] * 12))], NAMES, 15)
    with pytest.raises(FeatureMismatchError, match="fps"):
        merge_lerobot_v3([tmp_path / "a", tmp_path / "b"], tmp_path / "m")
    assert not (tmp_path / "m").exists()


def test_merged_dataset_passes_lerobot_doctor(tmp_path):
    for i in range(3):
        _dataset(tmp_path / f"s{i}", [(40, i, f"task {i % 2} (synthetic)")])
    merge_lerobot_v3([tmp_path / f"s{i}" for i in range(3)], tmp_path / "m", video_files_size_in_mb=1e-6)
    exe = Path(sys.executable).with_name("lerobot-doctor")
    if not exe.exists():
        pytest.skip("lerobot-doctor is not installed (pip install -e .[dev])")
    out = subprocess.run(
        [str(exe), "check", str(tmp_path / "m"), "--json"], capture_output=True, text=True, timeout=120
    )
    report = json.loads(out.stdout)
    fails = [
        (c["name"], m["message"]) for c in report["checks"] for m in c["messages"] if m["severity"] == "FAIL"
    ]
    assert not fails, fails
