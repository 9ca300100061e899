"""Chunk loader on a synthetic LeRobot v3.0 dataset: chunks vs. tuples, images vs. PyAV, torch DataLoader."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.artifacts import future_relative_chunks
from h2h.capture.video import read_all_frames
from h2h.dataset.features import EGO_IMAGE
from h2h.dataset.lerobot_v3 import EpisodeData, write_lerobot_v3
from h2h.dataset.loader import ChunkReader, iter_chunk_batches

J, H, W = 60, 32, 48
NAMES = [f"synthetic_joint_{i}" for i in range(J)]


def _frames(T, seed):
    yy, xx = np.mgrid[0:H, 0:W]
    return np.stack(
        [
            np.dstack([(xx * 4 + 3 * t + seed) % 220, (yy * 5) % 220, np.full((H, W), 20 + 4 * t)])
            for t in range(T)
        ]
    ).astype(np.uint8)  # (T, H, W, 3)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("loader") / "ds"
    rng = np.random.default_rng(0)
    qs = [np.cumsum(rng.normal(scale=0.02, size=(T, J)), 0) for T in (50, 12)]  # synthetic walks
    eps = [
        EpisodeData(q, f"synthetic task {i}", ["ok"] * len(q), {EGO_IMAGE: iter(_frames(len(q), 7 * i))})
        for i, q in enumerate(qs)
    ]
    write_lerobot_v3(root, eps, NAMES, 30, video_hw={EGO_IMAGE: (H, W)})
    return root, [q.astype(np.float32) for q in qs]


def test_chunks_match_tuples(dataset):
    root, qs = dataset
    r = ChunkReader(root, horizon=40)
    assert len(r) == 62
    offset = 0
    for q in qs:
        ref = future_relative_chunks(q, 40)
        for t in (0, 5, len(q) - 1):
            s = r.sample(offset + t, with_image=False)
            np.testing.assert_array_equal(s["state"], q[t])
            np.testing.assert_array_equal(s["actions"], ref.actions[t])
            np.testing.assert_array_equal(s["action_is_pad"], ref.is_pad[t])
        offset += len(q)
    s = r.sample(50 + 11, with_image=False)  # last frame of the short episode: all padding, zero actions
    assert s["action_is_pad"].all() and not s["actions"].any() and s["instruction"] == "synthetic task 1"


def test_images_match_pyav_and_random_access(dataset):
    root, _ = dataset
    _, ref = read_all_frames(root / "videos/observation.images.ego/chunk-000/file-000.mp4")
    r = ChunkReader(root, horizon=4)
    for i in (61, 3, 50, 49, 0, 30, 31):  # backwards, forwards, across the episode boundary
        img = r.sample(i)["image"]
        assert img.shape == (3, H, W) and img.dtype == np.float32
        np.testing.assert_array_equal((img * 255).round().astype(np.uint8), ref[i].transpose(2, 0, 1))
    small = ChunkReader(root, horizon=4, image_size=(16, 24)).sample(5)["image"]
    assert small.shape == (3, 16, 24)


def test_numpy_batches_and_torch_dataloader(dataset):
    root, _ = dataset
    batches = list(iter_chunk_batches(root, batch_size=16, horizon=10, shuffle=True, seed=1))
    assert sum(len(b["instruction"]) for b in batches) == 62
    assert batches[0]["actions"].shape == (16, 10, J) and batches[0]["image"].shape == (16, 3, H, W)
    seen = np.concatenate([b["episode_index"] * 1000 + b["frame_index"] for b in batches])
    assert len(np.unique(seen)) == 62

    import torch

    from h2h.dataset.loader import ChunkDataset

    ds = ChunkDataset(root, horizon=40)
    assert isinstance(ds, torch.utils.data.Dataset)
    ds[3]  # decode in the parent first: workers must still work afterwards
    # "spawn": forking a process that already runs torch / OpenMP / codec threads can deadlock.
    dl = torch.utils.data.DataLoader(ds, batch_size=20, num_workers=2, shuffle=False,
                                     multiprocessing_context="spawn")
    got = [b for b in dl]
    assert sum(len(b["instruction"]) for b in got) == 62
    assert got[0]["actions"].shape == (20, 40, J) and got[0]["action_is_pad"].dtype == torch.bool
    np.testing.assert_array_equal(got[0]["state"][3].numpy(), ds[3]["state"].numpy())


def test_no_image_key(tmp_path):
    ep = EpisodeData(np.zeros((5, J)), "synthetic", ["ok"] * 5)
    write_lerobot_v3(tmp_path / "ds", [ep], NAMES, 10)
    s = ChunkReader(tmp_path / "ds", horizon=3).sample(2)
    assert "image" not in s and s["actions"].shape == (3, J)


def test_failed_frames_are_never_targets_and_are_left_out_of_splits(tmp_path):
    from h2h.policy.evaluate import episode_split

    T = 12
    q = np.cumsum(np.ones((T, J)), axis=0) * 0.01  # (T, J) a ramp
    status = ["ok"] * T
    status[5] = "failed"
    episodes = [EpisodeData(q, "synthetic", status), EpisodeData(q, "synthetic", ["ok"] * T)]
    write_lerobot_v3(tmp_path / "ds", episodes, NAMES, 10)
    reader = ChunkReader(tmp_path / "ds", horizon=4)
    assert reader.failed.tolist() == [i == 5 for i in range(2 * T)]
    s = reader.sample(3)  # targets 4, 5, 6, 7: frame 5 failed
    assert s["action_is_pad"].tolist() == [False, True, False, False]

    class _DS:  # the attributes episode_split reads from a ChunkDataset
        def __init__(self, r):
            self.reader = r

        def __len__(self):
            return len(self.reader)

    train_idx, val_idx = episode_split(_DS(reader), 1)
    assert 5 not in train_idx and len(train_idx) == T - 1 and len(val_idx) == T
