"""Conditional flow-matching DiT: ``v_θ(z_τ, τ, q_t, h_φ) -> velocity (B, H, A)``.

Sequence: one *state token* (the current joint state q_t, normalised, through a linear layer)
followed by H *action tokens* (the noisy chunk z_τ, one token per future step), plus a learned
position embedding. Each block is::

    x = x + g1 * SelfAttn(modulate(LN(x), b1, s1))        # action/state tokens talk
    x = x + CrossAttn(LN(x), vl_tokens)                   # read the VL context h_φ
    x = x + g2 * MLP(modulate(LN(x), b2, s2))

with ``(b, s, g) = adaLN(c)`` computed from the time embedding ``c = MLP(sinusoid(τ))``
(adaLN-Zero: the modulation layers start at zero so each block starts as the identity).
The final layer drops the state token and maps each action token to A values: the velocity
(``prediction: velocity``), or the clean chunk Â, turned into the velocity
``(Â - z_τ) / max(1 - τ, ε)`` (``prediction: sample``, x-prediction); the DiT returns the
velocity either way.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from h2h.policy.config import DiTConfig


def timestep_embedding(tau: torch.Tensor, dim: int, max_period: float = 10_000.0) -> torch.Tensor:
    """Sinusoidal embedding of τ ∈ [0, 1] (scaled by 1000 like DiT's integer steps).

    Args:
        tau: (B,) flow time.
        dim: embedding width (even).

    Returns:
        (B, dim) embedding ``[cos(1000τ ω_k), sin(1000τ ω_k)]``.
    """
    half = dim // 2
    freqs = torch.exp(
        -math.log(max_period) * torch.arange(half, dtype=torch.float32, device=tau.device) / half
    )
    args = 1000.0 * tau.float()[:, None] * freqs[None]  # (B, half)
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)  # (B, dim)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """adaLN modulation ``x * (1 + scale) + shift`` with (B, d) shift/scale over (B, T, d) x."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class Attention(nn.Module):
    """Multi-head attention; self-attention when ``ctx`` is None, else cross-attention."""

    def __init__(self, d: int, n_heads: int, dropout: float):
        super().__init__()
        self.n_heads = n_heads
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, d)
        self.dropout = dropout

    def forward(
        self, x: torch.Tensor, ctx: torch.Tensor | None = None, ctx_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``ctx_mask (B, S)`` bool: True for context tokens to attend to (None: all)."""
        B, T, d = x.shape
        ctx = x if ctx is None else ctx
        S = ctx.shape[1]
        nh = self.n_heads
        q = self.q(x).view(B, T, nh, d // nh).transpose(1, 2)  # (B, nh, T, hd)
        k, v = self.kv(ctx).split(d, dim=-1)  # (B, S, d) each
        k = k.view(B, S, nh, d // nh).transpose(1, 2)  # (B, nh, S, hd)
        v = v.view(B, S, nh, d // nh).transpose(1, 2)  # (B, nh, S, hd)
        mask = None if ctx_mask is None else ctx_mask[:, None, None, :]  # (B, 1, 1, S)
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        y = y.transpose(1, 2).reshape(B, T, d)  # (B, T, d)
        return self.out(y)


class DiTBlock(nn.Module):
    """Self-attention + cross-attention + MLP, adaLN-Zero conditioned on the time embedding."""

    def __init__(self, d: int, n_heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.ln1 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(d, n_heads, dropout)
        self.ln_x = nn.LayerNorm(d, eps=1e-6)
        self.xattn = Attention(d, n_heads, dropout)
        self.ln2 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        hidden = int(d * mlp_ratio)
        self.mlp = nn.Sequential(
            nn.Linear(d, hidden), nn.GELU(approximate="tanh"), nn.Dropout(dropout), nn.Linear(hidden, d)
        )
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 6 * d))
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(
        self, x: torch.Tensor, c: torch.Tensor, ctx: torch.Tensor, ctx_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        b1, s1, g1, b2, s2, g2 = self.ada(c).chunk(6, dim=-1)  # 6 x (B, d)
        x = x + g1.unsqueeze(1) * self.attn(modulate(self.ln1(x), b1, s1))
        x = x + self.xattn(self.ln_x(x), ctx, ctx_mask)
        x = x + g2.unsqueeze(1) * self.mlp(modulate(self.ln2(x), b2, s2))
        return x


class FlowDiT(nn.Module):
    """Velocity network ``v_θ(z_τ, τ, q_t, h_φ)``.

    Args:
        cfg: DiT sizes.
        horizon: chunk length H.
        action_dim: joints per step A.
        state_dim: joints of the state q_t.
    """

    def __init__(self, cfg: DiTConfig, horizon: int, action_dim: int, state_dim: int):
        super().__init__()
        d = cfg.d_model
        self.horizon = horizon
        self.predicts_sample = cfg.prediction == "sample"
        self.sample_eps = cfg.sample_eps
        self.action_in = nn.Linear(action_dim, d)
        self.state_in = nn.Linear(state_dim, d)
        self.pos = nn.Parameter(torch.randn(1, horizon + 1, d) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.blocks = nn.ModuleList(
            DiTBlock(d, cfg.n_heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.n_layers)
        )
        self.ln_f = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.ada_f = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.head = nn.Linear(d, action_dim)
        nn.init.zeros_(self.ada_f[1].weight)
        nn.init.zeros_(self.ada_f[1].bias)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(
        self,
        z: torch.Tensor,
        tau: torch.Tensor,
        state: torch.Tensor,
        ctx: torch.Tensor,
        ctx_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Velocity of the flow at ``(z, τ)``.

        Args:
            z: (B, H, A) noisy chunk z_τ (normalised action space).
            tau: (B,) flow time in [0, 1].
            state: (B, S) normalised current state q_t.
            ctx: (B, N, d) VL tokens.
            ctx_mask: (B, N) bool, True for real (non-padding) VL tokens; None: all.

        Returns:
            (B, H, A) velocity.
        """
        c = self.time_mlp(timestep_embedding(tau, self.pos.shape[-1]))  # (B, d)
        x = torch.cat([self.state_in(state).unsqueeze(1), self.action_in(z)], dim=1)  # (B, 1+H, d)
        x = x + self.pos
        for blk in self.blocks:
            x = blk(x, c, ctx, ctx_mask)
        shift, scale = self.ada_f(c).chunk(2, dim=-1)  # 2 x (B, d)
        x = modulate(self.ln_f(x), shift, scale)
        out = self.head(x[:, 1:])  # (B, H, A): drop the state token
        if not self.predicts_sample:
            return out
        return velocity_from_sample(out, z, tau, self.sample_eps)


def velocity_from_sample(a_hat: torch.Tensor, z: torch.Tensor, tau: torch.Tensor, eps: float) -> torch.Tensor:
    """Velocity of the linear path ``z_τ = (1-τ) z0 + τ A`` that a clean-chunk estimate implies:
    ``v = (Â - z_τ) / max(1 - τ, eps)`` (``a_hat, z (B, H, A)``, ``tau (B,)``)."""
    one_minus = (1.0 - tau.to(a_hat.dtype)).clamp_min(eps).view(-1, 1, 1)  # (B, 1, 1)
    return (a_hat - z.to(a_hat.dtype)) / one_minus


def euler_integrate(velocity_fn, z0: torch.Tensor, num_steps: int) -> torch.Tensor:
    """Integrate ``dz/dτ = v(z, τ)`` from τ=0 to τ=1 with ``num_steps`` explicit Euler steps.

    ``z_{k+1} = z_k + Δτ v(z_k, τ_k)``, ``Δτ = 1/num_steps``, ``τ_k = k Δτ``.

    Args:
        velocity_fn: ``(z (B, ...), tau (B,)) -> (B, ...)``.
        z0: (B, ...) start (noise).
        num_steps: Euler steps (>= 1).

    Returns:
        z at τ = 1, same shape as ``z0``.
    """
    dt = 1.0 / num_steps
    z = z0
    for k in range(num_steps):
        tau = torch.full((z.shape[0],), k * dt, dtype=z.dtype, device=z.device)
        z = z + dt * velocity_fn(z, tau)
    return z
