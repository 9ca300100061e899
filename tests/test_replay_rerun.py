"""rerun recordings: written atomically, loadable by the rerun CLI, with the expected entities."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from h2h.recovery.skeleton import KEYPOINT_NAMES, Skeleton
from h2h.replay.rerun_log import write_recording


def _synthetic_skeleton(T: int = 15) -> Skeleton:
    K = len(KEYPOINT_NAMES)
    rng = np.random.default_rng(0)
    pos = rng.normal(0, 0.3, (K, 3))[None] + 0.01 * np.arange(T)[:, None, None]  # (T, K, 3)
    valid = np.ones((T, K), bool)
    valid[3, :5] = False
    pos[~valid] = np.nan
    return Skeleton(timestamps_s=np.arange(T) / 30.0, positions_m=pos, valid=valid, confidence=valid.astype(float),
                    frame_status=np.array(["ok"] * T), fps=30.0, source="synthetic")


def _rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def test_recording_verifies_and_contains_skeleton(tmp_path):
    out = write_recording(tmp_path / "rec.rrd", skeleton=_synthetic_skeleton())
    assert out.exists() and out.stat().st_size > 1000
    assert not list(tmp_path.glob(".*tmp*"))  # no temp file left behind
    verify = subprocess.run([_rerun_cli(), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([_rerun_cli(), "rrd", "print", "--verbose", str(out)], capture_output=True, text=True,
                             timeout=120)
    text = printed.stdout + printed.stderr
    assert "world/skeleton/keypoints" in text
    assert "world/skeleton/bones" in text
