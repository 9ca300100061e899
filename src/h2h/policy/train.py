"""PhysDex training loop (reads top to bottom).

    stats   <- normalisation stats of the training split
    policy  <- PhysDexPolicy(config, stats);  AdamW + warm-up/cosine LR;  optional EMA
    (accelerate.Accelerator wraps model/optimizer/loader when installed: ``accelerate launch``
     gives multi-GPU data parallel; on CPU it is a thin no-op)
    resume  <- latest checkpoint in OUT/checkpoints (weights, optimizer, scheduler, step, EMA)
    for step in range(start, steps):
        loss, logs = policy(batch, step)          # Eq. total_objective, α(step) warm-up inside
        backward, clip, step;  EMA update
        every log_every:  TensorBoard + history;  every ckpt_every: checkpoint
    final: checkpoint, OUT/policy (EMA weights when enabled), loss_curve.png, history.json

Output folder::

    OUT/config.yaml                 full config
    OUT/checkpoints/step_000500/    model.safetensors, config.yaml, train_state.pt [, ema.safetensors]
    OUT/checkpoints/LATEST          name of the newest checkpoint folder
    OUT/policy/                     model.safetensors + config.yaml: what serve/eval load
    OUT/tb/                         TensorBoard events
    OUT/history.json, OUT/loss_curve.png
"""

from __future__ import annotations

import json
import math
import os
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from h2h.atomic import atomic_dir, atomic_path
from h2h.console import progress
from h2h.dataset.loader import ChunkDataset
from h2h.embodiment import load_primeu
from h2h.errors import PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.modeling import NormStats, PhysDexPolicy, compute_norm_stats

CKPT_DIR = "checkpoints"
POLICY_DIR = "policy"


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced."""

    out_dir: Path
    policy_dir: Path
    steps: int
    final_loss: float
    samples_per_s: float
    history: list[dict]


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def get_lr(step: int, cfg) -> float:
    """Linear warm-up to ``lr`` over ``lr_warmup_steps``, then cosine decay to 10% at ``steps``."""
    if step < cfg.lr_warmup_steps:
        return cfg.lr * (step + 1) / cfg.lr_warmup_steps
    prog = (step - cfg.lr_warmup_steps) / max(1, cfg.steps - cfg.lr_warmup_steps)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * min(prog, 1.0))))


class EMA:
    """Exponential moving average of a model's floating-point parameters and buffers:
    ``θ_ema <- d θ_ema + (1 - d) θ``."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for k, v in model.state_dict().items():
            if v.dtype.is_floating_point:
                self.shadow[k].mul_(self.decay).add_(v.detach(), alpha=1.0 - self.decay)
            else:
                self.shadow[k].copy_(v)


def _collate(items):
    from torch.utils.data import default_collate

    return default_collate(items)


def _infinite(loader):
    epoch = 0
    while True:
        sampler = getattr(loader, "sampler", None)
        if hasattr(sampler, "set_epoch"):
            sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def latest_checkpoint(out_dir: str | os.PathLike) -> Path | None:
    """Newest checkpoint folder under ``out_dir/checkpoints`` (None when there is none)."""
    marker = Path(out_dir) / CKPT_DIR / "LATEST"
    if not marker.is_file():
        return None
    path = marker.parent / marker.read_text().strip()
    return path if path.is_dir() else None


def save_checkpoint(
    out_dir: Path, policy: PhysDexPolicy, optimizer, scheduler, step: int, ema: EMA | None
) -> Path:
    """Atomically write ``checkpoints/step_XXXXXX`` and point ``LATEST`` at it."""
    from safetensors.torch import save_file

    name = f"step_{step:06d}"
    final = out_dir / CKPT_DIR / name
    with atomic_dir(final) as tmp:
        policy.save_pretrained(tmp)
        if ema is not None:
            save_file({k: v.cpu().contiguous() for k, v in ema.shadow.items()}, str(tmp / "ema.safetensors"))
        torch.save(
            {
                "step": step,
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "torch_rng": torch.get_rng_state(),
            },
            tmp / "train_state.pt",
        )
    with atomic_path(out_dir / CKPT_DIR / "LATEST") as tmp:
        tmp.write_text(name + "\n")
    return final


def plot_loss_curve(history: list[dict], path: Path, title: str = "PhysDex training") -> Path:
    """Loss-curve PNG (log scale) of the logged terms."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    steps = [h["step"] for h in history]
    for key in ("loss/total", "loss/fm", "loss/abs", "loss/dshkc"):
        ys = [h.get(key) for h in history]
        if any(y is not None for y in ys):
            ax.plot(steps, [np.nan if y is None else y for y in ys], label=key)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


def train(  # noqa: C901 - the training loop: resume, steps, logging and checkpoints share its state
    config: PhysDexConfig,
    dataset,
    out_dir: str | os.PathLike,
    train_indices: Sequence[int] | None = None,
    resume: bool = False,
    show_progress: bool = True,
    embodiment=None,
    on_log: Callable[[dict], None] | None = None,
) -> TrainResult:
    """Train a PhysDex policy on a chunk dataset.

    Args:
        config: full config (``config.train`` drives the loop).
        dataset: ``torch.utils.data.Dataset`` of chunk dicts (``h2h.dataset.loader.ChunkDataset``).
        out_dir: output folder (see module docstring).
        train_indices: items used for training (default: all; see ``evaluate.episode_split``).
        resume: continue from ``out_dir``'s latest checkpoint (error when there is none).
        show_progress: rich progress bar on stderr.
        embodiment: robot for DS-HKC (default PrimeU).
        on_log: called with each logged dict.

    Returns:
        :class:`TrainResult`.
    """
    from torch.utils.data import DataLoader, Subset
    from torch.utils.tensorboard import SummaryWriter

    tc = config.train
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    set_seed(tc.seed)
    train_set = dataset if train_indices is None else Subset(dataset, list(train_indices))
    if len(train_set) < tc.batch_size:
        raise PolicyError(
            f"training split has {len(train_set)} chunks, fewer than train.batch_size="
            f"{tc.batch_size}; lower the batch size or add data"
        )

    # --- model, optimizer, (resume) ---------------------------------------------------------
    ckpt = latest_checkpoint(out_dir) if resume else None
    if resume and ckpt is None:
        raise PolicyError(f"--resume: no checkpoint under {out_dir / CKPT_DIR}; train without --resume first")
    if ckpt is not None:
        policy = PhysDexPolicy.from_pretrained(ckpt, embodiment=embodiment)
        if policy.config.to_dict() | {"train": {}} != config.to_dict() | {"train": {}}:
            raise PolicyError(
                f"--resume: the model/loss config differs from the checkpoint's {ckpt / 'config.yaml'}"
            )
        policy.config = config
    else:
        stats: NormStats = compute_norm_stats(train_set, tc.stats_samples, tc.seed)
        policy = PhysDexPolicy(config, stats, embodiment=embodiment)
    config.to_yaml(out_dir / "config.yaml")

    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=tc.lr, weight_decay=tc.weight_decay, betas=(0.9, 0.95))
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: get_lr(s, tc) / tc.lr)
    start = 0
    ema = EMA(policy, tc.ema_decay) if tc.ema_decay else None
    history: list[dict] = []
    if ckpt is not None:
        state = torch.load(ckpt / "train_state.pt", weights_only=True)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        start = int(state["step"])
        if ema is not None and (ckpt / "ema.safetensors").is_file():
            from safetensors.torch import load_file

            ema.shadow = load_file(str(ckpt / "ema.safetensors"))
        hist_path = out_dir / "history.json"
        if hist_path.is_file():
            history = [h for h in json.loads(hist_path.read_text()) if h["step"] <= start]
    if start >= tc.steps:
        raise PolicyError(
            f"checkpoint {ckpt} is already at step {start} >= train.steps={tc.steps}; raise train.steps"
        )

    loader = DataLoader(
        train_set,
        batch_size=tc.batch_size,
        shuffle=True,
        drop_last=True,
        num_workers=tc.num_workers,
        # spawn, not fork: forking a process that runs torch / OpenMP / codec threads can deadlock
        multiprocessing_context="spawn" if tc.num_workers > 0 else None,
        persistent_workers=tc.num_workers > 0,
        collate_fn=_collate,
        generator=torch.Generator().manual_seed(tc.seed + start),
    )

    # --- accelerate (multi-GPU via `accelerate launch`; a no-op wrapper on one CPU) ----------
    accelerator = None
    try:
        from accelerate import Accelerator
    except ImportError:  # pragma: no cover - accelerate is a declared dependency
        Accelerator = None
    if Accelerator is not None:
        accelerator = Accelerator(cpu=not torch.cuda.is_available())
        model, optimizer, loader, scheduler = accelerator.prepare(policy, optimizer, loader, scheduler)
    else:
        model = policy
    is_main = accelerator is None or accelerator.is_main_process
    writer = SummaryWriter(str(out_dir / "tb")) if is_main else None

    # --- loop -------------------------------------------------------------------------------

    model.train()
    batches = _infinite(loader)
    t0, n_samples = time.perf_counter(), 0
    logs: dict = {}
    with progress(disable=not (show_progress and is_main)) as bar:
        task = bar.add_task("train", total=tc.steps, completed=start)
        for step in range(start, tc.steps):
            batch = next(batches)
            loss, logs = model(batch, step=step)
            if not torch.isfinite(loss):
                raise PolicyError(
                    f"loss became {loss.item()} at step {step}; lower train.lr or check the data"
                )
            optimizer.zero_grad(set_to_none=True)
            if accelerator is not None:
                accelerator.backward(loss)
                if tc.grad_clip > 0:
                    accelerator.clip_grad_norm_(params, tc.grad_clip)
            else:
                loss.backward()
                if tc.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(params, tc.grad_clip)
            optimizer.step()
            scheduler.step()
            if ema is not None:
                ema.update(policy)
            n_samples += int(batch["state"].shape[0])
            done = step + 1
            if is_main and (done % tc.log_every == 0 or done == tc.steps):
                logs = {
                    "step": done,
                    "lr": scheduler.get_last_lr()[0],
                    **logs,
                    "samples_per_s": n_samples / max(time.perf_counter() - t0, 1e-9),
                }
                history.append(logs)
                for k, v in logs.items():
                    if k != "step":
                        writer.add_scalar(k, v, done)
                if on_log is not None:
                    on_log(logs)
            if is_main and (done % tc.ckpt_every == 0 or done == tc.steps):
                save_checkpoint(out_dir, policy, optimizer, scheduler, done, ema)
                _write_history(out_dir, history)
            bar.update(task, advance=1)
    elapsed = time.perf_counter() - t0
    if accelerator is not None:
        accelerator.wait_for_everyone()

    # --- final artefacts ---------------------------------------------------------------------
    policy_dir = out_dir / POLICY_DIR
    if is_main:
        with atomic_dir(policy_dir) as tmp:
            if ema is not None:
                final = PhysDexPolicy(config, embodiment=embodiment)
                final.load_state_dict(ema.shadow)
                final.save_pretrained(tmp)
            else:
                policy.save_pretrained(tmp)
        _write_history(out_dir, history)
        if history:
            plot_loss_curve(history, out_dir / "loss_curve.png")
        writer.close()
    final_loss = float(history[-1]["loss/total"]) if history else float("nan")
    return TrainResult(out_dir, policy_dir, tc.steps, final_loss, n_samples / max(elapsed, 1e-9), history)


def _write_history(out_dir: Path, history: list[dict]) -> None:
    with atomic_path(out_dir / "history.json") as tmp:
        tmp.write_text(json.dumps(history, indent=1))


def check_joint_order(info: dict, embodiment=None, state_key: str = "observation.state") -> None:
    """Raise ``PolicyError`` unless the dataset's state names are the embodiment's action order.

    Args:
        info: the dataset's ``meta/info.json`` dict.
    """
    names = info.get("features", {}).get(state_key, {}).get("names")
    if isinstance(names, dict):  # LeRobot also allows {"motors": [...]}
        names = next(iter(names.values()), None)
    if names is None:
        return
    if embodiment is None:
        embodiment = load_primeu()
    order = list(embodiment.action_order)
    if list(names) != order:
        bad = next(
            (i for i, (a, b) in enumerate(zip(names, order, strict=False)) if a != b),
            min(len(names), len(order)),
        )
        got = names[bad] if bad < len(names) else "<missing>"
        want = order[bad] if bad < len(order) else "<none>"
        raise PolicyError(
            f"dataset {state_key} has {len(names)} joints in a different order than {embodiment.name}'s "
            f"{len(order)}-joint action order (first difference at column {bad}: {got!r} vs {want!r}); "
            "re-export the dataset from h2h labels"
        )


def load_chunk_dataset(root: str | os.PathLike, config: PhysDexConfig, embodiment=None):
    """``h2h.dataset.loader.ChunkDataset`` for ``root`` with the policy's horizon and image size.

    Raises:
        PolicyError: missing folder, or a state joint order other than the embodiment's.
    """

    if not Path(root).is_dir():
        raise PolicyError(f"dataset folder {root} does not exist; pass a LeRobot v3 dataset folder")
    if config.encoder.use_image:
        ds = ChunkDataset(root, horizon=config.horizon, image_size=config.encoder.image_size)
    else:
        ds = ChunkDataset(root, horizon=config.horizon, image_size=None, image_key=None)
    check_joint_order(ds.info, embodiment)
    return ds
