"""PhysDex training loop (reads top to bottom).

    dist    <- Dist.start(): one process, or data parallel under `accelerate launch` / `torchrun`
    policy  <- PhysDexPolicy(config, stats)   [--init-from: weights of a pretrained policy]
    resume  <- latest checkpoint in OUT/checkpoints (weights, optimizer, step, EMA, per-rank RNG)
    for step in range(start, steps):                       # optimizer steps
        lr(step): warm-up + cosine, set on the optimizer before the step
        for each of grad_accum_steps micro-batches:        # rank-sharded DistributedSampler
            loss, logs = policy(batch, step)               # Eq. total_objective, α(step) inside
            backward(loss / grad_accum_steps)              # DDP all-reduce on the last one
        clip, optimizer step;  EMA update
        every log_every:  mean of the logs over ranks -> TensorBoard + history   (main)
        every ckpt_every: checkpoint (main writes, then every rank waits at a barrier)
    final: OUT/policy (EMA weights when enabled), loss_curve.png, history.json   (main + barrier)

Every rank runs the same number of optimizer steps, so the LR and the DS-HKC warm-up are
functions of the optimizer step alone, whatever the number of processes. Rank ``r`` draws its
flow noise z0 and time τ from ``rank_seed(seed, r)``; the model starts from the same weights on
every rank (DDP broadcasts rank 0's).

Output folder::

    OUT/config.yaml                 full config
    OUT/checkpoints/step_000500/    model.safetensors, config.yaml, train_state.pt [, ema.safetensors]
    OUT/checkpoints/LATEST          name of the newest checkpoint folder
    OUT/policy/                     model.safetensors + config.yaml: what serve/eval load
    OUT/tb/                         TensorBoard events
    OUT/history.json, OUT/loss_curve.png

``train_state.pt`` records the step, the optimizer, the world size, batch size and
accumulation, and every rank's RNG state; resuming with another world size keeps the schedule
(it counts optimizer steps) and reseeds each rank from ``(seed, rank, step)``.
"""

from __future__ import annotations

import json
import math
import os
import random
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch.utils.data import DataLoader, DistributedSampler, Subset, default_collate

from h2h.atomic import atomic_dir, atomic_path
from h2h.console import progress
from h2h.dataset.lerobot_v3 import read_info
from h2h.dataset.loader import ChunkDataset, video_features
from h2h.embodiment import load_robot
from h2h.errors import DatasetError, PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.distributed import Dist, rank_seed
from h2h.policy.encoders import resolve_encoder_config
from h2h.policy.modeling import NormStats, PhysDexPolicy, compute_norm_stats, resolve_policy_dir

CKPT_DIR = "checkpoints"
POLICY_DIR = "policy"
NORM_STATS_CHOICES = ("recompute", "keep")


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced (``history`` is complete on the main process only)."""

    out_dir: Path
    policy_dir: Path
    steps: int
    final_loss: float
    samples_per_s: float
    history: list[dict]
    is_main: bool = True
    world_size: int = 1


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def get_lr(step: int, cfg) -> float:
    """LR of optimizer step ``step`` (0-based): linear warm-up to ``lr`` over ``lr_warmup_steps``,
    then cosine decay to 10% at ``steps``."""
    if step < cfg.lr_warmup_steps:
        return cfg.lr * (step + 1) / cfg.lr_warmup_steps
    prog = (step - cfg.lr_warmup_steps) / max(1, cfg.steps - cfg.lr_warmup_steps)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * min(prog, 1.0))))


class EMA:
    """Exponential moving average of a model's saved floating-point tensors (a frozen backbone
    stored by reference is not shadowed): ``θ_ema <- d θ_ema + (1 - d) θ``."""

    def __init__(self, model: PhysDexPolicy, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.saved_state_dict().items()}

    @torch.no_grad()
    def update(self, model: PhysDexPolicy) -> None:
        for k, v in model.saved_state_dict().items():
            if v.dtype.is_floating_point:
                self.shadow[k].mul_(self.decay).add_(v.detach(), alpha=1.0 - self.decay)
            else:
                self.shadow[k].copy_(v)


def _infinite(loader: DataLoader, first_epoch: int) -> Iterator[dict]:
    epoch = first_epoch
    while True:
        loader.sampler.set_epoch(epoch)
        yield from loader
        epoch += 1


def latest_checkpoint(out_dir: str | os.PathLike) -> Path | None:
    """Newest checkpoint folder under ``out_dir/checkpoints`` (None when there is none)."""
    marker = Path(out_dir) / CKPT_DIR / "LATEST"
    if not marker.is_file():
        return None
    path = marker.parent / marker.read_text().strip()
    return path if path.is_dir() else None


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def save_checkpoint(
    out_dir: Path,
    policy: PhysDexPolicy,
    optimizer,
    step: int,
    ema: EMA | None,
    rng_states: list[dict],
    scaler=None,
) -> Path:
    """Atomically write ``checkpoints/step_XXXXXX`` and point ``LATEST`` at it (main process)."""
    tc = policy.config.train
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
                "scaler": scaler.state_dict() if scaler is not None else None,
                "world_size": len(rng_states),
                "batch_size": tc.batch_size,
                "grad_accum_steps": tc.grad_accum_steps,
                "rng": rng_states,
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


def _state_dim(dataset) -> int:
    return int(np.asarray(dataset[0]["state"]).shape[-1])


def check_action_dim(config: PhysDexConfig, dataset, embodiment=None) -> None:
    """The policy's action dimension must be the dataset's state width and the embodiment's."""
    n_data = _state_dim(dataset)
    n_emb = len(embodiment.action_order) if embodiment is not None else None
    if n_data != config.action_dim or (n_emb is not None and n_emb != config.action_dim):
        emb = f", the embodiment {embodiment.name} has {n_emb}" if n_emb is not None else ""
        raise PolicyError(
            f"the policy acts on {config.action_dim} joints but the dataset's state has {n_data}{emb}; "
            "train on a dataset of the same embodiment (or a fresh policy with that action_dim)"
        )


def _build_policy(
    config: PhysDexConfig,
    train_set,
    ckpt: Path | None,
    init_from: Path | None,
    norm_stats: str,
    embodiment,
) -> PhysDexPolicy:
    """Policy to train: resumed, initialised from a pretrained one, or fresh."""
    if ckpt is not None:
        policy = PhysDexPolicy.from_pretrained(ckpt, embodiment=embodiment)
        if policy.config.model_dict() != config.model_dict() or policy.config.loss != config.loss:
            raise PolicyError(
                f"--resume: the model/loss config differs from the checkpoint's {ckpt / 'config.yaml'}"
            )
        policy.config = config
        return policy
    if init_from is not None:
        policy = PhysDexPolicy.from_pretrained(init_from, embodiment=embodiment)
        diff = _dict_diff(policy.config.model_dict(), config.model_dict())
        if diff:
            raise PolicyError(
                f"--init-from {init_from}: the model config differs from the pretrained one at {diff[:4]}; "
                "keep the pretrained model sections (only train/loss/precision may change)"
            )
        if norm_stats == "recompute":
            policy.normalizer.set_stats(_norm_stats(train_set, config))
        policy.config = config
        return policy
    return PhysDexPolicy(config, _norm_stats(train_set, config), embodiment=embodiment)


def _norm_stats(train_set, config: PhysDexConfig) -> NormStats:
    tc = config.train
    return compute_norm_stats(train_set, tc.stats_samples, tc.seed, per_step=config.action_norm == "per_step")


def _dict_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys where two nested dicts differ."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _dict_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} vs {vb!r}")
    return out


def _restore_rng(state: dict, dist: Dist, seed: int, start: int) -> str:
    """Restore this rank's RNG from a checkpoint; reseed from (seed, rank, step) when the world
    size changed. Returns a note for the log."""
    rngs = state.get("rng") or []
    if len(rngs) == dist.world_size:
        torch.set_rng_state(rngs[dist.rank]["torch"])
        if "cuda" in rngs[dist.rank] and torch.cuda.is_available():
            torch.cuda.set_rng_state(rngs[dist.rank]["cuda"])
        return "rng restored"
    set_seed(rank_seed(seed + start, dist.rank))
    return f"world size {len(rngs)} -> {dist.world_size}: rng reseeded"


def _loader(train_set, tc, dist: Dist) -> DataLoader:
    sampler = DistributedSampler(
        train_set, num_replicas=dist.world_size, rank=dist.rank, shuffle=True, seed=tc.seed, drop_last=True
    )
    if len(sampler) < tc.batch_size:
        raise PolicyError(
            f"training split has {len(train_set)} chunks, {len(sampler)} per process over "
            f"{dist.world_size} process(es): fewer than train.batch_size={tc.batch_size}; "
            "lower the batch size or add data"
        )
    return DataLoader(
        train_set,
        batch_size=tc.batch_size,
        sampler=sampler,
        drop_last=True,
        num_workers=tc.num_workers,
        # spawn, not fork: forking a process that runs torch / OpenMP / codec threads can deadlock
        multiprocessing_context="spawn" if tc.num_workers > 0 else None,
        persistent_workers=tc.num_workers > 0,
        collate_fn=default_collate,
    )


def _grad_scaler(config: PhysDexConfig, device: torch.device):
    """A GradScaler for fp16 autocast (bf16 and fp32 need none)."""
    if config.precision != "fp16":
        return None
    return torch.amp.GradScaler(device.type)


def train(  # noqa: C901 - the training loop: resume, steps, logging and checkpoints share its state
    config: PhysDexConfig,
    dataset,
    out_dir: str | os.PathLike,
    train_indices: Sequence[int] | None = None,
    resume: bool = False,
    show_progress: bool = True,
    embodiment=None,
    on_log: Callable[[dict], None] | None = None,
    init_from: str | os.PathLike | None = None,
    norm_stats: str = "recompute",
) -> TrainResult:
    """Train a PhysDex policy on a chunk dataset (in every process of a launched run).

    Args:
        config: full config (``config.train`` drives the loop).
        dataset: ``torch.utils.data.Dataset`` of chunk dicts (``h2h.dataset.loader.ChunkDataset``).
        out_dir: output folder (see module docstring).
        train_indices: items used for training (default: all; see ``evaluate.episode_split``).
        resume: continue from ``out_dir``'s latest checkpoint (error when there is none).
        show_progress: rich progress bar on stderr (main process only).
        embodiment: robot for DS-HKC (default: ``config.embodiment``).
        on_log: called with each logged dict (main process only).
        init_from: post-training: start from the weights of this pretrained policy (a policy,
            checkpoint or run folder) with a new optimizer and LR schedule.
        norm_stats: with ``init_from``: ``recompute`` the normalisation stats on this dataset,
            or ``keep`` the pretrained ones.

    Returns:
        :class:`TrainResult`.
    """
    tc = config.train
    if resume and init_from is not None:
        raise PolicyError("--resume continues a run and --init-from starts a new one; pass only one")
    if norm_stats not in NORM_STATS_CHOICES:
        raise PolicyError(f"norm_stats={norm_stats!r} is not one of {NORM_STATS_CHOICES}")
    out_dir = Path(out_dir)
    cams = getattr(dataset, "cameras", None)
    if config.encoder.use_image and not config.encoder.cameras and cams:
        config = config.replace(encoder={"cameras": tuple(cams)})
    config = config.replace(encoder=resolve_encoder_config(config.encoder))
    dist = Dist.start()
    set_seed(tc.seed)  # identical model construction on every rank
    train_set = dataset if train_indices is None else Subset(dataset, list(train_indices))
    check_action_dim(config, train_set, embodiment)
    loader = _loader(train_set, tc, dist)

    # --- model, optimizer, (resume) ---------------------------------------------------------
    ckpt = latest_checkpoint(out_dir) if resume else None
    if resume and ckpt is None:
        raise PolicyError(f"--resume: no checkpoint under {out_dir / CKPT_DIR}; train without --resume first")
    init_dir = resolve_policy_dir(init_from) if init_from is not None else None
    policy = _build_policy(config, train_set, ckpt, init_dir, norm_stats, embodiment).to(dist.device)
    config = policy.config
    if dist.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        config.to_yaml(out_dir / "config.yaml")

    params = [p for p in policy.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=tc.lr, weight_decay=tc.weight_decay, betas=(0.9, 0.95))
    scaler = _grad_scaler(config, dist.device)
    model = dist.wrap(policy)
    ema = EMA(policy, tc.ema_decay) if tc.ema_decay else None  # after DDP's broadcast of rank 0
    start, history, note = 0, [], None
    set_seed(rank_seed(tc.seed, dist.rank))  # per-rank noise z0 and τ
    if ckpt is not None:
        state = torch.load(ckpt / "train_state.pt", weights_only=True)
        optimizer.load_state_dict(state["optimizer"])
        if scaler is not None and state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        start = int(state["step"])
        note = _restore_rng(state, dist, tc.seed, start)
        if ema is not None and (ckpt / "ema.safetensors").is_file():
            ema.shadow = {k: v.to(dist.device) for k, v in load_file(str(ckpt / "ema.safetensors")).items()}
        hist_path = out_dir / "history.json"
        if hist_path.is_file():
            history = [h for h in json.loads(hist_path.read_text()) if h["step"] <= start]
    if start >= tc.steps:
        raise PolicyError(
            f"checkpoint {ckpt} is already at step {start} >= train.steps={tc.steps}; raise train.steps"
        )
    writer = _tb_writer(out_dir) if dist.is_main else None

    # --- loop -------------------------------------------------------------------------------
    model.train()
    batches = _infinite(loader, first_epoch=start)
    samples_per_step = tc.batch_size * tc.grad_accum_steps * dist.world_size
    t0, n_samples = time.perf_counter(), 0
    with progress(disable=not (show_progress and dist.is_main)) as bar:
        task = bar.add_task("train", total=tc.steps, completed=start)
        for step in range(start, tc.steps):
            lr = get_lr(step, tc)
            for group in optimizer.param_groups:
                group["lr"] = lr
            logs = _optimizer_step(model, params, optimizer, scaler, batches, step, tc, dist)
            if ema is not None:
                ema.update(policy)
            n_samples += samples_per_step
            done = step + 1
            if done % tc.log_every == 0 or done == tc.steps:
                logs = dist.mean_logs(logs)  # every rank takes part
                if dist.is_main:
                    logs = {
                        "step": done,
                        "lr": optimizer.param_groups[0]["lr"],
                        **logs,
                        "samples_per_s": n_samples / max(time.perf_counter() - t0, 1e-9),
                        "world_size": dist.world_size,
                    }
                    if note:
                        logs["resume_note"], note = note, None
                    history.append(logs)
                    for k, v in logs.items():
                        if isinstance(v, int | float) and k != "step":
                            writer.add_scalar(k, v, done)
                    if on_log is not None:
                        on_log(logs)
            if done % tc.ckpt_every == 0 or done == tc.steps:
                rngs = dist.gather(_rng_state())  # every rank takes part
                if dist.is_main:
                    save_checkpoint(out_dir, policy, optimizer, done, ema, rngs, scaler)
                    _write_history(out_dir, history)
                dist.barrier()  # after the write: nobody reads a half-written checkpoint
            bar.update(task, advance=1)
    elapsed = time.perf_counter() - t0

    # --- final artefacts (main writes, then every rank waits for the write) ------------------
    policy_dir = out_dir / POLICY_DIR
    if dist.is_main:
        with atomic_dir(policy_dir) as tmp:
            policy.save_pretrained(tmp, state=ema.shadow if ema is not None else None)
        _write_history(out_dir, history)
        if history:
            plot_loss_curve(history, out_dir / "loss_curve.png")
        writer.close()
    dist.barrier()
    final_loss = float(history[-1]["loss/total"]) if history else float("nan")
    return TrainResult(
        out_dir,
        policy_dir,
        tc.steps,
        final_loss,
        n_samples / max(elapsed, 1e-9),
        history,
        dist.is_main,
        dist.world_size,
    )


def _tb_writer(out_dir: Path):
    from torch.utils.tensorboard import SummaryWriter  # imports tensorboard: main process only

    return SummaryWriter(str(out_dir / "tb"))


def _optimizer_step(model, params, optimizer, scaler, batches, step: int, tc, dist: Dist) -> dict:
    """One optimizer step over ``grad_accum_steps`` micro-batches; returns the mean logs."""
    n = tc.grad_accum_steps
    sums: dict[str, float] = {}
    for micro in range(n):
        batch = next(batches)
        with dist.no_sync(model, skip=micro < n - 1):
            loss, logs = model(batch, step=step)
            if not dist.all_true(bool(torch.isfinite(loss))):
                raise PolicyError(
                    f"loss became non-finite at step {step} (this rank: {loss.item()}); "
                    "lower train.lr or check the data"
                )
            scaled = loss / n
            (scaler.scale(scaled) if scaler is not None else scaled).backward()
        for k, v in logs.items():
            sums[k] = sums.get(k, 0.0) + float(v) / n
    if scaler is not None:
        scaler.unscale_(optimizer)
    if tc.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(params, tc.grad_clip)
    if scaler is not None:
        scaler.step(optimizer)
        scaler.update()
    else:
        optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    return sums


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
        embodiment = load_robot(None)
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
    """``h2h.dataset.loader.ChunkDataset`` for ``root`` with the policy's horizon, image size and
    cameras (``encoder.cameras``, or every camera of the dataset when empty; ``ds.cameras``).

    Raises:
        PolicyError: missing folder, a missing camera, or a state joint order other than the
            embodiment's.
    """
    if not Path(root).is_dir():
        raise PolicyError(f"dataset folder {root} does not exist; pass a LeRobot v3 dataset folder")
    if config.encoder.use_image:
        cams = list(config.encoder.cameras) or video_features(read_info(Path(root)))
        size = resolve_encoder_config(config.encoder).image_size
        try:
            ds = ChunkDataset(
                root,
                horizon=config.horizon,
                image_size=size,
                image_key=cams or None,
                n_obs_steps=config.n_obs_steps,
            )
        except DatasetError as err:
            raise PolicyError(f"{err}; set encoder.cameras to cameras the dataset has") from err
    else:
        ds = ChunkDataset(
            root, horizon=config.horizon, image_size=None, image_key=None, n_obs_steps=config.n_obs_steps
        )
    if embodiment is None:
        embodiment = load_robot(config.embodiment)
    check_joint_order(ds.info, embodiment)
    return ds
