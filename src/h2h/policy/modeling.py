"""``PhysDexPolicy``: VL encoder + flow-matching DiT + DS-HKC, LeRobot-style interface.

* ``forward(batch, step) -> (loss, loss_dict)`` for training;
* ``predict_action_chunk(obs) -> (B, H, 60)`` absolute joint targets [rad];
* ``select_action(obs) -> (B, 60)`` pops from a queue of the last chunk, re-planning every
  ``n_action_steps`` (call ``reset()`` at an episode start);
* ``save_pretrained(dir)`` / ``PhysDexPolicy.from_pretrained(dir)``: ``model.safetensors``
  (weights + normalisation stats) and ``config.yaml`` (the full :class:`PhysDexConfig`).

Batch / observation keys follow the chunk loader (``h2h.dataset.loader.ChunkDataset``):
``image`` (B, 3, H, W) float in [0, 1] (optional), ``instruction`` list[str], ``state``
(B, 60) [rad], ``actions`` (B, H, 60) future-relative [rad], ``action_is_pad`` (B, H) bool.

Normalisation (like LeRobot's processor, MEAN_STD): ``x_n = (x - mean) / std`` with the state
stats over frames and the action stats over the valid steps of relative chunks, per joint,
``std`` floored at ``STD_FLOOR``. The flow runs in the normalised action space; losses on
decoded joints and FK run in radians.
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from h2h.atomic import atomic_path
from h2h.errors import PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.dit import FlowDiT, euler_integrate
from h2h.policy.encoders import build_encoder
from h2h.policy.losses import (
    DSHKC,
    build_dshkc_fk,
    decode_absolute,
    flow_matching_loss,
    joint_losses,
    total_objective,
)

STD_FLOOR = 1e-3
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.yaml"


class NormStats(NamedTuple):
    """Per-joint normalisation statistics [rad] (numpy float32 arrays)."""

    state_mean: np.ndarray  # (S,)
    state_std: np.ndarray  # (S,)
    action_mean: np.ndarray  # (A,) over valid steps of relative chunks
    action_std: np.ndarray  # (A,)


def compute_norm_stats(dataset, max_samples: int = 2000, seed: int = 0) -> NormStats:
    """Estimate :class:`NormStats` from up to ``max_samples`` random items of a chunk dataset.

    Args:
        dataset: indexable, ``len()``-able; items are dicts with ``state`` (S,), ``actions``
            (H, A) relative, ``action_is_pad`` (H,).
    """
    n = len(dataset)
    if n == 0:
        raise PolicyError("cannot compute normalisation stats of an empty dataset")
    rng = np.random.default_rng(seed)
    idx = rng.choice(n, size=min(n, max_samples), replace=False)
    get = _no_image_getter(dataset)
    states, acts = [], []
    for i in idx:
        item = get(int(i))
        states.append(np.asarray(item["state"], dtype=np.float64))
        pad = np.asarray(item["action_is_pad"], dtype=bool)
        acts.append(np.asarray(item["actions"], dtype=np.float64)[~pad])  # (h_valid, A)
    s = np.stack(states)  # (N, S)
    a = np.concatenate(acts)  # (sum h_valid, A)
    if not np.isfinite(s).all() or not np.isfinite(a).all():
        raise PolicyError("dataset has non-finite state or action values; clean the labels first")
    f32 = np.float32
    return NormStats(
        s.mean(0).astype(f32),
        np.maximum(s.std(0), STD_FLOOR).astype(f32),
        a.mean(0).astype(f32),
        np.maximum(a.std(0), STD_FLOOR).astype(f32),
    )


def _no_image_getter(dataset):
    """``i -> item`` that skips image decoding for ``h2h.dataset.loader.ChunkDataset`` (and Subsets of it)."""
    base, remap = dataset, None
    if hasattr(dataset, "indices") and hasattr(dataset, "dataset"):  # torch.utils.data.Subset
        base, remap = dataset.dataset, list(dataset.indices)
    reader = getattr(base, "reader", None)
    if reader is None or not hasattr(reader, "sample"):
        return dataset.__getitem__
    return lambda i: reader.sample(remap[i] if remap is not None else i, with_image=False)


class Normalizer(nn.Module):
    """MEAN_STD normalisation of state and relative actions; stats live in (saved) buffers."""

    def __init__(self, state_dim: int, action_dim: int, stats: NormStats | None = None):
        super().__init__()
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("action_mean", torch.zeros(action_dim))
        self.register_buffer("action_std", torch.ones(action_dim))
        if stats is not None:
            self.set_stats(stats)

    def set_stats(self, stats: NormStats) -> None:
        for name in NormStats._fields:
            buf = getattr(self, name)
            val = torch.as_tensor(np.asarray(getattr(stats, name)), dtype=buf.dtype)
            if val.shape != buf.shape:
                raise PolicyError(
                    f"norm stat {name} has shape {tuple(val.shape)}, expected {tuple(buf.shape)}"
                )
            buf.copy_(val)

    def state(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self.state_mean) / self.state_std

    def action(self, a: torch.Tensor) -> torch.Tensor:
        return (a - self.action_mean) / self.action_std

    def unaction(self, a_n: torch.Tensor) -> torch.Tensor:
        return a_n * self.action_std + self.action_mean


class PhysDexPolicy(nn.Module):
    """PhysDex action head.

    Args:
        config: full config.
        stats: normalisation stats (None keeps identity stats; ``from_pretrained`` loads them).
        embodiment: robot for DS-HKC; None loads PrimeU lazily when FK is first needed.
    """

    def __init__(self, config: PhysDexConfig, stats: NormStats | None = None, embodiment=None):
        super().__init__()
        self.config = config
        d = config.dit.d_model
        self.normalizer = Normalizer(config.action_dim, config.action_dim, stats)
        self.encoder = build_encoder(config.encoder, d)
        self.dit = FlowDiT(config.dit, config.horizon, config.action_dim, config.action_dim)
        self._embodiment = embodiment
        self._aux: dict[str, Any] = {}  # DS-HKC module, kept out of the state dict
        self._queue: deque[torch.Tensor] = deque()

    # --- helpers ----------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.normalizer.state_mean.device

    def dshkc(self) -> DSHKC:
        """DS-HKC module on this policy's device (built once, float32)."""
        mod = self._aux.get("dshkc")
        if mod is None or mod.lower.device != self.device:
            fk, lower, upper = build_dshkc_fk(self._embodiment, torch.float32, self.device)
            mod = DSHKC(fk, lower, upper, self.config.loss.lambda_R)
            self._aux["dshkc"] = mod
        return mod

    def _inputs(self, batch: dict[str, Any]) -> tuple[torch.Tensor | None, list[str], torch.Tensor]:
        dev = self.device
        image = batch.get("image")
        if image is not None:
            image = torch.as_tensor(image, device=dev)
            image = image.float() / 255.0 if image.dtype == torch.uint8 else image.float()
            if image.ndim == 3:
                image = image.unsqueeze(0)
        if not self.config.encoder.use_image:
            image = None
        state = torch.as_tensor(batch["state"], device=dev).float()
        if state.ndim == 1:
            state = state.unsqueeze(0)
        if state.shape[-1] != self.config.action_dim:
            raise PolicyError(
                f"state has {state.shape[-1]} joints, the policy expects {self.config.action_dim}"
            )
        instr = batch.get("instruction", "")
        instructions = [instr] * state.shape[0] if isinstance(instr, str) else [str(s) for s in instr]
        if len(instructions) != state.shape[0]:
            raise PolicyError(f"{len(instructions)} instructions for a batch of {state.shape[0]} states")
        return image, instructions, state

    def _sample_tau(self, n: int) -> torch.Tensor:
        if self.config.loss.tau_sampling == "beta":
            # π0-style: τ = 1 - 0.999 * Beta(1.5, 1) sample, i.e. more weight near the noise end τ→0.
            beta = torch.distributions.Beta(torch.tensor(1.5), torch.tensor(1.0)).sample((n,))
            return (1.0 - 0.999 * beta).clamp(0.0, 1.0).to(self.device)
        return torch.rand(n, device=self.device)

    # --- training ---------------------------------------------------------------------------
    def forward(self, batch: dict[str, Any], step: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss (Eq. ``total_objective``) and its logged terms."""
        cfg = self.config
        image, instructions, state = self._inputs(batch)
        a_star = torch.as_tensor(batch["actions"], device=self.device).float()  # (B, H, A)
        if a_star.shape[1:] != (cfg.horizon, cfg.action_dim):
            raise PolicyError(
                f"actions have shape {tuple(a_star.shape[1:])}, the policy expects "
                f"({cfg.horizon}, {cfg.action_dim}); set horizon to the loader's horizon"
            )
        pad = batch.get("action_is_pad")
        valid = (
            ~torch.as_tensor(pad, device=self.device).bool()
            if pad is not None
            else torch.ones(a_star.shape[:2], dtype=torch.bool, device=self.device)
        )  # (B, H)
        B = state.shape[0]

        ctx = self.encoder(image, instructions)  # (B, N, d)
        s_n = self.normalizer.state(state)  # (B, A)
        a_n = self.normalizer.action(a_star)  # (B, H, A)
        z0 = torch.randn_like(a_n)
        tau = self._sample_tau(B)  # (B,)
        t = tau.view(B, 1, 1)
        z_tau = (1 - t) * z0 + t * a_n
        v = self.dit(z_tau, tau, s_n, ctx)  # (B, H, A)
        fm = flow_matching_loss(v, z0, a_n, valid)

        a_hat = self.normalizer.unaction(z_tau + (1 - t) * v)  # (B, H, A) [rad], one-step estimate
        q_hat = decode_absolute(state, a_hat)
        q_star = decode_absolute(state, a_star)
        joint = joint_losses(q_hat, q_star, state, valid)
        terms = None
        if cfg.loss.dshkc:
            terms = self.dshkc()(q_hat, q_star, valid)
        return total_objective(fm, joint, terms, cfg.loss, step)

    # --- inference --------------------------------------------------------------------------
    @torch.no_grad()
    def predict_action_chunk(
        self,
        obs: dict[str, Any],
        noise: torch.Tensor | None = None,
        num_steps: int | None = None,
        relative: bool = False,
    ) -> torch.Tensor:
        """Integrate the flow from noise to a chunk.

        Args:
            obs: ``image`` (optional), ``instruction`` (str or list), ``state`` (60,) or (B, 60).
            noise: (B, H, A) start z0 (default: standard normal).
            num_steps: Euler steps (default ``config.num_inference_steps``).
            relative: True returns the future-relative chunk Â instead of q_t + Â.

        Returns:
            (B, H, A) joints [rad]: absolute targets q̂_{t+1..t+H} (or relative offsets).
        """
        was_training = self.training
        self.eval()
        image, instructions, state = self._inputs(obs)
        B = state.shape[0]
        ctx = self.encoder(image, instructions)  # (B, N, d) computed once per chunk
        s_n = self.normalizer.state(state)
        if noise is None:
            noise = torch.randn(B, self.config.horizon, self.config.action_dim, device=self.device)
        z1 = euler_integrate(
            lambda z, tau: self.dit(z, tau, s_n, ctx),
            noise.to(self.device).float(),
            num_steps or self.config.num_inference_steps,
        )
        a_hat = self.normalizer.unaction(z1)  # (B, H, A) [rad]
        self.train(was_training)
        return a_hat if relative else decode_absolute(state, a_hat)

    def reset(self) -> None:
        """Forget the queued actions (call at an episode start)."""
        self._queue.clear()

    @torch.no_grad()
    def select_action(self, obs: dict[str, Any]) -> torch.Tensor:
        """Next absolute joint target (B, A); re-plans every ``n_action_steps`` calls."""
        if not self._queue:
            chunk = self.predict_action_chunk(obs)  # (B, H, A)
            self._queue.extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
        return self._queue.popleft()

    # --- persistence ------------------------------------------------------------------------
    def save_pretrained(
        self, directory: str | os.PathLike, extra: dict[str, torch.Tensor] | None = None
    ) -> Path:
        """Write ``model.safetensors`` + ``config.yaml`` into ``directory`` (atomically per file)."""
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        for k, v in (extra or {}).items():
            tensors[k] = v.detach().cpu().contiguous()
        with atomic_path(directory / WEIGHTS_FILE) as tmp:
            save_file(tensors, str(tmp), metadata={"format": "pt", "h2h": "physdex/1"})
        self.config.to_yaml(directory / CONFIG_FILE)
        return directory

    @classmethod
    def from_pretrained(
        cls,
        directory: str | os.PathLike,
        embodiment=None,
        device: str | torch.device = "cpu",
        weights: str = WEIGHTS_FILE,
    ) -> PhysDexPolicy:
        """Load a policy saved by :meth:`save_pretrained` (or a training checkpoint folder)."""
        from safetensors.torch import load_file

        directory = Path(directory)
        if not (directory / CONFIG_FILE).is_file() or not (directory / weights).is_file():
            raise PolicyError(f"{directory} is not a PhysDex checkpoint (needs {CONFIG_FILE} and {weights})")
        config = PhysDexConfig.from_yaml(directory / CONFIG_FILE)
        policy = cls(config, embodiment=embodiment)
        state = load_file(str(directory / weights))
        own = policy.state_dict()
        missing = sorted(set(own) - set(state))
        if missing:
            raise PolicyError(
                f"checkpoint {directory} lacks weights {missing[:5]}...; it does not match its config"
            )
        policy.load_state_dict({k: state[k] for k in own}, strict=True)
        return policy.to(device)
