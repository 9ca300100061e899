"""Crash safety of ``h2h batch``: SIGKILL the driver mid-run, rerun the same command: it completes,
no finished session is recomputed, no episode is duplicated or lost. SYNTHETIC sessions, real Ray.

One Ray worker (``--workers 1``): the sessions run one after another, so the driver is killed
after the first session finished and before the last one did, every time; 3 sessions keep
the cost small (each run pays the start of Ray and of one worker process)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from batch_helpers import synthetic_video_session
from h2h.dataset.lerobot_v3 import read_episodes, read_info
from h2h.dataset.merge import EXTRAS_PATH

pytest.importorskip("ray")
N = 3


def _cmd(src: Path, out: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "h2h.cli.main",
        "batch",
        str(src),
        "-o",
        str(out),
        "--workers",
        "1",
        "--stages",
        "recover,retarget,export",
        "--json",
    ]


def _env() -> dict[str, str]:
    src = str(Path(__file__).resolve().parents[1] / "src")
    return {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _markers(out: Path) -> dict[str, dict]:
    found = {}
    for p in (out / "sessions").glob("*/batch.json"):
        try:
            found[p.parent.name] = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            pass
    return found


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (Linux ``/proc``; parent links survive a new session)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()  # after "(comm)": state, ppid, ...
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def _kill_all(pids: set[int], group: int) -> None:
    """SIGKILL ``pids`` and the process group ``group``, then wait until none of them is left."""
    for target, kill in [(group, os.killpg)] + [(p, os.kill) for p in pids]:
        try:
            kill(target, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    deadline = time.time() + 30
    while time.time() < deadline and any(Path(f"/proc/{p}").exists() for p in pids):
        time.sleep(0.1)


def test_sigkill_driver_then_rerun_completes_without_recompute(tmp_path):
    src = tmp_path / "src"
    for i in range(N):
        synthetic_video_session(src / f"s{i}", ("grasp", "pour", "reach")[i], seed=i)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        _cmd(src, out),
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 600
    family: set[int] = set()
    try:
        while time.time() < deadline and not _markers(out) and proc.poll() is None:
            time.sleep(0.2)
        assert proc.poll() is None, "the batch ended before it could be killed"
        family = _descendants(proc.pid)  # Ray's processes of this run, found while the driver lives
        os.kill(proc.pid, signal.SIGKILL)  # the driver only
        proc.wait(30)
    finally:
        # then Ray's own processes of this run (raylet, workers), wherever their process group: a
        # worker still busy with the next session must not finish it (a session is one Ray task)
        # behind the test's back before the count below
        _kill_all(family | {p for f in family for p in _descendants(f)}, proc.pid)
    done_before = {k: v["run_id"] for k, v in _markers(out).items() if v["status"] == "ok"}
    assert 1 <= len(done_before) < N
    assert not (out / "dataset").exists()  # merged only at the end

    rerun = subprocess.run(_cmd(src, out), env=_env(), capture_output=True, text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    summary = json.loads(rerun.stdout)
    assert summary["landed"] == N and not summary["failed"]
    after = _markers(out)
    assert {k: after[k]["run_id"] for k in done_before} == done_before  # not recomputed
    report = json.loads((out / "batch_report.json").read_text())
    assert report["reused_from_earlier_run"] == len(done_before)
    info = read_info(out / "dataset")
    sessions = [json.loads(x)["session"] for x in (out / "dataset" / EXTRAS_PATH).read_text().splitlines()]
    assert info["total_episodes"] == N and sorted(sessions) == [f"s{i}" for i in range(N)]
    eps = read_episodes(out / "dataset")
    assert [e["episode_index"] for e in eps] == list(range(N))
    assert info["total_frames"] == sum(after[f"s{i}"]["summary"]["frames"] for i in range(N))
