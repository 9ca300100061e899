"""``h2h batch`` on a real embedded Ray (one instance for this module, 2 CPUs): failure isolation,
one merged dataset, the report, reruns that recompute nothing, manifests. SYNTHETIC sessions."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from batch_helpers import synthetic_video_session
from h2h.batch.engine import EXIT_NONE, EXIT_PART, BatchConfig, run_batch
from h2h.batch.sources import collect_sources
from h2h.dataset.lerobot_v3 import read_episodes, read_info
from h2h.dataset.merge import EXTRAS_PATH
from h2h.errors import BatchError

ray = pytest.importorskip("ray")
STAGES = ("recover", "retarget", "export")


@pytest.fixture(scope="module")
def ray_local():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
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
    res = run_batch(
        specs,
        tmp_path / "out",
        BatchConfig(stages=STAGES, workers=2),
        progress=lambda d, n, f, o: seen.append((d, n, f)),
    )
    assert res.exit_code == EXIT_PART
    st = {o["id"]: o for o in res.outcomes}
    assert st["a_grasp"]["status"] == st["b_pour"]["status"] == "ok"
    bad = st["c_broken"]
    assert bad["status"] == "failed" and bad["failed_step"] == "recover"
    assert "synthetic_cam1.mp4" in bad["error"] and "\n" not in bad["error"]
    assert seen[-1] == (3, 3, 1)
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
    assert set(video) == set(STAGES) and video["retarget"]["fps_per_core"] > 0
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
