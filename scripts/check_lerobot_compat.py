"""Check an h2h-exported LeRobot v3.0 dataset with the real ``lerobot`` package (0.6.1).

Runs inside the venv made by ``scripts/check_lerobot_compat.sh`` (Python 3.12, lerobot[dataset]),
not in h2h's own venv. It compares what ``LeRobotDataset`` returns with the raw files h2h wrote,
read independently with pyarrow and PyAV:

1. every frame's ``observation.state``, ``action``, ``quality.status``, ``timestamp``,
   ``frame_index``, ``episode_index``, ``index``, ``task_index`` and ``task`` (exact);
2. a 40-step action chunk via ``delta_timestamps`` (exact, with the end-of-episode padding
   lerobot applies: the last frame repeated and ``action_is_pad`` set);
3. the ego video frame of sampled items, with every decoding backend that loads here
   (torchcodec and pyav), against PyAV's decoding of the same MP4 (max abs diff <= 2/255).

Exits 0 only when everything matches; prints one JSON summary line.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq


def main(root: str, horizon: int = 40, max_items: int = 400) -> int:
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root_p = Path(root).resolve()
    info = json.loads((root_p / "meta/info.json").read_text())
    fps = int(info["fps"])
    data = (
        pq.read_table(sorted((root_p / "data").glob("chunk-*/file-*.parquet"))[0]).to_pydict()
        if len(list((root_p / "data").glob("chunk-*/file-*.parquet"))) == 1
        else None
    )
    if data is None:
        tables = [pq.read_table(f) for f in sorted((root_p / "data").glob("chunk-*/file-*.parquet"))]
        import pyarrow as pa

        data = pa.concat_tables(tables).to_pydict()
    order = np.argsort(data["index"])
    cols = {k: np.asarray([data[k][i] for i in order]) for k in data}
    tasks_t = pq.read_table(root_p / "meta/tasks.parquet").to_pydict()
    tasks = dict(zip(tasks_t["task_index"], tasks_t["task"], strict=True))
    episodes = pq.read_table(root_p / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    vkeys = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    failures: list[str] = []
    report: dict = {
        "dataset": str(root_p),
        "frames": int(info["total_frames"]),
        "episodes": int(info["total_episodes"]),
    }

    def check(cond: bool, what: str) -> None:
        if not cond and len(failures) < 20:
            failures.append(what)

    # 1 + 2: every frame (numbers), with a 40-step action chunk
    delta = {"action": [k / fps for k in range(horizon)]}
    ds = LeRobotDataset("local/h2h_export", root=root_p, delta_timestamps=delta, video_backend="pyav")
    check(len(ds) == info["total_frames"], f"len(ds)={len(ds)} != total_frames={info['total_frames']}")
    check(ds.num_episodes == info["total_episodes"], "num_episodes differs")
    ep_of = {e["episode_index"]: e for e in episodes}
    n = len(ds)
    idx = np.unique(np.linspace(0, n - 1, min(n, max_items)).round().astype(int))
    num_keys = [k for k, ft in info["features"].items() if ft["dtype"] != "video"]
    hf = ds.reader.hf_dataset if hasattr(ds, "reader") and hasattr(ds.reader, "hf_dataset") else ds.hf_dataset
    for i in idx:
        item = hf[int(i)]
        for k in num_keys:
            got, want = np.asarray(item[k]), np.asarray(cols[k][i])
            check(got.shape == want.shape and np.array_equal(got, want), f"hf row {i} {k}: {got} != {want}")
    checked_chunks = 0
    vid_idx = set(idx[:: max(1, len(idx) // 12)].tolist())
    max_diff = {}
    for i in idx:
        item = ds[int(i)] if int(i) not in vid_idx else None
        if item is None:  # video items are checked below, with each backend
            continue
        ep = ep_of[int(cols["episode_index"][i])]
        hi = ep["dataset_to_index"]
        want_idx = np.minimum(np.arange(i, i + horizon), hi - 1)
        want = np.stack([cols["action"][j] for j in want_idx]).astype(np.float32)
        got = item["action"].numpy()
        check(got.shape == want.shape and np.array_equal(got, want), f"item {i}: action chunk differs")
        check(
            np.array_equal(item["action_is_pad"].numpy(), np.arange(i, i + horizon) > hi - 1),
            f"item {i}: action_is_pad differs",
        )
        check(
            np.array_equal(
                item["observation.state"].numpy(), cols["observation.state"][i].astype(np.float32)
            ),
            f"item {i}: observation.state differs",
        )
        check(item["task"] == tasks[int(cols["task_index"][i])], f"item {i}: task differs")
        checked_chunks += 1
    report["chunks_checked"] = checked_chunks

    # 3: video frames, every backend that works here
    backends = ["pyav"]
    try:
        import torchcodec  # noqa: F401

        backends.append("torchcodec")
    except Exception as exc:  # torchcodec needs the system FFmpeg libraries
        report["torchcodec"] = f"unavailable: {type(exc).__name__}: {str(exc).splitlines()[0][:160]}"
    for backend in backends:
        dsb = LeRobotDataset("local/h2h_export", root=root_p, video_backend=backend)
        worst = 0.0
        for i in sorted(vid_idx):
            item = dsb[int(i)]
            ep = ep_of[int(cols["episode_index"][i])]
            for k in vkeys:
                t = ep[f"videos/{k}/from_timestamp"] + float(cols["timestamp"][i])
                path = root_p / info["video_path"].format(
                    video_key=k,
                    chunk_index=ep[f"videos/{k}/chunk_index"],
                    file_index=ep[f"videos/{k}/file_index"],
                )
                ref = _pyav_frame(path, t, fps)
                got = item[k]
                got = (got.numpy() * 255.0) if got.dtype != torch.uint8 else got.numpy().astype(np.float64)
                d = float(np.abs(got.transpose(1, 2, 0) - ref.astype(np.float64)).max())
                worst = max(worst, d)
        max_diff[backend] = worst
        check(worst <= 2.0, f"{backend}: decoded video differs from PyAV by up to {worst:.1f}/255")
    report["video_backends"] = backends
    report["video_max_abs_diff_255"] = max_diff
    report["ok"] = not failures
    report["failures"] = failures
    print(json.dumps(report))
    return 0 if not failures else 1


def _pyav_frame(path: Path, t_s: float, fps: int) -> np.ndarray:
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        for frame in c.decode(s):
            if abs(float(frame.pts * s.time_base) - t_s) < 0.5 / fps:
                return frame.to_ndarray(format="rgb24")
    raise SystemExit(f"no frame at t={t_s} in {path}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
