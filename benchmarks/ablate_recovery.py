"""Ablations of the motion recovery on pose2sim-single: what moves the leave-one-view-out error.

Issue 14's real-data target is a median LOO reprojection error <= 10 px for shoulders, elbows and
wrists. This script detects the 2D keypoints of the 4 views once (default perception), then runs
the 3D stage under one change at a time, and optionally re-detects with other perception settings.
The views are those ``h2h recover`` scores (after its second hand-detection pass,
``_shared.pose2sim_views``); ``--keypoints DIR`` reads them from a cache that ``--save-keypoints DIR``
wrote, so a 3D-side row costs ~20 CPU-seconds instead of a detection.
Every row uses the same cross-fitted LOO protocol as ``h2h recover`` (rotations refined on one
half of the clip, scored on the other).

    .venv/bin/python benchmarks/ablate_recovery.py --json                 # 3D-side rows (~1.5 min)
    .venv/bin/python benchmarks/ablate_recovery.py --json --keypoints /tmp/p2s_kp   # same, cached 2D
    .venv/bin/python benchmarks/ablate_recovery.py --json --detectors     # + static and Pose rows (~3 min)
    .venv/bin/python benchmarks/ablate_recovery.py --json --backend-model rtmpose-m.onnx  # + its row

Rows: ``loo_px`` {shoulders, elbows, wrists} (median px), ``wrists_by_source`` (held-out wrists
observed by the hand model vs the body model), and ``elbows_over_target_10px``.
The default row is the pipeline as shipped. Choosing the defaults among these rows on this same
clip is selection: the rows show how much each choice matters, not a held-out score of the best.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _shared import pose2sim_calibration, pose2sim_views, shared_data  # noqa: E402

TARGET_PX = 10.0  # issue 14 (issue 3 had 12 px)

#: 3D-side variants: RecoveryConfig overrides (name -> kwargs).
VARIANTS_3D: dict[str, dict] = {
    "default": {},
    "refine_arm_keypoints_only": {"refine_keypoints": tuple(
        f"{s}_{j}" for s in ("left", "right") for j in ("shoulder", "elbow", "wrist"))},
    "no_extrinsic_refinement": {"refine_extrinsics": False},
    "body_model_wrists_only": {"wrist_from_hand": False},
    "view_drop_threshold_10px": {"threshold_px": 10.0},
    "view_drop_threshold_30px": {"threshold_px": 30.0},
    "no_view_dropping": {"threshold_px": 1e9},
    "huber_10px": {"huber_px": 10.0},
    "bone_alpha_0": {"bone_alpha": 0.0},
    "bone_alpha_1": {"bone_alpha": 1.0},
    "cutoff_body_4hz": {"cutoff_body_hz": 4.0},
    "cutoff_body_8hz": {"cutoff_body_hz": 8.0},
    "no_spike_rejection": {"spike_threshold_m": None},
    "no_smoothing": {"smooth": False},
}

#: Perception variants (re-detect all views): PerceptionConfig overrides.
VARIANTS_DETECTOR: dict[str, dict] = {
    "detector_static_mode": {"static": True},
    "detector_mediapipe_pose_backend": {"backend": "mediapipe_pose"},
}


def run_variants(views: Mapping, calibration, variants: Mapping[str, dict]) -> dict[str, dict]:
    """LOO medians of each RecoveryConfig variant on the same 2D keypoints."""
    from h2h.recovery.config import RecoveryConfig
    from h2h.recovery.pipeline import recover_from_views

    out: dict[str, dict] = {}
    for name, kw in variants.items():
        s = recover_from_views(views, calibration, RecoveryConfig(**kw)).summary
        loo = s["loo_reprojection_px"]
        row = {"loo_px": {p: loo[p] for p in ("shoulders", "elbows", "wrists")},
               "wrists_by_source": s["loo_wrists_px_by_source"]}
        row["elbows_over_target_10px"] = loo["elbows"] / TARGET_PX if loo["elbows"] else None
        out[name] = row
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--detectors", action="store_true", help="also re-detect with other perception settings")
    ap.add_argument("--backend-model", default=None,
                    help="also detect with the onnx_simcc backend and this exported RTMPose-style .onnx")
    ap.add_argument("--keypoints", type=Path, default=None,
                    help="read the default perception's views from DIR/<camera>.npz instead of detecting")
    ap.add_argument("--save-keypoints", type=Path, default=None,
                    help="save the default perception's views there")
    args = ap.parse_args(argv)
    data = shared_data()
    if data is None or not (data / "pose2sim-single").is_dir():
        skipped = {"benchmark": "recovery_ablations", "skipped": "../shared/data/pose2sim-single not found"}
        print(json.dumps(skipped))
        return 0
    from h2h.perception.config import PerceptionConfig

    root = data / "pose2sim-single"
    calib = pose2sim_calibration(root)
    t0 = time.perf_counter()
    views = pose2sim_views(root, calib, args.keypoints, args.save_keypoints, PerceptionConfig())
    rows = run_variants(views, calib, VARIANTS_3D)
    if args.detectors:
        for name, kw in VARIANTS_DETECTOR.items():
            views = pose2sim_views(root, calib, perception=PerceptionConfig(**kw))
            rows[name] = run_variants(views, calib, {name: {}})[name]
    if args.backend_model:
        pc = PerceptionConfig(backend="onnx_simcc", backend_model=args.backend_model)
        views = pose2sim_views(root, calib, perception=pc)
        rows["detector_onnx_simcc"] = run_variants(views, calib, {"x": {}})["x"]
        rows["detector_onnx_simcc"]["model"] = str(args.backend_model)
    out = {"benchmark": "recovery_ablations", "clip": "pose2sim-single (real, 4 views x 100 frames)",
           "target_loo_px": TARGET_PX, "protocol": "cross-fitted LOO, as h2h recover",
           "rows": rows, "wall_s": time.perf_counter() - t0, "loadavg": os.getloadavg()}
    print(json.dumps(out, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
