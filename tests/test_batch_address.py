"""``h2h batch --address``: join a running Ray cluster instead of starting one. The cluster is a real
local head (``ray start --head --block`` on free ports, in its own process group, stopped by that
group only: other Ray instances on the machine are left alone). SYNTHETIC sessions."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

from batch_helpers import synthetic_video_session
from h2h.dataset.lerobot_v3 import read_info

pytest.importorskip("ray")
SRC = str(Path(__file__).resolve().parents[1] / "src")
RAY = Path(sys.executable).with_name("ray")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


#: Ray 2.60 clusters use token authentication: the head and every driver share this test's token.
_RAY_AUTH = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": uuid.uuid4().hex, "RAY_USAGE_STATS_ENABLED": "0"}


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "RAY_AUTH_TOKEN_PATH"} | _RAY_AUTH
    return env | {"PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _stop(proc: subprocess.Popen) -> None:
    """Stop the head's process group (SIGTERM, then SIGKILL): this cluster only."""
    for sig, wait in ((signal.SIGTERM, 5), (signal.SIGKILL, 10)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


@pytest.fixture
def ray_head():
    """``host:port`` of a one-CPU Ray head started for this test (workers import h2h from src/)."""
    if not RAY.exists():
        pytest.skip(f"no ray CLI next to {sys.executable}")
    port, nm, om, client, agent, agent_grpc, env_agent, metrics = _free_ports(8)
    temp = tempfile.mkdtemp(prefix="h2hray", dir="/tmp")  # short: Ray's socket paths are long
    cmd = [
        str(RAY), "start", "--head", "--block", "--num-cpus=1", "--include-dashboard=false",
        "--disable-usage-stats", "--node-ip-address=127.0.0.1", f"--port={port}",
        f"--node-manager-port={nm}", f"--object-manager-port={om}", f"--ray-client-server-port={client}",
        f"--dashboard-agent-listen-port={agent}", f"--dashboard-agent-grpc-port={agent_grpc}",
        f"--runtime-env-agent-port={env_agent}", f"--metrics-export-port={metrics}", f"--temp-dir={temp}",
    ]  # fmt: skip
    proc = subprocess.Popen(
        cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"ray start exited {proc.returncode}: {proc.stderr.read().decode()[-1500:]}")
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.5)
        else:
            pytest.fail("the Ray head did not open its port within 120 s")
        yield address
    finally:
        _stop(proc)
        shutil.rmtree(temp, ignore_errors=True)


def test_batch_joins_an_existing_cluster(ray_head, tmp_path):
    src = tmp_path / "src"
    synthetic_video_session(src / "a_grasp", "grasp", seed=1)
    synthetic_video_session(src / "b_pour", "pour", seed=2)
    out = tmp_path / "out"
    cmd = [
        sys.executable, "-m", "h2h.cli.main", "batch", str(src), "-o", str(out),
        "--address", ray_head, "--stages", "recover,retarget,export", "--json",
    ]  # fmt: skip
    driver = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = driver.communicate(timeout=600)
    assert driver.returncode == 0, stderr[-2000:]
    summary = json.loads(stdout)
    assert summary["landed"] == 2 and not summary["failed"]
    assert read_info(out / "dataset")["total_episodes"] == 2
    rep = json.loads((out / "batch_report.json").read_text())
    assert rep["config"]["address"] == ray_head
    # the steps ran in the cluster's worker processes, not in the driver
    for sid in ("a_grasp", "b_pour"):
        assert json.loads((out / "sessions" / sid / "batch.json").read_text())["pid"] != driver.pid
    # a wrong address is a one-line user error (exit 1), not a hang or a traceback
    bad = subprocess.run(
        cmd[:-5] + ["--address", f"127.0.0.1:{_free_ports(1)[0]}", "--stages", "recover", "--json"],
        env=_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 1, bad.stderr[-2000:]
    assert "no Ray cluster at 127.0.0.1:" in bad.stderr and "Traceback" not in bad.stderr
