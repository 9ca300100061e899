"""PhysDex objective: flow matching, decoded joint losses, and DS-HKC through torch FK.

Notation (paper, "PhysDex"): state ``q_t`` (60,), target chunk ``A* (H, 60)`` future-relative,
predicted chunk ``Â``; decoded absolute joints ``q̂_{t+h} = q_t + Â_h``, ``q*_{t+h} = q_t + A*_h``.
All means below run over the *valid* (non-padded) steps ``h`` of every sample.

* Flow matching (Eq. ``flow_matching_loss``), in normalised action units::

      z_τ = (1-τ) z0 + τ A*,   L_fm = mean ||v_θ(z_τ, τ, q_t, h_φ) - (A* - z0)||²

* Decoded joint losses use the one-step estimate of the chunk on the linear path,
  ``Â = z_τ + (1-τ) v_θ`` (exact when v_θ is the true velocity), unnormalised to radians::

      L_abs = mean_h mean_j (q̂_{t+h} - q*_{t+h})²                     [rad²]
      L_Δ   = mean_h mean_j (Δq̂_h - Δq*_h)²,  Δq_h = q_{t+h} - q_{t+h-1}, q_{t+0} = q_t
      L_sm  = mean_h mean_j (q̂_{t+h+1} - 2 q̂_{t+h} + q̂_{t+h-1})²      (second difference)

* DS-HKC (Eq. ``fk_loss``) through the embodiment's differentiable FK ``(W, R, P)(q)``::

      L_wrist = mean_h Σ_wrists ||W(q̂)-W(q*)||² + λ_R ||R(q̂)-R(q*)||_F²   [m², -]
      L_tip   = mean_h Σ_tips ||P(q̂)-P(q*)||²                          [m²]
      L_lim   = mean_h Σ_j relu(lower_j - q̂_j)² + relu(q̂_j - upper_j)²  [rad²]
      L_dshkc = λ_wrist L_wrist + λ_tip L_tip + λ_lim L_lim

* Total (Eq. ``total_objective``)::

      L = λ_fm L_fm + λ_abs L_abs + λ_Δ L_Δ + λ_sm L_sm + α(s) L_dshkc

  with the warm-up ``α(s) = clip((s - s0) / S, 0, 1)`` (see :func:`warmup_alpha`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from h2h.embodiment import load_robot
from h2h.errors import UnknownNameError
from h2h.kinematics.torch_fk import TorchFK
from h2h.policy.config import LossConfig

WRIST_SITES = ("left_wrist", "right_wrist")
FINGERS = ("thumb", "index", "middle", "ring", "little")
TIP_SITES = tuple(f"{side}_{f}_tip" for side in ("left", "right") for f in FINGERS)
DSHKC_SITES = WRIST_SITES + TIP_SITES  # FK output order used by DSHKC: 2 wrists, then 10 tips


@contextlib.contextmanager
def fp32_region() -> Iterator[None]:
    """Autocast off (CPU and CUDA): forward kinematics and losses run in the inputs' precision,
    which the callers make float32. Millimetre geometry does not survive bf16 (8 mantissa bits)."""
    with contextlib.ExitStack() as stack:
        stack.enter_context(torch.autocast("cpu", enabled=False))
        if torch.cuda.is_available():
            stack.enter_context(torch.autocast("cuda", enabled=False))
        yield


def _masked_mean(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean of ``x (B, H)`` over entries where ``valid (B, H)`` is True (0 when none are)."""
    w = valid.to(x.dtype)
    return (x * w).sum() / w.sum().clamp_min(1.0)


def flow_matching_loss(
    v_pred: torch.Tensor, z0: torch.Tensor, a_star: torch.Tensor, valid: torch.Tensor
) -> torch.Tensor:
    """``mean_valid mean_j (v_pred - (A* - z0))²`` over (B, H, A) tensors, ``valid (B, H)``."""
    err = (v_pred - (a_star - z0)).pow(2).mean(-1)  # (B, H)
    return _masked_mean(err, valid)


def decode_absolute(state: torch.Tensor, actions_rel: torch.Tensor) -> torch.Tensor:
    """``q_{t+h} = q_t + A_h``: state (B, A), relative chunk (B, H, A) -> absolute (B, H, A) [rad]."""
    return state.unsqueeze(1) + actions_rel


class JointTerms(NamedTuple):
    """Decoded joint-space losses [rad²]."""

    abs: torch.Tensor
    delta: torch.Tensor
    smooth: torch.Tensor


def joint_losses(
    q_hat: torch.Tensor, q_star: torch.Tensor, state: torch.Tensor, valid: torch.Tensor
) -> JointTerms:
    """L_abs, L_Δ, L_sm of absolute chunks ``q_hat, q_star (B, H, A)`` from ``state (B, A)``."""
    l_abs = _masked_mean((q_hat - q_star).pow(2).mean(-1), valid)
    prev_hat = torch.cat([state.unsqueeze(1), q_hat[:, :-1]], dim=1)  # (B, H, A): q_{t+h-1}
    prev_star = torch.cat([state.unsqueeze(1), q_star[:, :-1]], dim=1)
    d_hat, d_star = q_hat - prev_hat, q_star - prev_star  # (B, H, A)
    l_delta = _masked_mean((d_hat - d_star).pow(2).mean(-1), valid)
    acc = q_hat[:, 2:] - 2 * q_hat[:, 1:-1] + q_hat[:, :-2]  # (B, H-2, A)
    l_sm = _masked_mean(acc.pow(2).mean(-1), valid[:, 2:]) if acc.shape[1] > 0 else q_hat.sum() * 0
    return JointTerms(l_abs, l_delta, l_sm)


class DSHKCTerms(NamedTuple):
    """DS-HKC terms (unweighted except λ_R inside ``wrist``)."""

    wrist: torch.Tensor  # L_wrist = pos + λ_R rot
    wrist_pos: torch.Tensor  # mean_h Σ_wrists ||ΔW||² [m²]
    wrist_rot: torch.Tensor  # mean_h Σ_wrists ||ΔR||_F²
    tip: torch.Tensor  # mean_h Σ_tips ||ΔP||² [m²]
    limit: torch.Tensor  # mean_h Σ_j violation² [rad²]


def build_dshkc_fk(embodiment=None, dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"):
    """Torch FK of the embodiment restricted to :data:`DSHKC_SITES`, in that order.

    Args:
        embodiment: an ``h2h.embodiment.Embodiment``; None loads the default robot.

    Returns:
        ``(fk, lower, upper)``: ``fk(q (..., 60)) -> (pos (..., 12, 3), rot (..., 12, 3, 3))``
        and the (60,) joint limits [rad] as tensors.
    """
    if embodiment is None:
        embodiment = load_robot(None)
    missing = [s for s in DSHKC_SITES if s not in embodiment.sites]
    if missing:
        raise UnknownNameError("site", missing[0], embodiment.sites)
    fk = TorchFK(
        embodiment.model, joint_order=embodiment.action_order, sites=DSHKC_SITES, dtype=dtype, device=device
    )
    lower = torch.tensor(np.array(embodiment.lower), dtype=dtype, device=device)
    upper = torch.tensor(np.array(embodiment.upper), dtype=dtype, device=device)
    return fk, lower, upper


class DSHKC(nn.Module):
    """Dual-Space Hierarchical Kinematic Constraint on absolute chunks (paper Eq. ``fk_loss``).

    Args:
        fk: ``q (N, A) -> (pos (N, 12, 3), rot (N, 12, 3, 3))`` in :data:`DSHKC_SITES` order.
        lower, upper: (A,) joint limits [rad].
        lambda_R: weight of the wrist rotation Frobenius term inside L_wrist.
    """

    def __init__(self, fk: nn.Module, lower: torch.Tensor, upper: torch.Tensor, lambda_R: float):
        super().__init__()
        self.fk = fk
        self.register_buffer("lower", lower.clone(), persistent=False)
        self.register_buffer("upper", upper.clone(), persistent=False)
        self.lambda_R = float(lambda_R)

    def site_poses(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """FK of (B, H, A) joints -> pos (B, H, 12, 3), rot (B, H, 12, 3, 3) in the FK's dtype
        (float32 for training), with autocast disabled."""
        B, H, A = q.shape
        with fp32_region():
            q = q.to(self.lower.dtype)
            pos, rot = self.fk(q.reshape(B * H, A))  # (B*H, 12, 3), (B*H, 12, 3, 3)
        return pos.reshape(B, H, -1, 3), rot.reshape(B, H, -1, 3, 3)

    def forward(self, q_hat: torch.Tensor, q_star: torch.Tensor, valid: torch.Tensor) -> DSHKCTerms:
        """Terms for absolute chunks ``q_hat, q_star (B, H, A)`` and ``valid (B, H)`` (float32,
        autocast off, whatever the caller's autocast state)."""
        with fp32_region():
            return self._terms(q_hat.to(self.lower.dtype), q_star.to(self.lower.dtype), valid)

    def _terms(self, q_hat: torch.Tensor, q_star: torch.Tensor, valid: torch.Tensor) -> DSHKCTerms:
        p_hat, r_hat = self.site_poses(q_hat)
        with torch.no_grad():
            p_star, r_star = self.site_poses(q_star)
        nw = len(WRIST_SITES)
        wrist_pos = _masked_mean((p_hat[:, :, :nw] - p_star[:, :, :nw]).pow(2).sum((-1, -2)), valid)
        wrist_rot = _masked_mean((r_hat[:, :, :nw] - r_star[:, :, :nw]).pow(2).sum((-1, -2, -3)), valid)
        tip = _masked_mean((p_hat[:, :, nw:] - p_star[:, :, nw:]).pow(2).sum((-1, -2)), valid)
        lo = torch.relu(self.lower - q_hat).pow(2)  # (B, H, A)
        hi = torch.relu(q_hat - self.upper).pow(2)
        limit = _masked_mean((lo + hi).sum(-1), valid)
        return DSHKCTerms(wrist_pos + self.lambda_R * wrist_rot, wrist_pos, wrist_rot, tip, limit)


def warmup_alpha(step: int, start: int, steps: int) -> float:
    """DS-HKC warm-up ``α(s) = clip((s - start) / steps, 0, 1)``; a step at ``start`` when steps == 0."""
    if steps <= 0:
        return 1.0 if step >= start else 0.0
    return float(min(max((step - start) / steps, 0.0), 1.0))


def total_objective(
    fm: torch.Tensor, joint: JointTerms, dshkc: DSHKCTerms | None, cfg: LossConfig, step: int
) -> tuple[torch.Tensor, dict[str, float]]:
    """Eq. ``total_objective``; returns ``(loss, log dict)``.

    ``dshkc`` None, or ``cfg.dshkc`` False, leaves the DS-HKC term out of the loss (its values
    are still logged when given, detached).
    """
    loss = cfg.lambda_fm * fm + cfg.lambda_abs * joint.abs + cfg.lambda_delta * joint.delta
    loss = loss + cfg.lambda_sm * joint.smooth
    alpha = warmup_alpha(step, cfg.warmup_start, cfg.warmup_steps) if cfg.dshkc else 0.0
    logs = {
        "loss/fm": fm.item(),
        "loss/abs": joint.abs.item(),
        "loss/delta": joint.delta.item(),
        "loss/smooth": joint.smooth.item(),
        "alpha": alpha,
    }
    if dshkc is not None:
        l_dshkc = cfg.lambda_wrist * dshkc.wrist + cfg.lambda_tip * dshkc.tip + cfg.lambda_lim * dshkc.limit
        if cfg.dshkc:
            loss = loss + alpha * l_dshkc
        logs.update(
            {
                "loss/dshkc": l_dshkc.item(),
                "loss/wrist_pos": dshkc.wrist_pos.item(),
                "loss/wrist_rot": dshkc.wrist_rot.item(),
                "loss/tip": dshkc.tip.item(),
                "loss/limit": dshkc.limit.item(),
            }
        )
    logs["loss/total"] = loss.item()
    return loss, logs
