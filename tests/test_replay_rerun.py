"""rerun recordings: written atomically, loadable by the rerun CLI, with the expected entities."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, Skeleton
from h2h.replay.rerun_log import write_recording


def _synthetic_skeleton(T: int = 15) -> Skeleton:
    K = len(KEYPOINT_NAMES)
    rng = np.random.default_rng(0)
    pos = rng.normal(0, 0.3, (K, 3))[None] + 0.01 * np.arange(T)[:, None, None]  # (T, K, 3)
    valid = np.ones((T, K), bool)
    valid[3, :5] = False
    pos[~valid] = np.nan
    return Skeleton(
        timestamps_s=np.arange(T) / 30.0,
        positions_m=pos,
        valid=valid,
        confidence=valid.astype(float),
        frame_status=np.array(["ok"] * T),
        fps=30.0,
        source="synthetic",
    )


def _rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def test_recording_verifies_and_contains_skeleton(tmp_path):
    out = write_recording(tmp_path / "rec.rrd", skeleton=_synthetic_skeleton())
    assert out.exists() and out.stat().st_size > 1000
    assert not list(tmp_path.glob(".*tmp*"))  # no temp file left behind
    verify = subprocess.run(
        [_rerun_cli(), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=120
    )
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run(
        [_rerun_cli(), "rrd", "print", "--verbose", str(out)], capture_output=True, text=True, timeout=120
    )
    text = printed.stdout + printed.stderr
    assert "world/skeleton/keypoints" in text
    assert "world/skeleton/bones" in text


def test_robot_tree_edges_follow_the_urdf():
    """Every link but the root has exactly one parent edge, and FK puts that parent where the URDF says."""
    from h2h.embodiment import load_primeu
    from h2h.replay.rerun_log import _robot_tree_edges

    emb = load_primeu()
    fk = emb.fk()
    names = list(fk.link_names)
    edges = _robot_tree_edges(emb.model, names)
    assert len(edges) == len(names) - 1  # a tree with one root
    children = edges[:, 1].tolist()
    assert len(set(children)) == len(children)
    for p, c in edges:
        assert emb.model.parent_link(names[c]) == names[p]
    # parent and child link origins are neighbours on the robot
    T = fk.link_poses(np.asarray(emb.keyframes["home"], float)[None])[0]  # (L, 4, 4)
    seg = np.linalg.norm(T[edges[:, 1], :3, 3] - T[edges[:, 0], :3, 3], axis=1)
    assert np.all(seg < 0.6)  # no edge jumps across the robot (PrimeU links are < 0.6 m)


def test_recording_with_robot_has_tree(tmp_path):
    from h2h.artifacts import Labels
    from h2h.embodiment import load_primeu

    emb = load_primeu()
    T = 4
    q = np.tile(np.asarray(emb.keyframes["home"], float), (T, 1))
    lab = Labels(
        joint_names=emb.action_order, timestamps_s=np.arange(T) / 30.0, q=q, status=["ok"] * T, fps=30.0
    )
    out = write_recording(tmp_path / "robot.rrd", skeleton=_synthetic_skeleton(T), labels=lab, embodiment=emb)
    printed = subprocess.run(
        [_rerun_cli(), "rrd", "print", "--verbose", str(out)], capture_output=True, text=True, timeout=120
    )
    text = printed.stdout + printed.stderr
    assert "world/robot/links" in text and "world/robot/tree" in text and "plots/joints" in text
    assert "world/robot/frames" in text
