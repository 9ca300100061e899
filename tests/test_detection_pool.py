"""The detection pool of ``h2h recover`` (:class:`h2h.perception.worker.DetectionPool`): its processes
start when it is made, before any job, and :func:`detect_views` runs its jobs there (SYNTHETIC videos)."""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from h2h.errors import H2HError, RecoveryError
from h2h.perception import PerceptionConfig
from h2h.perception import worker as worker_mod
from h2h.perception.registry import make_backend
from h2h.perception.worker import DetectionPool, pool_size
from h2h.recovery.pipeline import detect_views
from h2h.recovery.redetect import HandRequest, palm_gate, video_hand_finder
from h2h.synthetic.video import write_synthetic_video


def test_pool_size_detects_in_process_for_one_worker_or_one_view():
    assert pool_size(1, 4) == 0 and pool_size(2, 1) == 0 and pool_size(2, 0) == 0
    assert pool_size(2, 4) == 2 and pool_size(4, 3) == 3


def test_a_pool_starts_its_processes_before_any_job():
    """The executor alone would spawn them at the first jobs, after the caller's own start-up."""
    before = set(mp.active_children())
    with DetectionPool(2):
        started = set(mp.active_children()) - before
        assert len(started) == 2  # no job submitted yet
    assert not [p for p in started if p.is_alive()]  # closed with the pool


def test_detect_views_runs_in_the_callers_pool_and_leaves_it_open(tmp_path):
    jobs = []
    for name, n in (("a", 4), ("b", 3)):
        write_synthetic_video(tmp_path / f"{name}.mp4", n, width=96, height=64)
        jobs.append((name, tmp_path / f"{name}.mp4", (96, 64)))
    cfg = PerceptionConfig(mask=False)
    before = set(mp.active_children())
    with DetectionPool(2) as pool:
        started = set(mp.active_children()) - before
        for _ in range(2):  # the same pool twice: detect_views does not close the caller's pool
            seen: list[str] = []
            views, timings = detect_views(jobs, cfg, workers=1, progress=seen.append, pool=pool)
            assert sorted(seen) == ["a"] * 4 + ["b"] * 3  # counted from the pool's processes
            assert views == {"a": None, "b": None}  # nobody in these frames: no_person, as in-process
            assert set(timings) == {"a", "b"}
            assert set(mp.active_children()) - before == started  # no other process was started
    assert detect_views(jobs, cfg, workers=1)[0] == views


def test_a_process_that_dies_is_a_recovery_error_in_the_second_hand_pass_too():
    """A pool process that dies (killed, out of memory) is the user error detection gives (exit 1,
    with the fix), also when it dies in the second hand pass's search (it was a bare
    BrokenProcessPool there: "internal error", exit 3)."""
    with DetectionPool(1) as pool:
        with pytest.raises(RecoveryError, match="worker process died"):
            pool.run(os._exit, 3)  # the process dies in the job
        req = HandRequest(0, "cam0", 0, 0, "left", "left", np.zeros((21, 2)), 10.0)
        with pytest.raises(RecoveryError, match="worker process died"):
            video_hand_finder({"cam0": "cam0.mp4"}, pool=pool)([req], palm_gate(0.5))
    with pytest.raises(ValueError, match="closed"):
        pool.frames.put("cam0")  # close() closed the frame queue too


def test_an_error_a_job_raises_comes_back_as_a_user_error_with_its_message():
    """An H2HError raised in a pool job comes back as (kind, message), as detection's do: also one
    whose __init__ takes more than the message (UnknownNameError), which does not unpickle and was
    reported as a dead worker."""
    with DetectionPool(1) as pool:
        with pytest.raises(H2HError, match="keypoint backend.*no_such_backend") as err:
            pool.run(make_backend, "no_such_backend")
        assert "worker process died" not in str(err.value)
        assert pool.run(pool_size, 2, 4) == 2  # and the pool still runs jobs


def test_a_pool_that_cannot_start_its_processes_stops_those_it_started(monkeypatch):
    """Spawning the second process fails (EAGAIN / ENOMEM): a RecoveryError with the fix, and the
    process already started is shut down (no __exit__ runs for a pool that was never made)."""
    started = []

    class FailingSecondSpawn(ProcessPoolExecutor):
        def submit(self, fn, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
            if started:
                raise OSError(11, "Resource temporarily unavailable")
            future = super().submit(fn, *args, **kwargs)
            started.extend(self._processes.values())  # the process this first job spawned
            return future

    monkeypatch.setattr(worker_mod, "ProcessPoolExecutor", FailingSecondSpawn)
    with pytest.raises(RecoveryError, match="could not start"):
        DetectionPool(2)
    assert len(started) == 1
    started[0].join(20)
    assert not started[0].is_alive()
