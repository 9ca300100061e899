"""Reproduce the experiments of issues 7 and 8 on SYNTHETIC human-derived demo data.

One readable script, three steps (each also runnable alone with ``--only``):

1. ``dataset``   -- a multi-episode SYNTHETIC human-derived LeRobot v3 dataset, made with the real
   pipeline for every (motion, seed): :func:`h2h.synthetic.capture.make_synthetic_capture` (scripted
   demonstrator, calibrated exo cameras, noisy 2D keypoints) -> :func:`save_synthetic_session`
   (``session.yaml`` with the known 2D keypoints as precomputed detector output) ->
   :func:`h2h.convert.pipeline.convert_session` stages ``recover`` + ``retarget`` ->
   :func:`h2h.dataset.export.export_labels` appending one episode per session to ONE dataset.
   No ego video is rendered (so the policy below runs without images: ``encoder.use_image: false``).
2. ``tokenizer`` -- issue 7's table: ``h2h tokenizer diagnose --human DS --synthetic-robot
   --windows 100 --json`` (run as the CLI, in a subprocess), plus the in-domain human-only row
   (``--human DS`` alone), printed next to the paper's numbers, plus per-group label smoothness.
3. ``policy``    -- issue 8's loss storyline: joint-only vs FK-aware PhysDex (same data, steps, seed,
   small model, CPU, 1 torch thread), trained with :func:`h2h.policy.train.train` (what ``h2h
   train`` runs), evaluated on the held-out (last) episodes with
   :func:`h2h.policy.evaluate.evaluate_policy` (what ``h2h eval-policy`` runs) at every checkpoint,
   next to a hold-the-current-state reference (no model) evaluated the same way.

Outputs: large artefacts under ``--work`` (default ``runs/experiments``, git-ignored); small JSON
and PNG results under ``--results`` (default ``docs/results``).

    .venv/bin/python scripts/run_experiments.py                 # the full run (~8-10 min on 2 busy cores)
    .venv/bin/python scripts/run_experiments.py --tiny --work /tmp/x --results /tmp/x/results   # smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

MOTIONS = ("reach", "grasp", "pour", "bimanual")

# The paper's table "Action-interface compatibility diagnostics" (real robot windows): EE error [mm]
# and normalized MAE, (mean, p95), per setting.
PAPER_TABLE = {
    "human_only": {"ee_error_mm": (5.34, 12.67), "normalized_mae": (0.0080, 0.0097)},
    "robot_only": {"ee_error_mm": (4.09, 6.84), "normalized_mae": (0.0099, 0.0117)},
    "robot_human": {"ee_error_mm": (4.86, 9.11), "normalized_mae": (0.0096, 0.0114)},
}

DS_NAME = "synthetic_human_demos_lerobot"


def _load() -> float:
    return os.getloadavg()[0]


def _write_json(path: Path, payload: dict) -> Path:
    from h2h.atomic import atomic_path
    from h2h.console import to_jsonable

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(to_jsonable(payload), indent=2) + "\n")
    return path


def code_version() -> dict:
    """Which code made the results: git HEAD (read-only query), and digests of the stage packages."""
    from h2h.convert.pipeline import _code_digest

    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=False,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except OSError:
        head = ""
    return {
        "git_head": head or None,
        "note": "the working tree may hold uncommitted changes; the digests identify the code used",
        "sha256_retarget_code": _code_digest(("retarget", "embodiment", "kinematics", "robots")),
        "sha256_recovery_code": _code_digest(("capture", "perception", "recovery")),
        "sha256_tokenizer_code": _code_digest(("tokenizer", "synthetic")),
        "sha256_policy_code": _code_digest(("policy", "dataset")),
        "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


# ----------------------------------------------------------------------------- 1. dataset
def build_human_dataset(work: Path, seeds: list[int], seconds: float, num_cameras: int = 3) -> dict:
    """SYNTHETIC human-derived LeRobot v3 dataset, one episode per (seed, motion), motions cycled.

    Episode order is seed-major (reach, grasp, pour, bimanual, reach, ...), so holding out the last
    4 episodes holds out one clip of every motion.

    Returns:
        JSON-ready summary: dataset path, per-episode timings [s], label status counts, residuals.
    """
    from h2h.artifacts import Labels, Session
    from h2h.convert.pipeline import ConvertConfig, convert_session
    from h2h.dataset.export import export_labels
    from h2h.synthetic.capture import NATURAL_SECONDS, make_synthetic_capture, save_synthetic_session

    root = work / DS_NAME
    sessions = work / "synthetic_sessions"
    for p in (root, sessions):
        if p.exists():
            shutil.rmtree(p)
    cfg = ConvertConfig(workers=1, cache=False)
    episodes, t_all = [], time.perf_counter()
    load0 = _load()
    for seed in seeds:
        for motion in MOTIONS:
            name = f"{motion}_seed{seed}_synthetic"
            t = {}
            t0 = time.perf_counter()
            cap = make_synthetic_capture(
                motion,
                seconds=seconds or None,  # 0 / None: the script's natural duration
                fps=30.0,
                num_cameras=num_cameras,
                noise_px=1.0,
                seed=seed,
                image_size=(640, 360),
            )
            session = save_synthetic_session(cap, sessions / name)  # known 2D keypoints as detector output
            t["capture_s"] = time.perf_counter() - t0
            res = convert_session(session, sessions / name / "converted", cfg, stages=("recover", "retarget"))
            for run in res.stages:
                t[f"{run.stage}_s"] = run.seconds
            t0 = time.perf_counter()
            exp = export_labels(Labels.load(res.paths["labels"]), Session.load(session), root,
                                append=root.exists())
            t["export_s"] = time.perf_counter() - t0
            episodes.append(
                {
                    "name": name,
                    "motion": motion,
                    "seed": seed,
                    "episode_index": exp.episode_indices[0],
                    "frames": int(exp.frames_added),
                    "instruction": cap.instruction,
                    "skeleton_status": res.summary.get("skeleton_status"),
                    "label_status": res.summary.get("label_status"),
                    "residual_medians": res.summary.get("residual_medians"),
                    "timings_s": t,
                }
            )
            print(f"[dataset] {name}: {exp.frames_added} frames, {sum(t.values()):.1f} s", file=sys.stderr)
    total = time.perf_counter() - t_all
    frames = sum(e["frames"] for e in episodes)
    status: dict[str, int] = {}
    for e in episodes:
        for k, v in (e["label_status"] or {}).items():
            status[k] = status.get(k, 0) + int(v)
    stage_totals = {}
    for k in ("capture_s", "recover_s", "retarget_s", "export_s"):
        stage_totals[k] = float(sum(e["timings_s"].get(k, 0.0) for e in episodes))
    return {
        "synthetic": True,
        "note": "SYNTHETIC scripted demonstrators (h2h.synthetic.capture), known noisy 2D keypoints "
        "(1 px noise + dropouts) as detector output, then the real recover -> retarget -> export chain",
        "dataset": str(root),
        "episodes": len(episodes),
        "frames": frames,
        "seconds_per_episode": seconds or "natural (h2h.synthetic.capture.NATURAL_SECONDS)",
        "natural_seconds": dict(NATURAL_SECONDS),
        "fps": 30.0,
        "exo_cameras": num_cameras,
        "motions": list(MOTIONS),
        "seeds": list(seeds),
        "label_status_total": status,
        "wall_s_total": total,
        "wall_s_per_episode": total / max(len(episodes), 1),
        "frames_per_s": frames / total if total > 0 else None,
        "stage_wall_s_total": stage_totals,
        "load_avg_1min_start": load0,
        "load_avg_1min_end": _load(),
        "per_episode": episodes,
    }


# ----------------------------------------------------------------------------- 2. tokenizer
def _h2h(*args: str) -> dict:
    """Run ``h2h ARGS --json`` as a subprocess (the real CLI) and parse its stdout."""
    cmd = [sys.executable, "-m", "h2h.cli.main", *args, "--json"]
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({out.returncode}): {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout)


def tokenizer_table(dataset: Path, windows: int, robot_episodes: int, vocab: int) -> dict:
    """Issue 7: the three settings against a SYNTHETIC robot domain, plus in-domain human-only."""
    common = ["--windows", str(windows), "--vocab", str(vocab)]
    t0 = time.perf_counter()
    load0 = _load()
    cross = _h2h(
        "tokenizer",
        "diagnose",
        "--human",
        str(dataset),
        "--synthetic-robot",
        "--robot-episodes",
        str(robot_episodes),
        *common,
    )
    t_cross = time.perf_counter() - t0
    t0 = time.perf_counter()
    human = _h2h("tokenizer", "diagnose", "--human", str(dataset), *common)
    t_human = time.perf_counter() - t0
    return {
        "synthetic": True,
        "human_data": "SYNTHETIC human-derived demos (this script, step 1)",
        "robot_data": f"SYNTHETIC robot domain ({robot_episodes} scripted IK episodes, "
        "h2h.synthetic.robot_domain)",
        "commands": [
            f"h2h tokenizer diagnose --human {dataset} --synthetic-robot --robot-episodes {robot_episodes} "
            f"--windows {windows} --vocab {vocab} --json",
            f"h2h tokenizer diagnose --human {dataset} --windows {windows} --vocab {vocab} --json",
        ],
        "paper_table": PAPER_TABLE,
        "cross_domain": cross,
        "human_in_domain": human,
        "wall_s": {"cross_domain": t_cross, "human_in_domain": t_human},
        "load_avg_1min_start": load0,
        "load_avg_1min_end": _load(),
    }


def roughness_by_group(dataset: Path, robot_episodes: int) -> dict:
    """Per joint group: mean |second difference| [deg/frame^2] and mean q01..q99 spread [deg].

    Human-derived labels vs the SYNTHETIC robot domain (the same episodes the CLI generates with
    ``--synthetic-robot``, seed 0). High-frequency content is what costs FAST tokens.
    """
    from h2h.embodiment import load_primeu
    from h2h.synthetic.robot_domain import make_synthetic_robot_episodes
    from h2h.tokenizer.diagnostics import load_episodes

    emb = load_primeu()
    domains = {
        "human": load_episodes(dataset, emb),
        "synthetic_robot": [e.q for e in make_synthetic_robot_episodes(robot_episodes, seed=0, emb=emb)],
    }
    out: dict = {}
    for dom, eps in domains.items():
        for g in emb.groups:
            idx = emb.group_indices(g)
            d2 = np.concatenate([np.abs(np.diff(q[:, idx], 2, axis=0)) for q in eps if len(q) > 2])  # (N, G)
            q = np.concatenate([q[:, idx] for q in eps])  # (M, G)
            spread = np.percentile(q, 99, axis=0) - np.percentile(q, 1, axis=0)
            out.setdefault(g, {})[dom] = {
                "mean_abs_d2q_deg_per_frame2": float(np.degrees(d2.mean())),
                "mean_q01_q99_spread_deg": float(np.degrees(spread.mean())),
            }
    return out


def roughness_markdown(r: dict) -> str:
    lines = [
        "| joint group | human mean abs d2q [deg/frame^2] | synthetic robot | human q01-q99 spread [deg] "
        "| synthetic robot |",
        "|---|---|---|---|---|",
    ]
    for g, v in r.items():
        h, rb = v["human"], v["synthetic_robot"]
        lines.append(
            f"| {g} | {h['mean_abs_d2q_deg_per_frame2']:.3f} | {rb['mean_abs_d2q_deg_per_frame2']:.3f} "
            f"| {h['mean_q01_q99_spread_deg']:.1f} | {rb['mean_q01_q99_spread_deg']:.1f} |"
        )
    return "\n".join(lines)


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def tokenizer_markdown(res: dict) -> str:
    """The table as markdown: every setting (FAST and binning), then the paper's human-only row."""
    lines = [
        "| setting | fit on | evaluated on | tokenizer | EE err mean [mm] | EE err p95 [mm] | nMAE mean "
        "| nMAE p95 | tokens/chunk | malformed | clipped |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = [*res["cross_domain"]["settings"]]
    rows += [dict(r, setting=r["setting"] + " (in-domain)") for r in res["human_in_domain"]["settings"]]
    for r in rows:
        for tok in ("fast", "binning"):
            m = r.get(tok)
            if not m:
                continue
            lines.append(
                f"| {r['setting']} | {r.get('train_data', '')} | {r.get('eval', '')} | {tok} "
                f"| {_fmt(m['ee_error_mm']['mean'], '.2f')} | {_fmt(m['ee_error_mm']['p95'], '.2f')} "
                f"| {_fmt(m['normalized_mae']['mean'], '.4f')} | {_fmt(m['normalized_mae']['p95'], '.4f')} "
                f"| {_fmt(m['tokens_per_chunk']['mean'], '.1f')} "
                f"| {_fmt(m.get('malformed_decode_rate'), '.3f')} "
                f"| {_fmt(m.get('clipped_fraction'), '.4f')} |"
            )
    for name, p in PAPER_TABLE.items():
        (e_mean, e_p95), (n_mean, n_p95) = p["ee_error_mm"], p["normalized_mae"]
        lines.append(
            f"| paper: {name} | (paper) | real robot | FAST | {e_mean:.2f} | {e_p95:.2f} "
            f"| {n_mean:.4f} | {n_p95:.4f} | | | |"
        )
    return "\n".join(lines)


# ----------------------------------------------------------------------------- 3. policy
METRICS = ("joint_mae_deg", "wrist_pos_mm", "wrist_rot_deg", "fingertip_mm")


def policy_storyline(
    dataset: Path,
    work: Path,
    steps: int,
    val_episodes: int,
    seed: int,
    batch_size: int,
    eval_every: int,
    max_eval_chunks: int | None,
    d_model: int = 64,
    n_layers: int = 2,
) -> tuple[dict, dict]:
    """Issue 8: joint-only vs FK-aware on the SAME data, steps, seed and small model (CPU).

    Every ``eval_every`` steps a checkpoint is saved; after training each checkpoint is evaluated on
    the held-out episodes with the same start noise, giving held-out curves for both variants.

    Returns:
        (results, histories): JSON-ready results, and the training-loss histories per variant.
    """
    import torch

    from h2h.embodiment import load_primeu
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.evaluate import HoldStateReference, episode_split, evaluate_policy
    from h2h.policy.modeling import PhysDexPolicy
    from h2h.policy.train import load_chunk_dataset, train

    torch.set_num_threads(1)
    emb = load_primeu()
    model = {"d_model": d_model, "n_layers": n_layers, "n_heads": 4}
    base = PhysDexConfig.from_dict(
        {
            "encoder": {"use_image": False},  # the dataset has no ego video (see the module docstring)
            "dit": model,
            "train": {
                "steps": steps,
                "batch_size": batch_size,
                "lr": 1e-3,
                "lr_warmup_steps": min(50, steps // 4),
                "seed": seed,
                "val_episodes": val_episodes,
                "log_every": max(1, min(10, steps // 4)),
                "ckpt_every": eval_every,
                "stats_samples": 2000,
            },
        }
    )
    ds = load_chunk_dataset(dataset, base, embodiment=emb)
    tr_idx, va_idx = episode_split(ds, val_episodes)
    results: dict = {
        "synthetic": True,
        "data": "SYNTHETIC human-derived demos (this script, step 1); no images (encoder.use_image false)",
        "dataset": str(dataset),
        "heldout_episodes": val_episodes,
        "train_chunks": len(tr_idx),
        "heldout_chunks": len(va_idx),
        "eval_chunks": min(len(va_idx), max_eval_chunks or len(va_idx)),
        "steps": steps,
        "batch_size": batch_size,
        "seed": seed,
        "model": {**model, "horizon": base.horizon, "num_inference_steps": base.num_inference_steps},
        "loss_weights": base.loss.__dict__ | {"dshkc": "per variant"},
        "torch_threads": torch.get_num_threads(),
        "device": "cpu",
        "load_avg_1min_start": _load(),
        "variants": {},
    }
    hold = evaluate_policy(
        HoldStateReference(base),
        ds,
        va_idx,
        batch_size=64,
        seed=seed,
        max_chunks=max_eval_chunks,
        embodiment=emb,
    )
    results["hold_state_baseline"] = hold.to_dict() | {"note": "predicts q_{t+h} = q_t (no model)"}
    histories = {}
    for name, fk in (("joint_only", False), ("fk_aware", True)):
        cfg = base.replace(loss={"dshkc": fk})
        out = work / "policy" / name
        if out.exists():
            shutil.rmtree(out)
        t0 = time.perf_counter()
        res = train(cfg, ds, out, train_indices=tr_idx, show_progress=False, embodiment=emb)
        wall = time.perf_counter() - t0
        curve = []
        for ckpt in sorted((out / "checkpoints").glob("step_*")):
            pol = PhysDexPolicy.from_pretrained(ckpt, embodiment=emb)
            ev = evaluate_policy(
                pol, ds, va_idx, batch_size=64, seed=seed, max_chunks=max_eval_chunks, embodiment=emb
            )
            curve.append({"step": int(ckpt.name.split("_")[1]), **{k: getattr(ev, k) for k in METRICS}})
        pol = PhysDexPolicy.from_pretrained(res.policy_dir, embodiment=emb)
        t1 = time.perf_counter()
        final = evaluate_policy(
            pol, ds, va_idx, batch_size=64, seed=seed, max_chunks=max_eval_chunks, embodiment=emb
        )
        histories[name] = res.history
        results["variants"][name] = {
            "dshkc": fk,
            "heldout": final.to_dict(),
            "heldout_curve": curve,
            "train_wall_s": wall,
            "eval_wall_s": time.perf_counter() - t1,
            "train_samples_per_s": res.samples_per_s,
            "final_train_loss_total": res.final_loss,
            "final_train_loss_fm": res.history[-1].get("loss/fm") if res.history else None,
        }
        print(
            f"[policy] {name}: " + ", ".join(f"{k}={getattr(final, k):.3f}" for k in METRICS), file=sys.stderr
        )
    j, f = results["variants"]["joint_only"]["heldout"], results["variants"]["fk_aware"]["heldout"]
    results["fk_aware_over_joint_only"] = {k: f[k] / j[k] if j[k] else None for k in METRICS}
    results["fk_aware_lower"] = {k: bool(f[k] < j[k]) for k in METRICS}
    results["load_avg_1min_end"] = _load()
    return results, histories


def _smooth(y: list[float], n: int = 10) -> np.ndarray:
    """Trailing moving average over up to ``n`` logged points (same length as ``y``)."""
    y = np.asarray(y, float)
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(1, len(y) + 1)
    k = np.minimum(i, n)
    return (c[i] - c[i - k]) / k


def plot_storyline(histories: dict, results: dict, path: Path) -> Path:
    """Top: training losses of both variants (raw faint, moving average solid). Bottom: held-out
    errors at every checkpoint and at the end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"joint_only": "tab:blue", "fk_aware": "tab:orange"}
    fig, ax = plt.subplots(2, 3, figsize=(15, 8), dpi=80)
    losses = (
        ("loss/fm", "flow-matching loss L_fm (train)"),
        ("loss/abs", "decoded joint loss L_abs (train) [rad^2]"),
        ("loss/total", "total objective (train; FK-aware adds DS-HKC)"),
    )
    for name, hist in histories.items():
        s = [h["step"] for h in hist]
        for k, (key, _) in enumerate(losses):
            y = [h.get(key, np.nan) for h in hist]
            ax[0, k].plot(s, y, color=colors[name], alpha=0.25, lw=0.8)
            ax[0, k].plot(s, _smooth(y), color=colors[name], label=name)
        curve = results["variants"][name]["heldout_curve"]
        cs = [c["step"] for c in curve]
        ax[1, 0].plot(
            cs, [c["wrist_pos_mm"] for c in curve], "o-", color=colors[name], label=f"{name}: wrist"
        )
        ax[1, 0].plot(
            cs, [c["fingertip_mm"] for c in curve], "s--", color=colors[name], label=f"{name}: tips"
        )
        ax[1, 1].plot(
            cs, [c["wrist_rot_deg"] for c in curve], "o-", color=colors[name], label=f"{name}: wrist rot"
        )
        ax[1, 1].plot(
            cs, [c["joint_mae_deg"] for c in curve], "s--", color=colors[name], label=f"{name}: joint MAE"
        )
    for k, (_, title) in enumerate(losses):
        ax[0, k].set(title=title, xlabel="step", yscale="log")
    ax[1, 0].set(title="held-out position error [mm]", xlabel="step (checkpoint)")
    ax[1, 1].set(title="held-out angle error [deg]", xlabel="step (checkpoint)")
    hold = results["hold_state_baseline"]
    ax[1, 0].axhline(hold["wrist_pos_mm"], color="grey", ls=":", label="hold q_t: wrist")
    ax[1, 0].axhline(hold["fingertip_mm"], color="grey", ls="-.", label="hold q_t: tips")
    ax[1, 1].axhline(hold["wrist_rot_deg"], color="grey", ls=":", label="hold q_t: wrist rot")
    ax[1, 1].axhline(hold["joint_mae_deg"], color="grey", ls="-.", label="hold q_t: joint MAE")
    x = np.arange(len(METRICS))
    groups = (
        ("joint_only", results["variants"]["joint_only"]["heldout"], colors["joint_only"]),
        ("fk_aware", results["variants"]["fk_aware"]["heldout"], colors["fk_aware"]),
        ("hold q_t (reference)", hold, "lightgrey"),
    )
    for k, (name, h, color) in enumerate(groups):
        bars = ax[1, 2].bar(x + 0.27 * k, [h[m] for m in METRICS], width=0.27, color=color, label=name)
        ax[1, 2].bar_label(bars, fmt="%.1f", fontsize=6)
    ax[1, 2].set_xticks(x + 0.27, ["joint MAE\n[deg]", "wrist\n[mm]", "wrist rot\n[deg]", "fingertip\n[mm]"])
    ax[1, 2].set_title(
        f"held-out ({results['heldout_episodes']} episodes, {results['eval_chunks']} chunks), final"
    )
    for a_ in ax.flat:
        a_.grid(alpha=0.3)
        a_.legend(fontsize=7)
    fig.suptitle(
        f"PhysDex joint-only vs FK-aware on SYNTHETIC human-derived demos "
        f"({results['steps']} steps, same data/seed, d_model {results['model']['d_model']}, CPU, 1 thread)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    from h2h.atomic import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


def storyline_markdown(res: dict) -> str:
    lines = [
        "| variant | joint MAE [deg] | wrist pos [mm] | wrist rot [deg] | fingertip [mm] | train s |",
        "|---|---|---|---|---|---|",
    ]
    rows = [
        *res["variants"].items(),
        ("hold-state reference (q_t repeated)", {"heldout": res["hold_state_baseline"]}),
    ]
    for name, v in rows:
        h = v["heldout"]
        lines.append(
            f"| {name} | {h['joint_mae_deg']:.3f} | {h['wrist_pos_mm']:.2f} | {h['wrist_rot_deg']:.3f} "
            f"| {h['fingertip_mm']:.2f} | {_fmt(v.get('train_wall_s'), '.0f')} |"
        )
    return "\n".join(lines)


def write_summary_md(results: Path) -> Path:
    """``results/SUMMARY.md``: the tables of whichever result files exist (so partial reruns agree)."""
    from h2h.atomic import atomic_path

    def load(name: str) -> dict | None:
        f = results / name
        return json.loads(f.read_text()) if f.is_file() else None

    out = ["# Experiments on SYNTHETIC human-derived demo data (issues 7, 8)", ""]
    out.append(
        "Made by `scripts/run_experiments.py`; every number below is measured by it (CPU, 2 shared cores)."
    )
    ds = load("human_dataset_synthetic.json")
    if ds:
        out += [
            "",
            "## Dataset (SYNTHETIC)",
            "",
            f"{ds['episodes']} episodes ({', '.join(ds['motions'])} x seeds {ds['seeds']}), "
            f"{ds['frames']} frames "
            f"at {ds['fps']:g} Hz, {ds['exo_cameras']} exo cameras; built in {ds['wall_s_total']:.1f} s "
            f"({ds['frames_per_s']:.0f} frames/s, load avg {ds['load_avg_1min_start']:.1f}); "
            f"label status {ds['label_status_total']}; made at {ds['code_version']['utc']}.",
        ]
    tok = load("tokenizer_diagnostics.json")
    if tok:
        out += ["", "## Action-interface diagnostics (issue 7)", "", tok["markdown"]]
        out += [
            "",
            "Smoothness of the two domains (what FAST pays tokens for):",
            "",
            tok["roughness_markdown"],
        ]
    pol = load("physdex_storyline.json")
    if pol:
        out += [
            "",
            "## PhysDex loss storyline (issue 8)",
            "",
            f"{pol['steps']} steps, batch {pol['batch_size']}, seed {pol['seed']}, model {pol['model']}, "
            f"{pol['train_chunks']} train / {pol['eval_chunks']} held-out chunks "
            f"({pol['heldout_episodes']} held-out episodes).",
            "",
            pol["markdown"],
            "",
            "![loss storyline](physdex_loss_storyline.png)",
        ]
    path = results / "SUMMARY.md"
    results.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        Path(tmp).write_text("\n".join(out) + "\n")
    return path


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="smoke-test sizes (seconds, not minutes)")
    ap.add_argument("--work", type=Path, default=Path("runs/experiments"), help="large artefacts")
    ap.add_argument("--results", type=Path, default=Path("docs/results"), help="small JSON/PNG results")
    ap.add_argument("--only", default="dataset,tokenizer,policy", help="comma list of steps to run")
    ap.add_argument("--seeds", type=int, default=5, help="seeds per motion (episodes = 4 x seeds)")
    ap.add_argument(
        "--seconds", type=float, default=4.0, help="episode length [s]; 0 = each script's natural duration"
    )
    ap.add_argument("--windows", type=int, default=100, help="tokenizer evaluation windows")
    ap.add_argument("--vocab", type=int, default=1024, help="tokenizer BPE vocabulary")
    ap.add_argument("--robot-episodes", type=int, default=12, help="synthetic robot episodes")
    ap.add_argument("--steps", type=int, default=4000, help="policy training steps per variant")
    ap.add_argument("--eval-every", type=int, default=500, help="steps between held-out evaluations")
    ap.add_argument("--val-episodes", type=int, default=4, help="held-out episodes (the last ones)")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument(
        "--max-eval-chunks", type=int, default=None, help="held-out chunks per evaluation (default: all)"
    )
    ap.add_argument("--seed", type=int, default=0, help="policy seed")
    a = ap.parse_args(argv)
    if a.tiny:
        a.seeds, a.seconds, a.windows, a.vocab, a.robot_episodes = 1, 2.0, 8, 300, 4
        a.steps, a.eval_every, a.val_episodes, a.batch_size, a.max_eval_chunks = 4, 2, 1, 8, 16
    steps = {s.strip() for s in a.only.split(",") if s.strip()}
    unknown = steps - {"dataset", "tokenizer", "policy"}
    if unknown:
        ap.error(f"unknown step(s) {sorted(unknown)}; choose from dataset, tokenizer, policy")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    a.work.mkdir(parents=True, exist_ok=True)
    dataset = a.work / DS_NAME
    summary: dict = {"tiny": a.tiny, "results": {}}
    version = code_version()

    if "dataset" in steps:
        info = build_human_dataset(a.work, list(range(a.seeds)), a.seconds)
        info["code_version"] = version
        summary["results"]["dataset"] = str(_write_json(a.results / "human_dataset_synthetic.json", info))
        print(
            f"[dataset] {info['episodes']} episodes, {info['frames']} frames in {info['wall_s_total']:.1f} s "
            f"(load {info['load_avg_1min_start']:.1f})",
            file=sys.stderr,
        )
    if not (dataset / "meta" / "info.json").is_file():
        print(f"no dataset at {dataset}; run with --only dataset first", file=sys.stderr)
        return 1

    if "tokenizer" in steps:
        tok = tokenizer_table(dataset, a.windows, a.robot_episodes, a.vocab)
        tok["markdown"] = tokenizer_markdown(tok)
        tok["label_roughness_by_group"] = roughness_by_group(dataset, a.robot_episodes)
        tok["roughness_markdown"] = roughness_markdown(tok["label_roughness_by_group"])
        tok["code_version"] = version
        summary["results"]["tokenizer"] = str(_write_json(a.results / "tokenizer_diagnostics.json", tok))
        print(tok["markdown"])

    if "policy" in steps:
        res, hist = policy_storyline(
            dataset, a.work, a.steps, a.val_episodes, a.seed, a.batch_size, a.eval_every, a.max_eval_chunks
        )
        res["plot"] = str(plot_storyline(hist, res, a.results / "physdex_loss_storyline.png"))
        res["train_loss_history"] = {
            n: [{k: h[k] for k in ("step", "loss/total", "loss/fm", "loss/abs") if k in h} for h in hs]
            for n, hs in hist.items()
        }
        res["markdown"] = storyline_markdown(res)
        res["code_version"] = version
        summary["results"]["policy"] = str(_write_json(a.results / "physdex_storyline.json", res))
        print(res["markdown"])
    summary["results"]["summary_md"] = str(write_summary_md(a.results))
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
