"""``h2h tokenizer fit|diagnose`` on tiny SYNTHETIC LeRobot v3 datasets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from h2h.cli.main import main


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    from h2h.synthetic.human_labels import write_synthetic_human_dataset
    from h2h.synthetic.robot_domain import write_synthetic_robot_dataset

    root = tmp_path_factory.mktemp("tok")
    write_synthetic_human_dataset(root / "synthetic_human", num_episodes=2, seed=0)
    write_synthetic_robot_dataset(root / "synthetic_robot", num_episodes=4, seconds=2.5, seed=0)
    return root / "synthetic_human", root / "synthetic_robot"


def test_diagnose_json_three_settings(datasets, capsys):
    human, robot = datasets
    rc = main(["tokenizer", "diagnose", "--human", str(human), "--robot", str(robot), "--windows", "12",
               "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["setting"]: r for r in out["settings"]}
    assert list(rows) == ["human_only", "robot_only", "robot_human"]
    for r in rows.values():
        f = r["fast"]
        assert r["eval_windows"] == 12
        assert np.isfinite(f["ee_error_mm"]["mean"]) and f["ee_error_mm"]["p95"] >= 0
        assert 0 < f["tokens_per_chunk"]["mean"] < 40 * 60
        assert f["malformed_decode_rate"] == 0.0
    assert rows["robot_human"]["fit_windows"] > rows["robot_only"]["fit_windows"]
    assert out["paper_human_only"]["ee_error_mm"]["mean"] == 5.34


def test_diagnose_human_only_and_synthetic_robot(datasets, capsys):
    human, _ = datasets
    assert main(["tokenizer", "diagnose", "--human", str(human), "--windows", "8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [r["setting"] for r in out["settings"]] == ["human_only"]
    assert out["robot_dataset"] is None
    assert main(["tokenizer", "diagnose", "--human", str(human), "--synthetic-robot", "--robot-episodes", "4",
                 "--windows", "8", "--no-binning", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["synthetic_robot"] is True and any("SYNTHETIC" in n for n in out["notes"])
    assert out["settings"][0]["eval"] == "synthetic robot" and "binning" not in out["settings"][0]


def test_fit_then_load(datasets, tmp_path, capsys):
    from h2h.tokenizer.diagnostics import all_windows, load_episodes
    from h2h.tokenizer.load import load_tokenizer

    human, _ = datasets
    rc = main(["tokenizer", "fit", "--dataset", str(human), "-o", str(tmp_path / "tok"), "--stride", "4",
               "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    tok = load_tokenizer(tmp_path / "tok")
    chunks = all_windows(load_episodes(human), 40, 4).chunks
    assert summary["fit_windows"] == len(chunks)
    assert summary["tokens_per_chunk_mean"] == pytest.approx(tok.tokens_per_chunk(chunks).mean())


def test_cli_errors_are_one_line(tmp_path, capsys):
    rc = main(["tokenizer", "diagnose", "--human", str(tmp_path), "--json"])
    assert rc == 1 and "h2h: error:" in capsys.readouterr().err
    rc = main(["tokenizer", "diagnose", "--json"])
    assert rc == 1 and "--synthetic-human" in capsys.readouterr().err
