"""``h2h export``: labels.npz + session.yaml -> a LeRobot v3.0 dataset (one episode per call)."""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.artifacts import Labels, Session
from h2h.console import console, print_json, progress
from h2h.dataset.export import check_labels_match_session, export_labels
from h2h.embodiment import load_robot
from h2h.errors import ConfigError


def _parse_hw(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(
            f"--image-size must be HEIGHTxWIDTH in pixels (e.g. 480x640), got {text!r}"
        ) from None
    return h, w


def register(app: typer.Typer) -> None:
    """Add ``h2h export`` to the top-level app."""

    @app.command("export")
    def export(
        labels: Path = typer.Argument(..., help="labels.npz (schema h2h.labels/1)."),
        session: Path = typer.Option(..., "--session", help="session.yaml the labels were made from."),
        out: Path = typer.Option(..., "-o", "--out", help="Output LeRobot v3.0 dataset folder."),
        append: bool = typer.Option(False, "--append", help="Add the episode to an existing dataset."),
        image_size: str | None = typer.Option(
            None, "--image-size", help="Resize video frames to HEIGHTxWIDTH px (even numbers)."
        ),
        no_ego: bool = typer.Option(False, "--no-ego", help="Do not store the ego video (no image feature)."),
        no_wrist: bool = typer.Option(False, "--no-wrist", help="Do not store wrist videos."),
        robot: str | None = typer.Option(
            None, "--robot", help="Robot NAME|PATH of the exported action order (default: the labels' robot)."
        ),
        json_out: bool = typer.Option(
            False, "--json", help="Print episodes, frames, features and paths as JSON."
        ),
    ) -> None:
        """Export retargeted labels and the session's ego video as a LeRobot v3.0 dataset episode."""

        labels, session = Labels.load(labels), Session.load(session)
        check_labels_match_session(labels, session)  # before the progress bar: a wrong pair is one line
        emb = None if robot is None else load_robot(robot)

        with progress() as bar:
            task = bar.add_task("export (video frames)", total=None)
            res = export_labels(
                labels,
                session,
                out,
                append=append,
                image_size=_parse_hw(image_size),
                include_ego=not no_ego,
                include_wrist=not no_wrist,
                joint_names=None if emb is None else emb.action_order,
                robot_type=None if emb is None else emb.name,
                progress=lambda done, total: bar.update(task, completed=done, total=total),
            )
        payload = {
            "dataset": str(res.root.resolve()),
            "episodes": res.episode_indices,
            "frames": res.frames_added,
            "total_episodes": res.total_episodes,
            "total_frames": res.total_frames,
            "features": res.features,
            "paths": res.paths,
        }
        if json_out:
            print_json(payload)
        else:
            console.print(
                f"[bold green]exported[/] episode(s) {res.episode_indices} ({res.frames_added} frames) "
                f"to {payload['dataset']}: {res.total_episodes} episodes, {res.total_frames} frames; "
                f"features {', '.join(res.features)}"
            )
