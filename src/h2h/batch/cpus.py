"""Keep a batch task to the CPUs it declares (its Ray ``num_cpus``), on the node where it runs.

Ray counts CPUs; it does not bind a task to any (its workers may run anywhere on the node) and
only sets ``OMP_NUM_THREADS``. The stages start their own threads: MediaPipe's graph executors
(one pool per graph, sized to the node's CPUs), OpenCV's ``parallel_for`` pool (node CPUs), the
encoders'. A task declared 1 CPU on an idle 2-core node used 1.14 cores (session 9), and two of
them at once ask the node for more CPUs than it has.

:func:`bound_cpus` (entered by :func:`h2h.batch.worker.run_steps` around a task's steps):

- **claims** ``ceil(cpus)`` of this node's allowed CPUs for the task's duration: an exclusive
  ``flock`` on ``<lock_dir>/h2h-cpu-<i>.lock`` per CPU (released when the task ends or its
  process dies, so a killed worker never keeps a CPU). Ray never runs more tasks on a node than
  its CPUs allow, so with one Ray CPU per core every running task finds free cores; a batch
  sharing the node with another batch shares the same locks when both see the same temporary
  folder (:data:`LOCK_DIR`: ``tempfile.gettempdir()``, so not across containers, a service's
  private ``/tmp`` or another ``TMPDIR``: there each batch claims from the lowest CPU, and tasks
  of the two may share cores);
- **binds** the process to them (``os.sched_setaffinity``: every thread, the ones the stages
  start included, and the pools that size themselves to the allowed CPUs), and sets OpenCV's
  pool to ``ceil(cpus)`` threads;
- restores both when the task ends (Ray reuses the worker process for other tasks).

When fewer CPUs are free than the task needs (a node where Ray declares more CPUs than it has,
or other programs hold the locks), the task runs unbound, with the thread limit only, and says
so (:attr:`Binding.cpus` is empty, :attr:`Binding.reason` says why). Linux only: elsewhere only
the thread limit applies.
"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

#: Where the per-CPU lock files live (one node, every batch on it that sees this temporary folder).
LOCK_DIR = Path(tempfile.gettempdir()) / "h2h-batch-cpus"

#: :attr:`Binding.reason`: bound to the claimed CPUs.
BOUND = "bound"
#: :attr:`Binding.reason`: the task declared every CPU it may use; left as it is.
EVERY_CPU = "declared every allowed CPU"
#: :attr:`Binding.reason`: fewer CPUs free than declared (held by other tasks, or no lock folder).
NOT_FREE = "not enough free CPUs"
#: :attr:`Binding.reason`: no ``os.sched_setaffinity`` (not Linux).
NO_AFFINITY = "no CPU affinity on this platform"


@dataclass
class Binding:
    """What :func:`bound_cpus` did: the CPUs claimed (empty: unbound), the thread limit, and
    ``reason``: :data:`BOUND`, or why it is unbound (:data:`EVERY_CPU`: the task declared all the
    CPUs it may use, left as it is; :data:`NOT_FREE`: other tasks hold them; :data:`NO_AFFINITY`)."""

    cpus: tuple[int, ...]
    threads: int
    _files: list = field(default_factory=list, repr=False)
    reason: str = BOUND

    def as_dict(self) -> dict:
        return {"cpus": list(self.cpus), "threads": self.threads, "binding": self.reason}


def _claim(n: int, allowed: list[int], lock_dir: Path) -> tuple[list[int], list]:
    """Exclusive locks on ``n`` of ``allowed`` CPUs (fewer when fewer are free)."""
    got, files = [], []
    for cpu in allowed:
        if len(got) == n:
            break
        try:
            lock_dir.mkdir(parents=True, exist_ok=True)
            f = open(lock_dir / f"h2h-cpu-{cpu}.lock", "a+")  # noqa: SIM115 - held for the task's duration
        except OSError:  # no lock folder (read-only tmp): the task runs unbound
            break
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held by a running task
            f.close()
            continue
        got.append(cpu)
        files.append(f)
    return got, files


def thread_ids() -> list[int]:
    """The ids of this process's threads now (Linux ``/proc/self/task``); empty where unreadable."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return []


def _set_affinity(cpus: list[int]) -> None:
    """Bind every thread of this process to ``cpus`` (``sched_setaffinity(0)`` binds the calling
    thread only; the threads the body starts inherit its mask, the ones already running do not)."""
    for tid in thread_ids() or [0]:
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            os.sched_setaffinity(tid, cpus)


def _release(files: list) -> None:
    for f in files:
        with contextlib.suppress(OSError):
            fcntl.flock(f, fcntl.LOCK_UN)
        f.close()


@contextlib.contextmanager
def bound_cpus(cpus: float, lock_dir: Path | None = None) -> Iterator[Binding]:
    """Run the body on ``ceil(cpus)`` claimed CPUs of this node, with that many OpenCV threads."""
    import cv2  # lazy: `h2h --help` imports h2h.batch and loads no heavy library (test_cli_main)

    n = max(1, math.ceil(cpus))
    threads0 = cv2.getNumThreads()
    cv2.setNumThreads(n)
    can_bind = hasattr(os, "sched_setaffinity")
    before = sorted(os.sched_getaffinity(0)) if can_bind else []
    got, files = _claim(n, before, lock_dir or LOCK_DIR) if can_bind and len(before) > n else ([], [])
    reason = (NO_AFFINITY if not can_bind else EVERY_CPU if len(before) <= n
              else BOUND if len(got) == n else NOT_FREE)
    if len(got) < n:  # not enough free CPUs: unbound, threads limited only
        _release(files)
        got, files = [], []
    binding = Binding(tuple(got), n, files, reason)
    try:
        if got:
            _set_affinity(got)
        yield binding
    finally:
        if got:
            _set_affinity(before)
        _release(files)
        cv2.setNumThreads(threads0)


__all__ = ["BOUND", "EVERY_CPU", "LOCK_DIR", "NOT_FREE", "NO_AFFINITY", "Binding", "bound_cpus", "thread_ids"]
