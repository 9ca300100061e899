"""Everything downstream follows the embodiment: on a SYNTHETIC G1 + BrainCo dataset the tokenizer
fits on 29-DoF chunks and PhysDex trains with DS-HKC through the G1's torch FK (mimic joints)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml

from h2h.cli.main import main
from h2h.embodiment.registry import load_robot


@pytest.fixture(scope="module")
def emb(g1_robot):
    return load_robot(g1_robot)


@pytest.fixture(scope="module")
def g1_dataset(emb, tmp_path_factory):
    from h2h.synthetic.robot_domain import write_synthetic_robot_dataset

    root = tmp_path_factory.mktemp("g1ds") / "g1_synthetic_robot"
    write_synthetic_robot_dataset(root, num_episodes=4, seconds=1.2, fps=30, seed=2, emb=emb)
    return root


def test_dataset_features_are_the_g1_joints(g1_dataset, emb):
    info = json.loads((g1_dataset / "meta" / "info.json").read_text())
    state = info["features"]["observation.state"]
    assert state["names"] == list(emb.action_order) and state["shape"] == [29]
    assert info["robot_type"] == "g1_brainco_synthetic_robot"


def test_tokenizer_fits_on_g1(g1_dataset, g1_robot, tmp_path, capsys):
    rc = main(["tokenizer", "fit", "--dataset", str(g1_dataset), "-o", str(tmp_path / "tok"), "--robot",
               str(g1_robot), "--horizon", "8", "--vocab", "300", "--stride", "2", "--json"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fit_windows"] > 0
    from h2h.tokenizer.diagnostics import all_windows, load_episodes
    from h2h.tokenizer.fast import FastTokenizer

    tok = FastTokenizer.load(tmp_path / "tok")
    assert tok.config.dof == 29 and tok.config.horizon == 8  # the G1 action space was fitted
    chunks = all_windows(load_episodes(g1_dataset, load_robot(g1_robot)), 8, 4).chunks[:5]
    back = tok.decode(tok.encode(chunks))
    assert np.abs(np.asarray(back.chunks) - chunks).max() < 0.05  # rad: quantization only


def test_physdex_trains_on_g1_with_dshkc_through_g1_fk(g1_dataset, g1_robot, emb, tmp_path, capsys):
    from h2h.policy.losses import DSHKC_SITES, build_dshkc_fk

    fk, lower, upper = build_dshkc_fk(emb, torch.float64)
    q = torch.tensor(emb.keyframes["home"], dtype=torch.float64)
    pos = fk(q)[0].numpy()
    ref = emb.fk(sites=DSHKC_SITES).site_poses(emb.keyframes["home"]).pos
    np.testing.assert_allclose(pos, ref, atol=1e-12)
    cfg = {
        "horizon": 8, "n_action_steps": 4, "num_inference_steps": 2, "encoder": {"use_image": False},
        "dit": {"d_model": 32, "n_layers": 1, "n_heads": 2}, "loss": {"warmup_steps": 0},
        "train": {"steps": 3, "batch_size": 8, "log_every": 1, "ckpt_every": 3, "val_episodes": 1,
                  "stats_samples": 50},
    }  # fmt: skip
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    rc = main(["train", "--dataset", str(g1_dataset), "--config", str(tmp_path / "cfg.yaml"), "--out",
               str(tmp_path / "run"), "--robot", str(g1_robot), "--json", "--no-progress"])  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert np.isfinite(summary["final_loss"]) and summary["heldout"]["fingertip_mm"] > 0
    saved = yaml.safe_load(next((tmp_path / "run").rglob("config.yaml")).read_text())
    assert saved["action_dim"] == 29 and saved["embodiment"] == str(g1_robot)
