"""Benchmark of motion recovery (issue 3): accuracy on SYNTHETIC data, speed and LOO error on real data.

Usage::

    python benchmarks/bench_recovery.py --json [--skip-real] [--workers 2] [--frames N] [--model-complexity 1]

``--model-complexity`` picks MediaPipe's pose landmark model for the pose2sim parts (b) and (c)
(0 lite, 1 full: the default, 2 heavy; 0 and 2 need ``make pose-models``); the CPU ratio then
compares with bare detectors at the same complexity, and also, beside it, with complexity 1's.
The SYNTHETIC part (a) and the handpose3d-stereo part run no pose model.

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
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _shared import pose2sim_calibration, shared_data  # benchmarks/_shared.py
from h2h.artifacts import hand_slice

ANCHORS = {
    "paper_fps": 20.0,
    "target_exo_view_fps": 25.0,
    "target_mpjpe_mm_4_views": 10.0,
    "target_mpjpe_mm_2_views": 20.0,
    "target_loo_px_arm": 10.0,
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


def bench_real(data: Path, workers: int, frames: int | None, model_complexity: int = 1) -> dict:
    from h2h.artifacts import make_session
    from h2h.perception.config import PerceptionConfig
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
        ru0 = _rusage_cpu_s()
        t0 = time.perf_counter()
        result = recover_session(session, tmp / "skeleton.npz", workers=workers,
                                 perception=PerceptionConfig(pose_model_complexity=model_complexity))
        wall = time.perf_counter() - t0
        ru1 = _rusage_cpu_s()
        load1 = os.getloadavg()
    # Same 2D keypoints, today's per-keypoint path (triangulate + filter, no articulated model).
    from h2h.recovery.config import RecoveryConfig
    from h2h.recovery.pipeline import recover_from_views

    per_keypoint = recover_from_views(result.views, calib, RecoveryConfig(model_fit=False)).summary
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
        "pose_model_complexity": model_complexity,
        "end_to_end_exo_view_fps": fps,
        # detection + first fit + second hand pass + refit (all that makes skeleton.npz; no evaluation)
        "end_to_end_exo_view_fps_detect_and_fit": tm.get("exo_view_frames_per_s_detect_and_fit"),
        "end_to_end_s": tm["detect_s"] + 1e-3 * s["timing_ms"]["triangulate_filter"],
        "worker_cpu_s": cpu_s,
        # CPU of all processes per exo-view frame: the detection workers (all their threads) plus
        # the main process's triangulate + filter (single-threaded numpy, wall ~= CPU).
        "cpu_ms_per_exo_view_frame_all_processes": (1e3 * cpu_s + s["timing_ms"]["triangulate_filter"]) / n,
        # Estimate, not a measurement of wall time: the CPU work divided over 2 idle cores.
        "estimated_exo_view_fps_on_2_idle_cores": (
            n / ((cpu_s + 1e-3 * s["timing_ms"]["triangulate_filter"]) / 2) if cpu_s > 0 else None),
        "wall_s_including_evaluation": wall,
        # every CPU second recover_session spent (getrusage around it): this process (the fits, the
        # evaluation, waiting on the workers) and its finished child processes (the detection workers:
        # their start-up, detection and the second hand pass's landmark model)
        "cpu_s_recover_session_including_evaluation": {
            "main_process": ru1[0] - ru0[0], "child_processes": ru1[1] - ru0[1]},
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
        "loo_wrists_px_by_source": s["loo_wrists_px_by_source"],
        "loo_reprojection_px_per_keypoint": s.get("loo_reprojection_px_per_keypoint"),
        "model": s.get("model"),
        "hand_redetection": s.get("hand_redetection"),
        "left_right_swapped_fraction": s.get("left_right_swapped_fraction"),
        "per_keypoint_triangulation_no_model": {
            "loo_reprojection_px": per_keypoint["loo_reprojection_px"],
            "frame_status": per_keypoint["frame_status"],
        },
        "speed_vs_bare_detectors": _speed_ratio(ms_per_frame),
        "loadavg_before_after": [load0, load1],
    }


def _rusage_cpu_s() -> tuple[float, float]:
    """(this process, its finished children): user + system CPU seconds so far."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def _speed_ratio(ms: dict[str, float]) -> dict[str, float]:
    """Per exo-view frame: everything (decode, tracking, mask, detectors, recovery with the model
    fit) over the bare detectors (MediaPipe pose + hands calls), from the same run's stage timers."""
    bare = ms.get("pose", 0.0) + ms.get("hands", 0.0)
    total = ms.get("view_total", 0.0) + ms.get("triangulate_filter", 0.0)
    return {"bare_detectors_ms": bare, "all_ms": total, "ratio": total / bare if bare else None,
            "target_ratio": 1.15,
            "note": "stage timers of single-threaded workers (per view) + the recovery in the main process"}


def bench_cpu_ratio(data: Path, frames: int, model_complexity: int = 1) -> dict:
    """CPU time per exo-view frame of the whole recovery over the bare detectors, in one process.

    On the first ``frames`` frames of each pose2sim-single view, all in this process (so
    ``time.process_time`` counts MediaPipe's own threads): decode the frames; the bare detectors
    (a fresh MediaPipe pose backend with its hand stage, no segmentation, whole frames: pose +
    hands and nothing else) and ``detect_view`` (tracking, crops, mask, detectors) on the same
    decoded frames, interleaved frame by frame (each frame to the bare detectors, then to
    ``detect_view``: both sides under the same load, which swings within seconds here); then
    ``recover_from_views`` with the default config (articulated fit included, no LOO evaluation)
    and the second hand-detection pass of ``recover_session`` (the hand landmark model on the
    first pass's crops of the missed hands, ``HandCrops``, kept by ``detect_view`` as
    ``recover_session`` has them kept, or on re-decoded frames where it kept none; the refit:
    ``redetect_and_refit``). MediaPipe is imported and one backend built and closed before
    timing, so neither side pays the one-off import.
    ``decode_streamed``: the same frames decoded again, each dropped at once (what a detection worker
    does); reported beside ``decode``, which also pays for holding all frames in memory.
    ``model_complexity``: the pose landmark model of both ``detect_view`` and the bare detectors
    (the ratio compares like with like); when it is not 1, a second bare-detector backend at
    complexity 1 runs interleaved on the same frames too (``bare_detectors_complexity_1``), so the
    ratio over the default model's detectors is reported beside it.
    The recovery and the second pass are called one by one, not through
    ``pipeline.recover_at_output_rate``, so that each gets its own CPU time; at the default output
    rate (the views') that function runs the same two calls.
    """
    import itertools

    from h2h.capture.video import VideoReader, probe
    from h2h.perception.config import PerceptionConfig
    from h2h.perception.detect import detect_view
    from h2h.perception.hand_landmarks import HandCrops
    from h2h.perception.registry import backend_options, make_backend
    from h2h.perception.worker import DECODE_THREADS
    from h2h.recovery.config import RecoveryConfig
    from h2h.recovery.pipeline import recover_from_views, redetect_and_refit
    from h2h.recovery.redetect import video_hand_finder

    root = data / "pose2sim-single"
    calib = pose2sim_calibration(root)
    pcfg = PerceptionConfig(pose_model_complexity=model_complexity)
    bare_opts = dict(backend_options(pcfg), segmentation=False)
    make_backend(pcfg.backend, **bare_opts).close()  # warm-up: imports, model files
    cpu = {"decode": 0.0, "decode_streamed": 0.0, "bare_detectors": 0.0, "detect_view": 0.0, "recovery": 0.0}
    ref_opts = dict(bare_opts, model_complexity=1) if model_complexity != 1 else None
    if ref_opts is not None:
        make_backend(pcfg.backend, **ref_opts).close()
        cpu["bare_detectors_complexity_1"] = 0.0
    detect_wall: dict[str, float] = {}  # detect_view's own stage timers (wall s, this process)
    views = {}
    config = RecoveryConfig()
    crops = {}  # the missed hands' crops the first pass keeps for the second (as in recover_session)
    load0 = os.getloadavg()
    n_frames = 0
    for name in calib.names:
        path = root / "videos" / f"{name}.mp4"
        info = probe(path)
        t = time.process_time()
        with VideoReader(path, threads=DECODE_THREADS) as reader:  # as the detection workers decode
            decoded = list(itertools.islice(iter(reader), frames))
        cpu["decode"] += time.process_time() - t
        # the same decode streamed, each frame dropped after use (as in a detection worker): keeping
        # all frames (above, so every part gets the same ones) adds fresh-memory page faults
        t = time.process_time()
        with VideoReader(path, threads=DECODE_THREADS) as reader:
            for _ in itertools.islice(iter(reader), frames):
                pass
        cpu["decode_streamed"] += time.process_time() - t
        n_frames += len(decoded)
        t = time.process_time()
        bare = make_backend(pcfg.backend, **bare_opts)
        cpu["bare_detectors"] += time.process_time() - t
        bare_s = [0.0]
        t = time.process_time()
        ref = make_backend(pcfg.backend, **ref_opts) if ref_opts is not None else None
        ref_s = [time.process_time() - t if ref is not None else 0.0]

        def interleaved(bare=bare, bare_s=bare_s, decoded=decoded, ref=ref, ref_s=ref_s):
            """Each frame to the bare detectors, then to detect_view: both sides measured at the same
            moments (the machine's load changes from second to second), on the same frames."""
            for item in decoded:
                t0 = time.process_time()
                bare.detect(item[2], None)
                bare_s[0] += time.process_time() - t0
                if ref is not None:
                    t0 = time.process_time()
                    ref.detect(item[2], None)
                    ref_s[0] += time.process_time() - t0
                yield item

        t = time.process_time()
        crops[name] = HandCrops(config.redetect_crop_budget_mb)
        timings: dict[str, float] = {}
        views[name] = detect_view(interleaved(), name, (info.width, info.height), pcfg, timings=timings,
                                  hand_crops=crops[name])
        cpu["detect_view"] += time.process_time() - t - bare_s[0] - ref_s[0]
        t = time.process_time()
        bare.close()
        cpu["bare_detectors"] += time.process_time() - t + bare_s[0]
        if ref is not None:
            t = time.process_time()
            ref.close()
            cpu["bare_detectors_complexity_1"] += time.process_time() - t + ref_s[0]
        for k in ("track", "pose", "hands", "mask"):
            detect_wall[k] = detect_wall.get(k, 0.0) + timings.get(k, 0.0)
    # recover_at_output_rate's two calls (pipeline.detect_and_recover's chain at the views' rate), one
    # by one so that each has its own CPU time (docstring); the labels are the same
    t = time.process_time()
    rec = recover_from_views(views, calib, config, evaluate=False)
    cpu["recovery"] += time.process_time() - t
    # the second hand-detection pass of recover_session (re-decode, landmark model, refit), counted too
    t = time.process_time()
    finder_stats: dict = {}
    find = video_hand_finder({n: root / "videos" / f"{n}.mp4" for n in calib.names}, stats=finder_stats,
                             crops=crops)
    rec, _, redetection = redetect_and_refit(rec, views, calib, config, find)
    redetection.update(finder_stats)
    cpu["hand_redetection"] = time.process_time() - t
    all_s = cpu["decode"] + cpu["detect_view"] + cpu["recovery"] + cpu["hand_redetection"]
    ms = {k: 1e3 * v / n_frames for k, v in cpu.items()}
    out = {
        "exo_view_frames": n_frames,
        "pose_model_complexity": model_complexity,
        "cpu_ms_per_exo_view_frame": ms,
        # where detect_view's time goes (wall ms per frame of its stage timers; "track" is the
        # demonstrator acquisition, the person finder on the first frames, and the tracker)
        "detect_view_stage_wall_ms_per_frame": {k: 1e3 * v / n_frames for k, v in detect_wall.items()},
        "ratio_all_over_bare_detectors": all_s / cpu["bare_detectors"],
        "ratio_without_recovery": (cpu["decode"] + cpu["detect_view"]) / cpu["bare_detectors"],
        # the same with the decode streamed (frames dropped after use, as the pipeline decodes)
        "ratio_all_over_bare_detectors_decode_streamed": (
            all_s - cpu["decode"] + cpu["decode_streamed"]) / cpu["bare_detectors"],
        "ratio_without_hand_redetection": (all_s - cpu["hand_redetection"]) / cpu["bare_detectors"],
        "hand_redetection": {k: redetection.get(k) for k in (
            "hands_unseen", "view_frames_searched", "detections_accepted", "hands_recovered", "refitted",
            "cpu_s_search", "cpu_s", "requests_from_crops", "frames_decoded")},
        "hand_crops_mib_per_view": {n: c.nbytes / 2**20 for n, c in crops.items()},
        "target_ratio": 1.15,
        "model_iterations": rec.summary["model"]["iterations"] if rec.summary.get("model") else None,
        "loadavg_before_after": [load0, os.getloadavg()],
        "note": "process CPU time in one process, same decoded frames for every part",
    }
    if ref_opts is not None:  # the same CPU over the default (complexity 1) model's bare detectors
        out["ratio_all_over_bare_detectors_complexity_1"] = all_s / cpu["bare_detectors_complexity_1"]
    return out


def bench_hands_only(data: Path, scale_m_per_unit: float) -> dict:
    """handpose3d-stereo (2 real close-range views, hands only): recover_session --hands-only."""
    from h2h.artifacts import make_session
    from h2h.capture.importers import import_calibration
    from h2h.capture.video import probe
    from h2h.recovery.config import RecoveryConfig
    from h2h.recovery.pipeline import recover_session

    root = data / "handpose3d-stereo"
    videos = {f"cam{i}": root / "videos" / f"cam{i}.mp4" for i in (0, 1)}
    sizes = {n: (probe(p).width, probe(p).height) for n, p in videos.items()}
    calib = import_calibration(root / "calibration", "handpose3d", translation_scale=scale_m_per_unit,
                               image_sizes=sizes)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        session = make_session(videos, calib.save(tmp / "calib.toml"), "handpose3d hand (real)", root=tmp)
        t0 = time.perf_counter()
        res = recover_session(session, tmp / "skeleton.npz", workers=2,
                              config=RecoveryConfig(subject="hands"))
        wall = time.perf_counter() - t0
    sk, s = res.skeleton, res.summary
    hands = s["model"]["hands"]
    full = (np.stack([sk.valid[:, hand_slice(h)].all(1) for h in hands], 1).all(1) if hands
            else np.zeros(1, bool))
    return {
        "frames": int(sk.num_frames),
        "translation_scale_m_per_unit": scale_m_per_unit,
        "hands": hands,
        "frames_with_21_keypoint_hands_fraction": float(full.mean()),
        "detection_rate": s["detection_rate"],
        "frame_status": s["frame_status"],
        "reprojection_px_in_sample": {h: s["reprojection_px"][f"{h}_hand"] for h in hands},
        "fingertip_reprojection_px_view_dropped": s.get("fingertip_reprojection_px_view_dropped"),
        "hands_laterality": s.get("hands_laterality"),
        "model": s["model"],
        "body_keypoints_valid": bool(sk.valid[:, :15].any()),
        "wall_s": wall,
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
    ap.add_argument("--skip-synthetic", action="store_true", help="no synthetic part")
    ap.add_argument("--skip-hands", action="store_true", help="no handpose3d-stereo part")
    ap.add_argument("--skip-end-to-end", action="store_true",
                    help="no end-to-end pose2sim run (recover_session + LOO); the CPU-ratio run still runs")
    ap.add_argument("--cpu-frames", type=int, default=100,
                    help="frames per view of the CPU-ratio run (0: skip it)")
    ap.add_argument("--model-complexity", type=int, default=1, choices=(0, 1, 2),
                    help="MediaPipe pose landmark model of the pose2sim runs (0 lite, 1 full: the default, "
                    "2 heavy; 0 and 2 need `make pose-models`); the synthetic and hands-only parts use no "
                    "pose model")
    ap.add_argument("--hand-scale", type=float, default=0.03,
                    help="handpose3d metres per calibration unit (its README: ~3 cm squares)")
    args = ap.parse_args(argv)
    out: dict = {"benchmark": "recovery", "cpus": os.cpu_count(), "anchors": ANCHORS,
                 "note": "2-core machine shared by several agents: speed numbers are pessimistic"}
    ratios: dict = {}
    if not args.skip_synthetic:
        out["synthetic"] = bench_synthetic()
        m = out["synthetic"]["mean"]
        ratios.update({
            "mpjpe_4_views_body_over_target": m["4_views_body_mm"] / ANCHORS["target_mpjpe_mm_4_views"],
            "mpjpe_4_views_hands_over_target": m["4_views_hands_mm"] / ANCHORS["target_mpjpe_mm_4_views"],
            "mpjpe_2_views_body_over_target": m["2_views_body_mm"] / ANCHORS["target_mpjpe_mm_2_views"],
            "mpjpe_2_views_hands_over_target": m["2_views_hands_mm"] / ANCHORS["target_mpjpe_mm_2_views"],
        })
    data = shared_data()
    if not args.skip_hands and data is not None and (data / "handpose3d-stereo").is_dir():
        out["hands_only"] = bench_hands_only(data, args.hand_scale)
    have_p2s = data is not None and (data / "pose2sim-single").is_dir()
    if not args.skip_real and not args.skip_end_to_end and have_p2s:
        real = bench_real(data, args.workers, args.frames, args.model_complexity)
        out["real"] = real
        fps = real["end_to_end_exo_view_fps"]
        ratios["fps_over_paper_20"] = fps / ANCHORS["paper_fps"] if fps else None
        ratios["fps_over_target_25"] = fps / ANCHORS["target_exo_view_fps"] if fps else None
        for part in ("shoulders", "elbows", "wrists", "left_hand", "right_hand"):
            v = real["loo_reprojection_px"].get(part)
            ratios[f"loo_{part}_over_target_10px"] = v / ANCHORS["target_loo_px_arm"] if v else None
        ratios["cpu_over_bare_detectors_stage_timers"] = real["speed_vs_bare_detectors"]["ratio"]
    if not args.skip_real and have_p2s and args.cpu_frames:
        out["cpu_ratio"] = bench_cpu_ratio(data, args.cpu_frames, args.model_complexity)
        ratios["cpu_over_bare_detectors"] = out["cpu_ratio"]["ratio_all_over_bare_detectors"]
        if "ratio_all_over_bare_detectors_complexity_1" in out["cpu_ratio"]:
            ratios["cpu_over_bare_detectors_complexity_1"] = (
                out["cpu_ratio"]["ratio_all_over_bare_detectors_complexity_1"])
    if not args.skip_real and not have_p2s:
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
