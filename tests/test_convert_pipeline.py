"""``h2h convert`` on a tiny SYNTHETIC session: outputs valid, caching resumes, failures name the stage."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from h2h.capture.video import VideoReader
from h2h.replay.video import CAPTION_BAR_PX

SMALL = dict(replay_size=(128, 96), side_by_side_height=96, image_stride=3)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A 1 s, 15 Hz SYNTHETIC session with known 2D keypoints (no detector), converted once."""
    from h2h.convert.demo import run_demo
    from h2h.convert.pipeline import ConvertConfig

    out = tmp_path_factory.mktemp("convert") / "demo_synthetic"
    return run_demo(out, motion="reach", seconds=1.0, fps=15.0, image_size=(192, 108), ego_size=(96, 72),
                    use_detector=False, convert_config=ConvertConfig(**SMALL))


def _n_frames(path: Path) -> tuple[int, tuple[int, ...]]:
    with VideoReader(path) as r:
        frames = [rgb.shape for _, _, rgb in r]
    return len(frames), frames[0]


def _rerun() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def test_every_output_is_valid(demo):
    import pyarrow.parquet as pq

    from h2h.artifacts import Labels, Skeleton
    from h2h.embodiment import load_primeu

    res = demo.convert
    p = res.paths
    skel = Skeleton.load(p["skeleton"])
    lab = Labels.load(p["labels"])
    T = 15
    assert skel.num_frames == lab.num_frames == T
    lab.check_joint_order(load_primeu().action_order)
    np.testing.assert_allclose(lab.timestamps_s, skel.timestamps_s)
    # LeRobot dataset: one episode of T frames, the ego view as a video feature, state = labels q
    info = json.loads((p["dataset"] / "meta" / "info.json").read_text())
    assert info["total_frames"] == T and info["total_episodes"] == 1
    assert "observation.images.ego" in info["features"]
    table = pq.read_table(next((p["dataset"] / "data").rglob("*.parquet")))
    state = np.stack(table.column("observation.state").to_numpy(zero_copy_only=False))
    np.testing.assert_allclose(state, lab.q, atol=1e-6)
    # replay: T frames, front | side tiles of 128 x 96
    n, shape = _n_frames(p["replay"])
    assert n == T and shape == (96, 256, 3)
    # side-by-side: T frames, [overlay on view A | overlay on view B | robot], 96 px panels under captions
    n, shape = _n_frames(p["side_by_side"])
    src_w = round(192 * 96 / 108)
    assert n == T and shape[0] == 96 + CAPTION_BAR_PX and shape[1] in (2 * src_w + 128, 2 * src_w + 128 + 1)
    # rerun recording verifies and holds the skeleton, the robot tree and the cameras
    rrd = str(p["recording"])
    v = subprocess.run([_rerun(), "rrd", "verify", rrd], capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stderr
    text = subprocess.run([_rerun(), "rrd", "print", "--verbose", rrd], capture_output=True, text=True,
                          timeout=120)
    text = text.stdout + text.stderr
    for entity in ("world/skeleton/keypoints", "world/robot/links", "world/robot/tree", "world/robot/frames",
                   "world/cameras/synthetic_cam0", "plots/joints", "plots/residuals"):
        assert entity in text, entity
    # report: self-contained, with its plots
    html = p["report"].read_text()
    assert html.count("data:image/png;base64,") >= 3 and "http" not in html.split("<body>")[1][:2000]
    summary = json.loads(p["summary"].read_text())
    assert summary["run"] == "completed" and summary["status"] == summary["label_verdict"]["verdict"]
    assert summary["status"] == ("ok" if summary["label_status"].get("ok", 0) == T else "degraded")
    assert summary["completed"] == list(
        ("recover", "retarget", "export", "replay", "recording", "report"))
    assert summary["frames"] == T and sum(summary["label_status"].values()) == T
    assert set(summary["residual_medians"]) >= {"wrist_error_mm", "fingertip_error_mm"}
    # the known keypoints were used, and said so; the session is labelled synthetic
    assert demo.keypoint_source == "precomputed_synthetic"
    sess = yaml.safe_load(demo.session_path.read_text())
    assert set(sess["keypoints"]) == set(sess_cam["camera"] for sess_cam in sess["exo"])
    assert "synthetic" in sess["instruction"]
    # recovery against ground truth (1 px noise, 3 views): a few millimetres
    assert demo.mpjpe_mm["body_median"] < 20.0


def _code_now() -> dict[str, str]:
    from h2h.convert.pipeline import STAGE_TABLE, _code_digest

    return {stage.name: _code_digest(stage.code) for stage in STAGE_TABLE}


def _stable(before: dict[str, str], after: dict[str, str]) -> set[str]:
    """Stages whose code (and that of every earlier stage) did not change meanwhile.

    Other people may edit the package while the test runs; a code change must invalidate.
    """
    from h2h.convert.pipeline import STAGES

    stable: set[str] = set()
    for s in STAGES:
        if before[s] != after[s]:
            break
        stable.add(s)
    return stable


def test_rerun_resumes_from_cache(demo, tmp_path):
    from h2h.convert.pipeline import ConvertConfig, convert_session

    out = tmp_path / "resume"
    c0 = _code_now()
    first = convert_session(demo.session_path, out, ConvertConfig(**SMALL), stages=("recover", "retarget"))
    assert [r.stage for r in first.stages] == ["recover", "retarget"]
    assert not (out / "dataset").exists()
    labels_bytes = (out / "labels.npz").read_bytes()
    c1 = _code_now()
    again = convert_session(demo.session_path, out, ConvertConfig(**SMALL))
    stable = _stable(c0, _code_now())
    cached = {r.stage: r.cached for r in again.stages}
    hits = {s for s, c in cached.items() if c}
    assert {"recover", "retarget"} & stable <= hits <= {"recover", "retarget"}
    if "retarget" in stable:
        assert (out / "labels.npz").read_bytes() == labels_bytes
    c2 = _code_now()
    third = convert_session(demo.session_path, out, ConvertConfig(**SMALL))
    stable = _stable(c1, _code_now())  # cached iff unchanged since the previous run filled the cache
    assert {r.stage for r in third.stages if r.cached} >= stable
    assert all(r.seconds < 5.0 for r in third.stages if r.cached)
    # a changed option invalidates only the stages that depend on it
    fourth = convert_session(demo.session_path, out, ConvertConfig(**{**SMALL, "replay_size": (96, 72)}))
    stable = _stable(c2, _code_now())
    cached = {r.stage: r.cached for r in fourth.stages}
    assert not cached["replay"]
    early = ("recover", "retarget", "export")
    assert {s for s in early if cached[s]} >= set(early) & stable, (fourth.stages, stable)
    assert _n_frames(out / "replay.mp4")[1] == (72, 192, 3)
    # outputs are hard links of the cache entries the summary names (one copy on disk), and
    # pruning removes the stale replay entry of the third run, never an output
    entries = json.loads((out / "summary.json").read_text())["cache"]
    assert list(entries) == [r.stage for r in fourth.stages]
    assert (out / "labels.npz").samefile(out / ".cache" / entries["retarget"] / "labels.npz")
    assert (out / "dataset" / "meta" / "info.json").samefile(
        out / ".cache" / entries["export"] / "dataset" / "meta" / "info.json")
    from h2h.convert.cache import prune

    res = prune(out)
    assert {p.name for p in res.kept} == set(entries.values())
    assert any(p.name.startswith("replay@primeu-") for p in res.removed)
    assert (out / "replay.mp4").is_file() and (out / "labels.npz").is_file()


def _session_copy(src: Path, dst: Path, **changes) -> Path:
    """A session.yaml in ``dst`` pointing at ``src``'s files (absolute paths), with ``changes``."""
    y = yaml.safe_load(src.read_text())
    root = src.parent
    y["calibration"] = str(root / y["calibration"])
    for s in y["exo"]:
        s["path"] = str(root / s["path"])
    if y.get("ego"):
        y["ego"]["path"] = str(root / y["ego"]["path"])
    y["keypoints"] = {k: str(root / v) for k, v in y.get("keypoints", {}).items()}
    y.update(changes)
    dst.mkdir(parents=True, exist_ok=True)
    (dst / "session.yaml").write_text(yaml.safe_dump(y))
    return dst / "session.yaml"


def test_export_failure_names_stage_and_keeps_earlier_outputs(demo, tmp_path):
    from h2h.artifacts import Labels, Skeleton
    from h2h.convert.pipeline import ConvertConfig, convert_session
    from h2h.errors import StageError

    # LeRobot needs an integer fps: export fails after recover and retarget succeeded
    sess = _session_copy(demo.session_path, tmp_path / "bad_fps", output_fps=12.5)
    out = tmp_path / "bad_fps" / "out"
    with pytest.raises(StageError) as info:
        convert_session(sess, out, ConvertConfig(**SMALL))
    err = info.value
    assert err.stage == "export" and "integer frame rate" in str(err)
    assert str(err).startswith("stage 'export' failed:")
    assert Skeleton.load(out / "skeleton.npz").num_frames > 0  # earlier outputs are complete and valid
    assert Labels.load(out / "labels.npz").fps == pytest.approx(12.5)
    assert not (out / "dataset").exists() and not (out / "replay.mp4").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["completed"] == ["recover", "retarget"]
    assert not [p for p in out.iterdir() if ".tmp" in p.name]


def test_cli_corrupt_video_fails_with_one_line(demo, tmp_path, capsys):
    from h2h.cli.main import main

    folder = tmp_path / "corrupt"
    shutil.copytree(demo.session_path.parent, folder)
    video = folder / "synthetic_cam1.mp4"
    video.write_bytes(video.read_bytes()[: int(video.stat().st_size * 0.6)])  # cut mid-way
    code = main(["convert", str(folder / "session.yaml"), "-o", str(tmp_path / "out"), "--json"])
    captured = capsys.readouterr()
    assert code == 1
    lines = [ln for ln in captured.err.splitlines() if ln.startswith("h2h: error:")]
    assert len(lines) == 1 and "stage 'recover' failed" in lines[0] and "synthetic_cam1.mp4" in lines[0]
    assert captured.out == ""


def test_cli_convert_json_and_report_and_replay(demo, tmp_path, capsys):
    from h2h.cli.main import main

    out = tmp_path / "cli"
    shutil.copytree(demo.convert.out_dir / ".cache", out / ".cache")  # reused unless the code changed since
    assert main(["convert", str(demo.session_path), "-o", str(out), "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["run"] == "completed" and payload["frames"] == 15
    assert payload["status"] == payload["label_verdict"]["verdict"] != "failed"
    assert {"dataset", "replay", "side_by_side", "recording", "report"} <= set(payload["paths"])
    assert not payload["stages"]["replay"]["cached"]  # the default replay size differs from SMALL
    assert main(["report", str(out), "-o", str(tmp_path / "r.html"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert Path(rep["report"]).read_text().count("data:image/png;base64,") >= 3
    assert main(["replay", str(out / "labels.npz"), "-o", str(tmp_path / "replay.mp4"), "--width", "96",
                 "--height", "72", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["frames"] == 15 and _n_frames(tmp_path / "replay.mp4") == (15, (72, 192, 3))


def test_no_ego_video_exports_without_image_feature(demo, tmp_path):
    from h2h.convert.pipeline import ConvertConfig, convert_session

    sess = _session_copy(demo.session_path, tmp_path / "no_ego", ego=None)
    res = convert_session(sess, tmp_path / "no_ego" / "out", ConvertConfig(**SMALL),
                          stages=("recover", "retarget", "export"))
    info = json.loads((res.paths["dataset"] / "meta" / "info.json").read_text())
    assert info["total_frames"] == 15
    assert not [k for k in info["features"] if k.startswith("observation.images")]


def test_bad_session_fails_at_load(tmp_path):
    from h2h.convert.pipeline import convert_session
    from h2h.errors import StageError

    (tmp_path / "session.yaml").write_text("h2h_session: 1\ninstruction: x\n")
    with pytest.raises(StageError) as info:
        convert_session(tmp_path / "session.yaml", tmp_path / "out")
    assert info.value.stage == "load" and str(info.value).startswith("stage 'load' failed:")
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_pipeline_report_renders_in_headless_chromium(demo, tmp_path):
    import re

    html = demo.convert.paths["report"].read_text()
    assert "[synthetic]" in html  # the demo's episode is tagged synthetic
    probe = tmp_path / "probe.html"
    probe.write_text(html.replace(
        "</body>",
        "<div id='probe'></div><script>window.addEventListener('load',()=>{const im=[...document.images];"
        "document.getElementById('probe').textContent='loaded='+im.filter(i=>i.complete&&i.naturalWidth>100)"
        ".length+' total='+im.length;});</script></body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'chrome'}", "--virtual-time-budget=5000"]
    dom = subprocess.run(["chromium", *flags, "--dump-dom", probe.as_uri()], capture_output=True, text=True,
                         timeout=120).stdout
    m = re.search(r"loaded=(\d+) total=(\d+)", dom)
    assert m, dom[-500:]
    assert int(m.group(2)) >= 3 and m.group(1) == m.group(2)  # recovery, residuals, limits plots all decode


def test_one_session_to_two_robots(demo, g1_robot, tmp_path, monkeypatch, capsys):
    """`h2h convert SESSION --robot primeu --robot g1_brainco`: the recovered skeleton and PrimeU's
    own stages are reused (cache hits: the demo converted PrimeU with the same config), each robot
    gets its labels, dataset, replays and recording in OUT/<robot>/, the retarget bar counts frames,
    and the end-of-run summary (JSON and text) gives every robot's label verdict."""
    import functools

    import h2h.cli.convert as cli_convert
    from h2h.artifacts import Labels
    from h2h.cli.main import main
    from h2h.convert.pipeline import ConvertConfig
    from h2h.embodiment import load_robot
    from h2h.retarget.model import NO_NECK_NOTE

    # the CLI with the demo fixture's (small) output sizes, so the PrimeU entries it filled are hits
    monkeypatch.setattr(cli_convert, "ConvertConfig", functools.partial(ConvertConfig, **SMALL))
    make_bar, notes = cli_convert._bar, []

    def recording_bar():  # the CLI's own bar, and a record of what it was told
        bar, note = make_bar()
        return bar, lambda stage, done, total: (notes.append((stage, done, total)), note(stage, done, total))

    monkeypatch.setattr(cli_convert, "_bar", recording_bar)
    out = tmp_path / "multi"
    shutil.copytree(demo.convert.out_dir / ".cache", out / ".cache")  # recovery is not run again
    argv = ["convert", str(demo.session_path), "-o", str(out), "--robot", "primeu", "--robot", str(g1_robot)]
    assert main([*argv, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["robots"] == json.loads((out / "summary.json").read_text())["robots"]
    for stage in ("recover", "retarget@primeu", "export@primeu", "replay@primeu", "recording@primeu"):
        assert summary["stages"][stage]["cached"] is True, stage
    assert summary["stages"]["retarget@g1_brainco"]["cached"] is False
    g1_retarget = [done for stage, done, _ in notes if stage == "retarget@g1_brainco"]
    assert g1_retarget[-1] == 15 and len(set(g1_retarget)) >= 4 and g1_retarget == sorted(g1_retarget)
    assert set(summary["robots"]) == {"primeu", "g1_brainco"}
    assert NO_NECK_NOTE in summary["robots"]["g1_brainco"]["notes"]
    verdicts = {name: r["label_verdict"]["verdict"] for name, r in summary["robots"].items()}
    order = ("failed", "degraded", "ok")
    assert summary["status"] == min(verdicts.values(), key=order.index)  # the worst robot's verdict
    for name in ("primeu", "g1_brainco"):
        emb = load_robot(name)
        lab = Labels.load(out / name / "labels.npz")
        assert lab.robot == name and lab.joint_names == emb.action_order and lab.num_frames == 15
        assert summary["robots"][name]["label_verdict"] == lab.verdict
        info = json.loads((out / name / "dataset" / "meta" / "info.json").read_text())
        assert info["robot_type"] == name
        assert info["features"]["observation.state"]["names"] == list(emb.action_order)
        assert _n_frames(out / name / "replay.mp4")[0] == 15
        assert (out / name / "side_by_side.mp4").is_file() and (out / name / "recording.rrd").is_file()
    assert not (out / "g1_brainco" / "skeleton.npz").exists()  # one skeleton for both
    html = (out / "report.html").read_text()  # one report, each robot's episode with its own stills
    assert "robot <code>primeu</code>" in html and "robot <code>g1_brainco</code>" in html
    assert html.count("<h3>Robot frames (kinematic replay)</h3><img") == 2
    assert main(argv) == 0  # every stage a cache hit now: the text summary
    text = capsys.readouterr().out
    for name, verdict in verdicts.items():
        assert f"label verdict {name} (labels stage): {verdict}" in text
