"""CLI: ``h2h train``, ``h2h serve``, ``h2h eval-policy`` (PhysDex, see :mod:`h2h.policy`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import typer

from h2h.cli.robot import ROBOT_HELP
from h2h.console import console, print_json
from h2h.embodiment import load_robot
from h2h.policy.config import PhysDexConfig, read_yaml_mapping
from h2h.policy.serve import PolicyServer


def _resolve_checkpoint(path: Path) -> Path:
    """A run folder (``OUT`` of ``h2h train``) or a policy/checkpoint folder -> the policy folder."""
    from h2h.policy.modeling import resolve_policy_dir  # lazy: torch

    return resolve_policy_dir(path)


def _train_config(config: Path | None, init_from: Path | None):
    """The run's config: the YAML file (defaults for what it omits), or with ``--init-from`` the
    pretrained policy's config with the YAML file's keys laid over it."""

    overrides = read_yaml_mapping(config) if config is not None else {}
    if init_from is None:
        return PhysDexConfig.from_dict(overrides)
    base = PhysDexConfig.from_yaml(_resolve_checkpoint(init_from) / "config.yaml")
    return base.merged(overrides)


def _set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(threads)


_THREADS_HELP = "torch CPU threads (default: torch's; 1 is often fastest on a shared, loaded CPU)."


def register(app: typer.Typer) -> None:
    """Add this area's commands to the top-level app."""

    @app.command("train")
    def train_cmd(
        dataset: Path = typer.Option(..., "--dataset", help="LeRobot v3 dataset folder (60-DoF h2h order)."),
        config: Path | None = typer.Option(
            None, "--config", help="PhysDex YAML config (defaults if omitted)."
        ),
        out: Path = typer.Option(Path("runs/physdex"), "-o", "--out", help="Output run folder."),
        resume: bool = typer.Option(False, "--resume", help="Continue from the latest checkpoint in --out."),
        init_from: Path | None = typer.Option(
            None,
            "--init-from",
            help="Post-train: start from this pretrained policy (policy, checkpoint or run folder) with a "
            "new optimizer and LR schedule; --config keys are laid over its config.",
        ),
        norm_stats: str = typer.Option(
            "recompute",
            "--norm-stats",
            help="With --init-from: 'recompute' the normalisation stats on --dataset, "
            "or 'keep' the pretrained ones.",
        ),
        steps: int | None = typer.Option(None, "--steps", min=1, help="Override train.steps."),
        joint_only: bool = typer.Option(False, "--joint-only", help="Disable DS-HKC (joint-space baseline)."),
        json_out: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
        no_progress: bool = typer.Option(False, "--no-progress", help="Hide the progress bar."),
        threads: int | None = typer.Option(None, "--threads", min=1, help=_THREADS_HELP),
        robot: str | None = typer.Option(
            None, "--robot", help=ROBOT_HELP + " Sets embodiment and action_dim."
        ),
    ) -> None:
        """Train a PhysDex policy; evaluates on the held-out episodes at the end."""
        from h2h.policy.distributed import shutdown  # lazy: torch
        from h2h.policy.evaluate import episode_split, evaluate_policy  # lazy: torch
        from h2h.policy.modeling import PhysDexPolicy  # lazy: torch
        from h2h.policy.train import load_chunk_dataset, train  # lazy: torch

        _set_threads(threads)
        cfg = _train_config(config, init_from)
        if steps is not None:
            cfg = cfg.replace(train={"steps": steps})
        if joint_only:
            cfg = cfg.replace(loss={"dshkc": False})
        if robot is not None:
            cfg = dataclasses.replace(cfg, embodiment=str(robot), action_dim=load_robot(robot).dof)
        emb = load_robot(cfg.embodiment)
        ds = load_chunk_dataset(dataset, cfg, emb)
        tr_idx, va_idx = episode_split(ds, cfg.train.val_episodes)
        res = train(
            cfg,
            ds,
            out,
            train_indices=tr_idx,
            resume=resume,
            show_progress=not no_progress,
            init_from=init_from,
            norm_stats=norm_stats,
            embodiment=emb,
        )
        if not res.is_main:  # other ranks of a launched run: the main process evaluates and reports
            shutdown()
            return
        summary = {
            "out_dir": res.out_dir,
            "policy_dir": res.policy_dir,
            "steps": res.steps,
            "final_loss": res.final_loss,
            "train_samples_per_s": res.samples_per_s,
            "train_chunks": len(tr_idx),
            "heldout_chunks": len(va_idx),
            "dshkc": cfg.loss.dshkc,
            "world_size": res.world_size,
            "init_from": init_from,
        }
        if va_idx:
            pol = PhysDexPolicy.from_pretrained(res.policy_dir)
            summary["heldout"] = evaluate_policy(pol, ds, va_idx, max_chunks=512).to_dict()
        if json_out:
            print_json(summary)
        else:
            console.print(
                f"[green]trained[/] {res.steps} steps -> {res.policy_dir} "
                f"(final loss {res.final_loss:.4g}, {res.samples_per_s:.1f} samples/s)"
            )
            if "heldout" in summary:
                h = summary["heldout"]
                console.print(
                    f"held-out: joint MAE {h['joint_mae_deg']:.3f} deg, wrist {h['wrist_pos_mm']:.2f} mm "
                    f"/ {h['wrist_rot_deg']:.2f} deg, fingertip {h['fingertip_mm']:.2f} mm"
                )
        shutdown()

    @app.command("serve")
    def serve_cmd(
        checkpoint: Path = typer.Option(..., "--checkpoint", help="Policy folder or `h2h train` run folder."),
        host: str = typer.Option("127.0.0.1", "--host", help="Interface to bind (0.0.0.0 for all)."),
        port: int = typer.Option(5555, "--port", min=1, max=65535, help="TCP port."),
        max_requests: int | None = typer.Option(
            None, "--max-requests", min=1, help="Exit after this many replies."
        ),
        device: str = typer.Option("cpu", "--device", help="torch device, e.g. cpu or cuda."),
        threads: int | None = typer.Option(None, "--threads", min=1, help=_THREADS_HELP),
    ) -> None:
        """Serve action chunks over ZeroMQ (client: h2h.policy.serve.PolicyClient)."""
        from h2h.policy.modeling import PhysDexPolicy  # lazy: torch

        _set_threads(threads)
        pol = PhysDexPolicy.from_pretrained(_resolve_checkpoint(checkpoint), device=device)
        addr = f"tcp://{host}:{port}"
        console.print(
            f"serving PhysDex (H={pol.config.horizon}, {pol.config.num_inference_steps} Euler steps) "
            f"on {addr}; Ctrl-C to stop"
        )
        n = PolicyServer(pol, addr).serve(max_requests=max_requests)
        console.print(f"served {n} request(s)")

    @app.command("eval-policy")
    def eval_cmd(
        checkpoint: Path = typer.Option(..., "--checkpoint", help="Policy folder or `h2h train` run folder."),
        dataset: Path = typer.Option(..., "--dataset", help="LeRobot v3 dataset folder."),
        all_episodes: bool = typer.Option(
            False, "--all-episodes", help="Evaluate every episode, not only the held-out ones."
        ),
        max_chunks: int | None = typer.Option(None, "--max-chunks", min=1, help="Evaluate at most N chunks."),
        steps: int | None = typer.Option(None, "--steps", min=1, help="Euler steps (default: the config's)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the start noise."),
        json_out: bool = typer.Option(False, "--json", help="Print the metrics as JSON on stdout."),
        threads: int | None = typer.Option(None, "--threads", min=1, help=_THREADS_HELP),
    ) -> None:
        """Joint MAE, wrist position/rotation and fingertip errors on held-out episodes."""
        from h2h.policy.evaluate import episode_split, evaluate_policy  # lazy: torch
        from h2h.policy.modeling import PhysDexPolicy  # lazy: torch
        from h2h.policy.train import load_chunk_dataset  # lazy: torch

        _set_threads(threads)
        pol = PhysDexPolicy.from_pretrained(_resolve_checkpoint(checkpoint))
        ds = load_chunk_dataset(dataset, pol.config)
        idx = None if all_episodes else episode_split(ds, pol.config.train.val_episodes)[1] or None
        res = evaluate_policy(pol, ds, idx, num_steps=steps, seed=seed, max_chunks=max_chunks)
        out = {
            "checkpoint": checkpoint,
            "dataset": dataset,
            "episodes": "all" if idx is None else "heldout",
            **res.to_dict(),
        }
        if json_out:
            print_json(out)
        else:
            console.print(
                f"{res.n_chunks} chunks: joint MAE {res.joint_mae_deg:.3f} deg, wrist "
                f"{res.wrist_pos_mm:.2f} mm / {res.wrist_rot_deg:.2f} deg, "
                f"fingertip {res.fingertip_mm:.2f} mm"
            )
