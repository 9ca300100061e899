"""LeRobot dataset v3.0 writer and appender, on pyarrow and PyAV (h2h does not depend on lerobot).

Layout written (see https://huggingface.co/blog/lerobot-datasets-v3)::

    meta/info.json                                   codebase_version "v3.0", fps, features, totals, paths
    meta/stats.json                                  dataset-level stats per feature
    meta/tasks.parquet                               task (index) -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode: length, data/video file
                                                     indices, from/to timestamps, per-episode stats
    data/chunk-000/file-000.parquet                  one row per frame, several episodes per file
    videos/<video_key>/chunk-000/file-000.mp4        several episodes per file (one file per write)

Stats per feature are ``min, max, mean, std, count, q01, q10, q50, q90, q99``; numeric features
reduce over frames (shape (D,)), videos over sampled frames, pixels and channels (shape (3, 1, 1),
values in [0, 1]). Dataset-level stats aggregate the episodes' stats: count, min, max and mean
exactly, std by the pooled variance  sum_i n_i (s_i^2 + (m_i - m)^2) / N, quantiles as the
count-weighted mean of the episodes' quantiles (what LeRobot does).

Appending (``append=True``) copies the dataset into a temporary sibling, adds rows to the last
data file (a new file once it would exceed ``data_files_size_in_mb``), writes the new episodes'
frames to a new video file, and swaps the folder in only when everything is written
(:func:`h2h.atomic.atomic_dir`): a failure leaves the previous dataset untouched.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.artifacts.chunk import next_target_actions
from h2h.atomic import atomic_dir
from h2h.capture.video import encode_mp4, probe_stream_info
from h2h.dataset.features import (
    ACTION,
    CODEBASE_VERSION,
    QUALITY_STATUS,
    QUALITY_STATUS_NAMES,
    STATE,
    build_features,
    describe_mismatch,
    video_feature,
    video_keys,
)
from h2h.embodiment import DEFAULT_ROBOT
from h2h.errors import DatasetError, FeatureMismatchError

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)
MAX_STATS_FRAMES = 100  # sampled frames per episode for image stats
STATS_IMAGE_SIZE = 150  # image stats on frames downsampled to about this many px


@dataclass(frozen=True)
class VideoEncoding:
    """Encoder settings, recorded in ``info.json`` as ``video.*`` entries.

    Attributes:
        codec: FFmpeg encoder name (libx264).
        crf: constant rate factor (lower = better quality, larger files).
        gop: keyframe interval [frames] (small = fast random access).
        preset: x264 speed preset.
    """

    codec: str = "libx264"
    crf: int = 18
    gop: int = 10
    preset: str = "veryfast"

    def info(self) -> dict:
        return {
            "video.g": self.gop,
            "video.crf": self.crf,
            "video.preset": self.preset,
            "video.fast_decode": 0,
            "video.video_backend": "pyav",
            "video.extra_options": {},
        }


@dataclass
class EpisodeData:
    """One episode to write.

    Attributes:
        q: (T, J) joint positions [rad] in the dataset's joint order (``observation.state``).
        task: instruction text.
        status: (T,) per-frame status names (``ok|degraded|failed``) or indices into
            :data:`~h2h.dataset.features.QUALITY_STATUS_NAMES`.
        videos: ``{video_key: iterable of T (H, W, 3) uint8 RGB frames}``; must cover exactly the
            dataset's video features (consumed lazily, once).
    """

    q: np.ndarray
    task: str
    status: np.ndarray | Sequence
    videos: dict[str, Iterable[np.ndarray]] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.q)


class ExportResult(NamedTuple):
    """What a write did.

    Attributes:
        root: the dataset folder.
        episode_indices: indices of the episodes added.
        frames_added: frames written by this call.
        total_episodes: episodes in the dataset now.
        total_frames: frames in the dataset now.
        features: the feature keys.
        paths: dataset-relative paths of the files this call wrote or rewrote.
    """

    root: Path
    episode_indices: list[int]
    frames_added: int
    total_episodes: int
    total_frames: int
    features: list[str]
    paths: list[str]


# --- stats ---------------------------------------------------------------------------------
def feature_stats(
    x: np.ndarray, axis: int | tuple[int, ...] = 0, keepdims: bool = False
) -> dict[str, np.ndarray]:
    """LeRobot-style stats of ``x`` reduced over ``axis``.

    Args:
        x: (N, ...) samples.
        axis: axes reduced (0 for vectors, (0, 2, 3) for (N, C, H, W) images).
        keepdims: keep reduced axes except the first (images: (C, 1, 1)).
    """
    x = np.asarray(x, np.float64)
    out = {
        "min": np.min(x, axis=axis, keepdims=keepdims),
        "max": np.max(x, axis=axis, keepdims=keepdims),
        "mean": np.mean(x, axis=axis, keepdims=keepdims),
        "std": np.std(x, axis=axis, keepdims=keepdims),
    }
    q = np.quantile(x, QUANTILES, axis=axis, keepdims=keepdims)
    for i, key in enumerate(QUANTILE_KEYS):
        out[key] = q[i]
    if keepdims:  # drop the leading sample axis: (1, C, 1, 1) -> (C, 1, 1)
        out = {k: v[0] for k, v in out.items()}
    out = {k: np.atleast_1d(v) for k, v in out.items()}
    out["count"] = np.array([x.shape[0]], np.int64)
    return out


def aggregate_stats(stats_list: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Combine per-episode stats of one feature (see the module docstring for the formulas)."""
    n = np.array([float(s["count"][0]) for s in stats_list])  # (E,)
    N = n.sum()
    shape = (-1,) + (1,) * np.asarray(stats_list[0]["mean"]).ndim
    w = (n / N).reshape(shape)
    means = np.stack([s["mean"] for s in stats_list])
    mean = (w * means).sum(0)
    var = (w * (np.stack([s["std"] for s in stats_list]) ** 2 + (means - mean) ** 2)).sum(0)
    out = {
        "min": np.min(np.stack([s["min"] for s in stats_list]), 0),
        "max": np.max(np.stack([s["max"] for s in stats_list]), 0),
        "mean": mean,
        "std": np.sqrt(np.maximum(var, 0.0)),
    }
    for key in QUANTILE_KEYS:
        out[key] = (w * np.stack([s[key] for s in stats_list])).sum(0)
    out["count"] = np.array([int(N)], np.int64)
    return out


def _image_stats(frames: list[np.ndarray]) -> dict[str, np.ndarray]:
    import cv2

    small = []
    for rgb in frames:
        h, w = rgb.shape[:2]
        s = min(1.0, STATS_IMAGE_SIZE / max(h, w))
        if s < 1.0:
            rgb = cv2.resize(rgb, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
        small.append(rgb)
    x = np.stack(small).transpose(0, 3, 1, 2).astype(np.float64) / 255.0  # (N, 3, h, w)
    return feature_stats(x, axis=(0, 2, 3), keepdims=True)


# --- small io helpers ------------------------------------------------------------------------
def _write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=4))


def _jsonable_stats(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}


def _hf_feature(ft: dict) -> dict:
    if list(ft["shape"]) == [1]:
        return {"dtype": ft["dtype"], "_type": "Value"}
    return {
        "feature": {"dtype": ft["dtype"], "_type": "Value"},
        "length": int(ft["shape"][0]),
        "_type": "List",
    }


def _data_schema(features: dict[str, dict]):
    import pyarrow as pa

    fields = []
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        base = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}
        if ft["dtype"] not in base:
            raise DatasetError(f"feature {key!r} has unsupported dtype {ft['dtype']!r}")
        t = base[ft["dtype"]]
        fields.append(pa.field(key, t if list(ft["shape"]) == [1] else pa.list_(t, int(ft["shape"][0]))))
    hf = {"info": {"features": {k: _hf_feature(ft) for k, ft in features.items() if ft["dtype"] != "video"}}}
    return pa.schema(fields, metadata={"huggingface": json.dumps(hf)})


def _column(values: np.ndarray, ft: dict):
    import pyarrow as pa

    dtype = {"float32": np.float32, "float64": np.float64, "int64": np.int64, "bool": np.bool_}[ft["dtype"]]
    values = np.asarray(values, dtype)
    if list(ft["shape"]) == [1]:
        return pa.array(values.reshape(-1))
    D = int(ft["shape"][0])
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), D)  # (N*D,) -> (N, D)


def _write_tasks(path: Path, tasks: list[str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.3.3",
    }
    schema = pa.schema(
        [pa.field("task_index", pa.int64()), pa.field("task", pa.string())],
        metadata={"pandas": json.dumps(pandas_meta)},
    )
    table = pa.table(
        {"task_index": pa.array(np.arange(len(tasks), dtype=np.int64)), "task": pa.array(tasks, pa.string())},
        schema=schema,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _read_tasks(root: Path) -> list[str]:
    import pyarrow.parquet as pq

    t = pq.read_table(root / TASKS_PATH).to_pydict()
    order = np.argsort(t["task_index"])
    return [t["task"][i] for i in order]


def read_info(root: str | os.PathLike) -> dict:
    """``meta/info.json`` of a dataset (raises :class:`DatasetError` if it is not a v3.0 dataset)."""
    path = Path(root) / INFO_PATH
    if not path.is_file():
        raise DatasetError(f"{root} is not a LeRobot dataset: {INFO_PATH} is missing")
    info = json.loads(path.read_text())
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise DatasetError(
            f"{root} has codebase_version {info.get('codebase_version')!r}; only "
            f"{CODEBASE_VERSION!r} is supported (convert it with lerobot's v30 converter)"
        )
    return info


def read_episodes(root: str | os.PathLike) -> list[dict]:
    """All rows of ``meta/episodes/*/*.parquet``, sorted by ``episode_index``."""
    import pyarrow.parquet as pq

    files = sorted((Path(root) / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    rows: list[dict] = []
    for f in files:
        rows += pq.read_table(f).to_pylist()
    return sorted(rows, key=lambda r: r["episode_index"])


def _next_file(chunk: int, file: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file >= CHUNKS_SIZE - 1 else (chunk, file + 1)


def _copy_tree(src: Path, dst: Path) -> None:
    """Copy a dataset; videos are hard-linked when possible (this writer never rewrites a video)."""

    def copy(s: str, d: str) -> None:
        if s.endswith(".mp4"):
            try:
                os.link(s, d)
                return
            except OSError:
                pass
        shutil.copy2(s, d)

    shutil.copytree(src, dst, dirs_exist_ok=True, copy_function=copy)


def _status_indices(status: np.ndarray | Sequence, T: int) -> np.ndarray:
    status = np.asarray(status)
    if status.shape != (T,):
        raise DatasetError(f"status has shape {status.shape}, expected ({T},)")
    if status.dtype.kind in "iu":
        bad = (status < 0) | (status >= len(QUALITY_STATUS_NAMES))
        if bad.any():
            raise DatasetError(f"status index {int(status[bad][0])} out of range for {QUALITY_STATUS_NAMES}")
        return status.astype(np.int64)
    lut = {n: i for i, n in enumerate(QUALITY_STATUS_NAMES)}
    unknown = sorted(set(status.astype(str)) - set(lut))
    if unknown:
        raise DatasetError(
            f"unknown status values {unknown}; valid statuses are {list(QUALITY_STATUS_NAMES)}"
        )
    return np.array([lut[s] for s in status.astype(str)], np.int64)


# --- the writer ---------------------------------------------------------------------------------
def write_lerobot_v3(  # noqa: C901 - one atomic write of parquet, videos and meta sharing the temporary folder
    root: str | os.PathLike,
    episodes: Sequence[EpisodeData],
    joint_names: Sequence[str],
    fps: float,
    *,
    append: bool = False,
    video_hw: dict[str, tuple[int, int]] | None = None,
    robot_type: str = DEFAULT_ROBOT,
    encoding: VideoEncoding = VideoEncoding(),
) -> ExportResult:
    """Write (or append) episodes as a LeRobot v3.0 dataset at ``root``.

    Args:
        root: dataset folder. Must not exist unless ``append``.
        episodes: the episodes to add (each with the dataset's video keys).
        joint_names: J joint names of ``observation.state`` / ``action`` (the embodiment's action order).
        fps: frame rate [Hz]; must be an integer (LeRobot stores fps as int).
        append: add to an existing dataset; its features and fps must match.
        video_hw: ``{video_key: (height, width)}`` of the video features; None = no video.
        robot_type: ``info.json`` robot_type.
        encoding: video encoder settings.

    Returns:
        :class:`ExportResult`.

    Raises:
        DatasetError: bad input (nothing is written).
        FeatureMismatchError: ``append`` to a dataset whose features or fps differ.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    if not episodes:
        raise DatasetError("no episodes to write")
    if abs(fps - round(fps)) > 1e-6 or round(fps) <= 0:
        raise DatasetError(
            f"LeRobot datasets need an integer frame rate, got {fps} Hz; set output_fps "
            "in session.yaml (e.g. 30) and re-run retargeting"
        )
    fps = int(round(fps))
    features = build_features(joint_names, None, None)
    for key, (h, w) in (video_hw or {}).items():
        features[key] = video_feature(h, w)
    # LeRobot order: data features, videos, then the bookkeeping columns
    order = [
        k
        for k in features
        if features[k]["dtype"] != "video"
        and k not in ("timestamp", "frame_index", "episode_index", "index", "task_index")
    ]
    order += video_keys(features) + ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    features = {k: features[k] for k in order}
    vkeys = video_keys(features)
    J = len(joint_names)
    for i, ep in enumerate(episodes):
        q = np.asarray(ep.q)
        if q.ndim != 2 or q.shape[1] != J or len(q) == 0:
            raise DatasetError(f"episode {i}: q has shape {q.shape}, expected (T>0, {J})")
        if not np.isfinite(q).all():
            raise DatasetError(f"episode {i}: q contains NaN/inf")
        if set(ep.videos) != set(vkeys):
            raise DatasetError(
                f"episode {i}: videos {sorted(ep.videos)} do not match the video features {vkeys}"
            )
        _status_indices(ep.status, len(q))

    if root.exists() and not append:
        raise DatasetError(f"{root} already exists; pass --append to add episodes, or choose a new folder")
    old_info: dict | None = None
    old_eps: list[dict] = []
    tasks: list[str] = []
    if append and root.exists():
        old_info = read_info(root)
        old_feats = {k: v for k, v in old_info["features"].items()}
        why = describe_mismatch(old_feats, features)
        if why is not None:
            raise FeatureMismatchError(f"cannot append to {root}: {why}; export to a new dataset folder")
        if int(old_info["fps"]) != fps:
            raise FeatureMismatchError(
                f"cannot append to {root}: it has fps {old_info['fps']}, the new "
                f"episodes have {fps}; export to a new dataset folder"
            )
        old_eps = read_episodes(root)
        tasks = _read_tasks(root)
        for k in vkeys:  # keep the existing video info
            features[k]["info"] = old_info["features"][k].get("info", {})

    written: list[str] = []
    with atomic_dir(root) as tmp:
        if old_info is not None:
            _copy_tree(root, tmp)
        first_ep = (old_eps[-1]["episode_index"] + 1) if old_eps else 0
        first_index = old_eps[-1]["dataset_to_index"] if old_eps else 0

        # data file: continue the last one unless it would grow past the size limit
        if old_eps:
            d_chunk, d_file = old_eps[-1]["data/chunk_index"], old_eps[-1]["data/file_index"]
            d_path = tmp / DATA_PATH.format(chunk_index=d_chunk, file_index=d_file)
            old_table = pq.read_table(d_path)
            est_mb = (
                d_path.stat().st_size
                / 1e6
                * (1 + sum(e.num_frames for e in episodes) / max(old_table.num_rows, 1))
            )
            if est_mb >= DATA_FILES_SIZE_IN_MB:
                d_chunk, d_file = _next_file(d_chunk, d_file)
                old_table = None
        else:
            d_chunk, d_file, old_table = 0, 0, None
        # videos: one new file per key for this write
        v_files: dict[str, tuple[int, int]] = {}
        for k in vkeys:
            if old_eps:
                v_files[k] = _next_file(
                    old_eps[-1][f"videos/{k}/chunk_index"], old_eps[-1][f"videos/{k}/file_index"]
                )
            else:
                v_files[k] = (0, 0)

        schema = _data_schema(features)
        new_tables, new_eps = [], []
        index = first_index
        v_offset = {k: 0 for k in vkeys}  # frames already in the new video file
        samples: dict[str, list[list[np.ndarray]]] = {k: [] for k in vkeys}
        for e, ep in enumerate(episodes):
            T = ep.num_frames
            ep_index = first_ep + e
            if ep.task not in tasks:
                tasks.append(ep.task)
            cols = {
                STATE: np.asarray(ep.q, np.float32),
                ACTION: next_target_actions(np.asarray(ep.q, np.float32)),
                QUALITY_STATUS: _status_indices(ep.status, T),
                "timestamp": (np.arange(T) / fps).astype(np.float32),
                "frame_index": np.arange(T, dtype=np.int64),
                "episode_index": np.full(T, ep_index, np.int64),
                "index": np.arange(index, index + T, dtype=np.int64),
                "task_index": np.full(T, tasks.index(ep.task), np.int64),
            }
            new_tables.append(
                pa.table({k: _column(cols[k], features[k]) for k in schema.names}, schema=schema)
            )
            stats = {k: feature_stats(np.asarray(cols[k], np.float64).reshape(T, -1)) for k in schema.names}
            new_eps.append(
                {
                    "episode_index": ep_index,
                    "tasks": [ep.task],
                    "length": T,
                    "data/chunk_index": d_chunk,
                    "data/file_index": d_file,
                    "dataset_from_index": index,
                    "dataset_to_index": index + T,
                    "_stats": stats,
                }
            )
            index += T

        # encode each video key: all new episodes into one file, frame k at k / fps
        for k in vkeys:
            h, w = features[k]["shape"][:2]
            chunk, file = v_files[k]
            rel = VIDEO_PATH.format(video_key=k, chunk_index=chunk, file_index=file)
            path = tmp / rel
            path.parent.mkdir(parents=True, exist_ok=True)

            def frames(key=k):
                for e, ep in enumerate(episodes):
                    T = ep.num_frames
                    pick = set(np.linspace(0, T - 1, min(T, MAX_STATS_FRAMES)).round().astype(int).tolist())
                    sampled: list[np.ndarray] = []
                    n = 0
                    for rgb in ep.videos[key]:
                        if n >= T:
                            raise DatasetError(
                                f"episode {e}: video {key!r} has more frames than the {T} labels"
                            )
                        if n in pick:
                            sampled.append(np.asarray(rgb))
                        yield rgb
                        n += 1
                    if n != T:
                        raise DatasetError(f"episode {e}: video {key!r} has {n} frames, the labels have {T}")
                    samples[key].append(sampled)

            _, n_enc, _ = encode_mp4(path, frames(), fps, encoding.crf, encoding.preset, codec=encoding.codec,
                                     gop=encoding.gop, b_frames=0, size=(w, h))
            assert n_enc == sum(ep.num_frames for ep in episodes)
            written.append(rel)
            info = probe_stream_info(path)
            info.update(encoding.info())
            info["is_depth_map"] = False
            features[k]["info"] = (
                {**features[k].get("info", {}), **info} if old_info is None else features[k]["info"]
            )
            for e, row in enumerate(new_eps):
                row[f"videos/{k}/chunk_index"] = chunk
                row[f"videos/{k}/file_index"] = file
                row[f"videos/{k}/from_timestamp"] = v_offset[k] / fps
                row[f"videos/{k}/to_timestamp"] = (v_offset[k] + row["length"]) / fps
                v_offset[k] += row["length"]
                row["_stats"][k] = _image_stats(samples[k][e])

        # data parquet
        table = pa.concat_tables(([old_table] if old_table is not None else []) + new_tables)
        rel = DATA_PATH.format(chunk_index=d_chunk, file_index=d_file)
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, tmp / rel)
        written.append(rel)

        # episodes parquet (one file; rewritten whole). Column order as LeRobot writes it.
        stat_keys = [k for k in features]
        ep_rows = []
        for row in old_eps:
            ep_rows.append(row)
        for row in new_eps:
            st = row.pop("_stats")
            out = {
                k: row[k]
                for k in (
                    "episode_index",
                    "tasks",
                    "length",
                    "data/chunk_index",
                    "data/file_index",
                    "dataset_from_index",
                    "dataset_to_index",
                )
            }
            for k in vkeys:
                for s in ("chunk_index", "file_index", "from_timestamp", "to_timestamp"):
                    out[f"videos/{k}/{s}"] = row[f"videos/{k}/{s}"]
            for k in stat_keys:
                for s in ("min", "max", "mean", "std", "count", *QUANTILE_KEYS):
                    v = np.asarray(st[k][s])
                    out[f"stats/{k}/{s}"] = (
                        v.astype(np.int64).tolist() if s == "count" else v.astype(np.float64).tolist()
                    )
            out["meta/episodes/chunk_index"] = 0
            out["meta/episodes/file_index"] = 0
            ep_rows.append(out)
        for old in sorted((tmp / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
            old.unlink()
        rel = EPISODES_PATH.format(chunk_index=0, file_index=0)
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(ep_rows), tmp / rel)
        written.append(rel)

        # dataset stats from all episodes' stats
        stats = {}
        for k in stat_keys:
            per_ep = [
                {
                    s: np.asarray(r[f"stats/{k}/{s}"])
                    for s in ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)
                }
                for r in ep_rows
            ]
            stats[k] = aggregate_stats(per_ep)
        _write_json(tmp / STATS_PATH, _jsonable_stats(stats))
        _write_tasks(tmp / TASKS_PATH, tasks)
        total_eps, total_frames = len(ep_rows), int(ep_rows[-1]["dataset_to_index"])
        info = {
            "codebase_version": CODEBASE_VERSION,
            "fps": fps,
            "features": features,
            "total_episodes": total_eps,
            "total_frames": total_frames,
            "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if vkeys else None,
            "robot_type": robot_type,
            "splits": {"train": f"0:{total_eps}"},
        }
        _write_json(tmp / INFO_PATH, info)
        written += [STATS_PATH, TASKS_PATH, INFO_PATH]

    return ExportResult(
        root,
        [r["episode_index"] for r in new_eps],
        sum(e.num_frames for e in episodes),
        total_eps,
        total_frames,
        list(features),
        written,
    )
