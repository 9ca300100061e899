"""Benchmark the action-interface diagnostics against the paper's table, on the data we have.

Runs :func:`h2h.tokenizer.diagnostics.diagnose` (FAST-style tokenizer, H = 40, vocab 1024, plus
the uniform-binning baseline) with SYNTHETIC human-derived labels (scripted demonstrators
retargeted by ``h2h.retarget``) or a human LeRobot dataset (``--human``), and the SYNTHETIC
robot domain (``h2h.synthetic.robot_domain``) or a robot dataset (``--robot``). Prints, per
setting, the measured EE error [mm] and normalized MAE (mean / p95), tokens per chunk (FAST and
binning: the compression ratio), encode/decode throughput, and the paper's numbers
(table ``action_interface_compatibility``; real robot data) with measured / paper ratios.

The paper's numbers come from real PrimeU robot logs; ours from synthetic stand-ins, so the
ratios compare a tool run on different data, not a reproduction. Timings are wall-clock on a
shared 2-core machine (other jobs running).

Usage: ``python benchmarks/bench_tokenizer.py --json``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

PAPER = {  # table action_interface_compatibility: EE mm mean/p95, normalized MAE mean/p95
    "human_only": {"ee_error_mm": (5.34, 12.67), "normalized_mae": (0.0080, 0.0097)},
    "robot_only": {"ee_error_mm": (4.09, 6.84), "normalized_mae": (0.0099, 0.0117)},
    "robot_human": {"ee_error_mm": (4.86, 9.11), "normalized_mae": (0.0096, 0.0114)},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--human", default=None, help="human-derived LeRobot v3 dataset (default: synthetic)")
    ap.add_argument("--robot", default=None, help="robot LeRobot v3 dataset (default: synthetic)")
    ap.add_argument("--windows", type=int, default=100)
    ap.add_argument("--robot-episodes", type=int, default=12)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from h2h.embodiment import load_primeu
    from h2h.synthetic.human_labels import synthetic_human_episodes
    from h2h.synthetic.robot_domain import make_synthetic_robot_episodes
    from h2h.tokenizer.diagnostics import all_windows, diagnose, load_episodes
    from h2h.tokenizer.fast import FastTokenizer

    emb = load_primeu()
    t0 = time.perf_counter()
    human = (load_episodes(args.human, emb) if args.human else
             [q for _, q, _ in synthetic_human_episodes(8, 0, emb)])
    robot = (load_episodes(args.robot, emb) if args.robot else
             [e.q for e in make_synthetic_robot_episodes(args.robot_episodes, seed=0, emb=emb)])
    data_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = diagnose(human, robot, num_windows=args.windows, emb=emb,
                   human_label="human" if args.human else "synthetic human",
                   robot_label="robot" if args.robot else "synthetic robot")
    diag_s = time.perf_counter() - t0

    # throughput of one fitted tokenizer on the robot windows
    win = all_windows(robot, 40, 1).chunks
    tok = FastTokenizer.fit(all_windows(human, 40, 2).chunks)
    t0 = time.perf_counter()
    ids = tok.encode(win)
    enc_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    tok.decode(ids)
    dec_s = time.perf_counter() - t0

    rows = {}
    for r in res["settings"]:
        f, b, p = r["fast"], r["binning"], PAPER[r["setting"]]
        rows[r["setting"]] = {
            "train": r["train_data"], "eval": r["eval"], "fit_windows": r["fit_windows"],
            "eval_windows": r["eval_windows"],
            "ee_error_mm": [f["ee_error_mm"]["mean"], f["ee_error_mm"]["p95"]],
            "normalized_mae": [f["normalized_mae"]["mean"], f["normalized_mae"]["p95"]],
            "clipped_fraction": f["clipped_fraction"],
            "tokens_per_chunk_fast": f["tokens_per_chunk"]["mean"],
            "tokens_per_chunk_binning": b["tokens_per_chunk"]["mean"],
            "compression_vs_binning": b["tokens_per_chunk"]["mean"] / f["tokens_per_chunk"]["mean"],
            "binning_ee_error_mm": [b["ee_error_mm"]["mean"], b["ee_error_mm"]["p95"]],
            "malformed_decode_rate": f["malformed_decode_rate"],
            "paper": {"ee_error_mm": list(p["ee_error_mm"]), "normalized_mae": list(p["normalized_mae"])},
            "ratio_to_paper": {"ee_error_mm_mean": f["ee_error_mm"]["mean"] / p["ee_error_mm"][0],
                               "normalized_mae_mean": f["normalized_mae"]["mean"] / p["normalized_mae"][0]},
        }
    out = {
        "data": {"human": args.human or "synthetic (h2h.synthetic.capture -> h2h.retarget)",
                 "robot": args.robot or f"synthetic ({args.robot_episodes} episodes, "
                                        "h2h.synthetic.robot_domain)"},
        "settings": rows,
        "timing_s": {"make_data": data_s, "diagnose_3_settings": diag_s},
        "throughput": {"encode_chunks_per_s": len(win) / enc_s, "decode_chunks_per_s": len(win) / dec_s,
                       "chunks": len(win)},
        "note": "paper numbers are on real robot logs; ours on synthetic data; wall-clock on a shared "
                "2-core machine",
    }
    if args.json:
        print(json.dumps(out, indent=2, default=lambda v: float(v) if isinstance(v, np.generic) else str(v)))
    else:
        for k, r in rows.items():
            print(f"{k:12s} EE {r['ee_error_mm'][0]:.2f}/{r['ee_error_mm'][1]:.2f} mm (paper "
                  f"{r['paper']['ee_error_mm'][0]}/{r['paper']['ee_error_mm'][1]})  NMAE "
                  f"{r['normalized_mae'][0]:.4f}/{r['normalized_mae'][1]:.4f}  "
                  f"tok {r['tokens_per_chunk_fast']:.1f}")


if __name__ == "__main__":
    main()
