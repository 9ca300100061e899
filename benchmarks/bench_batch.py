"""Benchmark of ``h2h batch`` (issue 15 targets). Prints JSON.

Parts (``--part``, default all):

- ``speedup``: video sessions (pose2sim-single copies, real MediaPipe detection on its 4 real
  views; SYNTHETIC stick-figure sessions with precomputed keypoints when the shared data is
  absent), the same batch with 1 and with 2 Ray workers, side by side in one process. Anchor:
  the single-worker run; target ratio >= 1.7 in video frames per second of wall time.
- ``importers``: SYNTHETIC EgoDex / SMPL-X episodes without video through import -> recover
  (skeleton copy) -> retarget on one worker; frames per second per core from source to labels
  (target >= 3000: the tasks' CPU, ``fps_per_cpu_second``; and their wall x declared CPUs,
  ``fps_per_core``), beside the measured batch as a whole (``whole_batch``: the driver's and Ray's
  daemons' CPU too), and separately the export stage with ego-video re-encoding (EgoDex
  episodes with a SYNTHETIC 1080p ego video, re-encoded at ``--image-size``).
- ``mixed``: >= 20 sessions mixing SYNTHETIC video sessions, importer fixtures, DexYCB and
  pose2sim-single, 2 broken on purpose; checks that every good session is in the merged
  dataset, both broken ones are reported, and runs lerobot-doctor (and
  ``scripts/check_lerobot_compat.sh`` when its lerobot 0.6.1 venv exists) on the merged dataset.

Usage: ``python benchmarks/bench_batch.py [--part speedup|importers|mixed] [--json] [--small]``;
A/B of the Ray task grouping: ``--part speedup --grouping session,step --rounds 2`` (the variants,
:data:`VARIANTS`: ``session``, one Ray task per session; ``step``, one per step; ``unbound``, one
per session with the CPU binding off, the 1-worker anchor of ``ratio_w2_over_unbound_w1``); interleaved
rounds within a time budget: ``--part speedup --rounds 3 --frames 16 --budget-s 420``
(``median_ratio``, ``ratios_all_rounds``; per round ``cores_used``, load average and ceilings
in ``ab``). Where the 2-worker run's wall goes, per run: ``serial_s`` (Ray's start and stop and the
merge, which no worker count shortens), ``task_thread_states`` (the fraction of a task's time in
which none of its worker's threads was runnable: waits on disk, Ray or a timer, whatever the
load) and ``ceiling_ratios_with_serial`` / ``ceiling_w2_over_unbound_w1`` (the most any 2-worker
run could give with those serial seconds and the 1-worker run's task CPU on every core).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ray  # noqa: E402

from _shared import REPO, pose2sim_calibration, shared_data  # noqa: E402
from h2h.artifacts import make_session  # noqa: E402
from h2h.batch.engine import BatchConfig, init_ray, machine_cpu_count, run_batch  # noqa: E402
from h2h.batch.report import OVERHEAD  # noqa: E402
from h2h.batch.sources import collect_sources  # noqa: E402
from h2h.capture.video import encode_mp4  # noqa: E402
from h2h.synthetic import importer_files as fx  # noqa: E402
from h2h.synthetic.capture import synthetic_keypoints  # noqa: E402
from h2h.synthetic.ego_session import save_synthetic_ego_exo_session  # noqa: E402

MOTIONS = ("grasp", "pour", "reach", "bimanual")


def synthetic_video_session(folder: Path, motion: str, seed: int, seconds: float, fps: int = 30) -> Path:
    """A SYNTHETIC ego-exo session (2 stick-figure 320x240 views with precomputed 2D keypoints)."""
    return save_synthetic_ego_exo_session(
        folder, motion, seed, seconds, fps, exo_size=(320, 240), ego_hw=(120, 160)
    )


def _first_frames(src: Path, dst: Path, n: int) -> Path:
    """The first ``n`` frames of ``src`` re-encoded (H.264, same size and rate) to ``dst``."""
    from h2h.capture.video import VideoReader, probe

    fps = probe(src).fps

    def frames():
        with VideoReader(src) as r:
            for i, _t, rgb in r:
                if i >= n:
                    return
                yield rgb

    encode_mp4(dst, frames(), fps, preset="veryfast")
    return dst


def pose2sim_session(folder: Path, frames: int | None = None) -> Path | None:
    """A session.yaml for the real pose2sim-single capture (4 views, 60 fps, 100 frames; the first
    ``frames`` of each view when given), or None when the shared data is absent."""
    data = shared_data()
    if data is None or not (data / "pose2sim-single").is_dir():
        return None
    root = data / "pose2sim-single"
    folder.mkdir(parents=True, exist_ok=True)
    calib = pose2sim_calibration(root).save(folder / "calib.toml")
    videos = {n: root / "videos" / f"{n}.mp4" for n in ("cam01", "cam02", "cam03", "cam04")}
    if frames is not None:
        videos = {n: _first_frames(p, folder / f"{n}_first{frames}.mp4", frames) for n, p in videos.items()}
    sess = make_session(videos, calib, "lunge and reach (pose2sim-single)", output_fps=30, root=folder)
    return sess.save(folder / "session.yaml")


def _rate(report: dict, kind: str, steps: tuple[str, ...]) -> dict:
    thr = report["throughput"].get(kind, {})
    frames = {s: thr[s]["frames"] for s in steps if s in thr}
    core = sum(thr[s]["core_seconds"] for s in steps if s in thr)
    cpu = sum(thr[s]["cpu_seconds"] for s in steps if s in thr)
    n = max(frames.values()) if frames else 0
    return {
        "frames": n,
        "core_seconds": core,
        "fps_per_core": n / core if core else None,
        "cpu_ms_per_frame": 1e3 * cpu / n if n else None,
        "fps_per_cpu_second": n / cpu if cpu else None,
        "per_stage_fps_per_core": {s: thr[s]["fps_per_core"] for s in steps if s in thr},
        "per_stage_cpu_ms_per_frame": {s: thr[s]["cpu_ms_per_frame"] for s in steps if s in thr},
    }


class RayProcessCPU:
    """CPU seconds that this process's Ray cluster used while a run lasted, by process name
    (``gcs_server``, ``raylet``, ``dashboard.py``, ``ray::DashboardAgent``, ..., ``task workers``).

    Every ``period_s`` the ``/proc`` listing is read for new processes and the ``stat`` of each Ray
    process; each process's last reading is kept (a process that exits between two readings loses
    at most ``period_s`` of its CPU). A process counts when it descends from this one (the driver
    starts the daemons, the raylet the workers), so another engineer's cluster on the machine is
    left out, and a process that ran before counts what it used since (a cluster reused across
    runs). Linux only (empty elsewhere).

    The sampler runs in the driver, on the machine it measures, and reports its own CPU
    (:attr:`sampler_cpu_s`). Until session 8 it read every process's command line and stat on
    every tick: ~14 CPU-ms per tick with ~100 processes, 0.06 cores at 4 Hz, taken from the
    workers in a 2-worker run on 2 cores; now a command line is read while its process is young
    or a Ray one (~0.5 CPU-ms per tick).

    Thread states (:attr:`states`): on every tick, the state of each thread of each task worker
    (``/proc/<pid>/task/<tid>/stat``): how many are ``R`` (running or waiting for a CPU) and how
    many ``D`` (waiting on disk). A tick in which a worker runs a task but none of its threads is
    ``R`` is a tick its task waited on something other than a CPU (disk, a sleep, Ray, a graph's
    timer): :func:`_task_waits`. Unlike CPU / wall, this does not depend on the machine's load."""

    def __init__(self, period_s: float = 0.5):
        self.period_s = period_s
        self.sampler_cpu_s = 0.0
        self._stop = threading.Event()
        self._tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._names: dict[int, str | None] = {}  # pid -> Ray process name (None: not Ray's)
        self._first_tick: dict[int, int] = {}  # pid -> the tick it was first seen in
        self._ppid: dict[int, int] = {}
        self._ticks = 0
        self.last: dict[int, tuple[str, float]] = {}
        self.states: dict[int, list[tuple[float, int, int]]] = {}  # pid -> [(unix time, R, D)]
        self._base = self._read()

    def _stat(self, pid: int) -> list[str] | None:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            return None
        self._ppid[pid] = int(stat[1])
        return stat

    def _read(self) -> dict[int, tuple[str, float]]:
        out: dict[int, tuple[str, float]] = {}
        try:
            pids = [int(p) for p in os.listdir("/proc") if p.isdigit()]
        except OSError:
            return out
        me, self._ticks = os.getpid(), self._ticks + 1
        for pid in pids:
            if pid == me:
                continue
            first = self._first_tick.setdefault(pid, self._ticks)
            # a command line is read again while its process is young (between fork and exec a
            # child shows its parent's) and for Ray processes (a worker renames itself ray::<task>)
            if pid not in self._names or self._names[pid] or self._ticks - first < 3:
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                self._names[pid] = _ray_process_name([c.decode(errors="replace") for c in cmd if c])
            name = self._names[pid]
            stat = self._stat(pid) if name else None
            if stat is not None:
                out[pid] = (name, (int(stat[11]) + int(stat[12])) / self._tick)  # utime + stime
                self._mine(pid)  # its ancestors' pids while they live (a dead one can't be read)
                if name.startswith("task workers"):
                    self._thread_states(pid)
        return out

    def _thread_states(self, pid: int) -> None:
        """Append ``(now, threads R, threads D)`` of ``pid`` to :attr:`states`."""
        now, r, d = time.time(), 0, 0
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            return
        for tid in tids:  # raw os.read: a quarter of read_text's CPU (0.33 ms per 26 threads)
            try:
                fd = os.open(f"/proc/{pid}/task/{tid}/stat", os.O_RDONLY)
            except OSError:  # the thread ended
                continue
            try:
                stat = os.read(fd, 512)
            except OSError:
                continue
            finally:
                os.close(fd)
            state = stat[stat.rfind(b")") + 2 : stat.rfind(b")") + 3]  # the field after "(comm)"
            r += state == b"R"
            d += state == b"D"
        self.states.setdefault(pid, []).append((now, r, d))

    def _mine(self, pid: int) -> bool:
        """Whether ``pid`` descends from this process (parents read on demand, e.g. a forkserver)."""
        me, seen = os.getpid(), set()
        while pid > 1 and pid not in seen:
            seen.add(pid)
            if pid not in self._ppid and self._stat(pid) is None:
                return False
            pid = self._ppid[pid]
            if pid == me:
                return True
        return False

    def _run(self) -> None:
        c0 = time.thread_time()
        while not self._stop.wait(self.period_s):
            self.last.update(self._read())
        self.last.update(self._read())
        self.sampler_cpu_s = time.thread_time() - c0

    def __enter__(self) -> RayProcessCPU:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _used(self) -> dict[int, tuple[str, float]]:
        """pid -> (name, CPU seconds during the run) of this cluster's processes."""
        return {
            pid: (name, cpu - (self._base[pid][1] if pid in self._base else 0.0))
            for pid, (name, cpu) in self.last.items()
            if self._mine(pid)
        }

    def by_name(self) -> dict[str, float]:
        tot: dict[str, float] = {}
        for name, cpu in self._used().values():
            tot[name] = tot.get(name, 0.0) + cpu
        return {k: round(v, 2) for k, v in sorted(tot.items(), key=lambda kv: -kv[1])}

    def task_workers(self) -> dict[str, float]:
        """CPU seconds per task-worker process (pid), to set beside the task CPU it reported."""
        used = self._used().items()
        return {str(pid): round(cpu, 2) for pid, (name, cpu) in used if name.startswith("task workers")}


def _ray_process_name(cmd: list[str]) -> str | None:
    """A short name of a Ray process from its command line, or None when it is not one."""
    if not cmd:
        return None
    if cmd[0].startswith("ray::"):
        return "ray::DashboardAgent" if "Dashboard" in cmd[0] else (
            "ray::RuntimeEnvAgent" if "RuntimeEnv" in cmd[0] else "task workers (ray::*)"
        )
    for c in cmd[:3]:
        base = os.path.basename(c)
        if "/ray/" in c and base in ("gcs_server", "raylet", "dashboard.py", "log_monitor.py", "monitor.py"):
            return base
        if "/ray/" in c and base.endswith(".py") and "default_worker" in base:
            return "task workers (ray::*)"
        # the agents before they rename themselves (ray::DashboardAgent, ray::RuntimeEnvAgent)
        if c.endswith("/ray/dashboard/agent.py"):
            return "ray::DashboardAgent"
        if c.endswith("/ray/_private/runtime_env/agent/main.py"):
            return "ray::RuntimeEnvAgent"
    return None


def _task_waits(res, states: dict[int, list[tuple[float, int, int]]]) -> dict:
    """Of the thread-state ticks that fall inside a task (:attr:`RayProcessCPU.states`), the
    fraction with no thread of its worker runnable (``waiting``: the task waited on something
    other than a CPU) and with one in disk wait (``disk``), over all tasks of the run. Only the
    task's own worker process is sampled: a task whose CPU is spent in child processes (``h2h
    recover``'s detection pool with ``detect_workers`` > 1) would count as waiting there; the
    default ``detect_workers=1`` detects in the worker itself."""
    n = waiting = disk = 0
    for o in res.outcomes:
        for t in o.get("tasks", []):
            a, b = t["started_unix"], t["started_unix"] + t["seconds"]
            for when, r, d in states.get(t["pid"], []):
                if a <= when <= b:
                    n += 1
                    waiting += r == 0
                    disk += r == 0 and d > 0
    return {
        "ticks": n,
        "waiting_fraction": waiting / n if n else None,
        "disk_wait_fraction": disk / n if n else None,
    }


def _timeline(res, t_sessions_unix: float) -> dict:
    """Per task-worker process: its tasks as ``[session, start_s, seconds, cpu_seconds]`` from the
    start of the sessions phase; plus the first task's delay, the gaps between a worker's tasks,
    each worker's idle tail (from its last task's end to the last end of any worker), and each
    worker's first-session extra seconds over the median of its later sessions."""
    per: dict[int, list] = {}
    for o in res.outcomes:
        for t in o.get("tasks", []):
            per.setdefault(t["pid"], []).append(
                [o["id"], round(t["started_unix"] - t_sessions_unix, 2), round(t["seconds"], 2),
                 round(t["cpu_seconds"], 2)]
            )
    for rows in per.values():
        rows.sort(key=lambda r: r[1])
    ends = {pid: rows[-1][1] + rows[-1][2] for pid, rows in per.items()}
    last = max(ends.values(), default=0.0)
    return {
        "tasks_per_worker": {str(pid): rows for pid, rows in per.items()},
        "first_task_start_s": min((rows[0][1] for rows in per.values()), default=None),
        "gaps_between_tasks_s": [
            round(b[1] - (a[1] + a[2]), 3) for rows in per.values() for a, b in itertools.pairwise(rows)
        ],
        "idle_tail_s": {str(pid): round(last - e, 2) for pid, e in ends.items()},
        "first_session_extra_s": {
            str(pid): round(rows[0][2] - float(np.median([r[2] for r in rows[1:]])), 2)
            for pid, rows in per.items() if len(rows) > 1
        },
    }


def _speedup_sessions(
    work: Path, small: bool, sessions: int | None = None, frames: int | None = None
) -> tuple[list, str]:
    n = sessions or (3 if small else 8)
    n_frames = frames or (20 if small else 40)
    base = pose2sim_session(work / "pose2sim", frames=n_frames)
    if base is not None:
        rows = [{"session": str(base), "id": f"pose2sim_{i}"} for i in range(n)]
        kind = f"pose2sim-single, first {n_frames} frames of its 4 real views (MediaPipe detection)"
    else:
        rows = []
        for i in range(n):
            p = synthetic_video_session(work / f"syn{i}", MOTIONS[i % 4], seed=i, seconds=2.0)
            rows.append({"session": str(p), "id": f"synthetic_{i}"})
        kind = "SYNTHETIC stick-figure sessions with precomputed 2D keypoints"
    man = work / "speedup.jsonl"
    man.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return collect_sources([man]), kind


#: Phases of ``run_batch`` outside its sessions phase (the same with 1 or 2 workers).
SERIAL_PHASES = ("prepare_s", "ray_init_s", "ray_shutdown_s", "merge_s")

#: Speedup variants (``--grouping``): (one Ray task per step, tasks kept to their declared CPUs).
VARIANTS = {"session": (False, True), "step": (True, True), "unbound": (False, False)}


def _speedup_run(specs: list, dst: Path, workers: int, variant: str) -> dict:
    """One timed batch of ``specs`` on ``workers`` Ray CPUs (a fresh embedded Ray)."""
    shutil.rmtree(dst, ignore_errors=True)
    per_step, bind = VARIANTS[variant]
    cfg = BatchConfig(
        stages=("recover", "retarget", "export"), workers=workers, output_fps=30, task_per_step=per_step,
        bind_cpus=bind,
    )
    load0 = os.getloadavg()[0]
    t0, c0, u0 = time.perf_counter(), time.process_time(), time.time()
    with RayProcessCPU() as ray_cpu:
        res = run_batch(specs, dst, cfg)
    wall = time.perf_counter() - t0
    ok = [o for o in res.outcomes if o["status"] == "ok"]
    frames = sum(int(o.get("summary", {}).get("frames", 0)) for o in ok)
    task_cpu = sum(t["cpu_seconds"] for o in res.outcomes for t in o.get("tasks", []))
    busy: dict[int, float] = {}
    for o in res.outcomes:
        for task in o.get("tasks", []):
            busy[task["pid"]] = busy.get(task["pid"], 0.0) + task["seconds"]
    sessions_s = res.phases.get("sessions_s") or wall
    return {
        "workers": workers,
        "tasks": "one per step" if per_step else "one per session",
        "bind_cpus": bind,
        "cpus_bound": sorted({str(t.get("cpus")) for o in res.outcomes for t in o.get("tasks", [])}),
        "wall_s": wall,
        "phases_s": res.phases,
        "task_seconds_per_worker_process": sorted(busy.values()),
        "task_seconds_per_session": {
            o["id"]: round(sum(t["seconds"] for t in o.get("tasks", [])), 2) for o in res.outcomes
        },
        "frames": frames,
        "frames_per_s": frames / wall,
        "ok": len(ok),
        "driver_cpu_s": time.process_time() - c0,
        "driver_cpu_sampler_s": ray_cpu.sampler_cpu_s,
        "task_cpu_s": task_cpu,
        "task_cpu_ms_per_frame": 1e3 * task_cpu / frames if frames else None,
        "cores_used": task_cpu / wall,
        "cores_used_sessions_phase": task_cpu / sessions_s,
        "load_avg_1min_start": load0,
        "load_avg_1min_end": os.getloadavg()[0],
        # where the time goes (diagnosis): Ray's own processes' CPU (the task workers' includes
        # their start and what lies outside tasks), and each worker's tasks on one time axis
        "ray_processes_cpu_s": ray_cpu.by_name(),
        "task_worker_process_cpu_s": ray_cpu.task_workers(),
        "timeline": _timeline(res, u0 + res.phases.get("prepare_s", 0.0) + res.phases.get("ray_init_s", 0.0)),
        # where a bound task's wall goes apart from its CPU, independent of the machine's load
        "task_thread_states": _task_waits(res, ray_cpu.states),
        # the parts of the wall no worker count shortens: Ray's start and stop, the merge
        "serial_s": sum(res.phases.get(k, 0.0) for k in SERIAL_PHASES),
    }


def _ratios(r1: dict, r2: dict) -> dict:
    s1, s2 = r1["phases_s"].get("sessions_s"), r2["phases_s"].get("sessions_s")
    return {
        "ratio": r2["frames_per_s"] / r1["frames_per_s"],
        # diagnosis only (not the target): the same ratio over the sessions phase alone (without
        # Ray's start and stop and the merge); the most 2 workers can give when one worker's tasks
        # already keep cores_used cores busy (its own threads: MediaPipe's graph, the decoder);
        # the CPU each frame costs with 2 workers over with 1 (contention: caches, memory, Ray)
        "ratio_sessions_phase_only": (r2["frames"] / s2) / (r1["frames"] / s1) if s1 and s2 else None,
        "ceiling_ratio": min(2.0, machine_cpu_count() / r1["cores_used"]) if r1["cores_used"] else None,
        "cpu_per_frame_2_over_1": (r2["task_cpu_ms_per_frame"] or 0) / (r1["task_cpu_ms_per_frame"] or 1),
        # the same ceiling with the cores that the 2-worker run's driver and Ray daemons took
        # (on 2 cores they come out of the workers' share; in the 1-worker run, of the idle core)
        "ceiling_ratio_less_driver_and_daemons": _ceiling_less_overhead(r1, r2),
        "ceiling_ratio_with_serial": _ceiling_with_serial(r1, r2),
    }


def _ceiling_with_serial(r1: dict, r2: dict) -> float | None:
    """The most a 2-worker run can give against ``r1``: ``r1``'s wall over the 2-worker run's
    serial phases (:data:`SERIAL_PHASES`, measured) plus ``r1``'s task CPU spread over every CPU
    of the machine (:func:`h2h.batch.engine.machine_cpu_count`, the CPUs this process may run on, as
    every ceiling here; no idle, no driver or Ray daemon, no CPU per frame lost to a second process)."""
    if not r1["task_cpu_s"]:
        return None
    return r1["wall_s"] / (r2["serial_s"] + r1["task_cpu_s"] / machine_cpu_count())


def _ceiling_less_overhead(r1: dict, r2: dict) -> float | None:
    """``(cpus - cores of the 2-worker run's driver and Ray daemons) / cores of the 1-worker run``."""
    if not r1["cores_used"] or not r2["wall_s"]:
        return None
    daemons = sum(v for k, v in r2.get("ray_processes_cpu_s", {}).items() if not k.startswith("task workers"))
    overhead = (daemons + r2["driver_cpu_s"]) / r2["wall_s"]
    return min(2.0, (machine_cpu_count() - overhead) / r1["cores_used"])


def _warm_up(work: Path) -> str:
    """An untimed batch before the timed runs: the on-disk numba cache and the OS file cache
    (MediaPipe's libraries and models, the recovery code), so that neither timed run pays a
    first compile or a first read from disk that the other does not. A SYNTHETIC session with
    precomputed keypoints, and the first 8 frames of pose2sim-single (real MediaPipe detection)
    when the shared data is there."""
    warm = synthetic_video_session(work / "warm", "reach", seed=99, seconds=1.0)
    rows = [{"session": str(warm), "id": "warm_synthetic"}]
    p2s = pose2sim_session(work / "warm_pose2sim", frames=8)
    if p2s is not None:
        rows.append({"session": str(p2s), "id": "warm_pose2sim"})
    man = work / "warm.jsonl"
    man.write_text("".join(json.dumps(r) + "\n" for r in rows))
    shutil.rmtree(work / "warm_out", ignore_errors=True)
    run_batch(collect_sources([man]), work / "warm_out", BatchConfig(workers=1, output_fps=30))
    return " + ".join(r["id"] for r in rows)


def _ab_summary(xs: list[dict]) -> dict:
    """The rounds of one grouping: ratios, both absolute throughputs, cores used, load, ceilings."""
    return {
        "ratios": [round(x["ratio"], 4) for x in xs],
        "median_ratio": float(np.median([x["ratio"] for x in xs])),
        "frames_per_s_w1": [round(x["runs"][1]["frames_per_s"], 4) for x in xs],
        "frames_per_s_w2": [round(x["runs"][2]["frames_per_s"], 4) for x in xs],
        "cores_used_w1_w2": [[round(x["runs"][w]["cores_used"], 3) for w in (1, 2)] for x in xs],
        "load_avg_1min_w1_w2_start": [
            [round(x["runs"][w]["load_avg_1min_start"], 2) for w in (1, 2)] for x in xs
        ],
        "ceiling_ratios": [round(x["ceiling_ratio"] or 0.0, 3) for x in xs],
        "ceiling_ratios_less_driver_and_daemons": [
            round(x["ceiling_ratio_less_driver_and_daemons"] or 0.0, 3) for x in xs
        ],
        "ceiling_ratios_with_serial": [round(x["ceiling_ratio_with_serial"] or 0.0, 3) for x in xs],
        "serial_s_w1_w2": [[round(x["runs"][w]["serial_s"], 2) for w in (1, 2)] for x in xs],
        "task_waiting_fraction_w1_w2": [
            [x["runs"][w]["task_thread_states"]["waiting_fraction"] for w in (1, 2)] for x in xs
        ],
        "rounds": xs,
    }


def part_speedup(
    work: Path, small: bool, groupings: tuple[str, ...] = ("session",), rounds: int = 1,
    sessions: int | None = None, frames: int | None = None, budget_s: float | None = None,
) -> dict:
    """1 and 2 Ray workers side by side; with several ``groupings`` (``session``: one Ray task per
    session, ``step``: one per step, ``unbound``: per session, not kept to the declared CPUs) and
    ``rounds``, the runs alternate (round 1: session w1, w2,
    step w1, w2; round 2: session w2, w1, step w2, w1; ...), so that every variant sees the same
    minutes and a drift over them favours neither worker count.
    ``sessions``: batch size (default 8: more sessions than workers, as in a corpus, whose
    thousands of sessions pay Ray's start and stop and each worker's first session once; 4 was
    the batch of sessions 6-9);
    ``frames``: pose2sim-single frames per session (default 40; fewer: shorter runs, in which
    Ray's start and each worker's first session weigh more); ``budget_s``: no round starts that
    would end past this many seconds from the part's start (at the last round's pace). After
    every round the part so far is written to ``work/speedup_partial.json``."""
    t_part = time.perf_counter()
    specs, kind = _speedup_sessions(work, small, sessions, frames)
    out: dict = {"sessions": len(specs), "video": kind, "runs": {}}
    out["warm_up"] = _warm_up(work)
    ab: dict[str, list] = {g: [] for g in groupings}
    for rnd in range(1, rounds + 1):
        t_round = time.perf_counter()
        for g in groupings:
            # ABBA: odd rounds run 1 worker first, even rounds 2 workers first, so that a drift of
            # the machine over the minutes (other work starting or ending) biases neither
            order = (1, 2) if rnd % 2 else (2, 1)
            pair = {w: _speedup_run(specs, work / f"speedup_{g}_w{w}", w, g) for w in order}
            ab[g].append({"round": rnd, "order": list(order), **_ratios(pair[1], pair[2]), "runs": pair})
        (work / "speedup_partial.json").write_text(json.dumps(ab, indent=1, default=str))
        pace = time.perf_counter() - t_round
        if budget_s and rnd < rounds and time.perf_counter() - t_part + pace > budget_s:
            out["rounds_left_out_for_budget"] = rounds - rnd
            break
    first = ab[groupings[0]][0]
    out["runs"] = {f"workers_{w}": r for w, r in first["runs"].items()}
    out["anchor"] = "workers_1 frames_per_s"
    out.update({k: v for k, v in first.items() if k not in ("runs", "round", "order")})
    out["tasks"] = first["runs"][1]["tasks"]
    out["target_ratio"] = 1.7
    out["met"] = out["ratio"] >= 1.7  # round 1, as in every session before
    ratios = [x["ratio"] for x in ab[groupings[0]]]
    out["ratios_all_rounds"] = [round(r, 4) for r in ratios]
    out["median_ratio"] = float(np.median(ratios))
    out["met_median"], out["met_every_round"] = out["median_ratio"] >= 1.7, min(ratios) >= 1.7
    # what a user sees, per round: both absolute throughputs of the whole run_batch call (Ray's
    # start and stop and the merge included), the ratio, the cores each run used and the ceiling
    out["ab"] = {g: _ab_summary(xs) for g, xs in ab.items()}
    main = out["ab"][groupings[0]]
    for k in ("frames_per_s_w1", "frames_per_s_w2", "ceiling_ratios"):
        out[f"median_{k}"] = float(np.median(main[k]))
    less = main["ceiling_ratios_less_driver_and_daemons"]
    out["median_ceiling_less_driver_and_daemons"] = float(np.median(less))
    cores = main["cores_used_w1_w2"]
    out["median_cores_used_w1_w2"] = [float(np.median([c[i] for c in cores])) for i in (0, 1)]
    if "unbound" in ab and groupings[0] != "unbound":
        # the 2-worker run of the default against the 1-worker run with unbound threads (the
        # baseline of sessions 6-9, whose worker used more than its 1 CPU), same rounds
        cross = [
            b["runs"][2]["frames_per_s"] / u["runs"][1]["frames_per_s"]
            for b, u in zip(ab[groupings[0]], ab["unbound"], strict=False)
        ]
        out["ratio_w2_over_unbound_w1"] = [round(r, 4) for r in cross]
        out["median_ratio_w2_over_unbound_w1"] = float(np.median(cross))
        # the most any 2-worker run could give against the unbound 1-worker run (whose threads
        # use the idle core: ~1.13 cores on a quiet machine), with the default run's serial phases
        cross_ceiling = [
            _ceiling_with_serial(u["runs"][1], b["runs"][2])
            for b, u in zip(ab[groupings[0]], ab["unbound"], strict=False)
        ]
        out["ceiling_w2_over_unbound_w1"] = [round(c or 0.0, 3) for c in cross_ceiling]
        # a bound 1-worker run got 1.0 core instead of ~1.14 (session 10, before BatchConfig.binds
        # left a batch that cannot fill the machine unbound): the target is met only against both
        # baselines, never against the slower one alone
        out["met"] = out["met"] and cross[0] >= 1.7
        out["met_median"] = out["met_median"] and out["median_ratio_w2_over_unbound_w1"] >= 1.7
        out["met_every_round"] = out["met_every_round"] and min(cross) >= 1.7
        out["met_judged_against"] = "both 1-worker baselines (bound and unbound)"
    else:
        out["met_judged_against"] = f"the {groupings[0]} 1-worker run only (add --grouping ...,unbound)"
    out["note"] = (
        "meaningful on a quiet machine only: cores_used says how much CPU each run got; with other "
        "work on the machine a second worker gets no second core"
    )
    return out


def _whole_batch(res, batch: dict, ray_cpu: RayProcessCPU, frames: int, cpus: int) -> dict:
    """The measured batch as a whole, beside the rate of its tasks (``source_to_labels``): every
    process's CPU while ``run_batch`` ran (the driver: sources, run keys, submission, the report;
    the task worker outside its tasks: Ray's own threads, argument and result transfer; Ray's
    daemons) and the wall time on ``cpus`` declared CPUs. The target's rate is the tasks' (a
    corpus's per-core cost: one batch pays the driver and the daemons once, however many cores run
    its tasks); this says how much a batch of this size adds around it."""
    procs = ray_cpu.by_name()
    workers = sum(v for k, v in procs.items() if k.startswith("task workers"))
    daemons = sum(v for k, v in procs.items() if not k.startswith("task workers"))
    task_cpu = sum(t["cpu_seconds"] for o in res.outcomes for t in o.get("tasks", []))
    cpu = batch["driver_cpu_s"] + workers + daemons
    return {
        "sessions": len(res.outcomes),
        "wall_s": round(batch["wall_s"], 3),
        "fps_wall_per_declared_cpu": frames / (batch["wall_s"] * cpus) if batch["wall_s"] else None,
        "cpu_s": {
            "tasks": round(task_cpu, 3),
            "task_worker_outside_tasks": round(max(0.0, workers - task_cpu), 3),
            "driver": round(batch["driver_cpu_s"], 3),
            "driver_cpu_sampler": round(ray_cpu.sampler_cpu_s, 3),
            "ray_daemons": round(daemons, 3),
        },
        "ray_processes_cpu_s": procs,
        "fps_per_cpu_second_all_processes": frames / cpu if cpu else None,
        "note": "per-process CPU from /proc at 2 Hz (0.01 s resolution); the driver's includes the sampler",
    }


def _synthetic_ego_frames(n: int):
    """``n`` SYNTHETIC 1920x1080 RGB frames (a flat grey that brightens frame by frame)."""
    return (np.full((1080, 1920, 3), (3 * t) % 255, np.uint8) for t in range(n))


def part_importers(work: Path, small: bool, image_size: tuple[int, int]) -> dict:
    T = 600 if small else 1800  # 20 s / 60 s at 30 Hz (EgoDex episodes are about a minute)
    n = 2 if small else 6
    src = work / "imp"
    src.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(n):
        kp = synthetic_keypoints(MOTIONS[i % 4], np.arange(T) / 30.0, seed=i)
        if i % 2 == 0:
            p = fx.write_egodex(src / f"{i}.hdf5", kp, f"{MOTIONS[i % 4]} (synthetic EgoDex layout)")
            rows.append({"format": "egodex", "source": str(p), "id": f"egodex_{i}"})
        else:
            p = fx.write_smpl(
                src / f"smplx_{i}.npz", kp, "smplx", 127, "y", 30.0, f"{MOTIONS[i % 4]} (synthetic)"
            )
            rows.append({"format": "smplx", "source": str(p), "id": f"smplx_{i}"})
    man = work / "importers.jsonl"
    man.write_text("".join(json.dumps(r) + "\n" for r in rows))
    dst = work / "importers_out"
    shutil.rmtree(dst, ignore_errors=True)
    # one Ray worker, warmed up first (imports, numba cache loads and compiles): a short episode
    # with export, then the measured episodes themselves into another folder, not measured. Which
    # kernels (and signatures) a clip needs depends on its motion and length: after a short
    # episode alone, a fresh checkout compiled kernels inside the measured run (two episodes at
    # 14-16 CPU-s instead of 0.4-0.9, main 8d859a2). The warm-up episode has a SYNTHETIC 1080p
    # ego video, so that the process's first video work (PyAV's import, ~90 CPU-ms) is not
    # charged to the first measured episode with video (session 8: its import step 0.11 CPU-s,
    # the second's 0.025, for the same 300 frames)
    init_ray(BatchConfig(workers=1))
    warm = work / "warm"
    wsrc = work / "imp_warm"
    wsrc.mkdir(parents=True, exist_ok=True)
    kp = synthetic_keypoints("reach", np.arange(90) / 30.0, seed=99)
    fx.write_egodex(wsrc / "warm.hdf5", kp, "reach (synthetic EgoDex layout, warm-up)")
    encode_mp4(wsrc / "warm.mp4", _synthetic_ego_frames(90), 30, preset="ultrafast")
    (work / "warm.jsonl").write_text(
        json.dumps({"format": "egodex", "source": str(wsrc / "warm.hdf5")}) + "\n"
    )
    shutil.rmtree(warm, ignore_errors=True)
    wres = run_batch(
        collect_sources([work / "warm.jsonl"]), warm,
        BatchConfig(stages=("recover", "retarget", "export"), image_size=image_size),
    )
    # what the worker's first episode paid on top (imports, numba cache loads, the robot model):
    # per-process costs, left out of the per-frame rates below, reported here
    first_episode = {
        k: round(v["cpu_seconds"], 3) for o in wres.outcomes for k, v in o.get("steps", {}).items()
    }
    shutil.rmtree(work / "warm_same", ignore_errors=True)
    cfg = BatchConfig(stages=("recover", "retarget"), workers=1)
    run_batch(collect_sources([man]), work / "warm_same", cfg)
    t0, c0 = time.perf_counter(), time.process_time()
    with RayProcessCPU() as ray_cpu:
        res = run_batch(collect_sources([man]), dst, cfg)
    batch = {"wall_s": time.perf_counter() - t0, "driver_cpu_s": time.process_time() - c0}
    rep = json.loads(res.report_json.read_text())
    no_video = _rate(rep, "skeleton", ("import", "recover", "retarget", OVERHEAD))
    whole = _whole_batch(res, batch, ray_cpu, no_video["frames"], cpus=1)
    # with ego video: EgoDex episodes with a SYNTHETIC 1080p ego video, export re-encodes it
    Tv = 150 if small else 300
    vsrc = work / "imp_video"
    vsrc.mkdir(parents=True, exist_ok=True)
    vrows = []
    for i in range(2):
        kp = synthetic_keypoints("grasp", np.arange(Tv) / 30.0, seed=10 + i)
        p = fx.write_egodex(vsrc / f"{i}.hdf5", kp, "grasp (synthetic EgoDex layout, synthetic 1080p video)")
        encode_mp4(vsrc / f"{i}.mp4", _synthetic_ego_frames(Tv), 30, preset="ultrafast")
        vrows.append({"format": "egodex", "source": str(p), "id": f"egodex_video_{i}"})
    vman = work / "importers_video.jsonl"
    vman.write_text("".join(json.dumps(r) + "\n" for r in vrows))
    vdst = work / "importers_video_out"
    shutil.rmtree(vdst, ignore_errors=True)
    vres = run_batch(
        collect_sources([vman]),
        vdst,
        BatchConfig(stages=("recover", "retarget", "export"), workers=1, image_size=image_size),
    )
    vrep = json.loads(vres.report_json.read_text())
    ray.shutdown()
    return {
        "anchor": "frames per core-second, import + recover + retarget, one warmed-up Ray worker",
        "note": "fps_per_core: frames / (wall x declared CPUs), shared machine; fps_per_cpu_second: task CPU",
        "episodes": n,
        "frames_per_episode": T,
        "source_to_labels": no_video,
        "target_fps_per_core": 3000,
        "met_wall": bool(no_video["fps_per_core"] and no_video["fps_per_core"] >= 3000),
        "met_cpu": bool(no_video["fps_per_cpu_second"] and no_video["fps_per_cpu_second"] >= 3000),
        "whole_batch": whole,
        "warm_up_episode_cpu_s_per_step": {"frames": 90, "ego_video_frames": 90, **first_episode},
        "with_ego_video": {
            "episodes": 2,
            "frames_per_episode": Tv,
            "video": "SYNTHETIC 1920x1080 H.264, 30 fps",
            "export_image_size": list(image_size),
            "source_to_labels": _rate(vrep, "skeleton", ("import", "recover", "retarget", OVERHEAD)),
            "export_with_reencode": _rate(vrep, "skeleton", ("export",)),
            "cpu_s_per_episode_step": {
                o["id"]: {k: round(v["cpu_seconds"], 3) for k, v in o.get("steps", {}).items()}
                for o in vres.outcomes
            },
        },
        "failed": [o["id"] for o in res.outcomes + vres.outcomes if o["status"] != "ok"],
    }


def _doctor(dataset: Path) -> dict:
    exe = Path(sys.executable).with_name("lerobot-doctor")
    if not exe.exists():
        return {"ran": False, "why": "lerobot-doctor not installed"}
    p = subprocess.run(
        [str(exe), "check", str(dataset), "--json"], capture_output=True, text=True, timeout=600
    )
    rep = json.loads(p.stdout)
    fails = [
        (c["name"], m["message"]) for c in rep["checks"] for m in c["messages"] if m["severity"] == "FAIL"
    ]
    return {"ran": True, "overall": rep.get("overall_severity"), "fails": fails, "passed": not fails}


def _compat(dataset: Path) -> dict:
    venv = Path(os.environ.get("H2H_LEROBOT_VENV", Path.home() / ".cache/h2h/lerobot-0.6.1-py312"))
    if not (venv / "bin" / "python").exists():
        return {
            "ran": False,
            "why": f"no lerobot 0.6.1 venv at {venv} (scripts/check_lerobot_compat.sh creates it)",
        }
    p = subprocess.run(
        ["bash", str(REPO / "scripts" / "check_lerobot_compat.sh"), str(dataset)],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    return {
        "ran": True,
        "returncode": p.returncode,
        "passed": p.returncode == 0,
        "tail": p.stdout[-1500:] + p.stderr[-1500:],
    }


def part_mixed(work: Path, small: bool) -> dict:
    src = work / "mixed"
    rows: list[dict] = []
    n_syn = 4 if small else 8
    for i in range(n_syn):
        p = synthetic_video_session(src / f"synthetic_{i}", MOTIONS[i % 4], seed=100 + i, seconds=2.0)
        rows.append({"session": str(p), "id": f"synthetic_video_{i}"})
    T = 120
    (src / "egodex").mkdir(parents=True, exist_ok=True)
    for i in range(4 if small else 6):
        kp = synthetic_keypoints(MOTIONS[i % 4], np.arange(T) / 30.0, seed=200 + i)
        p = fx.write_egodex(src / "egodex" / f"{i}.hdf5", kp, f"{MOTIONS[i % 4]} (synthetic EgoDex layout)")
        rows.append({"format": "egodex", "source": str(p), "id": f"egodex_{i}"})
    for i, (model, J) in enumerate((("smplx", 127), ("smplh", 73), ("smplx", 144))):
        kp = synthetic_keypoints(MOTIONS[i % 4], np.arange(T) / 30.0, seed=300 + i)
        p = fx.write_smpl(
            src / f"{model}_{i}.npz", kp, model, J, "y", 30.0, f"{MOTIONS[i % 4]} ({model}, synthetic)"
        )
        rows.append({"format": model, "source": str(p), "id": f"{model}_{i}"})
    kp = synthetic_keypoints("bimanual", np.arange(T) / 30.0, seed=400)
    bp, _ = fx.write_egoexo4d(src / "egoexo", kp)
    rows.append(
        {"format": "egoexo4d", "source": str(bp), "id": "egoexo4d_0", "instruction": "bimanual (synthetic)"}
    )
    data = shared_data()
    if data is not None and (data / "dexycb-grasp" / "dexycb_motion.pkl").is_file():
        rows.append(
            {"format": "dexycb", "source": str(data / "dexycb-grasp" / "dexycb_motion.pkl"), "id": "dexycb"}
        )
    p2s = pose2sim_session(work / "mixed_pose2sim")
    if p2s is not None:
        rows.append({"session": str(p2s), "id": "pose2sim_single"})
    # broken on purpose: a session whose exo video is missing, and a truncated EgoDex file
    broken = synthetic_video_session(src / "broken_video", "reach", seed=999, seconds=1.0)
    (broken.parent / "synthetic_cam1.mp4").unlink()
    rows.append({"session": str(broken), "id": "broken_missing_video"})
    (src / "broken.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n truncated")
    rows.append({"format": "egodex", "source": str(src / "broken.hdf5"), "id": "broken_egodex"})
    man = work / "mixed.jsonl"
    man.write_text("".join(json.dumps(r) + "\n" for r in rows))
    dst = work / "mixed_out"
    shutil.rmtree(dst, ignore_errors=True)
    res = run_batch(
        collect_sources([man]),
        dst,
        BatchConfig(stages=("recover", "retarget", "export"), workers=2, output_fps=30),
    )
    good = [o for o in res.outcomes if not o["id"].startswith("broken")]
    broken_out = [o for o in res.outcomes if o["id"].startswith("broken")]
    return {
        "sessions": len(res.outcomes),
        "kinds": {
            k: sum(r["id"].startswith(k) for r in rows)
            for k in ("synthetic_video", "egodex", "smpl", "egoexo4d", "dexycb", "pose2sim")
        },
        "good_merged": sum(bool(o.get("merged")) for o in good),
        "good": len(good),
        "every_good_session_merged": all(o.get("merged") for o in good),
        "not_merged": {o["id"]: o.get("error") or o.get("merge_note") for o in good if not o.get("merged")},
        "broken_reported": {o["id"]: o.get("error") for o in broken_out},
        "both_broken_reported": all(o["status"] == "failed" and o.get("error") for o in broken_out)
        and len(broken_out) == 2,
        "exit_code": res.exit_code,
        "dataset": res.merge,
        "label_verdicts": {o["id"]: (o.get("label") or {}).get("verdict") for o in res.outcomes},
        "wall_s": res.wall_seconds,
        "lerobot_doctor": _doctor(res.dataset) if res.dataset else {"ran": False},
        "check_lerobot_compat": _compat(res.dataset) if res.dataset else {"ran": False},
        "report": str(res.report_html),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("speedup", "importers", "mixed", "all"), default="all")
    ap.add_argument("--small", action="store_true", help="fewer and shorter sessions (smoke run)")
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--work", type=Path, default=None, help="keep the outputs here (default: a temp folder)")
    ap.add_argument("--image-size", default="224x224", help="export size for the ego re-encode part (HxW)")
    ap.add_argument(
        "--grouping", default="session",
        help="speedup: A/B variants, comma-separated: session (one Ray task per session), step (per "
        "step), unbound (one per session, threads not kept to the declared CPUs)",
    )
    ap.add_argument("--rounds", type=int, default=1, help="speedup: rounds of the alternating A/B")
    ap.add_argument(
        "--budget-s", type=float, default=None,
        help="speedup: start no round that would end past this many seconds (at the last round's pace)",
    )
    ap.add_argument(
        "--frames", type=int, default=None,
        help="speedup: pose2sim-single frames per session (default 40, --small 20)",
    )
    ap.add_argument(
        "--sessions", type=int, default=None,
        help="speedup: sessions per batch (default 8, --small 3; sessions 6-9 used 4)",
    )
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="h2h_bench_batch_"))
    work.mkdir(parents=True, exist_ok=True)
    hw = tuple(int(v) for v in args.image_size.lower().split("x"))
    result: dict = {"benchmark": "bench_batch", "cpus": machine_cpu_count()}
    result["load_avg_start"] = os.getloadavg()
    parts = ("speedup", "importers", "mixed") if args.part == "all" else (args.part,)
    for part in parts:
        t0 = time.perf_counter()
        if part == "speedup":
            groupings = tuple(g.strip() for g in args.grouping.split(",") if g.strip())
            bad = [g for g in groupings if g not in VARIANTS]
            if bad or not groupings:
                ap.error(f"--grouping takes {', '.join(VARIANTS)}, got {args.grouping!r}")
            result[part] = part_speedup(
                work / part, args.small, groupings, max(1, args.rounds), args.sessions, args.frames,
                args.budget_s,
            )
        elif part == "importers":
            result[part] = part_importers(work / part, args.small, hw)
        else:
            result[part] = part_mixed(work / part, args.small)
        result[part]["bench_wall_s"] = time.perf_counter() - t0
    result["load_avg_end"] = os.getloadavg()
    result["work"] = str(work)
    print(json.dumps(result, indent=2, default=str))


if __name__ == "__main__":
    main()
