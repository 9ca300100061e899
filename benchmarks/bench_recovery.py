"""Benchmark of motion recovery (issue 3): accuracy on SYNTHETIC data, speed and LOO error on real data.

Usage::

    python benchmarks/bench_recovery.py --json [--skip-real] [--workers 2] [--frames N]

Measures
  (a) SYNTHETIC MPJPE [mm] for body and hand keypoints at 2 px noise with 4 and with 2 views
      (every scripted motion, natural duration, 30 fps), after the full recovery (temporal
      filtering included) and for raw triangulation. Targets: <= 10 mm (4 views), <= 20 mm (2).
  (b) pose2sim-single (4 real views, 1080x1920, 100 frames): end-to-end exo-view frames/s of
      ``recover_session`` (decode + track + detect + triangulate + filter; views in ``workers``
      processes, process start-up included), per-stage ms/frame, and the ratio to the
      paper's ~20 FPS and to the 25 frames/s target; also the workers' CPU seconds, the CPU
      ms per exo-view frame of all processes (workers + triangulate/filter) and the frames/s
      that CPU time would allow on 2 idle cores (an estimate, labelled as such; under load the
      CPU time itself grows, so it is pessimistic).
  (c) pose2sim-single median leave-one-view-out reprojection error per body part (triangulate
      from 3 views, project into the 4th, compare with its detection). Target <= 12 px for
      shoulders, elbows, wrists; plain DLT on MediaPipe was measured at 12-19 px per camera.
      Also with per-camera time offsets estimated from the keypoints (fitted, so optimistic).
      The recovery refines the camera rotations from the arm keypoints (h2h.recovery.refine);
      its LOO is then 2-fold cross-fitted over the two halves of the clip (refine on one half,
      score the other), reported with the LOO of the unrefined calibration and the LOO
      without the temporal spike rejection, to show what each change does.

All numbers are measured on this machine at run time; the machine load (os.getloadavg) is
reported with them because the CPU is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _shared import pose2sim_calibration, shared_data  # benchmarks/_shared.py

ANCHORS = {
    "paper_fps": 20.0,
    "target_exo_view_fps": 25.0,
    "target_mpjpe_mm_4_views": 10.0,
    "target_mpjpe_mm_2_views": 20.0,
    "target_loo_px_arm": 12.0,
    "plain_dlt_mediapipe_px_per_camera": [12.0, 19.0],
}


def bench_synthetic(noise_px: float = 2.0, fps: float = 30.0) -> dict:
    from h2h.recovery.config import RecoveryConfig
    from h2h.recovery.evaluation import mpjpe_mm
    from h2h.recovery.pipeline import recover_from_views
    from h2h.synthetic.capture import MOTIONS, make_synthetic_capture

    per_motion: dict[str, dict] = {}
    acc: dict[str, list[float]] = {}
    for i, motion in enumerate(MOTIONS):
        cap = make_synthetic_capture(motion, fps=fps, num_cameras=4, noise_px=noise_px, seed=i)
        gt = cap.positions_gt_m
        res = {}
        for nv, subset in ((4, cap.camera_names), (2, cap.camera_names[1:3])):
            c = cap.with_cameras(subset)
            for smooth in (True, False):
                t0 = time.perf_counter()
                r = recover_from_views(c.keypoints_2d, c.calibration, RecoveryConfig(smooth=smooth),
                                       evaluate=False, source="synthetic")
                dt = time.perf_counter() - t0
                m = mpjpe_mm(r.skeleton.positions_m, gt, r.skeleton.valid)
                key = f"{nv}_views" + ("" if smooth else "_raw")
                res[key] = {"body_mm": m["body"], "hands_mm": m["hands"], "valid_fraction":
                            float(r.skeleton.valid.mean()), "ms_per_frame": 1e3 * dt / gt.shape[0]}
                for part in ("body_mm", "hands_mm"):
                    acc.setdefault(f"{key}_{part}", []).append(res[key][part])
        per_motion[motion] = {"frames": int(gt.shape[0]), **res}
    mean = {k: float(np.mean(v)) for k, v in acc.items()}
    return {"noise_px": noise_px, "fps": fps, "per_motion": per_motion, "mean": mean}


def bench_real(data: Path, workers: int, frames: int | None) -> dict:
    from h2h.artifacts import make_session
    from h2h.recovery.pipeline import recover_session

    root = data / "pose2sim-single"
    videos = {f"cam0{i}": root / "videos" / f"cam0{i}.mp4" for i in range(1, 5)}
    calib = pose2sim_calibration(root)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if frames:  # optional: a shorter clip (re-encoded), for quick runs
            videos = {n: _cut(p, tmp / f"{n}.mp4", frames) for n, p in videos.items()}
        cpath = calib.save(tmp / "calib.toml")
        session = make_session(videos, cpath, "pose2sim-single lunge and reach (real)", root=tmp)
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        result = recover_session(session, tmp / "skeleton.npz", workers=workers)
        wall = time.perf_counter() - t0
        load1 = os.getloadavg()
    # Same 2D keypoints, with per-camera time offsets estimated from them (h2h.recovery.sync).
    from h2h.recovery.config import RecoveryConfig
    from h2h.recovery.pipeline import recover_from_views

    synced = recover_from_views(result.views, calib, RecoveryConfig(estimate_offsets=True)).summary
    without_spikes = recover_from_views(result.views, calib, RecoveryConfig(spike_threshold_m=None)).summary
    body_wrists = recover_from_views(result.views, calib, RecoveryConfig(wrist_from_hand=False)).summary
    s = result.summary
    tm = s["timing"]
    n = tm["exo_view_frames"]
    stages: dict[str, float] = {}
    cpu_s = 0.0
    for per in tm["per_view_s"].values():
        cpu_s += per.get("cpu_s", 0.0)
        for k, v in per.items():
            if k not in ("frames", "cpu_s"):
                stages[k] = stages.get(k, 0.0) + v
    ms_per_frame = {k: 1e3 * v / n for k, v in stages.items()}
    ms_per_frame["triangulate_filter"] = s["timing_ms"]["triangulate_filter"] / n
    fps = tm["exo_view_frames_per_s"]
    return {
        "exo_view_frames": n,
        "views": s["views"],
        "workers": workers,
        "end_to_end_exo_view_fps": fps,
        "end_to_end_s": tm["detect_s"] + 1e-3 * s["timing_ms"]["triangulate_filter"],
        "worker_cpu_s": cpu_s,
        # CPU of all processes per exo-view frame: the detection workers (all their threads) plus
        # the main process's triangulate + filter (single-threaded numpy, wall ~= CPU).
        "cpu_ms_per_exo_view_frame_all_processes": (1e3 * cpu_s + s["timing_ms"]["triangulate_filter"]) / n,
        # Estimate, not a measurement of wall time: the CPU work divided over 2 idle cores.
        "estimated_exo_view_fps_on_2_idle_cores": (
            n / ((cpu_s + 1e-3 * s["timing_ms"]["triangulate_filter"]) / 2) if cpu_s > 0 else None),
        "wall_s_including_evaluation": wall,
        "ms_per_view_frame_by_stage_single_core": ms_per_frame,
        "detection_rate": s["detection_rate"],
        "frame_status": s["frame_status"],
        "reprojection_px": s["reprojection_px"],
        "loo_reprojection_px": s["loo_reprojection_px"],
        "loo_reprojection_px_raw_triangulation": s["loo_reprojection_px_raw_triangulation"],
        "loo_reprojection_px_per_camera": s["loo_reprojection_px_per_camera"],
        "loo_protocol": s.get("loo_protocol"),
        "loo_reprojection_px_unrefined_calibration": s.get("loo_reprojection_px_unrefined_calibration"),
        "extrinsic_refinement": s.get("extrinsic_refinement"),
        "loo_reprojection_px_without_spike_rejection": without_spikes["loo_reprojection_px"],
        # wrists: the default observes a view's wrist with the hand model where it found the hand
        "loo_wrists_px_by_source": s["loo_wrists_px_by_source"],
        "loo_reprojection_px_body_model_wrists_only": body_wrists["loo_reprojection_px"],
        "with_estimated_offsets": {
            "offsets_s": synced["estimated_offsets_s"],
            "loo_reprojection_px": synced["loo_reprojection_px"],
            "loo_reprojection_px_raw_triangulation": synced["loo_reprojection_px_raw_triangulation"],
            "note": "offsets are fitted to minimise the LOO arm error on this clip (optimistic)",
        },
        "loadavg_before_after": [load0, load1],
    }


def _cut(src: Path, dst: Path, frames: int) -> Path:
    import av

    from h2h.capture.video import VideoReader

    with VideoReader(src) as r:
        out = av.open(str(dst), "w")
        st = out.add_stream("libx264", rate=int(round(r.info.fps or 60)))
        st.width, st.height, st.pix_fmt = r.info.width, r.info.height, "yuv420p"
        st.options = {"crf": "16", "preset": "ultrafast"}
        for i, _t, rgb in r:
            if i >= frames:
                break
            for p in st.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                out.mux(p)
        for p in st.encode():
            out.mux(p)
        out.close()
    return dst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--skip-real", action="store_true", help="only the synthetic part")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--frames", type=int, default=None, help="use only the first N real frames")
    args = ap.parse_args(argv)
    out: dict = {"benchmark": "recovery", "cpus": os.cpu_count(), "anchors": ANCHORS,
                 "note": "2-core machine shared by several agents: speed numbers are pessimistic"}
    out["synthetic"] = bench_synthetic()
    m = out["synthetic"]["mean"]
    ratios = {
        "mpjpe_4_views_body_over_target": m["4_views_body_mm"] / ANCHORS["target_mpjpe_mm_4_views"],
        "mpjpe_4_views_hands_over_target": m["4_views_hands_mm"] / ANCHORS["target_mpjpe_mm_4_views"],
        "mpjpe_2_views_body_over_target": m["2_views_body_mm"] / ANCHORS["target_mpjpe_mm_2_views"],
        "mpjpe_2_views_hands_over_target": m["2_views_hands_mm"] / ANCHORS["target_mpjpe_mm_2_views"],
    }
    data = shared_data()
    if not args.skip_real and data is not None and (data / "pose2sim-single").is_dir():
        real = bench_real(data, args.workers, args.frames)
        out["real"] = real
        fps = real["end_to_end_exo_view_fps"]
        ratios["fps_over_paper_20"] = fps / ANCHORS["paper_fps"] if fps else None
        ratios["fps_over_target_25"] = fps / ANCHORS["target_exo_view_fps"] if fps else None
        for part in ("shoulders", "elbows", "wrists"):
            v = real["loo_reprojection_px"].get(part)
            ratios[f"loo_{part}_over_target_12px"] = v / ANCHORS["target_loo_px_arm"] if v else None
    elif not args.skip_real:
        out["real"] = None
        out["real_skipped_reason"] = "../shared/data/pose2sim-single not found"
    out["ratios"] = ratios
    if args.json:
        from h2h.console import print_json

        print_json(out)
    else:
        print(json.dumps(out, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
