"""Training loop: checkpoints, resume, EMA, TensorBoard, loss curve; held-out evaluation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from h2h.errors import PolicyError
from h2h.policy.config import PhysDexConfig
from h2h.policy.evaluate import episode_split, evaluate_policy
from h2h.policy.modeling import PhysDexPolicy
from h2h.policy.train import get_lr, latest_checkpoint, train
from h2h.synthetic.policy_chunks import SyntheticChunkDataset, synthetic_trajectories


@pytest.fixture(scope="module")
def emb():
    from h2h.embodiment import load_primeu

    return load_primeu()


def _cfg(**train_over) -> PhysDexConfig:
    return PhysDexConfig.from_dict(
        {
            "horizon": 8,
            "n_action_steps": 4,
            "num_inference_steps": 2,
            "encoder": {"use_image": False},
            "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
            "loss": {"dshkc": True, "warmup_steps": 5},
            "train": {
                "steps": 12,
                "batch_size": 8,
                "lr": 1e-3,
                "lr_warmup_steps": 2,
                "log_every": 3,
                "ckpt_every": 6,
                "val_episodes": 1,
                "stats_samples": 200,
            }
            | train_over,
        }
    )


@pytest.fixture(scope="module")
def dataset(emb):
    trajs = synthetic_trajectories(3, 24, np.asarray(emb.lower), np.asarray(emb.upper), seed=0)
    return SyntheticChunkDataset(trajs, horizon=8)


def test_train_writes_checkpoints_logs_and_resumes(tmp_path, dataset, emb):
    cfg = _cfg()
    tr_idx, va_idx = episode_split(dataset, cfg.train.val_episodes)
    assert set(dataset.episode_indices[va_idx]) == {2} and len(tr_idx) == 48
    res = train(cfg, dataset, tmp_path, train_indices=tr_idx, show_progress=False, embodiment=emb)
    assert res.steps == 12 and np.isfinite(res.final_loss) and res.samples_per_s > 0
    assert latest_checkpoint(tmp_path).name == "step_000012"
    assert (tmp_path / "checkpoints" / "step_000006" / "model.safetensors").is_file()
    assert (tmp_path / "loss_curve.png").stat().st_size > 1000
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))
    hist = json.loads((tmp_path / "history.json").read_text())
    assert [h["step"] for h in hist] == [3, 6, 9, 12]
    assert hist[0]["alpha"] == pytest.approx(0.4) and hist[-1]["alpha"] == 1.0  # α(s) = s/5 at s=2
    assert all(np.isfinite(h["loss/dshkc"]) for h in hist)
    # the final policy equals the last checkpoint's weights (no EMA)
    pol = PhysDexPolicy.from_pretrained(res.policy_dir, embodiment=emb)
    last = PhysDexPolicy.from_pretrained(latest_checkpoint(tmp_path), embodiment=emb)
    for (k, a), (_, b) in zip(pol.state_dict().items(), last.state_dict().items(), strict=True):
        assert torch.equal(a, b), k

    # resume: continue the same run to 18 steps
    res2 = train(
        _cfg(steps=18),
        dataset,
        tmp_path,
        train_indices=tr_idx,
        resume=True,
        show_progress=False,
        embodiment=emb,
    )
    hist2 = json.loads((tmp_path / "history.json").read_text())
    assert [h["step"] for h in hist2] == [3, 6, 9, 12, 15, 18] and res2.steps == 18
    assert latest_checkpoint(tmp_path).name == "step_000018"

    ev = evaluate_policy(pol, dataset, va_idx, batch_size=16, embodiment=emb)
    assert ev.n_chunks == len(va_idx) == 24
    assert ev.n_steps == int((~torch.stack([dataset[i]["action_is_pad"] for i in va_idx])).sum())
    for v in (ev.joint_mae_deg, ev.wrist_pos_mm, ev.wrist_rot_deg, ev.fingertip_mm):
        assert np.isfinite(v) and v > 0


def test_resume_without_checkpoint_and_config_mismatch(tmp_path, dataset, emb):
    with pytest.raises(PolicyError, match="no checkpoint"):
        train(_cfg(), dataset, tmp_path, resume=True, show_progress=False, embodiment=emb)
    train(_cfg(steps=3, ckpt_every=3, log_every=3), dataset, tmp_path, show_progress=False, embodiment=emb)
    other = _cfg(steps=6).replace(dit={"d_model": 64})
    with pytest.raises(PolicyError, match="differs"):
        train(other, dataset, tmp_path, resume=True, show_progress=False, embodiment=emb)


def test_ema_policy_differs_from_raw_weights(tmp_path, dataset, emb):
    res = train(
        _cfg(steps=6, ema_decay=0.5, log_every=3, ckpt_every=6),
        dataset,
        tmp_path,
        show_progress=False,
        embodiment=emb,
    )
    ema = PhysDexPolicy.from_pretrained(res.policy_dir, embodiment=emb)
    raw = PhysDexPolicy.from_pretrained(latest_checkpoint(tmp_path), embodiment=emb)
    assert (latest_checkpoint(tmp_path) / "ema.safetensors").is_file()
    assert not torch.equal(ema.dit.head.weight, raw.dit.head.weight)


def test_evaluate_matches_numpy_fk(dataset, emb):
    """The torch-FK metrics equal an independent computation with the numpy FK."""
    from torch.utils.data import default_collate

    from h2h.kinematics import NumpyFK
    from h2h.policy.losses import DSHKC_SITES

    torch.manual_seed(0)
    pol = PhysDexPolicy(_cfg(), embodiment=emb)
    torch.nn.init.normal_(pol.dit.head.weight, std=0.05)
    idx = list(range(0, 24, 3))
    ev = evaluate_policy(pol, dataset, idx, batch_size=4, seed=3, embodiment=emb)
    batch = default_collate([dataset[i] for i in idx])
    noise = torch.randn(len(idx), 8, 60, generator=torch.Generator().manual_seed(3))
    q_hat = (
        torch.cat(
            [
                pol.predict_action_chunk(
                    {k: v[s : s + 4] if k != "instruction" else v[s : s + 4] for k, v in batch.items()},
                    noise=noise[s : s + 4],
                )
                for s in range(0, len(idx), 4)
            ]
        )
        .double()
        .numpy()
    )
    q_star = (batch["state"][:, None] + batch["actions"]).double().numpy()
    valid = ~batch["action_is_pad"].numpy()
    fk = NumpyFK(emb.model, joint_order=emb.action_order, sites=DSHKC_SITES)
    p_h, r_h = fk.site_poses(q_hat[valid])
    p_s, r_s = fk.site_poses(q_star[valid])
    tip = 1000 * np.linalg.norm(p_h[:, 2:] - p_s[:, 2:], axis=-1).mean()
    wpos = 1000 * np.linalg.norm(p_h[:, :2] - p_s[:, :2], axis=-1).mean()
    cos = (np.einsum("nsij,nsij->ns", r_h[:, :2], r_s[:, :2]) - 1) / 2
    wrot = np.degrees(np.arccos(np.clip(cos, -1, 1))).mean()
    mae = np.degrees(np.abs(q_hat[valid] - q_star[valid]).mean())
    assert ev.fingertip_mm == pytest.approx(tip, rel=1e-9)
    assert ev.wrist_pos_mm == pytest.approx(wpos, rel=1e-9)
    assert ev.wrist_rot_deg == pytest.approx(wrot, rel=1e-7)
    assert ev.joint_mae_deg == pytest.approx(mae, rel=1e-9)


def test_init_from_post_trains_with_a_new_schedule(tmp_path, dataset, emb):
    """Pretrain -> post-train: the weights come from the pretrained policy, the optimizer and LR
    schedule start afresh, the normalisation stats are recomputed or kept by choice."""
    from h2h.policy.modeling import compute_norm_stats

    pre = train(
        _cfg(steps=3, ckpt_every=3, log_every=1),
        dataset,
        tmp_path / "pre",
        show_progress=False,
        embodiment=emb,
    )
    pretrained = PhysDexPolicy.from_pretrained(pre.policy_dir, embodiment=emb)
    other = SyntheticChunkDataset(
        synthetic_trajectories(2, 24, np.asarray(emb.lower), np.asarray(emb.upper), seed=7), horizon=8
    )
    # a vanishing LR: the post-trained weights stay the pretrained ones
    cfg = _cfg(steps=2, ckpt_every=2, log_every=1, lr=1e-12, val_episodes=0)
    for choice in ("recompute", "keep"):
        res = train(
            cfg,
            other,
            tmp_path / choice,
            init_from=tmp_path / "pre",
            norm_stats=choice,
            show_progress=False,
            embodiment=emb,
        )
        assert [h["step"] for h in res.history] == [1, 2]  # a new run, not a continuation
        assert res.history[0]["lr"] == pytest.approx(get_lr(0, cfg.train))
        post = PhysDexPolicy.from_pretrained(res.policy_dir, embodiment=emb)
        torch.testing.assert_close(post.dit.head.weight, pretrained.dit.head.weight, atol=1e-8, rtol=0)
        stats = compute_norm_stats(other, cfg.train.stats_samples, cfg.train.seed)
        want = stats.action_std if choice == "recompute" else pretrained.normalizer.action_std.numpy()
        np.testing.assert_allclose(post.normalizer.action_std.numpy(), want, rtol=1e-6)
    fresh = PhysDexPolicy(cfg, embodiment=emb)
    assert not torch.allclose(fresh.dit.blocks[0].attn.q.weight, post.dit.blocks[0].attn.q.weight)

    # the model sections must stay the pretrained ones; the action dimension must fit the data
    with pytest.raises(PolicyError, match="differs from the pretrained one"):
        train(
            cfg.replace(dit={"d_model": 64}),
            other,
            tmp_path / "bad",
            init_from=tmp_path / "pre",
            show_progress=False,
            embodiment=emb,
        )
    narrow = SyntheticChunkDataset([np.zeros((24, 30), np.float32)] * 2, horizon=8)
    with pytest.raises(PolicyError, match="acts on 60 joints but the dataset's state has 30"):
        train(cfg, narrow, tmp_path / "narrow", init_from=tmp_path / "pre", show_progress=False)
    with pytest.raises(PolicyError, match="pass only one"):
        train(cfg, other, tmp_path / "pre", init_from=tmp_path / "pre", resume=True, show_progress=False)
