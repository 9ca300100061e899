"""The `h2h` entry point: every command area is listed, and errors are one line, never a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from h2h.cli.main import main

COMMANDS = (
    "robot", "session", "calib", "recover", "retarget", "export", "convert", "demo", "replay", "report",
    "tokenizer", "train", "serve", "eval-policy",
)


def _run(*args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "h2h.cli.main", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_help_lists_every_command_area():
    out = _run("--help")
    assert out.returncode == 0
    for cmd in COMMANDS:
        assert cmd in out.stdout, cmd


#: Libraries that cost a second or more to import: `h2h --help` loads none of them (numba/LLVM is
#: loaded by the first compiled kernel call, scipy by the solvers, torch by the policy commands).
HEAVY = ("numba", "llvmlite", "scipy", "torch", "ray", "mujoco", "mediapipe", "cv2", "matplotlib", "pyarrow",
         "av", "rerun")


def test_help_imports_no_heavy_library():
    code = f"import sys, h2h.cli.main; print([m for m in {HEAVY!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("argv", [["no-such-command"], ["robot", "info", "--no-such-option"]])
def test_usage_errors_exit_2_without_traceback(argv):
    out = _run(*argv)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("h2h: usage error:") and "--help" in lines[0]


def test_h2h_error_is_one_line_and_exit_1(tmp_path, capsys):
    rc = main(["retarget", str(tmp_path / "missing.npz"), "-o", str(tmp_path / "labels.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert len(err) == 1 and err[0].startswith("h2h: error:") and "does not exist" in err[0]
    assert not (tmp_path / "labels.npz").exists()
