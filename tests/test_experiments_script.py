"""Smoke test of ``scripts/run_experiments.py --tiny``: every step runs and writes readable results."""

from __future__ import annotations

import json

import numpy as np
import pytest

from script_helpers import load_script


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    mod = load_script("scripts/run_experiments.py")
    work = tmp_path_factory.mktemp("exp")
    results = work / "results"
    rc = mod.main(["--tiny", "--work", str(work), "--results", str(results)])
    return mod, work, results, rc


def test_tiny_run_writes_all_results(tiny_run):
    mod, work, results, rc = tiny_run
    assert rc == 0
    for name in (
        "human_dataset_synthetic.json",
        "tokenizer_diagnostics.json",
        "physdex_storyline.json",
        "physdex_loss_storyline.png",
        "SUMMARY.md",
    ):
        assert (results / name).is_file(), name
    md = (results / "SUMMARY.md").read_text()
    assert "## Action-interface diagnostics (issue 7)" in md and "## PhysDex loss storyline (issue 8)" in md
    png = (results / "physdex_loss_storyline.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_dataset_episodes_read_back(tiny_run):
    """The appended dataset has one episode per motion, and its rows equal the retargeted labels."""
    import pyarrow.parquet as pq

    from h2h.artifacts import Labels
    from h2h.dataset.lerobot_v3 import read_episodes, read_info

    mod, work, results, _ = tiny_run
    info = json.loads((results / "human_dataset_synthetic.json").read_text())
    root = work / mod.DS_NAME
    assert info["synthetic"] is True and info["episodes"] == len(mod.MOTIONS)
    assert read_info(root)["total_episodes"] == len(mod.MOTIONS)
    assert [e["episode_index"] for e in read_episodes(root)] == list(range(len(mod.MOTIONS)))
    rows = pq.read_table(root / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    ep = np.asarray(rows["episode_index"])
    state = np.asarray(rows["observation.state"], np.float32)  # (N, 60)
    for e in info["per_episode"]:
        labels = Labels.load(work / "synthetic_sessions" / e["name"] / "converted" / "labels.npz")
        np.testing.assert_array_equal(state[ep == e["episode_index"]], labels.q.astype(np.float32))


def test_tokenizer_and_policy_results_are_consistent(tiny_run):
    mod, _, results, _ = tiny_run
    tok = json.loads((results / "tokenizer_diagnostics.json").read_text())
    settings = [r["setting"] for r in tok["cross_domain"]["settings"]]
    assert settings == ["human_only", "robot_only", "robot_human"]
    assert tok["cross_domain"]["synthetic_robot"] is True
    assert "| paper: human_only |" in tok["markdown"]
    for r in tok["cross_domain"]["settings"]:
        assert np.isfinite(r["fast"]["ee_error_mm"]["mean"]) and r["fast"]["ee_error_mm"]["mean"] >= 0
    pol = json.loads((results / "physdex_storyline.json").read_text())
    assert set(pol["variants"]) == {"joint_only", "fk_aware"}
    for v in pol["variants"].values():
        h = v["heldout"]
        assert all(np.isfinite(h[k]) and h[k] >= 0 for k in mod.METRICS)
        assert [c["step"] for c in v["heldout_curve"]] == [2, 4]
    ratio = pol["fk_aware_over_joint_only"]["wrist_pos_mm"]
    j, f = pol["variants"]["joint_only"]["heldout"], pol["variants"]["fk_aware"]["heldout"]
    assert ratio == pytest.approx(f["wrist_pos_mm"] / j["wrist_pos_mm"])
