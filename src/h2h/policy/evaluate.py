"""Held-out evaluation of a PhysDex policy: joint MAE, wrist position/rotation and fingertip errors.

For each held-out chunk the policy integrates the flow from a fixed-seed noise chunk, and the
decoded absolute joints ``q̂_{t+h}`` are compared with the labels ``q*_{t+h}`` over the valid
(non-padded) steps:

* ``joint_mae_deg = mean_{h,j} |q̂ - q*|`` (also in rad);
* ``wrist_pos_mm = mean_{h,wrist} ||W(q̂) - W(q*)||``;
* ``wrist_rot_deg = mean_{h,wrist} arccos((tr(R(q̂)ᵀ R(q*)) - 1) / 2)`` (geodesic angle);
* ``fingertip_mm = mean_{h,tip} ||P(q̂) - P(q*)||``;

with FK in float64 through the same DS-HKC sites as training.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from h2h.errors import PolicyError
from h2h.policy.losses import WRIST_SITES, build_dshkc_fk, decode_absolute


@dataclass(frozen=True)
class PolicyEval:
    """Held-out metrics (means over valid steps of all evaluated chunks)."""

    n_chunks: int
    n_steps: int
    joint_mae_rad: float
    joint_mae_deg: float
    wrist_pos_mm: float
    wrist_rot_deg: float
    fingertip_mm: float
    num_inference_steps: int

    def to_dict(self) -> dict:
        return asdict(self)


class HoldStateReference:
    """Reference predictor, not a model: every future step repeats the current state (Â = 0).

    Evaluated with :func:`evaluate_policy` like a policy, its errors say how far the held-out
    chunks move, which puts a policy's errors in scale (a policy must beat holding still).
    """

    def __init__(self, config):
        self.config = config

    def predict_action_chunk(self, obs: dict, noise=None, num_steps=None) -> torch.Tensor:
        state = torch.as_tensor(obs["state"], dtype=torch.float32)  # (B, 60)
        return state[:, None, :].expand(-1, self.config.horizon, -1).clone()  # (B, H, 60)


def _collate(items: list[dict]) -> dict:
    from torch.utils.data import default_collate

    return default_collate(items)


def episode_split(dataset, val_episodes: int) -> tuple[list[int], list[int]]:
    """Split item indices by episode: the last ``val_episodes`` episodes are held out.

    Uses ``dataset.episode_indices`` (per-item episode index array) when the dataset has it,
    else reads ``episode_index`` from every item. Items whose state is a failed label frame
    (``ChunkReader.failed``) are left out of both splits.
    """
    ep = getattr(dataset, "episode_indices", None)
    if ep is None and hasattr(dataset, "reader"):  # h2h.dataset.loader.ChunkDataset
        ep = getattr(dataset.reader, "episode_index", None)
    if ep is None:
        ep = [int(dataset[i]["episode_index"]) for i in range(len(dataset))]
    ep = np.asarray(ep, dtype=np.int64)
    episodes = np.unique(ep)
    if val_episodes <= 0:
        return list(range(len(ep))), []
    if len(episodes) <= val_episodes:
        raise PolicyError(
            f"dataset has {len(episodes)} episode(s); cannot hold out {val_episodes} and still "
            "train; add episodes or set train.val_episodes lower"
        )
    held = set(episodes[-val_episodes:].tolist())
    failed = getattr(getattr(dataset, "reader", None), "failed", None)
    usable = np.ones(len(ep), bool) if failed is None else ~np.asarray(failed, bool)
    train_idx = [i for i, e in enumerate(ep) if int(e) not in held and usable[i]]
    val_idx = [i for i, e in enumerate(ep) if int(e) in held and usable[i]]
    return train_idx, val_idx


@torch.no_grad()
def evaluate_policy(
    policy,
    dataset,
    indices: Sequence[int] | None = None,
    batch_size: int = 32,
    num_steps: int | None = None,
    seed: int = 0,
    max_chunks: int | None = None,
    embodiment=None,
) -> PolicyEval:
    """Evaluate ``policy`` on chunks ``indices`` of ``dataset`` (all when None).

    Args:
        policy: a ``PhysDexPolicy``.
        dataset: chunk dataset (items as in :mod:`h2h.policy.modeling`).
        indices: item indices to evaluate (e.g. the held-out episodes of :func:`episode_split`).
        num_steps: Euler steps (default: the policy's config).
        seed: seed of the start noise (fixed so variants are compared on the same noise).
        max_chunks: evaluate at most this many chunks (evenly spaced over ``indices``).
    """
    idx = list(range(len(dataset))) if indices is None else list(indices)
    if max_chunks is not None and len(idx) > max_chunks:
        idx = [idx[int(i)] for i in np.linspace(0, len(idx) - 1, max_chunks).round()]
    if not idx:
        raise PolicyError("no chunks to evaluate; the held-out split is empty")
    fk, _, _ = build_dshkc_fk(embodiment if embodiment is not None else policy._embodiment, torch.float64)
    nw = len(WRIST_SITES)
    cfg = policy.config
    gen = torch.Generator().manual_seed(seed)
    sums = {"abs": 0.0, "wpos": 0.0, "wrot": 0.0, "tip": 0.0}
    n_steps = 0
    for start in range(0, len(idx), batch_size):
        batch = _collate([dataset[i] for i in idx[start : start + batch_size]])
        B = batch["state"].shape[0]
        noise = torch.randn(B, cfg.horizon, cfg.action_dim, generator=gen)
        q_hat = policy.predict_action_chunk(batch, noise=noise, num_steps=num_steps).cpu().double()
        state = torch.as_tensor(batch["state"]).double()
        q_star = decode_absolute(state, torch.as_tensor(batch["actions"]).double())  # (B, H, A)
        valid = ~torch.as_tensor(batch["action_is_pad"]).bool()  # (B, H)
        qh, qs = q_hat[valid], q_star[valid]  # (V, A)
        p_hat, r_hat = fk(qh)  # (V, 12, 3), (V, 12, 3, 3)
        p_star, r_star = fk(qs)
        sums["abs"] += (qh - qs).abs().mean(-1).sum().item()
        sums["wpos"] += (p_hat[:, :nw] - p_star[:, :nw]).norm(dim=-1).mean(-1).sum().item()
        tr = torch.einsum("vsij,vsij->vs", r_hat[:, :nw], r_star[:, :nw])  # tr(R̂ᵀR*) (V, 2)
        ang = torch.arccos(((tr - 1) / 2).clamp(-1.0, 1.0))
        sums["wrot"] += ang.mean(-1).sum().item()
        sums["tip"] += (p_hat[:, nw:] - p_star[:, nw:]).norm(dim=-1).mean(-1).sum().item()
        n_steps += int(valid.sum())
    n = max(n_steps, 1)
    return PolicyEval(
        n_chunks=len(idx),
        n_steps=n_steps,
        joint_mae_rad=sums["abs"] / n,
        joint_mae_deg=math.degrees(sums["abs"] / n),
        wrist_pos_mm=1000.0 * sums["wpos"] / n,
        wrist_rot_deg=math.degrees(sums["wrot"] / n),
        fingertip_mm=1000.0 * sums["tip"] / n,
        num_inference_steps=int(num_steps or cfg.num_inference_steps),
    )
