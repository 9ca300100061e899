"""Chunk loader: training samples (image, instruction, q_t, A_{1:H}) from any LeRobot v3.0 dataset.

For frame t of an episode with T frames (state q from ``observation.state``)::

    actions[h-1]      = q_{min(t+h, T-1)} - q_t       h = 1..H   (future-relative, see h2h.dataset.tuples)
    action_is_pad[h-1] = t + h > T - 1  or  frame t+h has label status "failed"

Failed frames (``quality.status`` = failed: the retargeter held a previous posture, nothing was
measured) never act as targets: their steps are padded. :attr:`ChunkReader.failed` marks them as
states too, so a training split can leave them out (``h2h.policy.evaluate.episode_split`` does).

Two front ends share :class:`ChunkReader` (numpy, no torch):

* ``ChunkDataset(root, horizon=DEFAULT_HORIZON, image_size=(H, W) | None)``: a ``torch.utils.data.Dataset``
  (torch is imported only when this name is first used) returning torch tensors;
* :func:`iter_chunk_batches`: a numpy batch iterator for non-torch users.

A sample is a dict: ``image`` (3, H, W) float32 in [0, 1] (absent when the dataset has no video
for ``image_key`` or ``image_key=None``) or, when ``image_key`` lists several cameras,
``images`` (V, 3, H, W) in that order, ``instruction`` str, ``state`` (J,), ``actions`` (H, J),
``action_is_pad`` (H,) bool, ``episode_index`` int, ``frame_index`` int, and with
``n_obs_steps`` > 1 ``past_states`` (n_obs_steps - 1, J) = q_{t-K..t-1}, oldest first (the
episode's first state repeated before its start, as LeRobot pads observation history).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from h2h.artifacts import DEFAULT_HORIZON, chunk_indices
from h2h.capture.video import VideoFrameReader
from h2h.dataset.features import EGO_IMAGE, QUALITY_STATUS, QUALITY_STATUS_NAMES, STATE
from h2h.dataset.lerobot_v3 import read_episodes, read_info
from h2h.errors import DatasetError, UnknownNameError


def video_features(info: dict) -> list[str]:
    """The dataset's video features (cameras), the ego view first."""
    vids = sorted(k for k, f in info.get("features", {}).items() if f.get("dtype") == "video")
    return sorted(vids, key=lambda k: k != EGO_IMAGE)


class ChunkReader:
    """Random access to chunk samples of a LeRobot v3.0 dataset on disk (numpy).

    Args:
        root: dataset folder (``meta/info.json`` ...).
        horizon: chunk length H.
        image_size: (height, width) [px] to resize images to; None = stored size.
        image_key: video feature used as the image; None = no image; a sequence of several
            video features gives ``images`` (V, 3, H, W), each of them must exist.
        state_key: feature holding q_t.
        n_obs_steps: observed states per sample (q_t and the n_obs_steps - 1 before it).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        horizon: int = DEFAULT_HORIZON,
        image_size: tuple[int, int] | None = None,
        image_key: str | Sequence[str] | None = EGO_IMAGE,
        state_key: str = STATE,
        n_obs_steps: int = 1,
    ):
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.root = Path(root)
        self.info = read_info(self.root)
        self.fps = int(self.info["fps"])
        self.horizon = int(horizon)
        if self.horizon < 1:
            raise DatasetError(f"horizon must be >= 1, got {horizon}")
        self.n_obs_steps = int(n_obs_steps)
        if self.n_obs_steps < 1:
            raise DatasetError(f"n_obs_steps must be >= 1, got {n_obs_steps}")
        feats = self.info["features"]
        if state_key not in feats:
            raise UnknownNameError("feature", state_key, list(feats))
        self.image_size = tuple(image_size) if image_size is not None else None
        self.videos = video_features(self.info)
        keys = [image_key] if isinstance(image_key, str) or image_key is None else list(image_key)
        if len(keys) > 1:
            missing = [k for k in keys if k not in self.videos]
            if missing:
                raise DatasetError(
                    f"{self.root}: camera {missing[0]!r} is not a video feature of this dataset; "
                    f"it has {self.videos or 'none'}"
                )
        self.image_keys = [k for k in keys if k in self.videos]
        self.image_key = self.image_keys[0] if self.image_keys else None
        self.episodes = read_episodes(self.root)
        files = sorted((self.root / "data").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(f"{self.root}: no data/chunk-*/file-*.parquet files")
        table = pa.concat_tables(
            [
                pq.read_table(
                    f, columns=[state_key, "episode_index", "frame_index", "index", "task_index", "timestamp"]
                )
                for f in files
            ]
        )
        order = np.argsort(table.column("index").to_numpy())
        # (N,) True where the label status is "failed"; all False for datasets without the column
        self.failed = np.zeros(len(order), bool)
        if QUALITY_STATUS in feats:
            status = pa.concat_tables([pq.read_table(f, columns=[QUALITY_STATUS]) for f in files])
            codes = np.stack(status.column(QUALITY_STATUS).to_numpy(zero_copy_only=False)).reshape(-1)[order]
            self.failed = codes == QUALITY_STATUS_NAMES.index("failed")
        self.state = np.stack(table.column(state_key).to_numpy(zero_copy_only=False))[order]  # (N, J)
        self.state = self.state.astype(np.float32)
        self.episode_index = table.column("episode_index").to_numpy()[order]
        self.frame_index = table.column("frame_index").to_numpy()[order]
        self.task_index = table.column("task_index").to_numpy()[order]
        self.timestamp = table.column("timestamp").to_numpy()[order]
        t = pq.read_table(self.root / "meta" / "tasks.parquet").to_pydict()
        self.tasks = dict(zip(t["task_index"], t["task"], strict=True))
        self._ep = {e["episode_index"]: e for e in self.episodes}
        self._readers: dict[Path, object] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.state)

    def __getstate__(self) -> dict:
        # Open video decoders do not cross process boundaries (spawned DataLoader workers):
        # each process opens its own on first use.
        state = self.__dict__.copy()
        state["_readers"] = {}
        state.pop("_stale", None)
        return state

    def _episode_bounds(self, i: int) -> tuple[int, int]:
        ep = self._ep[int(self.episode_index[i])]
        return int(ep["dataset_from_index"]), int(ep["dataset_to_index"])

    def image(self, i: int, key: str | None = None) -> np.ndarray:
        """(3, H, W) float32 image of row i in [0, 1] from camera ``key`` (default: the first)."""
        import cv2

        if os.getpid() != self._pid:  # forked DataLoader worker: open its own decoders and never
            self._stale = self._readers  # touch (close) the parent's, which would block
            self._readers, self._pid = {}, os.getpid()
        k = key or self.image_key
        ep = self._ep[int(self.episode_index[i])]
        path = self.root / self.info["video_path"].format(
            video_key=k, chunk_index=ep[f"videos/{k}/chunk_index"], file_index=ep[f"videos/{k}/file_index"]
        )
        reader = self._readers.get(path)
        if reader is None:
            reader = self._readers[path] = VideoFrameReader(path, tolerance_s=0.4 / self.fps)
        t_s = float(ep[f"videos/{k}/from_timestamp"]) + float(self.frame_index[i]) / self.fps
        rgb = reader.frame_at(t_s)
        if self.image_size is not None and rgb.shape[:2] != self.image_size:
            rgb = cv2.resize(rgb, (self.image_size[1], self.image_size[0]), interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / 255.0

    def sample(self, i: int, with_image: bool = True) -> dict:
        """The training sample of dataset row ``i`` (see the module docstring)."""
        if not 0 <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} frames")
        lo, hi = self._episode_bounds(i)
        idx, is_pad = chunk_indices(hi - lo, self.horizon)
        local = i - lo
        q_t = self.state[i]
        out = {
            "instruction": self.tasks[int(self.task_index[i])],
            "state": q_t,
            "actions": self.state[lo + idx[local]] - q_t[None, :],  # (H, J)
            "action_is_pad": is_pad[local] | self.failed[lo + idx[local]],
            "episode_index": int(self.episode_index[i]),
            "frame_index": int(self.frame_index[i]),
        }
        if self.n_obs_steps > 1:
            past = np.maximum(local - np.arange(self.n_obs_steps - 1, 0, -1), 0)  # (K,) oldest first
            out["past_states"] = self.state[lo + past]  # (K, J)
        if with_image and len(self.image_keys) == 1:
            out["image"] = self.image(i)
        elif with_image and self.image_keys:
            out["images"] = np.stack([self.image(i, k) for k in self.image_keys])  # (V, 3, H, W)
        return out


def iter_chunk_batches(
    root: str | os.PathLike,
    batch_size: int = 32,
    horizon: int = DEFAULT_HORIZON,
    image_size: tuple[int, int] | None = None,
    shuffle: bool = True,
    seed: int = 0,
    drop_last: bool = False,
    image_key: str | None = EGO_IMAGE,
) -> Iterator[dict]:
    """Numpy batches of chunk samples: arrays stacked on a leading batch axis, ``instruction`` a list."""
    reader = ChunkReader(root, horizon, image_size, image_key)
    order = np.random.default_rng(seed).permutation(len(reader)) if shuffle else np.arange(len(reader))
    for s in range(0, len(order), batch_size):
        rows = order[s : s + batch_size]
        if drop_last and len(rows) < batch_size:
            return
        samples = [reader.sample(int(i)) for i in rows]
        batch = {k: np.stack([x[k] for x in samples]) for k in samples[0] if k != "instruction"}
        batch["instruction"] = [x["instruction"] for x in samples]
        yield batch


def _make_chunk_dataset():
    import torch
    from torch.utils.data import Dataset

    class ChunkDataset(Dataset):
        """``torch.utils.data.Dataset`` of chunk samples (see :mod:`h2h.dataset.loader`).

        Args:
            root: LeRobot v3.0 dataset folder.
            horizon: chunk length H (default :data:`h2h.artifacts.DEFAULT_HORIZON`).
            image_size: (height, width) [px] of ``image``; None = stored size.
            image_key: video feature to use as ``image``; None = none; several give ``images``.
            n_obs_steps: observed states per sample (``past_states`` when > 1).
        """

        def __init__(
            self,
            root,
            horizon: int = DEFAULT_HORIZON,
            image_size: tuple[int, int] | None = None,
            image_key: str | Sequence[str] | None = EGO_IMAGE,
            n_obs_steps: int = 1,
        ):
            self.reader = ChunkReader(root, horizon, image_size, image_key, n_obs_steps=n_obs_steps)
            self.cameras = tuple(self.reader.image_keys)
            self.horizon = self.reader.horizon
            self.fps = self.reader.fps
            self.info = self.reader.info

        def __len__(self) -> int:
            return len(self.reader)

        def __getitem__(self, i: int) -> dict:
            s = self.reader.sample(int(i))
            out = {
                k: torch.from_numpy(np.asarray(v))
                for k, v in s.items()
                if k not in ("instruction", "episode_index", "frame_index")
            }
            out["instruction"] = s["instruction"]
            out["episode_index"] = s["episode_index"]
            out["frame_index"] = s["frame_index"]
            return out

    ChunkDataset.__module__ = __name__
    ChunkDataset.__qualname__ = "ChunkDataset"
    return ChunkDataset


def __getattr__(name: str):
    if name == "ChunkDataset":
        cls = _make_chunk_dataset()
        globals()["ChunkDataset"] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
