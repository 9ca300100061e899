"""CLI of the main job: ``h2h convert``, ``h2h demo``, ``h2h replay``, ``h2h report``."""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.artifacts import Labels
from h2h.cli._options import require_positive
from h2h.cli._tables import print_convert_summary
from h2h.cli.robot import ROBOT_HELP
from h2h.console import make_console, print_json, progress
from h2h.convert.demo import DEMO_SECONDS, RELIABLE, run_demo
from h2h.convert.pipeline import ConvertConfig, convert_session
from h2h.embodiment import load_robot
from h2h.errors import UnknownNameError
from h2h.replay.video import robot_stills, write_replay_video
from h2h.report.html import build_report, find_episodes


def _bar():
    """A progress bar with one task per stage; returns ``(progress, callback)``."""

    bar = progress()
    tasks: dict[str, int] = {}

    def note(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = bar.add_task(stage, total=max(total, 1))
        bar.update(tasks[stage], completed=done, total=max(total, 1))

    return bar, note


def register(app: typer.Typer) -> None:
    """Add ``convert``, ``demo``, ``replay`` and ``report`` to the top-level app."""

    @app.command("convert")
    def convert(
        session: Path = typer.Argument(..., help="session.yaml"),
        out_dir: Path = typer.Option(..., "-o", "--out", help="output folder"),
        workers: int = typer.Option(2, "--workers", min=1, help="processes for per-view detection"),
        no_cache: bool = typer.Option(False, "--no-cache", help="ignore and do not fill OUT/.cache"),
        as_json: bool = typer.Option(False, "--json", help="print the summary as JSON on stdout"),
        robot: list[str] = typer.Option(
            [], "--robot", help=ROBOT_HELP + " Repeat for several robots: one skeleton, OUT/<robot>/ each."
        ),
    ) -> None:
        """Run recover -> retarget -> export -> replay -> recording -> report on a session."""

        robots = [load_robot(r) for r in robot] or None
        bar, note = _bar()
        with bar:
            result = convert_session(
                session,
                out_dir,
                ConvertConfig(workers=workers, cache=not no_cache),
                progress=note,
                embodiment=robots[0] if robots and len(robots) == 1 else robots,
            )
        if as_json:
            payload = dict(result.summary)
            payload["paths"] = {k: str(v) for k, v in result.paths.items()}
            print_json(payload)
            return
        print_convert_summary(make_console(), result)

    @app.command("demo")
    def demo(
        out_dir: Path = typer.Option(Path("h2h_demo_synthetic"), "-o", "--out", help="output folder"),
        seconds: float = typer.Option(
            DEMO_SECONDS, "--seconds", help="clip length [s] (4 s or more holds one 100-frame chunk)"
        ),
        motion: str = typer.Option("grasp", "--motion", help="reach | grasp | pour | bimanual"),
        detector: str = typer.Option("auto", "--detector", help="auto (probe MediaPipe) | on | off"),
        fast: bool = typer.Option(
            False, "--fast", help="tiny session (1 s, 15 Hz, low resolution): smoke test"
        ),
        as_json: bool = typer.Option(False, "--json", help="print paths and summary numbers as JSON"),
    ) -> None:
        """SYNTHETIC demo: render an ego-exo session, convert it, and print where everything is."""

        require_positive(seconds=seconds)
        if detector not in ("auto", "on", "off"):
            raise UnknownNameError("detector mode", detector, ("auto", "on", "off"))
        use = {"auto": None, "on": True, "off": False}[detector]
        bar, note = _bar()
        with bar:
            if fast:
                res = run_demo(
                    out_dir,
                    motion=motion,
                    seconds=1.0,
                    fps=15.0,
                    image_size=(320, 180),
                    ego_size=(160, 120),
                    probe_frames=6,
                    use_detector=use,
                    progress=note,
                    convert_config=ConvertConfig(replay_size=(160, 120), side_by_side_height=120),
                )
            else:
                res = run_demo(out_dir, motion=motion, seconds=seconds, use_detector=use, progress=note)
        payload = res.to_dict()
        if as_json:
            print_json(payload)
            return
        out = make_console()
        out.print(
            "[bold yellow]h2h demo: everything below is SYNTHETIC[/] (scripted demonstrator, rendered views)"
        )
        probe = res.detector_probe
        rates = ", ".join(
            f"{v}: body {r['body']:.2f} / hands {r['left_hand']:.2f},{r['right_hand']:.2f}"
            for v, r in probe.get("views", {}).items()
        )
        if res.keypoint_source == "mediapipe":
            out.print(
                f"MediaPipe found the rendered demonstrator reliably ({rates}); "
                "recovery ran the real detector."
            )
        else:
            why = (
                "skipped (--detector off)"
                if probe.get("skipped")
                else f"did not find the rendered demonstrator reliably on {probe.get('frames_per_view')} "
                f"frames/view ({rates}; needs {RELIABLE})"
            )
            out.print(
                f"[bold]MediaPipe {why}: using the known synthetic 2D keypoints through the "
                f"precomputed-keypoint input (session.yaml 'keypoints').[/]"
            )
        if res.keypoint_source != "mediapipe":
            out.print(
                "The per-view table below is the coverage of the known SYNTHETIC 2D keypoints that the "
                "renderer wrote (visible keypoints per frame), not a measured detection rate."
            )
        print_convert_summary(out, res.convert)
        if res.mpjpe_mm:
            out.print(
                "recovered vs ground-truth keypoint error (mm): "
                + ", ".join(f"{k} {v:.1f}" for k, v in res.mpjpe_mm.items())
            )
        out.print(f"synthetic session: {res.session_path}")
        for k, v in res.videos.items():
            out.print(f"  video {k}: {v}")
        out.print(
            f"demo took {res.timings_s['total_s']:.1f} s "
            f"(render {res.timings_s['render_s']:.1f}, probe {res.timings_s['detector_probe_s']:.1f}, "
            f"convert {res.timings_s['convert_s']:.1f})"
        )

    @app.command("replay")
    def replay(
        labels: Path = typer.Argument(..., help="labels.npz"),
        output: Path = typer.Option(..., "-o", "--out", help="replay .mp4 to write"),
        camera: list[str] = typer.Option(
            ["front", "side"], "--camera", help="scene camera(s), tiled; repeat"
        ),
        width: int = typer.Option(480, "--width", min=16, help="tile width [px]"),
        height: int = typer.Option(360, "--height", min=16, help="tile height [px]"),
        as_json: bool = typer.Option(False, "--json", help="print the result as JSON"),
        robot: str | None = typer.Option(
            None, "--robot", help="Robot NAME|PATH to replay on (default: the labels' robot)."
        ),
    ) -> None:
        """Kinematic MuJoCo replay of labels.npz on the robot's scene to MP4 (front and side cameras)."""

        bar, note = _bar()
        with bar:
            res = write_replay_video(
                Labels.load(labels),
                output,
                cameras=tuple(camera),
                width=width,
                height=height,
                embodiment=None if robot is None else load_robot(robot),
                progress=lambda i, n: note("replay", i, n),
            )
        if as_json:
            print_json(res._asdict())
        else:
            print(
                f"{res.path}: {res.frames} frames {res.width}x{res.height} at {res.fps:g} Hz "
                f"({res.frames / max(res.seconds, 1e-9):.1f} frames/s)"
            )

    @app.command("report")
    def report(
        out_dir: Path = typer.Argument(
            ..., help="output folder of `h2h convert` (or any folder with labels.npz)"
        ),
        output: Path = typer.Option(..., "-o", "--out", help="report .html to write"),
        as_json: bool = typer.Option(False, "--json", help="print the result as JSON"),
    ) -> None:
        """Self-contained HTML quality report with PNG plots per episode."""

        eps = find_episodes(out_dir)
        bar, note = _bar()
        with bar:
            robots = {e.labels.robot: load_robot(e.labels.robot) for e in eps}  # each labels' own robot
            emb = next(iter(robots.values())) if len(robots) == 1 else None
            path = build_report(
                eps, output, embodiment=emb, progress=lambda i, n: note("report", i, n),
                robot_view=lambda lab, idx: robot_stills(lab, idx, robots[lab.robot]),
            )
        if as_json:
            print_json({"report": str(path), "episodes": [e.name for e in eps]})
        else:
            print(f"{path}: {len(eps)} episode(s)")
