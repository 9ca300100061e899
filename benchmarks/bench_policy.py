"""PhysDex speed benchmark, and the joint-only vs FK-aware experiment (both on SYNTHETIC data).

Default run (about a minute): training samples/s of the default small model (CNN + MiniLM
encoder, d_model 128, 4 DiT layers, H = 40, DS-HKC on and off) and inference latency of one
4-step chunk (batch 1, direct call and over ZeroMQ). Target anchor: <= 50 ms per chunk on CPU.

``data_parallel`` (in the default run; ``--dp-only`` runs it alone): training samples/s of the same
small model under ``torchrun`` with 1 and with 2 CPU processes (gloo), side by side on the same
SYNTHETIC LeRobot dataset, each process on 1 thread; samples/s counts every process's samples
(``batch_size x world_size`` per optimizer step) over the training loop only.

``--quality DATASET``: beyond holding still. Trains the FK-aware policy with a recipe (model size,
steps, ``n_obs_steps``) on DATASET (the SYNTHETIC human-derived demos of
``scripts/run_experiments.py --only dataset``), evaluates the held-out (last 4) episodes, and
prints joint MAE and wrist error as ratios to the hold-the-current-state reference evaluated the
same way (targets: <= 0.7 and <= 0.4); ``--ckpt-every N`` also evaluates the checkpoints written
every N steps (ratios over training steps from one run). The default width is d_model 128: at
d_model 64 (for 60 joints per action token) the velocity head cannot carry and cancel the start
noise, which then leaks into every sampled chunk (docs/results/physdex_beyond_hold.json, s6)::

    bench_policy.py --quality DS --n-obs-steps 3 --steps 1500 --ckpt-every 500 --threads 1 --json

``--predictability DATASET``: how predictable the held-out chunks of DATASET are from what the
policy observes (q_t, the ``n_obs_steps - 1`` states before it, the task), without a policy: a
ridge regression (the conditional mean, linear in those inputs) fitted on the training episodes,
as ratios to the hold-state reference on the same held-out chunks; its learning curve over the
number of training episodes; the same regression plus a training residual drawn at random
(a sampler of the conditional, as a flow policy is: one sample pays the spread on top of the mean);
the mean training trajectory of the same task at the same frame index (a phase-known reference:
it reads the frame index, which a policy does not see); and the label jitter per joint group
(|q - its 9-frame moving average|: what no reference can predict).

``--experiment``: the paper's loss-storyline comparison on a SYNTHETIC goal-reaching LeRobot v3
dataset written with EXPORT's writer (``h2h.synthetic.policy_chunks``): joint-only and FK-aware
variants, same data, steps, seed and small model, on CPU; held-out wrist/fingertip errors and a
loss-curve PNG. Numbers are for synthetic trajectories, not human-derived demos.

    .venv/bin/python benchmarks/bench_policy.py --json
    .venv/bin/python benchmarks/bench_policy.py --experiment --steps 800 --out runs/physdex_experiment --json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

TARGET_INFER_MS = 50.0
TARGET_OVER_HOLD = {"joint_mae_deg": 0.7, "wrist_pos_mm": 0.4}


def _load() -> float:
    return os.getloadavg()[0]


def bench_speed(train_steps: int = 6, batch_size: int = 16, n_infer: int = 40) -> dict:
    import socket
    import threading

    from torch.utils.data import default_collate

    from h2h.embodiment import load_primeu
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.modeling import PhysDexPolicy, compute_norm_stats
    from h2h.policy.serve import PolicyClient, PolicyServer, measure_latency
    from h2h.synthetic.policy_chunks import SyntheticChunkDataset, synthetic_reaching_trajectories

    emb = load_primeu()
    trajs, tasks = synthetic_reaching_trajectories(4, 90, np.asarray(emb.lower), np.asarray(emb.upper))
    base = PhysDexConfig()
    ds = SyntheticChunkDataset(trajs, base.horizon, base.encoder.image_size, tasks=tasks)
    stats = compute_norm_stats(ds, 300)
    out: dict = {
        "config": {
            "d_model": base.dit.d_model,
            "n_layers": base.dit.n_layers,
            "horizon": base.horizon,
            "image_size": list(base.encoder.image_size),
            "num_inference_steps": 4,
        },
        "torch_threads": torch.get_num_threads(),
        "load_avg_1min_start": _load(),
    }
    batch = default_collate([ds[i] for i in range(batch_size)])
    for name, fk in (("fk_aware", True), ("joint_only", False)):
        torch.manual_seed(0)
        pol = PhysDexPolicy(base.replace(loss={"dshkc": fk}), stats, embodiment=emb)
        opt = torch.optim.AdamW(pol.parameters(), lr=1e-4)
        times = []
        for s in range(train_steps + 1):
            t0 = time.perf_counter()
            loss, _ = pol(batch, step=10_000)
            opt.zero_grad()
            loss.backward()
            opt.step()
            if s > 0:  # first step: warm-up
                times.append(time.perf_counter() - t0)
        out[f"train_samples_per_s_{name}"] = batch_size / float(np.median(times))
        out[f"train_step_s_{name}"] = float(np.median(times))
    n_params = sum(p.numel() for p in pol.parameters())
    out["n_params"] = n_params

    obs = {"image": ds[0]["image"], "instruction": ds[0]["instruction"], "state": ds[0]["state"]}
    for _ in range(3):
        pol.predict_action_chunk(obs, num_steps=4)
    lat = []
    for _ in range(n_infer):
        t0 = time.perf_counter()
        pol.predict_action_chunk(obs, num_steps=4)
        lat.append(1000 * (time.perf_counter() - t0))
    out["infer_ms_p50"] = float(np.median(lat))
    out["infer_ms_p90"] = float(np.percentile(lat, 90))
    out["infer_ms_mean"] = float(np.mean(lat))

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    ready = threading.Event()
    server = PolicyServer(pol, addr)
    th = threading.Thread(target=server.serve, kwargs={"ready": ready}, daemon=True)
    th.start()
    ready.wait(10)
    client = PolicyClient(addr)
    img_u8 = (255 * obs["image"].numpy()).astype(np.uint8)
    rt = measure_latency(client, obs["state"].numpy(), obs["instruction"], img_u8, n=20, warmup=3)
    client.stop_server()
    client.close()
    th.join(10)
    out["zmq_roundtrip_ms_p50"] = rt.p50_ms
    out["zmq_server_ms_mean"] = rt.server_mean_ms
    out["anchors"] = {"infer_ms_target": TARGET_INFER_MS}
    out["ratios"] = {
        "infer_ms_p50_over_target": out["infer_ms_p50"] / TARGET_INFER_MS,
        "zmq_roundtrip_p50_over_target": rt.p50_ms / TARGET_INFER_MS,
    }
    out["meets_target"] = out["infer_ms_p50"] <= TARGET_INFER_MS
    out["load_avg_1min_end"] = _load()
    return out


def bench_data_parallel(steps: int = 30, batch_size: int = 16, processes: tuple[int, ...] = (1, 2)) -> dict:
    """Samples/s of `h2h train` under torchrun for each process count, same data and model."""
    import socket
    import subprocess
    import tempfile

    import yaml

    from h2h.embodiment import load_primeu
    from h2h.synthetic.policy_chunks import synthetic_reaching_trajectories, write_synthetic_lerobot

    emb = load_primeu()
    work = Path(tempfile.mkdtemp(prefix="bench_policy_dp_"))
    trajs, tasks = synthetic_reaching_trajectories(6, 90, np.asarray(emb.lower), np.asarray(emb.upper))
    write_synthetic_lerobot(work / "ds", trajs, tasks, emb.action_order, image_hw=None)
    cfg = {
        "encoder": {"use_image": False},
        "train": {
            "steps": steps,
            "batch_size": batch_size,
            "log_every": steps,
            "ckpt_every": steps,
            "val_episodes": 0,
            "stats_samples": 500,
        },
    }
    (work / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    out: dict = {
        "data": "SYNTHETIC goal-reaching LeRobot v3 dataset (h2h.synthetic.policy_chunks), no images",
        "model": "default DiT (d_model 128, 4 layers, H 40), DS-HKC on, text-only encoder",
        "steps": steps,
        "batch_size_per_process": batch_size,
        "threads_per_process": 1,
        "launcher": "torchrun (gloo on CPU)",
        "load_avg_1min_start": _load(),
        "runs": {},
    }
    for n in processes:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = str(sock.getsockname()[1])
        cmd = [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            str(n),
            "--master_port",
            port,
        ]
        cmd += [
            "-m",
            "h2h.cli.main",
            "train",
            "--dataset",
            str(work / "ds"),
            "--config",
            str(work / "cfg.yaml"),
        ]
        cmd += ["--out", str(work / f"run_{n}"), "--json", "--no-progress"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
        if proc.returncode != 0:
            raise RuntimeError(f"{n}-process run failed: {proc.stderr[-2000:]}")
        summary = json.loads(proc.stdout[proc.stdout.index("{") :])
        out["runs"][f"{n}_process"] = {
            "world_size": summary["world_size"],
            "train_samples_per_s": summary["train_samples_per_s"],
            "wall_s_with_startup": time.perf_counter() - t0,
        }
    if len(processes) >= 2:
        a, b = (out["runs"][f"{n}_process"]["train_samples_per_s"] for n in processes[:2])
        out["ratio_2_over_1_process"] = b / a
    out["load_avg_1min_end"] = _load()
    return out


def quality_recipe(
    steps: int,
    d_model: int,
    n_layers: int,
    n_obs_steps: int,
    batch_size: int = 32,
    lr: float = 1e-3,
    val_episodes: int = 4,
    seed: int = 0,
    action_norm: str = "per_joint",
    ckpt_every: int | None = None,
    ema_decay: float | None = None,
    prediction: str = "velocity",
    tau_sampling: str = "uniform",
) -> dict:
    """The config of the ``--quality`` policy (FK-aware, text-only) as a dict (``ema_decay``: the
    saved policy holds the EMA weights; checkpoints hold both)."""
    return {
        "n_obs_steps": n_obs_steps,
        "action_norm": action_norm,
        "encoder": {"use_image": False},
        "dit": {"d_model": d_model, "n_layers": n_layers, "n_heads": 4, "prediction": prediction},
        "loss": {"dshkc": True, "tau_sampling": tau_sampling},
        "train": {
            "steps": steps,
            "batch_size": batch_size,
            "lr": lr,
            "lr_warmup_steps": min(50, steps // 4),
            "seed": seed,
            "val_episodes": val_episodes,
            "log_every": max(1, steps // 20),
            "ckpt_every": ckpt_every or steps,
            "ema_decay": ema_decay,
        },
    }


def bench_quality(
    dataset: Path,
    out_dir: Path,
    recipe: dict,
    init_from: Path | None = None,
    eval_only: bool = False,
) -> dict:
    """FK-aware policy vs the hold-state reference on the held-out episodes of ``dataset``.

    Trains ``recipe`` (:func:`quality_recipe`) on the other episodes into ``out_dir``, then
    evaluates the policy and every checkpoint there (the same held-out chunks and start noise:
    with ``ckpt_every`` the ratios over training steps from one run). ``init_from``: post-train a
    pretrained policy (same model sections) with a new optimizer and schedule, its normalisation
    stats recomputed on the training episodes. ``eval_only``: evaluate the run already in
    ``out_dir`` (trained on the same training episodes) without training.
    """
    from h2h.embodiment import load_primeu
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.evaluate import HoldStateReference, episode_split, evaluate_policy
    from h2h.policy.modeling import PhysDexPolicy
    from h2h.policy.train import load_chunk_dataset, train

    emb = load_primeu()
    cfg = PhysDexConfig.from_dict(recipe)
    ds = load_chunk_dataset(dataset, cfg, embodiment=emb)
    seed, val_episodes = cfg.train.seed, cfg.train.val_episodes
    tr_idx, va_idx = episode_split(ds, val_episodes)
    load0, cpu0, t0 = _load(), time.process_time(), time.perf_counter()
    final_loss = None
    if not eval_only:
        res = train(
            cfg, ds, out_dir, train_indices=tr_idx, show_progress=False, embodiment=emb, init_from=init_from
        )
        final_loss = res.final_loss
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    pol = PhysDexPolicy.from_pretrained(out_dir, embodiment=emb)
    ev = evaluate_policy(pol, ds, va_idx, batch_size=64, seed=seed, embodiment=emb).to_dict()
    hold = evaluate_policy(HoldStateReference(cfg), ds, va_idx, batch_size=64, seed=seed, embodiment=emb)
    hold = hold.to_dict()
    keys = ("joint_mae_deg", "wrist_pos_mm", "wrist_rot_deg", "fingertip_mm")
    ratios = {k: ev[k] / hold[k] for k in keys}
    by_step = {}
    for ckpt in sorted((out_dir / "checkpoints").glob("step_*")):
        e = evaluate_policy(
            PhysDexPolicy.from_pretrained(ckpt, embodiment=emb),
            ds,
            va_idx,
            batch_size=64,
            seed=seed,
            embodiment=emb,
        ).to_dict()
        by_step[int(ckpt.name.split("_")[1])] = {k: e[k] / hold[k] for k in keys}
    return {
        "data": f"SYNTHETIC human-derived demos ({dataset}), no images",
        "train_chunks": len(tr_idx),
        "heldout_chunks": len(va_idx),
        "recipe": recipe,
        "trained_config": PhysDexConfig.from_yaml(out_dir / "config.yaml").to_dict() if eval_only else None,
        "init_from": None if init_from is None else str(init_from),
        "n_params": sum(p.numel() for p in pol.parameters()),
        "heldout": ev,
        "anchor_hold_state": hold,
        "ratios_over_hold_state": ratios,
        "ratios_over_hold_state_by_step": by_step,
        "targets_over_hold_state": TARGET_OVER_HOLD,
        "meets_targets": {k: ratios[k] <= v for k, v in TARGET_OVER_HOLD.items()},
        "train_wall_s": None if eval_only else wall,
        "train_cpu_s": None if eval_only else cpu,
        "torch_threads": torch.get_num_threads(),
        "load_avg_1min_start": load0,
        "load_avg_1min_end": _load(),
        "final_train_loss": final_loss,
    }


class _RidgeChunks:
    """Ridge regression of the relative chunk from (q_t, q_t - q_{t-k}, task one-hot, task x q_t).

    Not a policy: a reference for what is predictable. ``predict_action_chunk`` has the policy
    interface of :func:`h2h.policy.evaluate.evaluate_policy`; ``sample`` adds a random training
    residual to each predicted chunk.
    """

    def __init__(self, config, tasks: list[str], items: list[dict], idx: list[int], lam: float):
        self.config, self.tasks, self.sample = config, tasks, False
        X = np.stack([self._features(items[i]) for i in idx])  # (N, F)
        Y = np.stack([items[i]["actions"] for i in idx]).reshape(len(idx), -1)  # (N, H*A)
        self.mu, self.sd = X.mean(0), X.std(0) + 1e-6
        A = self._design(X)
        self.W = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ Y)  # (F+1, H*A)
        self.residuals = Y - A @ self.W
        self.rng = np.random.default_rng(0)

    def _features(self, item: dict) -> np.ndarray:
        q = np.asarray(item["state"], np.float64)
        onehot = np.zeros(len(self.tasks))
        onehot[self.tasks.index(item["instruction"])] = 1.0
        past = item.get("past_states")
        d = (q[None] - np.asarray(past)).ravel() if past is not None else np.zeros(0)
        return np.concatenate([q, d, onehot, np.outer(onehot, q).ravel()])

    def _design(self, X: np.ndarray) -> np.ndarray:
        return np.c_[(X - self.mu) / self.sd, np.ones(len(X))]

    def predict_action_chunk(self, obs: dict, noise=None, num_steps=None) -> torch.Tensor:
        state = obs["state"].numpy()
        items = [
            {"state": state[b], "instruction": obs["instruction"][b]}
            | ({"past_states": obs["past_states"][b].numpy()} if "past_states" in obs else {})
            for b in range(len(state))
        ]
        rel = self._design(np.stack([self._features(it) for it in items])) @ self.W  # (B, H*A)
        if self.sample:
            rel = rel + self.residuals[self.rng.integers(0, len(self.residuals), len(rel))]
        rel = rel.reshape(len(state), self.config.horizon, -1)  # (B, H, A)
        return torch.as_tensor(state[:, None] + rel, dtype=torch.float32)


class _PhaseKnownMean:
    """The mean training trajectory of the same task at the same frame index: q̂_{t+h} = mean_e q_e[f+h].

    Not a policy either: it reads ``frame_index``, which the policy does not observe. Its ratio says
    how much of a held-out chunk is predictable once the phase of the script is known; the rest
    is what differs from episode to episode (amplitudes, label jitter).
    """

    def __init__(self, config, items: list[dict], idx: list[int], frames: np.ndarray):
        self.config = config
        sums: dict[str, dict[int, list[np.ndarray]]] = {}
        for i in idx:  # every training frame, by task and frame index
            by_frame = sums.setdefault(items[i]["instruction"], {})
            by_frame.setdefault(int(frames[i]), []).append(items[i]["state"])
        self.mean = {task: {f: np.mean(v, 0) for f, v in by_frame.items()} for task, by_frame in sums.items()}

    def predict_action_chunk(self, obs: dict, noise=None, num_steps=None) -> torch.Tensor:
        state = obs["state"].numpy()
        out = np.repeat(state[:, None], self.config.horizon, 1)  # (B, H, J); q_t where no mean exists
        for b, (task, f) in enumerate(zip(obs["instruction"], obs["frame_index"].tolist(), strict=True)):
            for h in range(self.config.horizon):
                if f + 1 + h in self.mean[task]:
                    out[b, h] = self.mean[task][f + 1 + h]
        return torch.as_tensor(out, dtype=torch.float32)


def label_jitter_by_group(states: np.ndarray, episodes: np.ndarray, emb, window: int = 9) -> dict:
    """Per joint group of the embodiment: mean |q - its ``window``-frame moving average| [deg] (the
    wobble of the labels over a few frames, which no policy can predict from its observations) and
    the mean |q_{t+1} - q_t| [deg]."""
    from numpy.lib.stride_tricks import sliding_window_view

    res, dq = [], []
    for e in np.unique(episodes):
        q = states[episodes == e]  # (T, J), frames in order
        padded = np.pad(q, ((window // 2, window // 2), (0, 0)), mode="edge")
        res.append(q - sliding_window_view(padded, window, axis=0).mean(-1))
        dq.append(np.diff(q, axis=0))
    r, d = np.abs(np.concatenate(res)), np.abs(np.concatenate(dq))
    return {
        g: {
            "jitter_deg": float(np.degrees(r[:, emb.group_indices(g)].mean())),
            "mean_abs_dq_deg": float(np.degrees(d[:, emb.group_indices(g)].mean())),
        }
        for g in emb.groups
    }


def bench_predictability(
    dataset: Path, n_obs_steps: int = 3, lam: float = 30.0, val_episodes: int = 4
) -> dict:
    """Non-learned references on the held-out chunks of ``dataset`` (see the module docstring)."""
    from h2h.embodiment import load_primeu
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.evaluate import HoldStateReference, episode_split, evaluate_policy
    from h2h.policy.train import load_chunk_dataset

    emb = load_primeu()
    cfg = PhysDexConfig.from_dict({"n_obs_steps": n_obs_steps, "encoder": {"use_image": False}})
    ds = load_chunk_dataset(dataset, cfg, embodiment=emb)
    tr_idx, va_idx = episode_split(ds, val_episodes)
    items = [ds[i] for i in range(len(ds))]
    tasks = sorted({it["instruction"] for it in items})
    keys = ("joint_mae_deg", "wrist_pos_mm", "fingertip_mm")

    def ratios(pol, idx: list[int]) -> dict:
        e = evaluate_policy(pol, ds, idx, batch_size=64, embodiment=emb).to_dict()
        h = evaluate_policy(HoldStateReference(cfg), ds, idx, batch_size=64, embodiment=emb).to_dict()
        return {k: e[k] / h[k] for k in keys}

    hold = evaluate_policy(HoldStateReference(cfg), ds, va_idx, batch_size=64, embodiment=emb).to_dict()
    ep = np.asarray(ds.reader.episode_index)
    train_eps = sorted({int(ep[i]) for i in tr_idx})
    curve = {}
    for n in sorted(
        {max(1, len(train_eps) // 4), len(train_eps) // 2, 3 * len(train_eps) // 4, len(train_eps)}
    ):
        keep = set(train_eps[:n])
        curve[n] = ratios(
            _RidgeChunks(cfg, tasks, items, [i for i in tr_idx if int(ep[i]) in keep], lam), va_idx
        )
    ridge = _RidgeChunks(cfg, tasks, items, tr_idx, lam)
    out = {
        "data": f"{dataset} (held out: the last {val_episodes} episodes)",
        "n_obs_steps": n_obs_steps,
        "ridge_lambda": lam,
        "train_chunks": len(tr_idx),
        "heldout_chunks": len(va_idx),
        "anchor_hold_state": {k: hold[k] for k in keys},
        "ridge_heldout_over_hold": ratios(ridge, va_idx),
        "ridge_train_split_over_hold": ratios(ridge, tr_idx[::4]),
        "ridge_heldout_over_hold_by_train_episodes": curve,
    }
    ridge.sample = True
    out["ridge_plus_sampled_residual_heldout_over_hold"] = ratios(ridge, va_idx)
    frames = np.asarray(ds.reader.frame_index)
    phase = _PhaseKnownMean(cfg, items, tr_idx, frames)
    out["phase_known_mean_heldout_over_hold"] = ratios(phase, va_idx)
    out["label_jitter_by_group"] = label_jitter_by_group(np.asarray(ds.reader.state, np.float64), ep, emb)
    out["targets_over_hold_state"] = TARGET_OVER_HOLD
    return out


def run_experiment(
    out_dir: Path, steps: int, n_episodes: int = 12, length: int = 90, seed: int = 0, val_episodes: int = 3
) -> dict:
    """Joint-only vs FK-aware on a SYNTHETIC goal-reaching LeRobot v3 dataset."""
    import shutil

    from h2h.embodiment import load_primeu
    from h2h.policy.config import PhysDexConfig
    from h2h.policy.evaluate import episode_split, evaluate_policy
    from h2h.policy.modeling import PhysDexPolicy
    from h2h.policy.train import load_chunk_dataset, train
    from h2h.synthetic.policy_chunks import synthetic_reaching_trajectories, write_synthetic_lerobot

    emb = load_primeu()
    out_dir.mkdir(parents=True, exist_ok=True)
    ds_root = out_dir / "synthetic_reaching_lerobot"
    if ds_root.exists():
        shutil.rmtree(ds_root)
    trajs, tasks = synthetic_reaching_trajectories(
        n_episodes, length, np.asarray(emb.lower), np.asarray(emb.upper), seed=seed
    )
    write_synthetic_lerobot(ds_root, trajs, tasks, emb.action_order, image_hw=None)
    base = PhysDexConfig.from_dict(
        {
            "encoder": {"use_image": False},
            "dit": {"d_model": 64, "n_layers": 2, "n_heads": 4},
            "train": {
                "steps": steps,
                "batch_size": 32,
                "lr": 1e-3,
                "lr_warmup_steps": 50,
                "seed": seed,
                "val_episodes": val_episodes,
                "log_every": 10,
                "ckpt_every": steps,
                "stats_samples": 2000,
            },
        }
    )
    ds = load_chunk_dataset(ds_root, base)
    tr_idx, va_idx = episode_split(ds, val_episodes)
    results: dict = {
        "data": "SYNTHETIC goal-reaching trajectories (h2h.synthetic.policy_chunks), not human demos",
        "dataset": str(ds_root),
        "episodes": n_episodes,
        "frames_per_episode": length,
        "heldout_episodes": val_episodes,
        "train_chunks": len(tr_idx),
        "heldout_chunks": len(va_idx),
        "steps": steps,
        "model": {"d_model": 64, "n_layers": 2, "horizon": base.horizon},
        "torch_threads": torch.get_num_threads(),
        "load_avg_1min_start": _load(),
        "variants": {},
    }
    histories = {}
    for name, fk in (("joint_only", False), ("fk_aware", True)):
        cfg = base.replace(loss={"dshkc": fk})
        t0 = time.perf_counter()
        res = train(cfg, ds, out_dir / name, train_indices=tr_idx, show_progress=False, embodiment=emb)
        wall = time.perf_counter() - t0
        pol = PhysDexPolicy.from_pretrained(res.policy_dir, embodiment=emb)
        ev = evaluate_policy(pol, ds, va_idx, batch_size=64, seed=seed, embodiment=emb)
        histories[name] = res.history
        results["variants"][name] = {
            "heldout": ev.to_dict(),
            "train_wall_s": wall,
            "train_samples_per_s": res.samples_per_s,
            "final_train_loss_total": res.final_loss,
            "final_train_fm": res.history[-1]["loss/fm"],
            "final_train_l_dshkc": res.history[-1].get("loss/dshkc"),
        }
    j, f = results["variants"]["joint_only"]["heldout"], results["variants"]["fk_aware"]["heldout"]
    results["fk_aware_over_joint_only"] = {
        k: f[k] / j[k] for k in ("joint_mae_deg", "wrist_pos_mm", "wrist_rot_deg", "fingertip_mm")
    }
    results["load_avg_1min_end"] = _load()
    results["plot"] = str(_plot(histories, results, out_dir / "loss_storyline.png"))
    (out_dir / "experiment.json").write_text(json.dumps(results, indent=2))
    return results


def _plot(histories: dict, results: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4), dpi=110)
    for name, hist in histories.items():
        steps = [h["step"] for h in hist]
        axes[0].plot(steps, [h["loss/fm"] for h in hist], label=f"{name}: L_fm")
        axes[1].plot(
            steps,
            [h["loss/wrist_pos"] * 1e6 if "loss/wrist_pos" in h else np.nan for h in hist],
            label=f"{name}",
        )
    axes[0].set_yscale("log")
    axes[0].set_title("flow-matching loss (train)")
    axes[1].set_title("wrist pos term, train [mm^2] (FK-aware only)")
    axes[1].set_yscale("log")
    for ax in axes[:2]:
        ax.set_xlabel("step")
        ax.legend()
        ax.grid(alpha=0.3)
    keys = ("wrist_pos_mm", "fingertip_mm", "wrist_rot_deg", "joint_mae_deg")
    x = np.arange(len(keys))
    for k, name in enumerate(("joint_only", "fk_aware")):
        vals = [results["variants"][name]["heldout"][key] for key in keys]
        axes[2].bar(x + 0.38 * k, vals, width=0.38, label=name)
    axes[2].set_xticks(x + 0.19, keys, rotation=15)
    axes[2].set_title("held-out errors (SYNTHETIC data)")
    axes[2].legend()
    fig.suptitle("PhysDex joint-only vs FK-aware (SYNTHETIC goal-reaching data, CPU)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--experiment", action="store_true", help="run the joint-only vs FK-aware experiment")
    ap.add_argument("--steps", type=int, default=800, help="training steps per variant (experiment)")
    ap.add_argument(
        "--out", type=Path, default=Path("runs/physdex_experiment"), help="experiment output folder"
    )
    ap.add_argument("--seed", type=int, default=0, help="data/model/training seed (experiment)")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    ap.add_argument("--dp-only", action="store_true", help="only the 1- vs 2-process training speed")
    ap.add_argument("--quality", type=Path, default=None, help="dataset of the beyond-hold-state check")
    ap.add_argument("--predictability", type=Path, default=None, help="dataset: non-learned references")
    ap.add_argument(
        "--d-model", type=int, default=128, help="DiT width (--quality); 64 leaves the noise no room"
    )
    ap.add_argument("--layers", type=int, default=2, help="DiT blocks (--quality)")
    ap.add_argument("--n-obs-steps", type=int, default=1, help="observed states (--quality)")
    ap.add_argument("--batch-size", type=int, default=32, help="batch size (--quality)")
    ap.add_argument("--lr", type=float, default=1e-3, help="peak LR (--quality)")
    ap.add_argument(
        "--action-norm", choices=("per_joint", "per_step"), default="per_joint", help="(--quality)"
    )
    ap.add_argument(
        "--ckpt-every", type=int, default=None, help="also evaluate checkpoints every N steps (--quality)"
    )
    ap.add_argument("--ema-decay", type=float, default=None, help="EMA of the weights (--quality)")
    ap.add_argument(
        "--prediction", choices=("velocity", "sample"), default="velocity", help="DiT output (--quality)"
    )
    ap.add_argument(
        "--tau-sampling", choices=("uniform", "beta"), default="uniform", help="flow time τ (--quality)"
    )
    ap.add_argument("--eval-only", action="store_true", help="evaluate the run in --out (--quality)")
    ap.add_argument("--init-from", type=Path, default=None, help="policy to post-train (--quality)")
    ap.add_argument("--dp-steps", type=int, default=30, help="optimizer steps of each data-parallel run")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.predictability is not None:
        res = bench_predictability(args.predictability, args.n_obs_steps)
    elif args.quality is not None:
        recipe = quality_recipe(
            args.steps,
            args.d_model,
            args.layers,
            args.n_obs_steps,
            batch_size=args.batch_size,
            lr=args.lr,
            seed=args.seed,
            action_norm=args.action_norm,
            ckpt_every=args.ckpt_every,
            ema_decay=args.ema_decay,
            prediction=args.prediction,
            tau_sampling=args.tau_sampling,
        )
        res = bench_quality(
            args.quality, args.out, recipe, init_from=args.init_from, eval_only=args.eval_only
        )
    elif args.experiment:
        res = run_experiment(args.out, args.steps, seed=args.seed)
    elif args.dp_only:
        res = bench_data_parallel(args.dp_steps)
    else:
        res = bench_speed() | {"data_parallel": bench_data_parallel(args.dp_steps)}
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    sys.exit(main())
