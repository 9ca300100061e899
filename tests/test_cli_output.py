"""What a newcomer sees: help text, exit codes, hidden native logs, progress in frames, tables that
do not wrap off a terminal, the report's title/thresholds/links, and a demo clip that does what it says."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from h2h.cli.main import EXIT_INTERNAL, main


def _h2h(*args: str, **env: str) -> subprocess.CompletedProcess:
    e = {**os.environ, "COLUMNS": "200", **env}
    return subprocess.run([sys.executable, "-m", "h2h.cli.main", *args], capture_output=True, text=True,
                          timeout=300, env=e)


# --- help text ------------------------------------------------------------------------------
def _help(capsys, monkeypatch, *command: str) -> str:
    monkeypatch.setenv("COLUMNS", "200")
    assert main([*command, "--help"]) == 0
    return capsys.readouterr().out


def test_help_shows_bracketed_units_and_no_bool_type_on_flags(capsys, monkeypatch):
    render = _help(capsys, monkeypatch, "robot", "render")
    assert "Width of each view [px]." in render and "Height [px]." in render  # not eaten as markup
    recover = _help(capsys, monkeypatch, "recover")
    assert "<bool>" not in recover and "<bool>" not in render
    assert "--json" in recover and "-o" in recover and "--out" in recover


@pytest.mark.parametrize("command", [
    ["session", "make"], ["calib", "import"], ["calib", "charuco"], ["recover"], ["retarget"], ["export"],
    ["convert"], ["demo"], ["replay"], ["report"], ["train"], ["tokenizer", "fit"], ["robot", "render"],
])
def test_every_command_writes_with_o_out(command, capsys, monkeypatch):
    text = _help(capsys, monkeypatch, *command)
    assert "-o" in text and "--out" in text, command


def test_reprojection_tables_use_one_wording():
    from h2h.cli._tables import REPROJECTION_COLUMNS, reprojection_table

    t = reprojection_table({"wrists": 3.0}, {"wrists": 5.0})
    assert [c.header for c in t.columns] == list(REPROJECTION_COLUMNS)
    assert "all views (in-sample)" in REPROJECTION_COLUMNS


# --- exit codes -----------------------------------------------------------------------------
def test_a_bug_is_exit_3_internal_error(tmp_path, monkeypatch, capsys):
    from h2h.artifacts import Session

    def boom(*_a, **_k):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(Session, "load", boom)  # the first call of `h2h session check`
    rc = main(["session", "check", str(tmp_path / "session.yaml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == EXIT_INTERNAL == 3
    assert len(err) == 1 and err[0].startswith("h2h: internal error: RuntimeError: simulated bug")


# --- native logs ----------------------------------------------------------------------------
_NATIVE = (
    "import os, sys\n"
    "from h2h.native_log import quiet_native_logs\n"
    "with quiet_native_logs():\n"
    "    os.write(2, b'W0000 00:00:1797527244.449984    7554 feedback_manager.cc:114] native noise\\n')\n"
    "    os.write(2, b'INFO: Created TensorFlow Lite XNNPACK delegate for CPU.\\n')\n"
    "    print('a python warning inside', file=sys.stderr)\n"
    "print('python after', file=sys.stderr)\n"
)


def test_native_fd2_lines_are_hidden_unless_verbose_and_python_lines_kept():
    quiet = subprocess.run([sys.executable, "-c", _NATIVE], capture_output=True, text=True, timeout=60)
    assert "native noise" not in quiet.stderr and "TensorFlow Lite" not in quiet.stderr
    assert quiet.stderr.splitlines() == ["a python warning inside", "python after"]  # delayed, not lost
    loud = subprocess.run([sys.executable, "-c", _NATIVE], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "H2H_VERBOSE": "1"})
    assert "native noise" in loud.stderr and "TensorFlow Lite" in loud.stderr


_MEDIAPIPE = (
    "import sys, warnings\n"
    "import numpy as np\n"
    "from h2h.perception import PerceptionConfig, detect_view\n"
    "frames = [(i, i / 30, np.full((256, 256, 3), 90, np.uint8)) for i in range(3)]\n"
    "warnings.simplefilter('always')\n"
    "vk = detect_view(frames, 'cam', (256, 256), PerceptionConfig(mask=False), require_person=False)\n"
    "print('frames', vk.num_frames, file=sys.stderr)\n"
)


def test_mediapipe_log_lines_are_hidden_by_default_and_shown_with_verbose():
    quiet = subprocess.run([sys.executable, "-c", _MEDIAPIPE], capture_output=True, text=True, timeout=300)
    assert quiet.returncode == 0, quiet.stderr
    assert quiet.stderr.strip() == "frames 3", quiet.stderr  # Python's own lines still come through
    loud = subprocess.run([sys.executable, "-c", _MEDIAPIPE], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "H2H_VERBOSE": "1"})
    assert "TensorFlow Lite" in loud.stderr or "W0000" in loud.stderr  # the lines are real


def test_verbose_flag_is_accepted_anywhere():
    assert _h2h("robot", "info", "--verbose").returncode == 0
    assert _h2h("--verbose", "robot", "info").returncode == 0


# --- progress -------------------------------------------------------------------------------
@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_make_setup_shows_pip_progress_and_a_line_per_stage(tmp_path):
    """The first `make demo` / `make test` is not silent: every pip install shows its progress and
    each setup stage prints a line with the seconds so far (a dry run: nothing is installed)."""
    root = Path(__file__).resolve().parents[1]
    run = subprocess.run(["make", "-n", "-B", "setup", f"VENV={tmp_path / 'venv'}"], cwd=root,
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    pips = [ln for ln in lines if "pip install" in ln and not ln.startswith("echo")]
    assert len(pips) >= 3 and all("--progress-bar on" in ln and " -q" not in ln for ln in pips), pips
    stages = [ln for ln in lines if "==> [setup" in ln]
    assert len(stages) == len(pips) + 1 and all(" s)" in ln for ln in stages[1:]), stages


def test_detection_progress_counts_every_frame_across_worker_processes(tmp_path):
    from h2h.perception import PerceptionConfig
    from h2h.recovery.pipeline import detect_views
    from h2h.synthetic.video import write_synthetic_video

    jobs = []
    for name, n in (("a", 7), ("b", 5)):
        write_synthetic_video(tmp_path / f"{name}.mp4", n, width=96, height=64)
        jobs.append((name, tmp_path / f"{name}.mp4", (96, 64)))
    seen: list[str] = []
    views, _ = detect_views(jobs, PerceptionConfig(mask=False), workers=2, progress=seen.append)
    assert sorted(seen) == ["a"] * 7 + ["b"] * 5  # one call per decoded frame, from both workers
    assert set(views) == {"a", "b"}


def test_export_progress_is_in_frames(tmp_path):
    from h2h.dataset.export import _FrameCounter

    calls = []
    counter = _FrameCounter(lambda d, t: calls.append((d, t)), 6)
    assert len(list(counter.wrap(iter(range(6))))) == 6
    counter.finish()
    assert [d for d, _ in calls] == [1, 2, 3, 4, 5, 6, 6] and {t for _, t in calls} == {6}


# --- tables ---------------------------------------------------------------------------------
def test_tables_do_not_wrap_at_80_columns_off_a_terminal(monkeypatch, capsys):
    from h2h.cli._tables import mapping_table, status_table
    from h2h.console import OFF_TERMINAL_WIDTH, make_console

    monkeypatch.delenv("COLUMNS", raising=False)
    out = make_console()  # stdout is captured: not a terminal
    assert out.width == OFF_TERMINAL_WIDTH > 80
    long_path = "/very/long/output/folder/" + "x" * 90 + "/report.html"
    out.print(mapping_table("outputs", {"report": long_path}))
    out.print(status_table({"labels": {"ok": 90, "degraded": 10}}))
    text = capsys.readouterr().out
    assert long_path in text  # on one line, not cut into pieces
    assert "{" not in text and "'ok'" not in text  # no raw Python dicts


def test_per_view_table_says_when_keypoints_were_given_not_detected():
    """The demo's known SYNTHETIC 2D keypoints are coverage, not a measured detection rate."""
    from h2h.cli._tables import per_view_table

    rates = {"cam0": {"body": 1.0}, "cam1": {"body": 0.5}}
    assert per_view_table(rates, ["cam0", "cam1"]).title.startswith("keypoint coverage per view (given")
    assert per_view_table(rates).title == "detection rate per view"
    mixed = per_view_table(rates, ["cam1"])
    assert "* = given 2D keypoint file, not detected" in mixed.title
    assert list(mixed.columns[0].cells) == ["cam0", "cam1 *"]


def test_multi_robot_summary_gives_every_robots_verdict(monkeypatch, capsys):
    """`convert --robot A --robot B`: the end-of-run summary prints each robot's label verdict,
    frames per reason and residuals (not only the first robot's); the run status is the worst."""
    from h2h.artifacts.labels import clip_verdict
    from h2h.cli._tables import print_convert_summary
    from h2h.console import make_console
    from h2h.convert.pipeline import ConvertResult, _run_verdict

    monkeypatch.delenv("COLUMNS", raising=False)
    T = 10
    ok = clip_verdict(np.full(T, "ok"))
    degraded = clip_verdict(np.array(["ok"] * 4 + ["degraded"] * 6), np.array([""] * 4 + ["reach"] * 6))
    robots = {
        "robot_a": {"label_status": ok["status"], "label_verdict": ok, "notes": [],
                    "residual_medians": {"wrist_error_mm": 1.5}},
        "robot_b": {"label_status": degraded["status"], "label_verdict": degraded, "notes": ["has no neck"],
                    "residual_medians": {"wrist_error_mm": 7.25}},
    }  # fmt: skip
    summary = {"frames": T, "fps": 30.0, "skeleton_status": {"ok": T}, "label_status": ok["status"],
               "label_verdict": ok, "robots": robots}  # fmt: skip
    assert _run_verdict(summary) == "degraded"  # not the first robot's "ok"
    assert _run_verdict({"label_verdict": ok}) == "ok" and _run_verdict({}) is None
    print_convert_summary(make_console(), ConvertResult(Path("out"), {}, [], summary))
    text = capsys.readouterr().out
    assert "label verdict robot_a (labels stage): ok: 100.0% of frames ok" in text
    assert "label verdict robot_b (labels stage): degraded: 40.0% of frames ok" in text
    assert "labels (robot_a)" in text and "labels (robot_b)" in text  # one status row per robot
    reach = next(line for line in text.splitlines() if "reach" in line)  # frames per reason, per robot
    assert [c.strip() for c in reach.split("│")[2:4]] == ["0", "6"], reach
    wrist = next(line for line in text.splitlines() if "wrist_error_mm" in line)  # residuals, per robot
    assert "1.5" in wrist and "7.25" in wrist
    assert "note (robot_b): has no neck" in text
    assert "{" not in text


# --- report ---------------------------------------------------------------------------------
def _labels(T: int = 30):
    from h2h.artifacts import Labels

    t = np.arange(T) / 30.0
    return Labels(joint_names=("j0", "j1"), timestamps_s=t, q=np.zeros((T, 2)), status=np.full(T, "ok"),
                  fps=30.0, diagnostics={"wrist_error_mm": np.full((T, 2), 5.0)})


def test_report_title_is_the_task_with_thresholds_and_video_links(tmp_path):
    from h2h.report.html import build_report, default_thresholds, find_episodes

    out = tmp_path / "out"
    _labels().save(out / "labels.npz")
    (out / "summary.json").write_text(json.dumps({"instruction": "pour the tea into the cup"}))
    (out / "replay.mp4").write_bytes(b"\x00")  # only linked, never read
    stills = lambda lab, idx: [np.full((24, 32, 3), 200, np.uint8) for _ in idx]  # noqa: E731
    html = build_report(find_episodes(out), out / "report.html", robot_view=stills).read_text()
    assert "<title>h2h quality report: pour the tea into the cup</title>" in html
    assert "<h3>Robot frames (kinematic replay)</h3><img" in html  # robot frames are shown
    assert ">out<" not in html and "report: out" not in html  # not the folder name
    assert "href='replay.mp4'" in html and "<video" in html
    assert "dashed: status threshold" in html
    assert default_thresholds()["wrist_error_mm"] > 0


def test_report_progress_counts_frames_plot_by_plot(tmp_path):
    from h2h.report.html import build_report, find_episodes

    out = tmp_path / "out"
    _labels(30).save(out / "a" / "labels.npz")
    _labels(20).save(out / "b" / "labels.npz")
    calls: list[tuple[int, int]] = []
    episodes = find_episodes(out)
    build_report(episodes, out / "report.html", progress=lambda d, t: calls.append((d, t)))
    done = [d for d, _ in calls]
    assert {t for _, t in calls} == {50} and done[0] == 0 and done[-1] == 50 and done == sorted(done)
    assert len(set(done)) >= 9  # 0, then 5 steps per episode (4 plots + the episode's end), not 0 -> 50
    assert episodes[0].labels.num_frames in done  # the first episode's frames once it is done


def test_report_draws_no_empty_residual_panel():
    from h2h.report.html import residual_panels

    lab = _labels()
    lab.diagnostics["head_orientation_error_deg"] = np.full(lab.num_frames, np.nan)  # a robot without a neck
    assert [k for k, _ in residual_panels(lab)] == ["wrist_error_mm"]


def test_report_residual_plot_draws_the_threshold():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from h2h.report.html import EpisodeInputs, plot_residuals

    drawn = []
    real = matplotlib.axes.Axes.axhline

    def spy(self, y=0, *a, **k):
        drawn.append((y, k.get("label")))
        return real(self, y, *a, **k)

    matplotlib.axes.Axes.axhline = spy
    try:
        assert plot_residuals(EpisodeInputs("e", _labels()), {"wrist_error_mm": 20.0}) is not None
    finally:
        matplotlib.axes.Axes.axhline = real
        plt.close("all")
    assert (20.0, "degraded above 20") in drawn


# --- the demo clip --------------------------------------------------------------------------
@pytest.mark.parametrize("motion", ["grasp", "bimanual"])
def test_the_scripted_object_is_grasped_lifted_and_put_down(motion):
    from h2h.synthetic.capture import make_synthetic_capture
    from h2h.synthetic.scene_render import DemonstratorRenderer

    cap = make_synthetic_capture(motion, seconds=4.0, fps=15.0, num_cameras=2, seed=1, image_size=(320, 180))
    held = cap.held_object()
    z = held.T_world_object[:, 2, 3]
    rest = z[0]
    assert held.held.any() and not held.held[0] and not held.held[-1]
    assert z[held.held].max() - rest > 0.15  # lifted by more than 15 cm
    assert abs(z[-1] - rest) < 1e-9  # put back down on the surface
    # while held it stays in the hands: its centre within 20 cm of the nearest middle knuckle
    from h2h.artifacts import KEYPOINT_NAMES

    knuckles = [KEYPOINT_NAMES.index(f"{s}_hand_middle_mcp") for s in ("left", "right")]
    centre = held.T_world_object[held.held, :3, 3]  # (H, 3)
    d = np.linalg.norm(cap.positions_gt_m[held.held][:, knuckles] - centre[:, None], axis=-1).min(axis=1)
    assert d.max() < 0.2
    # and the rendered object moves up in the image
    with DemonstratorRenderer(cap) as r:
        gid = r.geom_id(f"held_{held.name}")
        cam = cap.camera_names[0]
        t_up = int(np.argmax(np.where(held.held, z, -np.inf)))
        rows = [np.nonzero(r.render_geom_ids(t, cam) == gid)[0] for t in (0, t_up)]
    assert rows[0].size and rows[1].size and rows[1].mean() < rows[0].mean() - 5  # higher in the image


def test_demo_default_clip_holds_a_100_frame_chunk():
    from h2h.convert.demo import DEMO_SECONDS

    assert DEMO_SECONDS * 30.0 >= 100 + 10  # 30 Hz demo: one episode holds ACT's 100-frame chunk
