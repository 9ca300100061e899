"""Benchmark of per-view perception (issue 3): ms/frame per component and detection rates.

Usage::

    python benchmarks/bench_perception.py --json [--frames N] [--cameras cam01,cam02] [--no-mask]
        [--backend mediapipe_holistic] [--no-hand-refine] [--set FIELD=VALUE ...]

On pose2sim-single (4 real views, 1080x1920 / 1088x1920, 60 fps, 100 frames) it runs
``h2h.perception.detect_view`` on each view in this one process (one core) and reports, per
view and in total:

- ms/frame for each component: ``decode`` (PyAV, RGB conversion), ``track`` (person finder at
  acquisition and re-acquisition + tracker), ``pose`` (body model on the demonstrator crop),
  ``hands`` (hand model on the wrist crops), ``mask`` (selfie segmentation every N frames +
  rejection), ``total``;
- ``cpu_total``: CPU seconds (all threads of the process) per frame; on a shared machine this
  is the better estimate of the cost, as wall-clock ``total`` grows with other people's load;
- detection rates (fraction of frames) for the body and each hand, frame statuses, and how
  many keypoints the person mask rejected.

Anchors: MediaPipe Holistic alone on the full 1080x1920 frame was measured at 35-41 ms/frame
here (see ``../shared/data/README.md``); the per-core budget that lets recovery reach 25
exo-view frames/s on 2 cores is 80 ms/frame for everything (decode + perception +
triangulation + filtering), so perception targets <= 65 ms/frame. The machine load
(``os.getloadavg``) is printed with the numbers because the CPU is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from _shared import shared_data  # benchmarks/_shared.py

ANCHORS = {
    "holistic_full_frame_ms": [35.0, 41.0],
    "target_perception_ms_per_frame": 65.0,
    "recovery_budget_ms_per_frame_per_core": 80.0,
    "holistic_full_frame_hand_rate": [0.50, 0.86],
}


def bench_view(path: Path, camera: str, cfg, max_frames: int) -> dict:
    import av

    from h2h.perception import detect_view

    decode_s = [0.0]

    def frames():
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            it = container.decode(stream)
            for i in range(max_frames):
                t0 = time.perf_counter()
                frame = next(it, None)
                if frame is None:
                    return
                rgb = frame.to_ndarray(format="rgb24")
                decode_s[0] += time.perf_counter() - t0
                yield i, float(frame.time), rgb

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        size = (s.width, s.height)
    timings: dict[str, float] = {}
    cpu0 = time.process_time()
    vk = detect_view(frames(), camera, size, cfg, timings=timings)
    cpu_s = time.process_time() - cpu0  # all threads of this process: a load-independent cost
    n = max(timings["frames"], 1.0)
    ms = {k: 1e3 * timings[k] / n for k in ("track", "pose", "hands", "mask")}
    ms["decode"] = 1e3 * decode_s[0] / n
    ms["total"] = 1e3 * timings["total"] / n  # includes decode (pulled through the iterator)
    ms["cpu_total"] = 1e3 * cpu_s / n  # CPU time of all threads, decode included
    statuses, counts = np.unique(vk.status, return_counts=True)
    # identity: frames whose demonstrator box centre lies inside another person's acquisition box
    others = vk.extra["candidate_tracks_xyxy"][1:, :4]  # (N-1, 4)
    ok = np.isfinite(vk.box_xyxy).all(axis=1)
    c = 0.5 * (vk.box_xyxy[ok, :2] + vk.box_xyxy[ok, 2:])  # (T_ok, 2)
    inside = (c[:, None, 0] >= others[None, :, 0]) & (c[:, None, 0] <= others[None, :, 2]) \
        & (c[:, None, 1] >= others[None, :, 1]) & (c[:, None, 1] <= others[None, :, 3])  # (T_ok, N-1)
    on_other = int(inside.any(axis=1).sum())
    return {
        "frames": int(n),
        "image_size": list(size),
        "ms_per_frame": {k: round(v, 2) for k, v in ms.items()},
        "detection_rate": {k: round(v, 3) for k, v in vk.detection_rate().items()},
        "status_counts": {str(s): int(c) for s, c in zip(statuses, counts, strict=True)},
        "mask_rejected_keypoints": int(vk.rejected_by_mask.sum()),
        "candidate_people_at_acquisition": int(len(vk.extra["candidate_tracks_xyxy"])),
        "frames_box_on_other_person": int(on_other),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--frames", type=int, default=100, help="frames per view (default: all 100)")
    ap.add_argument("--cameras", default="cam01,cam02,cam03,cam04")
    ap.add_argument("--backend", default=None, help="keypoint backend (default: PerceptionConfig's)")
    ap.add_argument("--no-mask", action="store_true", help="disable the person-mask check")
    ap.add_argument("--no-hand-refine", action="store_true", help="disable the wrist-crop hand model")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a PerceptionConfig field (Python literal), e.g. --set mask_every_n=10")
    args = ap.parse_args(argv)

    from h2h.perception import PerceptionConfig

    data = shared_data()
    if data is None or not (data / "pose2sim-single" / "videos").is_dir():
        print(json.dumps({"error": "../shared/data/pose2sim-single not found; set H2H_SHARED"}))
        return 1
    kw = {}
    if args.backend:
        kw["backend"] = args.backend
    if args.no_mask:
        kw["mask"] = False
    if args.no_hand_refine:
        kw["hand_refine"] = False
    import ast

    for item in args.set:
        key, _, value = item.partition("=")
        kw[key] = ast.literal_eval(value)
    cfg = PerceptionConfig(**kw)
    load_before = os.getloadavg()
    views = {}
    for cam in args.cameras.split(","):
        views[cam] = bench_view(data / "pose2sim-single" / "videos" / f"{cam}.mp4", cam, cfg, args.frames)
    frames = sum(v["frames"] for v in views.values())
    mean_ms = {k: round(sum(v["ms_per_frame"][k] * v["frames"] for v in views.values()) / frames, 2)
               for k in next(iter(views.values()))["ms_per_frame"]}
    out = {
        "benchmark": "perception",
        "data": "pose2sim-single (real)",
        "config": {k: getattr(cfg, k) for k in ("backend", "pose_input_max_px", "hand_refine",
                                                "hand_model_complexity", "mask", "mask_every_n")},
        "views": views,
        "mean_ms_per_frame": mean_ms,
        "perception_ms_per_frame_excl_decode": round(mean_ms["total"] - mean_ms["decode"], 2),
        "anchors": ANCHORS,
        "ratios": {
            "total_ms_to_target": round(mean_ms["total"] / ANCHORS["target_perception_ms_per_frame"], 3),
            "pose_ms_to_holistic_full_frame_low": round(
                mean_ms["pose"] / ANCHORS["holistic_full_frame_ms"][0], 3
            ),
        },
        "load_avg_1m_before_after": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        "cpu_count": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for cam, v in views.items():
            print(cam, v["ms_per_frame"], v["detection_rate"], v["status_counts"],
                  "box on other person:", v["frames_box_on_other_person"])
        print("mean ms/frame", mean_ms, "load", out["load_avg_1m_before_after"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
