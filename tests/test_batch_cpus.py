"""A batch task kept to the CPUs it declares (:func:`h2h.batch.cpus.bound_cpus`), without Ray."""

from __future__ import annotations

import os
import threading

import cv2
import pytest

from h2h.batch.cpus import BOUND, EVERY_CPU, NOT_FREE, _claim, _release, bound_cpus
from h2h.batch.engine import BatchConfig
from h2h.batch.sources import SessionSpec
from h2h.batch.worker import run_steps

pytestmark = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs Linux CPU affinity and at least 2 allowed CPUs",
)


def _affinity_of_thread_started_now() -> set[int]:
    seen: list[set[int]] = []
    t = threading.Thread(target=lambda: seen.append(os.sched_getaffinity(0)))
    t.start()
    t.join()
    return seen[0]


def test_a_task_is_bound_to_its_cpus_and_everything_is_restored(tmp_path):
    allowed, threads0 = os.sched_getaffinity(0), cv2.getNumThreads()
    # a thread already running when the task starts (a MediaPipe graph, OpenCV's pool, Ray's own)
    inside, go, done = [], threading.Event(), threading.Event()

    def running():
        go.wait()
        inside.append(os.sched_getaffinity(0))
        done.set()

    t = threading.Thread(target=running)
    t.start()
    with bound_cpus(1.0, tmp_path) as b:
        assert len(b.cpus) == 1 and b.threads == 1 and b.as_dict()["binding"] == BOUND
        assert os.sched_getaffinity(0) == set(b.cpus)
        assert _affinity_of_thread_started_now() == set(b.cpus)  # threads the stages start
        go.set()
        done.wait(5)
        assert inside == [set(b.cpus)]  # and the ones already running
        assert cv2.getNumThreads() == 1
    t.join()
    assert os.sched_getaffinity(0) == allowed and cv2.getNumThreads() == threads0


def test_running_tasks_get_distinct_cpus_and_one_without_free_cpus_runs_unbound(tmp_path):
    allowed = sorted(os.sched_getaffinity(0))
    a, fa = _claim(1, allowed, tmp_path)  # the claims of tasks running in other processes
    b, fb = _claim(len(allowed) - 1, allowed, tmp_path)
    assert not set(a) & set(b) and set(a) | set(b) == set(allowed)
    assert _claim(1, allowed, tmp_path) == ([], [])
    with bound_cpus(1.0, tmp_path) as c:  # every CPU is held: threads limited, not bound
        assert c.cpus == () and c.threads == 1 and os.sched_getaffinity(0) == set(allowed)
        assert c.reason == NOT_FREE  # the report tells "none free" from "declared every CPU"
    _release(fa)  # a task ended (or its process died): its CPU is free again
    with bound_cpus(1.0, tmp_path) as d:
        assert d.cpus == tuple(a)
    _release(fb)


def test_a_task_that_declares_every_cpu_is_left_as_it_is(tmp_path):
    n = len(os.sched_getaffinity(0))
    with bound_cpus(float(n), tmp_path) as b:
        assert b.cpus == () and b.threads == n and len(os.sched_getaffinity(0)) == n
        assert b.as_dict() == {"cpus": [], "threads": n, "binding": EVERY_CPU}


def test_a_task_not_kept_to_its_cpus_records_no_binding(tmp_path):
    """``BatchConfig(bind_cpus=False)`` / ``--no-bind-cpus`` submits ``cpus=None``: the task runs
    as it is and its report has no binding keys; a task kept to its CPUs has them (a session that
    fails at once: the report is written all the same)."""
    spec = SessionSpec("missing", "session", tmp_path / "missing" / "session.yaml").to_dict()
    task_cfg = BatchConfig(bind_cpus=False).task_config()
    free = run_steps(spec, str(tmp_path / "free"), task_cfg, ["recover"], None, "recover", "k", None)
    bound = run_steps(spec, str(tmp_path / "bound"), task_cfg, ["recover"], None, "recover", "k", 1.0)
    assert free["status"] == bound["status"] == "failed" and "not found" in free["error"]
    (t_free,), (t_bound,) = free["tasks"], bound["tasks"]
    assert t_free["declared_cpus"] is None and not {"cpus", "threads", "binding"} & set(t_free)
    assert t_bound["declared_cpus"] == 1.0 and t_bound["threads"] == 1
    assert t_bound["binding"] in (BOUND, NOT_FREE)  # NOT_FREE: another batch here holds the CPUs
