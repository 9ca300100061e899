"""DS-HKC and the PhysDex objective through PrimeU's torch FK: exact values, gradients, warm-up."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from h2h.policy.config import LossConfig
from h2h.policy.losses import (
    DSHKC,
    DSHKC_SITES,
    build_dshkc_fk,
    joint_losses,
    total_objective,
    warmup_alpha,
)


@pytest.fixture(scope="module")
def emb():
    from h2h.embodiment import load_primeu

    return load_primeu()


@pytest.fixture(scope="module")
def dshkc64(emb):
    fk, lo, hi = build_dshkc_fk(emb, torch.float64)
    return DSHKC(fk, lo, hi, lambda_R=0.1)


def _home_chunk(emb, B=2, H=5, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(emb.lower), np.asarray(emb.upper)
    mid = 0.5 * (lo + hi)
    q = mid + 0.2 * (hi - lo) * rng.uniform(-1, 1, size=(B, H, emb.dof))  # (B, H, 60) inside limits
    return torch.as_tensor(q, dtype=torch.float64)


def test_dshkc_sites_are_the_papers(emb):
    assert DSHKC_SITES[:2] == ("left_wrist", "right_wrist")
    assert len(DSHKC_SITES) == 12 and all(s in emb.sites for s in DSHKC_SITES)


def test_dshkc_is_zero_at_the_target_and_positive_elsewhere(emb, dshkc64):
    q = _home_chunk(emb)
    valid = torch.ones(q.shape[:2], dtype=torch.bool)
    t = dshkc64(q, q, valid)
    for v in t:
        assert v.item() == 0.0
    t2 = dshkc64(q + 0.05, q, valid)
    assert t2.wrist_pos.item() > 0 and t2.wrist_rot.item() > 0 and t2.tip.item() > 0


def test_wrist_rotation_term_is_exact_for_a_wrist_roll(emb, dshkc64):
    """Rolling the left wrist by θ about its joint axis rotates the left wrist site by θ, so
    ||R(q̂) - R(q*)||_F² = ||I - Rot(θ)||_F² = 4 (1 - cos θ); the right wrist is unchanged."""
    q = _home_chunk(emb, B=1, H=1)
    j = emb.joint_index("left_wrist_roll_joint")
    theta = 0.3
    q_hat = q.clone()
    q_hat[..., j] += theta
    t = dshkc64(q_hat, q, torch.ones(1, 1, dtype=torch.bool))
    assert t.wrist_rot.item() == pytest.approx(4 * (1 - math.cos(theta)), abs=1e-9)
    assert t.wrist.item() == pytest.approx(t.wrist_pos.item() + 0.1 * t.wrist_rot.item(), abs=1e-12)


def test_joint_limit_penalty_value(emb, dshkc64):
    q = _home_chunk(emb, B=1, H=2)
    valid = torch.ones(1, 2, dtype=torch.bool)
    assert dshkc64(q, q, valid).limit.item() == 0.0
    j = emb.joint_index("right_elbow_pitch_joint")
    k = emb.joint_index("left_finger2_joint1")
    q_bad = q.clone()
    q_bad[0, 0, j] = float(emb.upper[j]) + 0.2  # 0.2 rad above on step 0
    q_bad[0, 1, k] = float(emb.lower[k]) - 0.1  # 0.1 rad below on step 1
    lim = dshkc64(q_bad, q, valid).limit.item()
    assert lim == pytest.approx((0.2**2 + 0.1**2) / 2, abs=1e-9)
    # padded steps do not count
    only0 = dshkc64(q_bad, q, torch.tensor([[True, False]])).limit.item()
    assert only0 == pytest.approx(0.2**2, abs=1e-9)


def test_dshkc_gradient_matches_finite_differences(emb, dshkc64):
    q_star = _home_chunk(emb, B=1, H=2, seed=1)
    noise = torch.randn(q_star.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    q_hat = (q_star + 0.05 * noise).requires_grad_(True)
    valid = torch.ones(1, 2, dtype=torch.bool)

    def scalar(q):
        t = dshkc64(q, q_star, valid)
        return 10.0 * t.wrist + 10.0 * t.tip + t.limit

    scalar(q_hat).backward()
    g = q_hat.grad.clone()
    assert torch.count_nonzero(g) > 30  # arms and fingers of both sides get gradient
    eps = 1e-6
    rng = np.random.default_rng(0)
    for _ in range(12):
        h, j = int(rng.integers(2)), int(rng.integers(emb.dof))
        e = torch.zeros_like(q_star)
        e[0, h, j] = eps
        with torch.no_grad():
            fd = (scalar(q_hat + e) - scalar(q_hat - e)) / (2 * eps)
        assert g[0, h, j].item() == pytest.approx(fd.item(), rel=1e-5, abs=1e-8)


def test_warmup_alpha():
    assert warmup_alpha(0, 0, 100) == 0.0
    assert warmup_alpha(50, 0, 100) == 0.5
    assert warmup_alpha(500, 0, 100) == 1.0
    assert warmup_alpha(9, 10, 0) == 0.0 and warmup_alpha(10, 10, 0) == 1.0
    assert warmup_alpha(15, 10, 20) == 0.25


def test_joint_losses_values():
    state = torch.zeros(1, 3)
    q_star = torch.tensor([[[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]]])  # constant velocity: no acceleration
    valid = torch.ones(1, 3, dtype=torch.bool)
    t = joint_losses(q_star, q_star, state, valid)
    assert t.abs.item() == 0 and t.delta.item() == 0 and t.smooth.item() == 0
    q_hat = q_star.clone()
    q_hat[0, 1, 0] += 0.3  # one step off by 0.3 rad on one of 3 joints
    t = joint_losses(q_hat, q_star, state, valid)
    assert t.abs.item() == pytest.approx(0.09 / 3 / 3)
    assert t.delta.item() == pytest.approx(2 * 0.09 / 3 / 3)  # Δ at steps 1 and 2
    assert t.smooth.item() == pytest.approx((0.6**2) / 3)  # one second difference (-0.6) of 1 step


def test_total_objective_respects_warmup_and_the_switch(emb, dshkc64):
    q_star = _home_chunk(emb)
    q_hat = q_star + 0.1
    valid = torch.ones(q_star.shape[:2], dtype=torch.bool)
    state = q_star[:, 0]
    fm = torch.tensor(0.5, dtype=torch.float64)
    jt = joint_losses(q_hat, q_star, state, valid)
    terms = dshkc64(q_hat, q_star, valid)
    cfg = LossConfig(warmup_steps=100)
    base = 0.5 + cfg.lambda_abs * jt.abs + cfg.lambda_delta * jt.delta + cfg.lambda_sm * jt.smooth
    l_dshkc = cfg.lambda_wrist * terms.wrist + cfg.lambda_tip * terms.tip + cfg.lambda_lim * terms.limit
    l0, logs0 = total_objective(fm, jt, terms, cfg, step=0)
    l50, _ = total_objective(fm, jt, terms, cfg, step=50)
    assert l0.item() == pytest.approx(base.item())
    assert l50.item() == pytest.approx((base + 0.5 * l_dshkc).item())
    assert logs0["loss/dshkc"] == pytest.approx(l_dshkc.item())
    off, _ = total_objective(fm, jt, terms, LossConfig(dshkc=False), step=10_000)
    assert off.item() == pytest.approx(base.item())


def test_policy_gradients_flow_through_fk(emb):
    from torch.utils.data import default_collate

    from h2h.policy.config import PhysDexConfig
    from h2h.policy.modeling import PhysDexPolicy, compute_norm_stats
    from h2h.synthetic.policy_chunks import SyntheticChunkDataset, synthetic_trajectories

    trajs = synthetic_trajectories(2, 20, np.asarray(emb.lower), np.asarray(emb.upper), seed=0)
    ds = SyntheticChunkDataset(trajs, horizon=8)
    base = {
        "horizon": 8,
        "n_action_steps": 4,
        "encoder": {"use_image": False},
        "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
    }
    grads = {}
    for fk_aware in (False, True):
        cfg = PhysDexConfig.from_dict(
            base
            | {
                "loss": {
                    "dshkc": fk_aware,
                    "lambda_fm": 0.0,
                    "lambda_abs": 0.0,
                    "lambda_delta": 0.0,
                    "lambda_sm": 0.0,
                    "warmup_steps": 0,
                }
            }
        )
        torch.manual_seed(0)
        pol = PhysDexPolicy(cfg, compute_norm_stats(ds, 100), embodiment=emb)
        torch.nn.init.normal_(pol.dit.head.weight, std=0.01)
        batch = default_collate([ds[i] for i in range(8)])
        torch.manual_seed(1)
        loss, logs = pol(batch, step=10)
        loss.backward()
        grads[fk_aware] = pol.dit.head.weight.grad
        assert logs["loss/total"] == pytest.approx(loss.item())
    # only the DS-HKC term is active in the FK-aware run: its gradient reaches the DiT head
    assert grads[False] is None or torch.count_nonzero(grads[False]) == 0
    assert torch.count_nonzero(grads[True]) > 0 and torch.isfinite(grads[True]).all()


def _random_configs(emb, n: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(emb.lower), np.asarray(emb.upper)
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    return torch.as_tensor(rng.uniform(lo, hi, size=(1, n, emb.dof)), dtype=torch.float32)  # (1, N, 60)


def test_fk_under_bf16_autocast_matches_fp32(emb):
    """Wrist and fingertip positions of 256 configurations under CPU bf16 autocast equal the fp32
    ones to <= 0.01 mm: DS-HKC's FK runs in float32 with autocast off, whatever the caller's mode."""
    fk, lo, hi = build_dshkc_fk(emb, torch.float32)
    dshkc = DSHKC(fk, lo, hi, lambda_R=0.1)
    q = _random_configs(emb, 256)
    ref, ref_rot = dshkc.site_poses(q)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pos, rot = dshkc.site_poses(q)
        raw_pos, _ = fk(q.reshape(-1, emb.dof))  # the bare FK, autocast reaching its matmuls
        terms = dshkc(q, q + 0.01, torch.ones(1, 256, dtype=torch.bool))
    assert pos.dtype == torch.float32 and terms.wrist.dtype == torch.float32
    err_mm = 1000 * (pos - ref).norm(dim=-1)  # (1, 256, 12)
    assert err_mm.max() <= 0.01
    assert (rot - ref_rot).abs().max() <= 1e-6
    # the check can fail: the bare FK's bf16 matmuls are off by millimetres (the bug)
    raw_err_mm = 1000 * (raw_pos.float().reshape(1, 256, 12, 3) - ref).norm(dim=-1)
    assert raw_pos.dtype == torch.bfloat16 and raw_err_mm.max() > 1.0


def test_policy_bf16_autocast_keeps_losses_fp32(emb):
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.modeling import PhysDexPolicy

    cfg = PhysDexConfig.from_dict(
        {
            "horizon": 4,
            "n_action_steps": 2,
            "precision": "bf16",
            "encoder": {"use_image": False},
            "dit": {"d_model": 16, "n_layers": 1, "n_heads": 2},
            "loss": {"warmup_steps": 0},
        }
    )
    torch.manual_seed(0)
    pol = PhysDexPolicy(cfg, embodiment=emb)
    torch.nn.init.normal_(pol.dit.head.weight, std=0.05)
    q = _random_configs(emb, 2)[0]
    batch = {
        "state": q,
        "actions": 0.01 * torch.randn(2, 4, 60),
        "action_is_pad": torch.zeros(2, 4, dtype=torch.bool),
        "instruction": "synthetic: wave both hands",
    }
    loss, logs = pol(batch, step=10)
    assert loss.dtype == torch.float32 and torch.isfinite(loss) and logs["loss/dshkc"] > 0
    loss.backward()
    assert pol.dit.head.weight.grad is not None and torch.isfinite(pol.dit.head.weight.grad).all()
    chunk = pol.predict_action_chunk(batch, noise=torch.zeros(2, 4, 60))
    assert chunk.dtype == torch.float32
    with torch.autocast("cpu", dtype=torch.bfloat16):  # bf16 really runs inside the DiT
        v = pol.dit(torch.zeros(2, 4, 60), torch.zeros(2), pol.normalizer.state(q), torch.zeros(2, 1, 16))
    assert v.dtype == torch.bfloat16
