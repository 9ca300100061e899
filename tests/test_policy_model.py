"""PhysDex model: config validation, DiT shapes, Euler exactness, save/load, a few training steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from h2h.errors import ConfigError, PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.dit import FlowDiT, euler_integrate, velocity_from_sample
from h2h.policy.modeling import PhysDexPolicy, compute_norm_stats
from h2h.synthetic.policy_chunks import SyntheticChunkDataset, synthetic_trajectories

TINY = {
    "horizon": 8,
    "n_action_steps": 4,
    "encoder": {"image_size": [32, 32], "cnn_channels": [8, 16]},
    "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
    "loss": {"dshkc": False},
    "train": {
        "steps": 20,
        "batch_size": 8,
        "lr": 1e-3,
        "lr_warmup_steps": 0,
        "log_every": 5,
        "ckpt_every": 10,
    },
}


def tiny_config(**over) -> PhysDexConfig:
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in TINY.items()}
    for k, v in over.items():
        if isinstance(v, dict):
            d[k] = {**d.get(k, {}), **v}
        else:
            d[k] = v
    return PhysDexConfig.from_dict(d)


def synthetic_dataset(n_episodes=3, length=30, horizon=8, image=True, seed=0):
    lo, hi = -np.ones(60), np.ones(60)
    trajs = synthetic_trajectories(n_episodes, length, lo, hi, seed=seed)
    return SyntheticChunkDataset(trajs, horizon, (32, 32) if image else None)


def collate(items):
    from torch.utils.data import default_collate

    return default_collate(items)


# --- config --------------------------------------------------------------------------------
def test_config_yaml_round_trip(tmp_path):
    cfg = tiny_config(loss={"lambda_tip": 3.5, "warmup_steps": 7})
    cfg.to_yaml(tmp_path / "cfg.yaml")
    back = PhysDexConfig.from_yaml(tmp_path / "cfg.yaml")
    assert back == cfg
    assert back.encoder.image_size == (32, 32)


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"dit": {"d_model": 30, "n_heads": 4}}, "divisible"),
        ({"loss": {"lambda_tip": -1.0}}, "lambda_tip"),
        ({"n_action_steps": 50}, "n_action_steps"),
        ({"encoder": {"kind": "hf_vlm"}}, "hf_model"),
        ({"encoder": {"kind": "resnet"}}, "encoder.kind"),
        ({"train": {"ema_decay": 1.5}}, "ema_decay"),
        ({"dti": {}}, "unknown config key 'dti'"),
        ({"loss": {"lamda_tip": 1.0}}, "lamda_tip"),
        ({"dit": {"prediction": "noise"}}, "dit.prediction"),
        ({"dit": {"sample_eps": 0.0}}, "sample_eps"),
    ],
)
def test_config_validation_errors(bad, match):
    with pytest.raises(ConfigError, match=match):
        PhysDexConfig.from_dict(bad)


def test_config_bad_yaml_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        PhysDexConfig.from_yaml(p)
    with pytest.raises(ConfigError, match="does not exist"):
        PhysDexConfig.from_yaml(tmp_path / "missing.yaml")


# --- flow primitives -----------------------------------------------------------------------
def test_euler_integration_of_constant_velocity_is_exact():
    torch.manual_seed(0)
    z0 = torch.randn(3, 8, 60, dtype=torch.float64)
    v = torch.randn(3, 8, 60, dtype=torch.float64)
    for steps in (1, 4, 7):
        z1 = euler_integrate(lambda z, tau: v, z0, steps)
        assert torch.allclose(z1, z0 + v, atol=1e-6, rtol=0)


def test_euler_passes_the_right_times():
    seen = []

    def fn(z, tau):
        seen.append(tau[0].item())
        return torch.zeros_like(z)

    euler_integrate(fn, torch.zeros(2, 3), 4)
    assert seen == pytest.approx([0.0, 0.25, 0.5, 0.75])


def test_dit_shapes_and_adaln_zero_init():
    cfg = tiny_config()
    dit = FlowDiT(cfg.dit, cfg.horizon, 60, 60)
    z = torch.randn(5, cfg.horizon, 60)
    v = dit(z, torch.rand(5), torch.randn(5, 60), torch.randn(5, 7, cfg.dit.d_model))
    assert v.shape == (5, cfg.horizon, 60)
    assert torch.count_nonzero(v) == 0  # zero-initialised head: the untrained field is 0
    # once the adaLN-Zero gates and the head are non-zero, the output depends on τ, on the state
    # token (through self-attention) and on the VL context (through cross-attention)
    for mod in [dit.head, dit.ada_f[1], *[blk.ada[1] for blk in dit.blocks]]:
        torch.nn.init.normal_(mod.weight, std=0.1)
    ctx, tau = torch.randn(5, 7, cfg.dit.d_model), torch.rand(5)
    a = dit(z, tau, torch.zeros(5, 60), ctx)
    assert not torch.allclose(a, dit(z, tau, torch.ones(5, 60), ctx))
    assert not torch.allclose(a, dit(z, tau, torch.zeros(5, 60), ctx + 1.0))
    assert not torch.allclose(a, dit(z, 1.0 - tau, torch.zeros(5, 60), ctx))


def test_sample_prediction_returns_the_velocity_of_its_clean_chunk():
    cfg = tiny_config(dit={"prediction": "sample"})
    dit = FlowDiT(cfg.dit, cfg.horizon, 60, 60)
    for mod in [dit.head, dit.ada_f[1], *[blk.ada[1] for blk in dit.blocks]]:
        torch.nn.init.normal_(mod.weight, std=0.1)
    z, ctx = torch.randn(4, cfg.horizon, 60), torch.randn(4, 7, cfg.dit.d_model)
    tau, state = torch.tensor([0.0, 0.3, 0.75, 0.99]), torch.randn(4, 60)
    v = dit(z, tau, state, ctx)
    dit.predicts_sample = False  # the same weights: the raw head output, i.e. the clean chunk
    a_hat = dit(z, tau, state, ctx)
    one_minus = (1 - tau).clamp_min(cfg.dit.sample_eps).view(-1, 1, 1)  # τ = 0.99 hits the floor
    torch.testing.assert_close(v, (a_hat - z) / one_minus)
    # a zero head predicts the chunk 0 from any noise: one Euler step from τ = 0 lands on it
    torch.nn.init.zeros_(dit.head.weight)
    torch.nn.init.zeros_(dit.head.bias)
    dit.predicts_sample = True
    z1 = euler_integrate(lambda zz, t: dit(zz, t, state, ctx), z, 1)
    assert torch.count_nonzero(z1) == 0


def test_sample_prediction_euler_lands_on_the_predicted_chunk():
    """With a constant clean-chunk estimate Â, every Euler schedule ends exactly at Â (the last
    step has Δτ = 1 - τ), whatever the start noise."""
    target = torch.randn(3, 8, 60)
    for steps in (1, 2, 4, 10):
        z1 = euler_integrate(
            lambda z, t: velocity_from_sample(target, z, t, 0.05), torch.randn(3, 8, 60), steps
        )
        torch.testing.assert_close(z1, target, rtol=1e-5, atol=1e-5)


# --- policy --------------------------------------------------------------------------------
def test_policy_predict_shapes_and_decoding():
    ds = synthetic_dataset()
    cfg = tiny_config()
    pol = PhysDexPolicy(cfg, compute_norm_stats(ds, 200))
    batch = collate([ds[i] for i in range(4)])
    noise = torch.randn(4, cfg.horizon, 60)
    rel = pol.predict_action_chunk(batch, noise=noise, relative=True)
    ab = pol.predict_action_chunk(batch, noise=noise)
    assert ab.shape == (4, cfg.horizon, 60)
    assert torch.allclose(ab, batch["state"][:, None] + rel, atol=1e-6)
    # select_action replays the first n_action_steps of one chunk, then re-plans
    pol.reset()
    obs = {k: batch[k][:1] for k in ("state", "image")} | {"instruction": batch["instruction"][0]}
    acts = [pol.select_action(obs) for _ in range(cfg.n_action_steps + 1)]
    assert all(a.shape == (1, 60) for a in acts)
    assert len(pol._queue) == cfg.n_action_steps - 1


def test_policy_rejects_bad_batches():
    pol = PhysDexPolicy(tiny_config())
    with pytest.raises(PolicyError, match="joints"):
        pol.predict_action_chunk(
            {"state": torch.zeros(1, 59), "instruction": "x", "image": torch.zeros(1, 3, 32, 32)}
        )
    with pytest.raises(PolicyError, match="no 'image'"):
        pol.predict_action_chunk({"state": torch.zeros(1, 60), "instruction": "x"})
    with pytest.raises(PolicyError, match="horizon"):
        pol(
            {
                "state": torch.zeros(2, 60),
                "instruction": ["a", "b"],
                "image": torch.zeros(2, 3, 32, 32),
                "actions": torch.zeros(2, 5, 60),
            }
        )


@pytest.mark.parametrize("prediction", ["velocity", "sample"])
def test_save_load_round_trip_is_exact(tmp_path, prediction):
    ds = synthetic_dataset()
    pol = PhysDexPolicy(tiny_config(dit={"prediction": prediction}), compute_norm_stats(ds, 200))
    with torch.no_grad():  # make every weight non-trivial
        for p in pol.parameters():
            p.add_(0.01 * torch.randn_like(p))
    pol.save_pretrained(tmp_path / "ckpt")
    back = PhysDexPolicy.from_pretrained(tmp_path / "ckpt")
    assert back.config == pol.config
    sd_a, sd_b = pol.state_dict(), back.state_dict()
    assert sd_a.keys() == sd_b.keys()
    for k in sd_a:
        assert torch.equal(sd_a[k], sd_b[k]), k
    batch = collate([ds[i] for i in range(3)])
    noise = torch.randn(3, 8, 60)
    assert torch.equal(
        pol.predict_action_chunk(batch, noise=noise), back.predict_action_chunk(batch, noise=noise)
    )


def test_from_pretrained_rejects_non_checkpoint(tmp_path):
    with pytest.raises(PolicyError, match="not a PhysDex checkpoint"):
        PhysDexPolicy.from_pretrained(tmp_path)


@pytest.mark.parametrize("prediction", ["velocity", "sample"])
def test_a_few_training_steps_reduce_the_loss(prediction):
    torch.manual_seed(0)
    ds = synthetic_dataset(n_episodes=2, length=20, image=False)
    cfg = tiny_config(encoder={"use_image": False}, dit={"prediction": prediction})
    pol = PhysDexPolicy(cfg, compute_norm_stats(ds, 200))
    batch = collate([ds[i] for i in range(0, len(ds), 4)])  # a fixed batch of 10 chunks
    opt = torch.optim.Adam(pol.parameters(), lr=3e-3)

    def eval_loss():
        torch.manual_seed(123)  # same noise and τ every time
        with torch.no_grad():
            return pol(batch)[0].item()

    before = eval_loss()
    for _ in range(30):
        loss, _ = pol(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = eval_loss()
    assert after < 0.7 * before, (before, after)


def test_text_embedding_is_cached_and_distinguishes_instructions():
    from h2h.policy.encoders import shared_text_encoder

    enc = shared_text_encoder(None)
    e = enc.embed(["pour water into the cup", "wave both hands", "pour water into the cup"])
    assert e.shape == (3, 384)
    assert torch.allclose(e.norm(dim=-1), torch.ones(3), atol=1e-5)
    assert torch.equal(e[0], e[2])
    assert (e[0] @ e[1]).item() < 0.9
    assert "wave both hands" in enc._cache


def test_beta_tau_sampling_favours_the_noise_end():
    pol = PhysDexPolicy(tiny_config(loss={"tau_sampling": "beta"}, encoder={"use_image": False}))
    torch.manual_seed(0)
    tau = pol._sample_tau(20_000)
    assert tau.min() >= 0.0 and tau.max() <= 1.0
    # τ = 1 - 0.999 B, B ~ Beta(1.5, 1) with mean 0.6  ->  E[τ] = 1 - 0.999 * 0.6
    assert tau.mean().item() == pytest.approx(1 - 0.999 * 0.6, abs=0.01)


def test_observation_history_feeds_the_velocity():
    """n_obs_steps = 3: past states q_{t-2}, q_{t-1} (first state repeated before the start) enter
    the DiT as scaled differences to q_t; select_action keeps its own history."""
    from h2h.synthetic.policy_chunks import SyntheticChunkDataset

    q = np.cumsum(np.full((10, 60), 0.01, np.float32), axis=0)  # (T, 60) a steady ramp
    ds = SyntheticChunkDataset([q, q[::-1].copy()], horizon=4, n_obs_steps=3)
    np.testing.assert_array_equal(ds[0]["past_states"].numpy(), q[[0, 0]])
    np.testing.assert_array_equal(ds[5]["past_states"].numpy(), q[[3, 4]])
    stats = compute_norm_stats(ds)
    assert stats.past_delta_std.shape == (2, 60)
    cfg = PhysDexConfig.from_dict(
        {
            "horizon": 4,
            "n_action_steps": 2,
            "n_obs_steps": 3,
            "encoder": {"use_image": False},
            "dit": {"d_model": 16, "n_layers": 1, "n_heads": 2},
        }
    )
    torch.manual_seed(0)
    pol = PhysDexPolicy(cfg, stats)
    for p in pol.dit.parameters():  # leave adaLN-Zero's identity start: let the state token act
        torch.nn.init.normal_(p, std=0.1)
    assert pol.dit.state_in.in_features == 180
    item = ds[5]
    obs = {"state": item["state"], "past_states": item["past_states"], "instruction": item["instruction"]}
    noise = torch.randn(1, 4, 60)
    a = pol.predict_action_chunk(obs, noise=noise)
    b = pol.predict_action_chunk({**obs, "past_states": ds[15]["past_states"]}, noise=noise)
    assert not torch.allclose(a, b)  # the history matters
    with pytest.raises(PolicyError, match="no 'past_states'"):
        pol.predict_action_chunk({"state": item["state"], "instruction": "x"})
    # select_action: the history of earlier calls (q_3, q_4 before q_5) gives the same chunk
    pol.reset()
    for f in (3, 4):
        pol.select_action({"state": ds[f]["state"], "instruction": item["instruction"]})
    pol._queue.clear()  # re-plan at q_5
    torch.manual_seed(5)
    got = pol.select_action({"state": item["state"], "instruction": item["instruction"]})
    torch.manual_seed(5)
    want = pol.predict_action_chunk(obs)[:, 0]
    torch.testing.assert_close(got, want)


def test_per_step_action_norm(tmp_path):
    """action_norm per_step: one mean/std per chunk step (H, A), so step h's noise has step h's
    scale; the stats are saved with the weights and a chunk decodes in radians either way."""
    q = np.cumsum(np.full((30, 60), 0.01, np.float32), axis=0)  # (T, 60) a steady ramp
    ds = SyntheticChunkDataset([q], horizon=4)
    joint = compute_norm_stats(ds)
    step = compute_norm_stats(ds, per_step=True)
    assert joint.action_mean.shape == (60,) and step.action_mean.shape == (4, 60)
    valid = ~np.stack([ds[i]["action_is_pad"].numpy() for i in range(len(ds))])  # (N, H)
    acts = np.stack([ds[i]["actions"].numpy() for i in range(len(ds))])  # (N, H, A)
    for h in range(4):  # each step's own mean and spread over its valid samples
        np.testing.assert_allclose(step.action_mean[h], acts[valid[:, h], h].mean(0), atol=1e-6)
    assert (step.action_std[0] < joint.action_std).all()  # q_{t+1} - q_t spreads less than the chunk
    cfg = PhysDexConfig.from_dict(
        {
            "horizon": 4,
            "n_action_steps": 2,
            "action_norm": "per_step",
            "encoder": {"use_image": False},
            "dit": {"d_model": 16, "n_layers": 1, "n_heads": 2},
        }
    )
    pol = PhysDexPolicy(cfg, step)
    assert tuple(pol.normalizer.action_std.shape) == (4, 60)
    item = ds[3]
    obs = {"state": item["state"], "instruction": item["instruction"]}
    noise = torch.zeros(1, 4, 60)
    rel = pol.predict_action_chunk(obs, noise=noise, relative=True)  # adaLN-Zero start: v = 0
    np.testing.assert_allclose(rel[0].numpy(), step.action_mean, atol=1e-6)  # z = 0 decodes to the means
    pol.save_pretrained(tmp_path / "p")
    back = PhysDexPolicy.from_pretrained(tmp_path / "p")
    assert back.config.action_norm == "per_step"
    torch.testing.assert_close(back.normalizer.action_std, pol.normalizer.action_std)
    with pytest.raises(ConfigError, match="action_norm"):
        PhysDexConfig.from_dict({"action_norm": "per_frame"})
    loss, _ = pol(
        {
            k: torch.as_tensor(np.stack([ds[i][k] for i in range(4)]))
            for k in ("state", "actions", "action_is_pad")
        }
        | {"instruction": [item["instruction"]] * 4}
    )
    assert torch.isfinite(loss)
