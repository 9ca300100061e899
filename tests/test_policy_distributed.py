"""Data-parallel training on CPU (gloo): 2 processes under `torchrun` and under `accelerate launch`
exit 0 on every rank, write exactly one checkpoint, and follow the 1-process run's LR at every
optimizer step. Tiny model, 4 optimizer steps of 2 accumulated micro-batches."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from h2h.cli.main import main

CFG = {
    "horizon": 4,
    "n_action_steps": 2,
    "num_inference_steps": 2,
    "encoder": {"use_image": False},
    "dit": {"d_model": 16, "n_layers": 1, "n_heads": 2},
    "loss": {"warmup_steps": 2},
    "train": {
        "steps": 4,
        "batch_size": 4,
        "grad_accum_steps": 2,
        "lr": 1e-3,
        "lr_warmup_steps": 2,
        "log_every": 1,
        "ckpt_every": 4,
        "val_episodes": 1,
        "stats_samples": 50,
    },
}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from h2h.embodiment import load_primeu
    from h2h.synthetic.policy_chunks import synthetic_reaching_trajectories, write_synthetic_lerobot

    emb = load_primeu()
    root = tmp_path_factory.mktemp("dist")
    trajs, tasks = synthetic_reaching_trajectories(
        4, 20, np.asarray(emb.lower), np.asarray(emb.upper), seed=3
    )
    write_synthetic_lerobot(root / "ds", trajs, tasks, emb.action_order, image_hw=None)
    (root / "cfg.yaml").write_text(yaml.safe_dump(CFG))
    return root


def _args(root, out) -> list[str]:
    return ["train", "--dataset", str(root / "ds"), "--config", str(root / "cfg.yaml"), "--out", str(out)]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(launcher: str, root, out) -> subprocess.CompletedProcess:
    port = str(_free_port())
    if launcher == "torchrun":
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", port]
    else:  # without a GPU, `--multi_gpu` makes accelerate start N gloo CPU processes
        cmd = [sys.executable, "-m", "accelerate.commands.launch", "--multi_gpu", "--num_processes", "2"]
        cmd += [
            "--num_machines",
            "1",
            "--mixed_precision",
            "no",
            "--dynamo_backend",
            "no",
            "--main_process_port",
            port,
        ]
    cmd += ["-m", "h2h.cli.main", *_args(root, out), "--json", "--no-progress"]
    env = dict(os.environ, OMP_NUM_THREADS="1", H2H_DEBUG="1")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=400, env=env)


@pytest.mark.parametrize("launcher", ["torchrun", "accelerate"])
def test_two_processes_follow_the_one_process_schedule(setup, launcher, capsys):
    ref_out = setup / "ref"
    if not (ref_out / "history.json").is_file():
        assert main([*_args(setup, ref_out), "--json", "--no-progress"]) == 0
        capsys.readouterr()
    ref = json.loads((ref_out / "history.json").read_text())

    out = setup / f"run_{launcher}"
    proc = _launch(launcher, setup, out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout[proc.stdout.index("{") :])  # one JSON summary: the main rank's
    assert summary["world_size"] == 2 and summary["heldout"]["n_chunks"] == 20
    # exactly one checkpoint (and one policy), no leftover temporary folders from any rank
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["LATEST", "step_000004"]
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
    assert (out / "policy" / "model.safetensors").is_file()

    hist = json.loads((out / "history.json").read_text())
    assert [h["step"] for h in hist] == [1, 2, 3, 4] == [h["step"] for h in ref]
    assert [h["lr"] for h in hist] == pytest.approx([h["lr"] for h in ref], rel=1e-12)
    assert [h["lr"] for h in hist] == pytest.approx([5e-4, 1e-3, 1e-3, 5.5e-4], rel=1e-9)  # warm-up, cosine
    assert all(h["world_size"] == 2 for h in hist) and all(h["world_size"] == 1 for h in ref)

    state = torch.load(out / "checkpoints" / "step_000004" / "train_state.pt", weights_only=True)
    assert state["world_size"] == 2 and state["step"] == 4 and state["grad_accum_steps"] == 2
    assert not torch.equal(state["rng"][0]["torch"], state["rng"][1]["torch"])  # per-rank noise / τ
