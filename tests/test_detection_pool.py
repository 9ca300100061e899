"""The detection pool of ``h2h recover`` (:class:`h2h.perception.worker.DetectionPool`): its processes
start when it is made, before any job, and :func:`detect_views` runs its jobs there (SYNTHETIC videos)."""

from __future__ import annotations

import multiprocessing as mp

from h2h.perception import PerceptionConfig
from h2h.perception.worker import DetectionPool, pool_size
from h2h.recovery.pipeline import detect_views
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
