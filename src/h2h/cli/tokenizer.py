"""``h2h tokenizer fit|diagnose``: FAST-style action tokenizers and action-interface diagnostics."""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.artifacts import DEFAULT_HORIZON
from h2h.cli._options import require_positive
from h2h.cli.robot import ROBOT_HELP
from h2h.console import console, print_json
from h2h.embodiment import load_robot
from h2h.errors import ConfigError
from h2h.synthetic.human_labels import synthetic_human_episodes
from h2h.synthetic.robot_domain import make_synthetic_robot_episodes
from h2h.tokenizer.diagnostics import all_windows, load_episodes
from h2h.tokenizer.diagnostics import diagnose as run_diagnose
from h2h.tokenizer.fast import FastConfig, FastTokenizer

tokenizer_app = typer.Typer(
    help="Action tokenizers (FAST-style DCT+BPE, binning) and the "
    "action-interface compatibility diagnostics.",
    no_args_is_help=True,
)


@tokenizer_app.command("fit")
def fit(
    dataset: Path = typer.Option(..., "--dataset", help="LeRobot v3 dataset (60-DoF state, action order)."),
    out: Path = typer.Option(..., "-o", "--out", help="Tokenizer folder to write (replaced if it exists)."),
    horizon: int = typer.Option(DEFAULT_HORIZON, "--horizon", min=2, help="Chunk length H [frames]."),
    vocab: int = typer.Option(1024, "--vocab", min=2, help="BPE vocabulary size."),
    scale: float = typer.Option(10.0, "--scale", help="DCT coefficient scale before rounding."),
    stride: int = typer.Option(1, "--stride", min=1, help="Step between fit windows [frames]."),
    json_out: bool = typer.Option(False, "--json", help="Print a summary as JSON."),
    robot: str | None = typer.Option(None, "--robot", help=ROBOT_HELP),
) -> None:
    """Fit a FAST-style tokenizer on every H-frame window of a dataset and save it."""
    import numpy as np

    emb = load_robot(robot)
    require_positive(scale=scale)
    win = all_windows(load_episodes(dataset, emb), horizon, stride)
    cfg = FastConfig(horizon=horizon, dof=emb.dof, scale=scale, vocab_size=vocab)
    tok = FastTokenizer.fit(win.chunks, cfg)
    tok.save(out)
    tpc = tok.tokens_per_chunk(win.chunks)
    payload = {
        "tokenizer": str(out),
        "dataset": str(dataset),
        "fit_windows": len(win.chunks),
        "horizon": horizon,
        "vocab_size": tok.bpe.get_vocab_size(),
        "tokens_per_chunk_mean": float(np.mean(tpc)),
    }
    if json_out:
        print_json(payload)
    else:
        console.print(
            f"fit on {payload['fit_windows']} windows; vocab {payload['vocab_size']}; "
            f"{payload['tokens_per_chunk_mean']:.1f} tokens/chunk; wrote {out}"
        )


def _table(result: dict) -> None:
    from rich.table import Table

    t = Table(title="Action-interface compatibility diagnostics (FAST-style tokenizer)")
    for col in (
        "setting",
        "train",
        "eval",
        "fit/eval win",
        "EE mm mean/p95",
        "NMAE mean/p95",
        "tok/chunk",
        "binning EE mm",
        "malformed",
    ):
        t.add_column(col)
    for r in result["settings"]:
        f = r["fast"]
        b = r.get("binning")
        t.add_row(
            r["setting"],
            r["train_data"],
            r["eval"],
            f"{r['fit_windows']}/{r['eval_windows']}",
            f"{f['ee_error_mm']['mean']:.2f} / {f['ee_error_mm']['p95']:.2f}",
            f"{f['normalized_mae']['mean']:.4f} / {f['normalized_mae']['p95']:.4f}",
            f"{f['tokens_per_chunk']['mean']:.1f}",
            f"{b['ee_error_mm']['mean']:.2f} ({b['tokens_per_chunk']['mean']:.0f} tok)" if b else "-",
            f"{f['malformed_decode_rate']:.3f}",
        )
    p = result["paper_human_only"]
    t.add_row(
        "paper",
        "human only",
        "real robot",
        "-/100",
        f"{p['ee_error_mm']['mean']} / {p['ee_error_mm']['p95']}",
        f"{p['normalized_mae']['mean']} / {p['normalized_mae']['p95']}",
        "-",
        "-",
        "-",
    )
    console.print(t)
    for note in result.get("notes", []):
        console.print(f"note: {note}")


@tokenizer_app.command("diagnose")
def diagnose(
    human: Path | None = typer.Option(None, "--human", help="Human-derived LeRobot v3 dataset."),
    robot: Path | None = typer.Option(None, "--robot", help="Robot LeRobot v3 dataset (60-DoF)."),
    synthetic_robot: bool = typer.Option(False, "--synthetic-robot",
                                         help="Generate a SYNTHETIC robot domain on the fly (no --robot)."),
    synthetic_human: bool = typer.Option(False, "--synthetic-human",
                                         help="Make SYNTHETIC human-derived labels on the fly."),
    windows: int = typer.Option(100, "--windows", min=1, help="Evaluation windows."),
    horizon: int = typer.Option(DEFAULT_HORIZON, "--horizon", min=2, help="Chunk length H [frames]."),
    vocab: int = typer.Option(1024, "--vocab", min=2, help="BPE vocabulary size."),
    scale: float = typer.Option(10.0, "--scale", help="DCT coefficient scale before rounding."),
    robot_episodes: int = typer.Option(12, "--robot-episodes", min=1, help="Synthetic robot episodes."),
    seed: int = typer.Option(0, "--seed", help="Window sampling / synthetic data seed."),
    no_binning: bool = typer.Option(False, "--no-binning", help="Skip the uniform-binning baseline."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON."),
    embodiment: str | None = typer.Option(
        None, "--embodiment", help="Robot NAME|PATH of both datasets (--robot names the robot dataset here)."
    ),
) -> None:
    """Fit on human-derived chunks, evaluate on robot windows (human-only, robot-only, robot+human)."""

    require_positive(scale=scale)
    if (human is None) == (not synthetic_human):
        raise ConfigError("give exactly one of --human DATASET or --synthetic-human")
    if robot is not None and synthetic_robot:
        raise ConfigError("give at most one of --robot DATASET and --synthetic-robot")
    emb = load_robot(embodiment)
    notes = []
    if synthetic_human:
        human_eps = [q for _, q, _ in synthetic_human_episodes(8, seed, emb)]
        human_label = "synthetic human"
        notes.append("human-derived data is SYNTHETIC (scripted demonstrators retargeted by h2h.retarget)")
    else:
        human_eps = load_episodes(human, emb)
        human_label = "human"
    robot_eps, robot_label = None, "robot"
    if robot is not None:
        robot_eps = load_episodes(robot, emb)
    elif synthetic_robot:
        robot_eps = [e.q for e in make_synthetic_robot_episodes(robot_episodes, seed=seed, emb=emb)]
        robot_label = "synthetic robot"
        notes.append(
            f"robot domain is SYNTHETIC ({robot_episodes} scripted IK episodes from "
            "h2h.synthetic.robot_domain), not real robot logs"
        )
    else:
        notes.append("no robot dataset: only the human-only in-domain setting (held-out human windows)")
    result = run_diagnose(
        human_eps,
        robot_eps,
        num_windows=windows,
        horizon=horizon,
        vocab_size=vocab,
        seed=seed,
        emb=emb,
        with_binning=not no_binning,
        human_label=human_label,
        robot_label=robot_label,
        scale=scale,
    )
    result["human_dataset"] = str(human) if human else "synthetic"
    result["robot_dataset"] = str(robot) if robot else ("synthetic" if synthetic_robot else None)
    result["synthetic_robot"] = bool(synthetic_robot)
    result["synthetic_human"] = bool(synthetic_human)
    result["notes"] = notes
    if json_out:
        print_json(result)
    else:
        _table(result)


def register(app: typer.Typer) -> None:
    """Add ``h2h tokenizer fit|diagnose`` to the top-level app."""
    app.add_typer(tokenizer_app, name="tokenizer")
