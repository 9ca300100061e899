"""What a newcomer sees: help text, exit codes, hidden native logs, progress in frames, tables that
do not wrap off a terminal, the report's title/thresholds/links, and a demo clip that does what it says."""

from __future__ import annotations

import json
import os
import subprocess
import sys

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
    html = build_report(find_episodes(out), out / "report.html").read_text()
    assert "<title>h2h quality report: pour the tea into the cup</title>" in html
    assert ">out<" not in html and "report: out" not in html  # not the folder name
    assert "href='replay.mp4'" in html and "<video" in html
    assert "dashed: status threshold" in html
    assert default_thresholds()["wrist_error_mm"] > 0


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
