"""Merge LeRobot v3.0 datasets into one, as LeRobot's ``aggregate_datasets`` does, without re-encoding.

Given source datasets with the same fps, robot and data features (``observation.state``,
``action``, ``quality.status``), the merged dataset has every episode of every source, in
source order:

- tasks deduplicated (first occurrence order), ``task_index`` remapped;
- ``episode_index`` and ``index`` renumbered; data rows concatenated into
  ``data/chunk-CCC/file-FFF.parquet`` files of at most ``data_files_size_in_mb``;
- videos concatenated per key into ``videos/<key>/chunk-CCC/file-FFF.mp4`` files of at most
  ``video_files_size_in_mb`` by *remuxing* the packets (pts shifted; no decode, no re-encode),
  a new file index once a file is full and a new chunk every ``chunks_size`` files; each
  episode's ``from_timestamp``/``to_timestamp`` is moved by its file's offset;
- per-episode stats copied (those of ``episode_index``, ``index`` and ``task_index`` moved to the
  new numbers) and the dataset stats aggregated from them (:func:`aggregate_stats`).

A video key not present in every source, or with different frame sizes, cannot be one feature:
it is left out of the merged dataset and :attr:`MergeResult.dropped_video_keys` says why (each
source keeps it). The merged folder is written whole, atomically (:func:`h2h.atomic.atomic_dir`).
``episode_extras`` (one JSON-ready dict per source, e.g. where its motion came from) are written
to ``meta/h2h_episodes.jsonl`` with the new episode indices.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from h2h.atomic import atomic_dir
from h2h.dataset.features import video_keys
from h2h.dataset.lerobot_v3 import (
    CHUNKS_SIZE,
    DATA_FILES_SIZE_IN_MB,
    DATA_PATH,
    EPISODES_PATH,
    INFO_PATH,
    QUANTILE_KEYS,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_FILES_SIZE_IN_MB,
    VIDEO_PATH,
    _jsonable_stats,
    _next_file,
    _read_tasks,
    _write_json,
    _write_tasks,
    aggregate_stats,
    read_episodes,
    read_info,
)
from h2h.errors import DatasetError, FeatureMismatchError

EXTRAS_PATH = "meta/h2h_episodes.jsonl"
_STATS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)


class MergeResult(NamedTuple):
    """What :func:`merge_lerobot_v3` wrote.

    Attributes:
        root: the merged dataset.
        total_episodes, total_frames, total_tasks: its totals.
        episode_ranges: per source, ``(first, last + 1)`` merged episode indices.
        dropped_video_keys: ``{video key: why}`` for keys left out.
        video_files: dataset-relative video files written.
    """

    root: Path
    total_episodes: int
    total_frames: int
    total_tasks: int
    episode_ranges: list[tuple[int, int]]
    dropped_video_keys: dict[str, str]
    video_files: list[str]


def _data_features(info: dict) -> dict:
    return {k: v for k, v in info["features"].items() if v["dtype"] != "video"}


def _check_compatible(infos: list[dict], roots: list[Path]) -> None:
    ref, ref_root = infos[0], roots[0]
    for info, root in zip(infos[1:], roots[1:], strict=True):
        if int(info["fps"]) != int(ref["fps"]):
            raise FeatureMismatchError(
                f"cannot merge {root} ({info['fps']} fps) with {ref_root} ({ref['fps']} fps)"
            )
        if info.get("robot_type") != ref.get("robot_type"):
            raise FeatureMismatchError(
                f"cannot merge {root} (robot {info.get('robot_type')!r}) with {ref_root} "
                f"({ref.get('robot_type')!r})"
            )
        a, b = _data_features(ref), _data_features(info)
        for key in set(a) | set(b):
            fa, fb = a.get(key), b.get(key)
            if fa is None or fb is None or fa["shape"] != fb["shape"] or fa.get("names") != fb.get("names"):
                raise FeatureMismatchError(f"cannot merge {root} with {ref_root}: feature {key!r} differs")


def _common_video_keys(infos: list[dict], roots: list[Path]) -> tuple[list[str], dict[str, str]]:
    keys = list(dict.fromkeys(k for info in infos for k in video_keys(info["features"])))
    kept, dropped = [], {}
    for k in keys:
        lacking = [str(r) for r, info in zip(roots, infos, strict=True) if k not in info["features"]]
        if lacking:
            dropped[k] = f"not in {len(lacking)} of {len(roots)} sources (e.g. {lacking[0]})"
            continue
        shapes = {tuple(info["features"][k]["shape"]) for info in infos}
        if len(shapes) > 1:
            dropped[k] = f"frame sizes differ between sources: {sorted(shapes)}"
            continue
        kept.append(k)
    return kept, dropped


class _VideoConcat:
    """Concatenates MP4 files of one video key by remuxing, rolling files at the size limit."""

    def __init__(self, root: Path, key: str, fps: int, limit_mb: float):
        self.root, self.key, self.fps, self.limit = root, key, fps, limit_mb * 1e6
        self.chunk, self.file = 0, 0
        self.offset_s = 0.0
        self.out = self.stream = None
        self.written: list[str] = []

    def _open(self, template) -> None:
        import av

        rel = VIDEO_PATH.format(video_key=self.key, chunk_index=self.chunk, file_index=self.file)
        (self.root / rel).parent.mkdir(parents=True, exist_ok=True)
        self.path = self.root / rel
        self.out = av.open(str(self.path), "w", format="mp4")
        self.stream = self.out.add_stream_from_template(template)
        self.written.append(rel)

    def close(self) -> None:
        if self.out is not None:
            self.out.close()
            self.out = None

    def add(self, src: Path, duration_s: float) -> tuple[int, int, float]:
        """Append ``src`` (``duration_s`` long); returns ``(chunk, file, offset_s)`` it starts at."""
        import av

        if self.out is not None and self.path.stat().st_size + src.stat().st_size > self.limit:
            self.close()
            self.chunk, self.file = _next_file(self.chunk, self.file)
            self.offset_s = 0.0
        with av.open(str(src)) as inp:
            s_in = inp.streams.video[0]
            if self.out is None:
                self._open(s_in)
            start = self.chunk, self.file, self.offset_s
            shift = int(round(self.offset_s / float(self.stream.time_base)))
            for packet in inp.demux(s_in):
                if packet.dts is None:  # the demuxer's flush packet
                    continue
                packet.pts = int(round(packet.pts * s_in.time_base / self.stream.time_base)) + shift
                packet.dts = int(round(packet.dts * s_in.time_base / self.stream.time_base)) + shift
                packet.stream = self.stream
                self.out.mux(packet)
        self.offset_s = float(Fraction(self.offset_s).limit_denominator(10**6) + Fraction(duration_s))
        return start


def _move_stats(row: dict, key: str, new_value: float | None, shift: float = 0.0) -> None:
    """Per-episode stats of a renumbered column: constant ``new_value`` or shifted by ``shift``."""
    for s in ("min", "max", "mean", *QUANTILE_KEYS):
        col = f"stats/{key}/{s}"
        if col in row:
            v = np.asarray(row[col], np.float64)
            row[col] = (np.full_like(v, new_value) if new_value is not None else v + shift).tolist()
    if new_value is not None and f"stats/{key}/std" in row:
        row[f"stats/{key}/std"] = np.zeros_like(np.asarray(row[f"stats/{key}/std"], np.float64)).tolist()


def merge_lerobot_v3(  # noqa: C901 - one atomic merge of parquet, videos and meta sharing the temporary folder
    sources: Sequence[str | os.PathLike],
    dest: str | os.PathLike,
    *,
    episode_extras: Sequence[Mapping[str, Any]] | None = None,
    data_files_size_in_mb: float = DATA_FILES_SIZE_IN_MB,
    video_files_size_in_mb: float = VIDEO_FILES_SIZE_IN_MB,
) -> MergeResult:
    """Merge ``sources`` (LeRobot v3.0 folders) into ``dest`` (replaced whole); see the module docstring.

    Raises:
        DatasetError: no sources, or a source is not a v3.0 dataset.
        FeatureMismatchError: fps, robot or data features differ between sources.
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    roots = [Path(s) for s in sources]
    if not roots:
        raise DatasetError("no datasets to merge")
    if episode_extras is not None and len(episode_extras) != len(roots):
        raise DatasetError(f"{len(episode_extras)} episode_extras for {len(roots)} sources")
    infos = [read_info(r) for r in roots]
    _check_compatible(infos, roots)
    vkeys, dropped = _common_video_keys(infos, roots)
    fps = int(infos[0]["fps"])
    features = {k: v for k, v in infos[0]["features"].items() if v["dtype"] != "video" or k in vkeys}
    tasks: list[str] = []
    ep_rows: list[dict] = []
    ranges: list[tuple[int, int]] = []
    extras_out: list[dict] = []
    dest = Path(dest)
    with atomic_dir(dest) as tmp:
        concat = {k: _VideoConcat(tmp, k, fps, video_files_size_in_mb) for k in vkeys}
        d_chunk, d_file = 0, 0
        pending: list = []
        pending_bytes = 0
        written_data: list[str] = []

        def flush() -> None:
            nonlocal d_chunk, d_file, pending, pending_bytes
            if not pending:
                return
            rel = DATA_PATH.format(chunk_index=d_chunk, file_index=d_file)
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.concat_tables(pending), tmp / rel)
            written_data.append(rel)
            d_chunk, d_file = _next_file(d_chunk, d_file)
            pending, pending_bytes = [], 0

        for si, root in enumerate(roots):
            src_tasks = _read_tasks(root)
            task_map = {}
            for i, t in enumerate(src_tasks):
                if t not in tasks:
                    tasks.append(t)
                task_map[i] = tasks.index(t)
            episodes = read_episodes(root)
            ep0, idx0 = len(ep_rows), (ep_rows[-1]["dataset_to_index"] if ep_rows else 0)
            ep_map = {r["episode_index"]: ep0 + i for i, r in enumerate(episodes)}
            # data rows, renumbered
            files = sorted({(r["data/chunk_index"], r["data/file_index"]) for r in episodes})
            table = pa.concat_tables(
                [pq.read_table(root / DATA_PATH.format(chunk_index=c, file_index=f)) for c, f in files]
            )
            table = table.sort_by("index")
            old_ep = table.column("episode_index").to_numpy()
            first_index = int(episodes[0]["dataset_from_index"])
            cols = {
                "episode_index": pa.array(np.vectorize(ep_map.__getitem__)(old_ep).astype(np.int64)),
                "index": pc.add(table.column("index"), pa.scalar(idx0 - first_index, pa.int64())),
                "task_index": pa.array(
                    np.vectorize(task_map.__getitem__)(table.column("task_index").to_numpy()).astype(np.int64)
                ),
            }
            for name, col in cols.items():
                table = table.set_column(table.schema.get_field_index(name), name, col)
            if pending and pending_bytes + table.nbytes > data_files_size_in_mb * 1e6:
                flush()
            data_loc = (d_chunk, d_file)
            pending.append(table)
            pending_bytes += table.nbytes
            # videos: each source file once, in order
            video_loc: dict[tuple[str, int, int], tuple[int, int, float]] = {}
            for k in vkeys:
                for c, f in sorted(
                    {(r[f"videos/{k}/chunk_index"], r[f"videos/{k}/file_index"]) for r in episodes}
                ):
                    in_file = [
                        r
                        for r in episodes
                        if (r[f"videos/{k}/chunk_index"], r[f"videos/{k}/file_index"]) == (c, f)
                    ]
                    duration = max(float(r[f"videos/{k}/to_timestamp"]) for r in in_file)
                    src = root / VIDEO_PATH.format(video_key=k, chunk_index=c, file_index=f)
                    video_loc[(k, c, f)] = concat[k].add(src, duration)
            # episode rows
            for r in episodes:
                row = dict(r)
                new_ep = ep_map[r["episode_index"]]
                shift = idx0 - first_index
                row["episode_index"] = new_ep
                row["dataset_from_index"] = int(r["dataset_from_index"]) + shift
                row["dataset_to_index"] = int(r["dataset_to_index"]) + shift
                row["data/chunk_index"], row["data/file_index"] = data_loc
                for k in vkeys:
                    c, f, off = video_loc[(k, r[f"videos/{k}/chunk_index"], r[f"videos/{k}/file_index"])]
                    row[f"videos/{k}/chunk_index"], row[f"videos/{k}/file_index"] = c, f
                    row[f"videos/{k}/from_timestamp"] = off + float(r[f"videos/{k}/from_timestamp"])
                    row[f"videos/{k}/to_timestamp"] = off + float(r[f"videos/{k}/to_timestamp"])
                for k in dropped:
                    for col in [
                        c for c in row if c.startswith(f"videos/{k}/") or c.startswith(f"stats/{k}/")
                    ]:
                        del row[col]
                ep_tasks = [task_map[src_tasks.index(t)] for t in r["tasks"]]
                _move_stats(row, "episode_index", float(new_ep))
                _move_stats(row, "index", None, float(shift))
                _move_stats(row, "task_index", float(ep_tasks[0]) if len(set(ep_tasks)) == 1 else None)
                row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
                ep_rows.append(row)
                if episode_extras is not None:
                    extras_out.append({"episode_index": new_ep, **dict(episode_extras[si])})
            ranges.append((ep0, len(ep_rows)))
        flush()
        for c in concat.values():
            c.close()
        rel = EPISODES_PATH.format(chunk_index=0, file_index=0)
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(ep_rows), tmp / rel)
        stats = {}
        for k in features:
            per_ep = [
                {s: np.asarray(r[f"stats/{k}/{s}"]) for s in _STATS} for r in ep_rows if f"stats/{k}/min" in r
            ]
            if per_ep:
                stats[k] = aggregate_stats(per_ep)
        _write_json(tmp / STATS_PATH, _jsonable_stats(stats))
        _write_tasks(tmp / TASKS_PATH, tasks)
        if extras_out:
            (tmp / EXTRAS_PATH).write_text("".join(json.dumps(e) + "\n" for e in extras_out))
        total_frames = int(ep_rows[-1]["dataset_to_index"]) if ep_rows else 0
        info = dict(infos[0])
        info.update(
            features=features,
            total_episodes=len(ep_rows),
            total_frames=total_frames,
            total_tasks=len(tasks),
            chunks_size=CHUNKS_SIZE,
            data_files_size_in_mb=int(round(data_files_size_in_mb)),
            video_files_size_in_mb=int(round(video_files_size_in_mb)),
            video_path=VIDEO_PATH if vkeys else None,
            splits={"train": f"0:{len(ep_rows)}"},
        )
        _write_json(tmp / INFO_PATH, info)
        video_files = [f for c in concat.values() for f in c.written]
    return MergeResult(dest, len(ep_rows), total_frames, len(tasks), ranges, dropped, video_files)
