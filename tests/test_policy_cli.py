"""CLI: `h2h train` / `h2h eval-policy` on a SYNTHETIC LeRobot v3 dataset written by EXPORT's writer."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml

from h2h.cli.main import main


@pytest.fixture(scope="module")
def synthetic_lerobot(tmp_path_factory):
    from h2h.embodiment import load_primeu
    from h2h.synthetic.policy_chunks import synthetic_reaching_trajectories, write_synthetic_lerobot

    emb = load_primeu()
    trajs, tasks = synthetic_reaching_trajectories(
        4, 30, np.asarray(emb.lower), np.asarray(emb.upper), seed=1
    )
    root = tmp_path_factory.mktemp("ds") / "synthetic_reaching"
    write_synthetic_lerobot(root, trajs, tasks, emb.action_order, image_hw=None)
    return root


def test_train_then_eval_policy(tmp_path, synthetic_lerobot, capsys):
    cfg = {
        "horizon": 8,
        "n_action_steps": 4,
        "num_inference_steps": 2,
        "encoder": {"use_image": False},
        "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
        "loss": {"warmup_steps": 2},
        "train": {
            "steps": 4,
            "batch_size": 8,
            "log_every": 2,
            "ckpt_every": 4,
            "val_episodes": 1,
            "stats_samples": 100,
        },
    }
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "run"
    rc = main(
        [
            "train",
            "--dataset",
            str(synthetic_lerobot),
            "--config",
            str(tmp_path / "cfg.yaml"),
            "--out",
            str(out),
            "--json",
            "--no-progress",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == 4 and summary["train_chunks"] == 90 and summary["heldout_chunks"] == 30
    assert summary["heldout"]["n_chunks"] == 30 and summary["heldout"]["fingertip_mm"] > 0

    rc = main(["eval-policy", "--checkpoint", str(out), "--dataset", str(synthetic_lerobot), "--json"])
    assert rc == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["episodes"] == "heldout" and ev["n_chunks"] == 30
    assert ev["fingertip_mm"] == pytest.approx(summary["heldout"]["fingertip_mm"], rel=1e-9)
    for key in ("joint_mae_deg", "wrist_pos_mm", "wrist_rot_deg", "fingertip_mm"):
        assert np.isfinite(ev[key])

    # `h2h serve` answers a client, then exits after --max-requests
    import socket
    import threading

    from h2h.policy.serve import PolicyClient

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    rcs = []
    th = threading.Thread(
        target=lambda: rcs.append(
            main(["serve", "--checkpoint", str(out), "--port", str(port), "--max-requests", "2"])
        )
    )
    th.start()
    client = PolicyClient(f"tcp://127.0.0.1:{port}", timeout_ms=30_000)
    assert client.info()["horizon"] == 8
    assert client.predict(np.zeros(60, np.float32), "synthetic: pour water", seed=0).shape == (1, 8, 60)
    client.close()
    th.join(30)
    assert rcs == [0]


def test_cli_errors_are_one_line(tmp_path, capsys):
    (tmp_path / "bad.yaml").write_text("dit: {d_model: 30, n_heads: 4}\n")
    rc = main(["train", "--dataset", str(tmp_path), "--config", str(tmp_path / "bad.yaml")])
    assert rc == 1
    err = capsys.readouterr().err
    assert "divisible" in err and err.count("\n") == 1
    rc = main(["eval-policy", "--checkpoint", str(tmp_path), "--dataset", str(tmp_path)])
    assert rc == 1 and "neither a PhysDex policy folder" in capsys.readouterr().err


#: A tiny CNN-image PhysDex for the video datasets of :func:`_video_dataset`.
VIDEO_CFG = {
    "horizon": 4,
    "n_action_steps": 2,
    "encoder": {"image_size": [32, 32], "cnn_channels": [8, 16]},
    "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2},
    "train": {"steps": 2, "batch_size": 4, "log_every": 1, "ckpt_every": 2, "val_episodes": 1},
}


def _video_dataset(tmp_path, name: str, episodes: int, frames: int, seed: int, **writer):
    """A SYNTHETIC flat-colour video dataset ``tmp_path / name`` and ``VIDEO_CFG`` in
    ``tmp_path / "cfg.yaml"``; returns ``(root, tasks, cfg)``."""
    from h2h.embodiment import load_primeu
    from h2h.synthetic.policy_chunks import synthetic_reaching_trajectories, write_synthetic_lerobot

    emb = load_primeu()
    trajs, tasks = synthetic_reaching_trajectories(
        episodes, frames, np.asarray(emb.lower), np.asarray(emb.upper), seed=seed
    )
    root = tmp_path / name
    write_synthetic_lerobot(root, trajs, tasks, emb.action_order, image_hw=(32, 32), **writer)
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(VIDEO_CFG))
    return root, tasks, VIDEO_CFG


def test_train_with_ego_video(tmp_path, capsys):
    """The image path end to end: SYNTHETIC flat-colour ego video -> ChunkDataset -> CNN encoder."""
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.train import load_chunk_dataset
    from h2h.synthetic.policy_chunks import task_colour

    root, tasks, cfg = _video_dataset(tmp_path, "synthetic_video", episodes=3, frames=12, seed=2)
    ds = load_chunk_dataset(root, PhysDexConfig.from_dict(cfg))
    for e in range(3):  # the decoded ego frame carries the task colour (codec tolerance)
        img = ds[e * 12 + 3]["image"]
        assert img.shape == (3, 32, 32)
        np.testing.assert_allclose(img[:, 16, 16].numpy(), task_colour(tasks[e]), atol=0.02)
    rc = main(
        [
            "train",
            "--dataset",
            str(root),
            "--config",
            str(tmp_path / "cfg.yaml"),
            "--out",
            str(tmp_path / "run"),
            "--json",
            "--no-progress",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["heldout_chunks"] == 12 and np.isfinite(summary["heldout"]["fingertip_mm"])


def test_joint_order_mismatch_is_rejected(tmp_path, capsys):
    from h2h.embodiment import load_primeu
    from h2h.synthetic.policy_chunks import synthetic_reaching_trajectories, write_synthetic_lerobot

    emb = load_primeu()
    trajs, tasks = synthetic_reaching_trajectories(2, 5, np.asarray(emb.lower), np.asarray(emb.upper))
    names = list(emb.action_order)
    names[3], names[4] = names[4], names[3]
    root = tmp_path / "swapped"
    write_synthetic_lerobot(root, trajs, tasks, names, image_hw=None)
    rc = main(["train", "--dataset", str(root), "--steps", "1"])
    assert rc == 1
    assert "first difference at column 3" in capsys.readouterr().err


def test_train_with_ego_and_wrist_views(tmp_path, capsys):
    """Several cameras per sample: every camera of the dataset, each view its own tokens + view embedding."""
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.modeling import PhysDexPolicy
    from h2h.policy.train import load_chunk_dataset
    from h2h.synthetic.policy_chunks import task_colour

    root, tasks, cfg = _video_dataset(
        tmp_path, "synthetic_two_views", episodes=3, frames=8, seed=4, wrist_sides=("left",)
    )
    ds = load_chunk_dataset(root, PhysDexConfig.from_dict(cfg))
    assert ds.cameras == ("observation.images.ego", "observation.images.wrist_left")
    views = ds[3]["images"]  # (V, 3, H, W)
    assert views.shape == (2, 3, 32, 32)
    np.testing.assert_allclose(views[1, :, 16, 16].numpy(), 1 - task_colour(tasks[0]), atol=0.02)
    out = tmp_path / "run"
    args = ["train", "--dataset", str(root), "--config", str(tmp_path / "cfg.yaml"), "--out", str(out)]
    assert main([*args, "--json", "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert np.isfinite(summary["heldout"]["fingertip_mm"])
    pol = PhysDexPolicy.from_pretrained(out)
    assert pol.config.encoder.cameras == ds.cameras and pol.encoder.view_emb.shape == (2, 32)
    # each view's tokens carry its view embedding: swapping the views is not a mere permutation
    tok = pol.encoder(views[None], ["x"]).tokens  # (1, 1 + 2n, d): text token, view 0, view 1
    sw = pol.encoder(views[None].flip(1), ["x"]).tokens
    n = pol.encoder.n_img_tokens
    emb_gap = pol.encoder.view_emb[1] - pol.encoder.view_emb[0]
    torch.testing.assert_close(sw[:, 1 + n :] - tok[:, 1 : 1 + n], emb_gap.expand(1, n, -1).detach())
    assert emb_gap.abs().max() > 1e-3
