"""``h2h batch`` on a real embedded Ray (one instance for this module, 1 CPU: one worker process
to start, the sessions one after another): failure isolation, one merged dataset, the report,
reruns that recompute nothing, manifests. SYNTHETIC sessions."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from batch_helpers import synthetic_video_session
from h2h.batch.engine import EXIT_NONE, EXIT_PART, RAY_SYSTEM_CONFIG, BatchConfig, run_batch
from h2h.batch.report import OVERHEAD
from h2h.batch.sources import SessionSpec, collect_sources
from h2h.batch.worker import work_estimate
from h2h.dataset.lerobot_v3 import read_episodes, read_info
from h2h.dataset.merge import EXTRAS_PATH
from h2h.errors import BatchError

ray = pytest.importorskip("ray")
STAGES = ("recover", "retarget", "export")


@pytest.fixture(scope="module")
def ray_local():
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False,
             _system_config=RAY_SYSTEM_CONFIG)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("batch_sources")
    synthetic_video_session(root / "a_grasp", "grasp", seed=1)
    synthetic_video_session(root / "b_pour", "pour", seed=2)
    bad = synthetic_video_session(root / "c_broken", "reach", seed=3)
    (bad.parent / "synthetic_cam1.mp4").unlink()  # broken on purpose: a view is missing
    return root


def test_batch_isolates_failures_and_merges_the_rest(ray_local, sources, tmp_path):
    specs = collect_sources([sources])
    assert [s.id for s in specs] == ["a_grasp", "b_pour", "c_broken"]
    seen = []
    config = BatchConfig(stages=STAGES, workers=2)
    res = run_batch(specs, tmp_path / "out", config, progress=lambda d, n, f, o: seen.append((d, n, f)))
    assert res.exit_code == EXIT_PART
    st = {o["id"]: o for o in res.outcomes}
    assert st["a_grasp"]["status"] == st["b_pour"]["status"] == "ok"
    bad = st["c_broken"]
    assert bad["status"] == "failed" and bad["failed_step"] == "recover"
    assert "synthetic_cam1.mp4" in bad["error"] and "\n" not in bad["error"]
    assert seen[-1] == (3, 3, 1)
    # each task kept to its 1 declared CPU: OpenCV's pool 1 thread, bound to one CPU when one was
    # free (none is when another batch on this machine holds them: then it runs unbound)
    # (a machine with more CPUs than the 2 workers: unbound, BatchConfig.binds)
    tasks = [t for o in res.outcomes for t in o["tasks"]]
    assert tasks and all(t["declared_cpus"] == 1.0 for t in tasks)
    if config.binds():
        assert all(t["threads"] == 1 and len(t["cpus"]) in (0, 1) for t in tasks)
    else:
        assert not any("threads" in t or "cpus" in t for t in tasks)
    # one merged dataset with the two good episodes, in source order, tasks deduplicated
    info = read_info(res.dataset)
    eps = read_episodes(res.dataset)
    assert info["total_episodes"] == 2 and len(eps) == 2
    assert info["total_frames"] == sum(st[i]["summary"]["frames"] for i in ("a_grasp", "b_pour"))
    assert "observation.images.ego" in info["features"]
    extras = [json.loads(x)["session"] for x in (res.dataset / EXTRAS_PATH).read_text().splitlines()]
    assert extras == ["a_grasp", "b_pour"]
    tasks = pq.read_table(res.dataset / "meta/tasks.parquet").to_pydict()["task"]
    assert len(tasks) == len(set(tasks)) == 2
    # each session's own outputs and the report
    assert (tmp_path / "out/sessions/a_grasp/labels.npz").is_file()
    assert (tmp_path / "out/sessions/a_grasp/dataset/meta/info.json").is_file()
    rep = json.loads(res.report_json.read_text())
    assert rep["succeeded"] == 2 and rep["failed"] == 1
    assert {r["id"]: r["status"] for r in rep["per_session"]}["c_broken"] == "failed"
    video = rep["throughput"]["video"]
    assert set(video) == {*STAGES, OVERHEAD} and video["retarget"]["fps_per_core"] > 0
    # with the default CPUs a session is one task: its time outside the stages is the overhead row
    tasks = st["a_grasp"]["tasks"]
    assert [t["steps"] for t in tasks] == [list(STAGES)] and tasks[0]["cpu_seconds"] > 0
    assert video[OVERHEAD]["sessions"] == 2 and video[OVERHEAD]["cpu_seconds"] >= 0
    assert rep["projection"]["video"]["core_hours_total"] > 0
    assert "c_broken" in res.report_html.read_text()

    # rerun: the finished sessions are reused, not recomputed; the broken one is tried again
    before = {
        i: json.loads((tmp_path / f"out/sessions/{i}/batch.json").read_text())["run_id"]
        for i in ("a_grasp", "b_pour")
    }
    res2 = run_batch(specs, tmp_path / "out", BatchConfig(stages=STAGES, workers=2))
    after = {
        i: json.loads((tmp_path / f"out/sessions/{i}/batch.json").read_text())["run_id"]
        for i in ("a_grasp", "b_pour")
    }
    assert before == after and res2.exit_code == EXIT_PART
    assert [o["reused"] for o in res2.outcomes] == [True, True, False]
    assert read_info(res2.dataset)["total_episodes"] == 2


def test_manifest_rows_and_bad_sources(ray_local, sources, tmp_path):
    man = tmp_path / "m.jsonl"
    man.write_text(
        json.dumps({"session": str(sources / "b_pour" / "session.yaml"), "id": "pour"})
        + "\n"
        + json.dumps({"session": "missing/session.yaml", "id": "missing"})
        + "\n"
    )
    specs = collect_sources([man])
    assert [s.id for s in specs] == ["pour", "missing"]
    res = run_batch(specs, tmp_path / "out", BatchConfig(stages=("recover", "retarget"), workers=2))
    st = {o["id"]: o for o in res.outcomes}
    assert st["missing"]["status"] == "failed" and "session file not found" in st["missing"]["error"]
    assert st["pour"]["status"] == "ok" and res.dataset is None  # no export stage: nothing to merge
    assert res.exit_code == EXIT_NONE  # nothing landed in a dataset
    csv = tmp_path / "m.csv"
    csv.write_text("format,source,fps\negodex,x.hdf5,abc\n")
    with pytest.raises(BatchError, match="fps must be a number"):
        collect_sources([csv])
    csv.write_text("format,source,side\negodex,x.hdf5,left\n")
    with pytest.raises(BatchError, match="does not take"):
        collect_sources([csv])
    with pytest.raises(BatchError, match="not found"):
        collect_sources([tmp_path / "nowhere"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(BatchError, match="no session.yaml"):
        collect_sources([tmp_path / "empty"])


def test_importer_rows_land_with_their_provenance(ray_local, tmp_path):
    import numpy as np

    from h2h.synthetic import importer_files as fx
    from h2h.synthetic.capture import synthetic_keypoints

    kp = synthetic_keypoints("grasp", np.arange(45) / 15.0, seed=5)
    fx.write_egodex(tmp_path / "0.hdf5", kp, "grasp (synthetic EgoDex layout)")
    fx.write_smpl(tmp_path / "m.npz", kp, "smplx", 127, "y", 15.0, "grasp (synthetic SMPL-X)")
    fx.write_dexycb(tmp_path / "h.pkl", kp, "right")  # hand-only: no body
    (tmp_path / "bad.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n truncated")
    man = tmp_path / "m.csv"
    man.write_text(
        "format,source,fps,id\negodex,0.hdf5,15,ego\nsmplx,m.npz,,smplx\ndexycb,h.pkl,15,hand\n"
        "egodex,bad.hdf5,,bad\n"
    )
    specs = collect_sources([man])
    # one Ray task per step here (the A/B variant of bench_batch); the other tests: one per session
    res = run_batch(specs, tmp_path / "out", BatchConfig(stages=STAGES, workers=2, task_per_step=True))
    st = {o["id"]: o for o in res.outcomes}
    assert [t["steps"] for t in st["ego"]["tasks"]] == [["import"], ["recover"], ["retarget"], ["export"]]
    # one CPU: the sessions ran one after another, longest (largest source) first
    started = sorted(res.outcomes, key=lambda o: o["tasks"][0]["started_unix"])
    assert [o["id"] for o in started] == [s.id for s in sorted(specs, key=work_estimate, reverse=True)]
    assert st["bad"]["status"] == "failed" and st["bad"]["failed_step"] == "import"
    assert "not an HDF5 file" in st["bad"]["error"]
    for i in ("ego", "smplx", "hand"):
        assert st[i]["status"] == "ok" and st[i]["merged"] and st[i]["input"] == "skeleton"
        assert st[i]["summary"]["frames"] == 45
    assert st["hand"]["label"]["verdict"] == "degraded"  # hand-only: the body is unknown
    assert st["hand"]["summary"]["label_status"]["degraded"] == 45
    extras = [json.loads(x) for x in (res.dataset / EXTRAS_PATH).read_text().splitlines()]
    assert [(e["session"], e["skeleton_source"]) for e in extras] == [
        ("ego", "egodex"),
        ("smplx", "smplx"),
        ("hand", "dexycb"),
    ]
    rep = json.loads(res.report_json.read_text())
    assert {"import", "recover", "retarget", "export"} <= set(rep["throughput"]["skeleton"])


def test_steps_with_the_same_cpus_share_a_task():
    from h2h.batch.worker import step_tasks

    steps = ("import", "recover", "retarget", "export")
    assert step_tasks(steps, BatchConfig().cpus) == [steps]
    cpus = BatchConfig(stage_cpus={"recover": 2.0}).cpus
    assert step_tasks(steps, cpus) == [("import",), ("recover",), ("retarget", "export")]
    assert step_tasks(steps, BatchConfig().cpus, per_step=True) == [(s,) for s in steps]


def test_work_estimate_puts_video_sessions_and_larger_inputs_first(tmp_path):
    short = synthetic_video_session(tmp_path / "short", "grasp", seed=1, seconds=1.0)
    long = synthetic_video_session(tmp_path / "long", "grasp", seed=1, seconds=2.0)
    (tmp_path / "m.npz").write_bytes(b"x" * 10_000_000)  # a big importer source: still after video
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "session.yaml").write_text("exo: [")  # not YAML: estimated 0, fails later
    specs = [
        SessionSpec("short", "session", short),
        SessionSpec("imp", "import", tmp_path / "m.npz", "smplx"),
        SessionSpec("long", "session", long),
        SessionSpec("broken", "session", tmp_path / "broken" / "session.yaml"),
        SessionSpec("gone", "import", tmp_path / "gone.npz", "smplx"),
    ]
    est = {s.id: work_estimate(s) for s in specs}
    assert est["long"][0] == est["short"][0] == 1 and est["long"][1] > est["short"][1] > 0
    assert est["imp"] == (0, 10_000_000) and est["broken"] == est["gone"] == (0, 0)
    order = [s.id for s in sorted(specs, key=work_estimate, reverse=True)]
    assert order == ["long", "short", "imp", "broken", "gone"]
