"""Process topology of a training run: one process, or data parallel under ``accelerate launch``
or ``torchrun`` (the launcher's ``RANK`` / ``WORLD_SIZE`` / ``MASTER_ADDR`` environment).

:class:`Dist` wraps ``accelerate.Accelerator`` for what it does well (process group, device per
rank, DDP wrapping) and keeps the rest explicit in the training loop: the LR schedule counts
optimizer steps, data is sharded by a ``DistributedSampler``, only the main process writes, and
every write is followed by a barrier so no rank reads a folder that is still being written.

On CPU the process group is gloo. ``accelerate launch --multi_gpu --num_processes 2`` and
``torchrun --nproc_per_node 2`` both give 2 CPU processes on a machine without a GPU.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as tdist
from accelerate import Accelerator

RANK_SEED_STRIDE = 1_000_003  # rank r draws noise z0 and τ from seed + r * stride


def rank_seed(seed: int, rank: int) -> int:
    """Seed of rank ``rank``'s noise / τ stream (rank 0 keeps ``seed``: a 1-process run is unchanged)."""
    return int(seed) + RANK_SEED_STRIDE * int(rank)


@dataclass
class Dist:
    """Rank, world size and device of this process, and the collectives the loop needs."""

    accelerator: Accelerator

    @classmethod
    def start(cls) -> Dist:
        """Join the launcher's process group (a single process when there is no launcher)."""
        return cls(Accelerator(cpu=not torch.cuda.is_available()))

    @property
    def rank(self) -> int:
        return int(self.accelerator.process_index)

    @property
    def world_size(self) -> int:
        return int(self.accelerator.num_processes)

    @property
    def is_main(self) -> bool:
        return bool(self.accelerator.is_main_process)

    @property
    def device(self) -> torch.device:
        return self.accelerator.device

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        """DDP-wrapped model (the model itself in a single process), on this rank's device."""
        return self.accelerator.prepare_model(model)

    def barrier(self) -> None:
        self.accelerator.wait_for_everyone()

    def all_true(self, flag: bool) -> bool:
        """True when ``flag`` holds on every rank (every rank must call this)."""
        if not self.distributed:
            return bool(flag)
        t = torch.tensor([1.0 if flag else 0.0], device=self.device)
        tdist.all_reduce(t, op=tdist.ReduceOp.MIN)
        return bool(t.item() > 0.5)

    def mean_logs(self, logs: dict[str, float]) -> dict[str, float]:
        """Mean of each logged value over ranks (same keys on every rank)."""
        if not self.distributed or not logs:
            return logs
        keys = sorted(logs)
        t = torch.tensor([float(logs[k]) for k in keys], dtype=torch.float64, device=self.device)
        tdist.all_reduce(t, op=tdist.ReduceOp.SUM)
        return {k: float(v) / self.world_size for k, v in zip(keys, t.tolist(), strict=True)}

    def gather(self, obj: Any) -> list[Any]:
        """``obj`` of every rank, in rank order."""
        if not self.distributed:
            return [obj]
        out: list[Any] = [None] * self.world_size
        tdist.all_gather_object(out, obj)
        return out

    @contextlib.contextmanager
    def no_sync(self, model: torch.nn.Module, skip: bool) -> Iterator[None]:
        """Skip DDP's gradient all-reduce for an accumulation micro-batch when ``skip``."""
        if skip and self.distributed and hasattr(model, "no_sync"):
            with model.no_sync():
                yield
        else:
            yield


def shutdown() -> None:
    """Leave the process group (end of a launched run); a no-op in a single process."""
    if tdist.is_available() and tdist.is_initialized():
        tdist.destroy_process_group()
