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
stats over frames and the action stats over the valid steps of relative chunks, per joint
(``action_norm: per_joint``, stats (A,)) or per chunk step and joint (``per_step``, stats
(H, A)), ``std`` floored at ``STD_FLOOR``. The flow runs in the normalised action space; losses on
decoded joints and FK run in radians.
"""

from __future__ import annotations

import contextlib
import os
from collections import deque
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from h2h.atomic import atomic_path
from h2h.embodiment import load_robot
from h2h.errors import PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.dit import FlowDiT, euler_integrate
from h2h.policy.encoders import build_encoder, resolve_encoder_config
from h2h.policy.losses import (
    DSHKC,
    build_dshkc_fk,
    decode_absolute,
    flow_matching_loss,
    fp32_region,
    joint_losses,
    total_objective,
)

STD_FLOOR = 1e-3
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.yaml"
AUTOCAST_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}


def resolve_policy_dir(path: str | os.PathLike) -> Path:
    """A policy folder, a checkpoint folder, or a run folder (``OUT`` of ``h2h train``) -> the
    folder holding ``config.yaml`` + ``model.safetensors``."""
    path = Path(path)
    if (path / CONFIG_FILE).is_file() and (path / WEIGHTS_FILE).is_file():
        return path
    if (path / "policy" / WEIGHTS_FILE).is_file():
        return path / "policy"
    raise PolicyError(
        f"{path} is neither a PhysDex policy folder (config.yaml + model.safetensors) nor a "
        "training run folder with policy/; pass the OUT folder of `h2h train`"
    )


class NormStats(NamedTuple):
    """Per-joint normalisation statistics [rad] (numpy float32 arrays)."""

    state_mean: np.ndarray  # (S,)
    state_std: np.ndarray  # (S,)
    action_mean: np.ndarray  # (A,) over valid steps of relative chunks, or (H, A) per step
    action_std: np.ndarray  # (A,) or (H, A)
    past_delta_std: np.ndarray | None = None  # (K, S): std of q_t - q_{t-K+k} (n_obs_steps > 1)


def compute_norm_stats(
    dataset, max_samples: int = 2000, seed: int = 0, per_step: bool = False
) -> NormStats:
    """Estimate :class:`NormStats` from up to ``max_samples`` random items of a chunk dataset.

    Args:
        dataset: indexable, ``len()``-able; items are dicts with ``state`` (S,), ``actions``
            (H, A) relative, ``action_is_pad`` (H,).
        per_step: action stats per chunk step (H, A) instead of per joint (A,); a step without
            any valid sample takes the per-joint stats.
    """
    n = len(dataset)
    if n == 0:
        raise PolicyError("cannot compute normalisation stats of an empty dataset")
    rng = np.random.default_rng(seed)
    idx = rng.choice(n, size=min(n, max_samples), replace=False)
    get = _no_image_getter(dataset)
    states, chunks, valids, deltas = [], [], [], []
    for i in idx:
        item = get(int(i))
        states.append(np.asarray(item["state"], dtype=np.float64))
        chunks.append(np.asarray(item["actions"], dtype=np.float64))  # (H, A)
        valids.append(~np.asarray(item["action_is_pad"], dtype=bool))  # (H,)
        if "past_states" in item:
            deltas.append(states[-1][None] - np.asarray(item["past_states"], dtype=np.float64))  # (K, S)
    s = np.stack(states)  # (N, S)
    chunk, valid = np.stack(chunks), np.stack(valids)  # (N, H, A), (N, H)
    a = chunk[valid]  # (sum h_valid, A)
    if not np.isfinite(s).all() or not np.isfinite(a).all():
        raise PolicyError("dataset has non-finite state or action values; clean the labels first")
    f32 = np.float32
    past = np.maximum(np.stack(deltas).std(0), STD_FLOOR).astype(f32) if deltas else None  # (K, S)
    a_mean, a_std = a.mean(0), a.std(0)  # (A,)
    if per_step:
        a_mean, a_std = _per_step_stats(chunk, valid, a_mean, a_std)  # (H, A)
    return NormStats(
        s.mean(0).astype(f32),
        np.maximum(s.std(0), STD_FLOOR).astype(f32),
        a_mean.astype(f32),
        np.maximum(a_std, STD_FLOOR).astype(f32),
        past,
    )


def _per_step_stats(
    chunk: np.ndarray, valid: np.ndarray, mean: np.ndarray, std: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of ``chunk (N, H, A)`` over its valid samples ``(N, H)``, per step (H, A);
    steps without a valid sample keep the per-joint ``mean``/``std`` (A,)."""
    w = valid[..., None].astype(np.float64)  # (N, H, 1)
    n = w.sum(0)  # (H, 1)
    m = np.where(n > 0, (w * chunk).sum(0) / np.maximum(n, 1), mean)  # (H, A)
    var = (w * (chunk - m) ** 2).sum(0) / np.maximum(n, 1)
    return m, np.where(n > 0, np.sqrt(var), std)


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
    """MEAN_STD normalisation of state and relative actions, and scaling of the observed state
    differences ``q_t - q_{t-k}`` (``n_past`` > 0); stats live in (saved) buffers."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        stats: NormStats | None = None,
        n_past: int = 0,
        horizon: int | None = None,
    ):
        """``horizon`` given: per-step action stats (H, A), else per joint (A,)."""
        super().__init__()
        a_shape = (action_dim,) if horizon is None else (horizon, action_dim)
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))
        self.register_buffer("action_mean", torch.zeros(a_shape))
        self.register_buffer("action_std", torch.ones(a_shape))
        self.n_past = n_past
        if n_past > 0:
            self.register_buffer("past_delta_std", torch.ones(n_past, state_dim))
        if stats is not None:
            self.set_stats(stats)

    def set_stats(self, stats: NormStats) -> None:
        for name in NormStats._fields:
            if name == "past_delta_std" and self.n_past == 0:
                continue
            if getattr(stats, name) is None:
                raise PolicyError(
                    f"norm stats lack {name}: compute them on a dataset with past_states "
                    f"(n_obs_steps = {self.n_past + 1})"
                )
            buf = getattr(self, name)
            val = torch.as_tensor(np.asarray(getattr(stats, name)), dtype=buf.dtype)
            if val.shape != buf.shape:
                raise PolicyError(
                    f"norm stat {name} has shape {tuple(val.shape)}, expected {tuple(buf.shape)}"
                )
            buf.copy_(val)

    def state(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self.state_mean) / self.state_std

    def observation(self, s: torch.Tensor, past: torch.Tensor | None) -> torch.Tensor:
        """DiT state input: normalised q_t (B, S), then the scaled differences to the K past
        states ``(q_t - q_{t-k}) / std`` (B, K*S)."""
        s_n = self.state(s)
        if self.n_past == 0:
            return s_n
        d = (s.unsqueeze(1) - past) / self.past_delta_std  # (B, K, S)
        return torch.cat([s_n, d.flatten(1)], dim=-1)  # (B, (1+K) S)

    def action(self, a: torch.Tensor) -> torch.Tensor:
        return (a - self.action_mean) / self.action_std

    def unaction(self, a_n: torch.Tensor) -> torch.Tensor:
        return a_n * self.action_std + self.action_mean


class PhysDexPolicy(nn.Module):
    """PhysDex action head.

    Args:
        config: full config.
        stats: normalisation stats (None keeps identity stats; ``from_pretrained`` loads them).
        embodiment: robot for DS-HKC; None loads ``config.embodiment`` when FK is first needed.
    """

    def __init__(self, config: PhysDexConfig, stats: NormStats | None = None, embodiment=None):
        super().__init__()
        config = config.replace(encoder=resolve_encoder_config(config.encoder))
        self.config = config
        d = config.dit.d_model
        n_past = config.n_obs_steps - 1
        per_step = config.horizon if config.action_norm == "per_step" else None
        self.normalizer = Normalizer(config.action_dim, config.action_dim, stats, n_past, per_step)
        self.encoder = build_encoder(config.encoder, d)
        sha = getattr(self.encoder, "backbone_sha256", None)  # a frozen backbone, stored by reference
        if sha is not None:
            config = self.config = config.replace(encoder={"hf_model_sha256": sha})
        self.dit = FlowDiT(config.dit, config.horizon, config.action_dim, config.action_dim * (1 + n_past))
        self._embodiment = embodiment
        self._aux: dict[str, Any] = {}  # DS-HKC module, kept out of the state dict
        self._queue: deque[torch.Tensor] = deque()
        self._past: deque[torch.Tensor] = deque(maxlen=max(n_past, 1))  # select_action's observed states

    # --- helpers ----------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.normalizer.state_mean.device

    @property
    def embodiment(self):  # noqa: ANN201 - h2h.embodiment.Embodiment
        """The robot of this policy: the one given, else ``config.embodiment`` (resolved once)."""
        if self._embodiment is None:
            self._embodiment = load_robot(self.config.embodiment)
        return self._embodiment

    def dshkc(self) -> DSHKC:
        """DS-HKC module on this policy's device (built once, float32)."""
        mod = self._aux.get("dshkc")
        if mod is None or mod.lower.device != self.device:
            fk, lower, upper = build_dshkc_fk(self.embodiment, torch.float32, self.device)
            mod = DSHKC(fk, lower, upper, self.config.loss.lambda_R)
            self._aux["dshkc"] = mod
        return mod

    def _images(self, batch: dict[str, Any], n: int) -> torch.Tensor | None:
        """``images (B, V, 3, H, W)`` float in [0, 1] from the batch's ``images`` (B, V, 3, H, W)
        or single-view ``image`` (B, 3, H, W); None for a text-only encoder."""
        if not self.config.encoder.use_image:
            return None
        img = batch.get("images")
        if img is None and batch.get("image") is not None:
            img = torch.as_tensor(batch["image"])
            img = img.unsqueeze(-4)  # (..., 1, 3, H, W): one view
        if img is None:
            return None
        img = torch.as_tensor(img, device=self.device)
        img = img.float() / 255.0 if img.dtype == torch.uint8 else img.float()
        if img.ndim == 4:  # one sample (V, 3, H, W)
            img = img.unsqueeze(0)
        cams = self.config.encoder.cameras
        if img.ndim != 5 or img.shape[0] != n or img.shape[1] != len(cams) or img.shape[2] != 3:
            raise PolicyError(
                f"images have shape {tuple(img.shape)}; the policy expects (B={n}, V={len(cams)}, 3, H, W) "
                f"for its cameras {list(cams)}"
            )
        return img

    def _past_states(self, batch: dict[str, Any], state: torch.Tensor) -> torch.Tensor | None:
        """(B, K, S) past states q_{t-K..t-1} for ``n_obs_steps`` > 1 (None otherwise)."""
        k = self.config.n_obs_steps - 1
        if k == 0:
            return None
        past = batch.get("past_states")
        if past is None:
            raise PolicyError(
                f"this policy observes {k + 1} states (n_obs_steps) but the batch has no 'past_states' "
                f"({k}, {self.config.action_dim}); load the dataset with n_obs_steps={k + 1}"
            )
        past = torch.as_tensor(past, device=self.device).float()
        past = past.unsqueeze(0) if past.ndim == 2 else past
        if past.shape != (state.shape[0], k, state.shape[1]):
            raise PolicyError(
                f"past_states have shape {tuple(past.shape)}, expected {(state.shape[0], k, state.shape[1])}"
            )
        return past

    def _inputs(self, batch: dict[str, Any]) -> tuple[torch.Tensor | None, list[str], torch.Tensor]:
        state = torch.as_tensor(batch["state"], device=self.device).float()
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
        return self._images(batch, state.shape[0]), instructions, state

    def autocast(self) -> contextlib.AbstractContextManager:
        """``config.precision`` autocast for the encoder and the DiT (a no-op for fp32)."""
        dtype = AUTOCAST_DTYPES.get(self.config.precision)
        if dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=dtype)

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

        s_n = self.normalizer.observation(state, self._past_states(batch, state))  # (B, (1+K) A)
        a_n = self.normalizer.action(a_star)  # (B, H, A)
        z0 = torch.randn_like(a_n)
        tau = self._sample_tau(B)  # (B,)
        t = tau.view(B, 1, 1)
        z_tau = (1 - t) * z0 + t * a_n
        with self.autocast():
            ctx = self.encoder(image, instructions)  # (B, N, d) tokens + mask
            v = self.dit(z_tau, tau, s_n, ctx.tokens, ctx.mask)  # (B, H, A)
        with fp32_region():  # every loss, and the FK inside DS-HKC, in float32
            v = v.float()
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
        s_n = self.normalizer.observation(state, self._past_states(obs, state))
        if noise is None:
            noise = torch.randn(B, self.config.horizon, self.config.action_dim, device=self.device)
        with self.autocast():
            ctx = self.encoder(image, instructions)  # (B, N, d) computed once per chunk
        z1 = euler_integrate(  # the state z stays float32; each velocity is computed in autocast
            lambda z, tau: self._velocity(z, tau, s_n, ctx),
            noise.to(self.device).float(),
            num_steps or self.config.num_inference_steps,
        )
        a_hat = self.normalizer.unaction(z1)  # (B, H, A) [rad]
        self.train(was_training)
        return a_hat if relative else decode_absolute(state, a_hat)

    def _velocity(self, z, tau, s_n, ctx) -> torch.Tensor:
        with self.autocast():
            return self.dit(z, tau, s_n, ctx.tokens, ctx.mask).float()

    def reset(self) -> None:
        """Forget the queued actions and observed states (call at an episode start)."""
        self._queue.clear()
        self._past.clear()

    @torch.no_grad()
    def select_action(self, obs: dict[str, Any]) -> torch.Tensor:
        """Next absolute joint target (B, A); re-plans every ``n_action_steps`` calls.

        With ``n_obs_steps`` > 1 and no ``past_states`` in ``obs``, the states seen by earlier
        calls since :meth:`reset` are used (the first one repeated before the start, as in training).
        """
        k = self.config.n_obs_steps - 1
        state = torch.as_tensor(obs["state"]).float()
        state = state.unsqueeze(0) if state.ndim == 1 else state
        if k > 0 and "past_states" not in obs:
            hist = list(self._past) or [state]
            past = [hist[0]] * (k - len(hist)) + hist[-k:]
            obs = {**obs, "past_states": torch.stack(past, dim=1)}  # (B, K, A)
        if k > 0:
            self._past.append(state)
        if not self._queue:
            chunk = self.predict_action_chunk(obs)  # (B, H, A)
            self._queue.extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
        return self._queue.popleft()

    # --- persistence ------------------------------------------------------------------------
    def saved_state_dict(self) -> dict[str, torch.Tensor]:
        """The tensors a checkpoint stores: everything but a frozen backbone stored by reference."""
        skip = self.encoder.by_reference_prefix()
        sd = self.state_dict()
        if skip is None:
            return sd
        return {k: v for k, v in sd.items() if not k.startswith(f"encoder.{skip}")}

    def save_pretrained(
        self, directory: str | os.PathLike, state: dict[str, torch.Tensor] | None = None
    ) -> Path:
        """Write ``model.safetensors`` + ``config.yaml`` into ``directory`` (atomically per file).

        Args:
            state: tensors to write instead of this policy's (e.g. the EMA shadow, same keys as
                :meth:`saved_state_dict`).
        """
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = self.saved_state_dict() if state is None else state
        tensors = {k: v.detach().cpu().contiguous() for k, v in state.items()}
        with atomic_path(directory / WEIGHTS_FILE) as tmp:
            save_file(tensors, str(tmp), metadata={"format": "pt", "h2h": "physdex/1"})
        self.config.to_yaml(directory / CONFIG_FILE)
        return directory

    def load_saved_state_dict(self, state: dict[str, torch.Tensor], source: str = "checkpoint") -> None:
        """Load tensors written by :meth:`save_pretrained` (all of :meth:`saved_state_dict`'s keys)."""
        own = self.saved_state_dict()
        missing = sorted(set(own) - set(state))
        if missing:
            raise PolicyError(f"{source} lacks weights {missing[:5]}...; it does not match its config")
        bad = [k for k in own if tuple(own[k].shape) != tuple(state[k].shape)]
        if bad:
            raise PolicyError(
                f"{source}: weight {bad[0]} has shape {tuple(state[bad[0]].shape)}, the config builds "
                f"{tuple(own[bad[0]].shape)}"
            )
        self.load_state_dict({k: state[k] for k in own}, strict=False)

    @classmethod
    def from_pretrained(
        cls,
        directory: str | os.PathLike,
        embodiment=None,
        device: str | torch.device = "cpu",
        weights: str = WEIGHTS_FILE,
    ) -> PhysDexPolicy:
        """Load a policy saved by :meth:`save_pretrained` (a policy, checkpoint or run folder).

        A frozen backbone is loaded from its reference (``encoder.hf_model``) and must still have
        the hash recorded at training time.
        """
        from safetensors.torch import load_file

        directory = Path(directory)
        if not (directory / weights).is_file() and (directory / "policy" / WEIGHTS_FILE).is_file():
            directory = directory / "policy"  # a run folder (OUT of `h2h train`)
        if not (directory / CONFIG_FILE).is_file() or not (directory / weights).is_file():
            raise PolicyError(f"{directory} is not a PhysDex checkpoint (needs {CONFIG_FILE} and {weights})")
        config = PhysDexConfig.from_yaml(directory / CONFIG_FILE)
        policy = cls(config, embodiment=embodiment)
        policy.load_saved_state_dict(load_file(str(directory / weights)), source=f"checkpoint {directory}")
        return policy.to(device)
