"""``h2h retarget``: skeleton.npz -> labels.npz, or a bare hand keypoint sequence -> hand.npz."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from h2h.artifacts import LABEL_STATUSES, Skeleton, status_counts
from h2h.artifacts.labels import clip_verdict
from h2h.artifacts.objects import load_objects
from h2h.cli._options import require_positive
from h2h.cli._tables import fmt, print_verdict, status_table
from h2h.cli.robot import ROBOT_HELP
from h2h.console import make_console, print_json, progress
from h2h.embodiment import load_robot
from h2h.errors import RetargetError
from h2h.retarget.hand_only import load_hand_keypoints, retarget_hand_keypoints
from h2h.retarget.model import RobotModel
from h2h.retarget.retargeter import RetargetConfig, retarget_skeleton


def _summary(values: dict[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
    out = {}
    for k, v in values.items():
        v = np.asarray(v, float)
        if v.dtype == bool or not np.isfinite(v).any():
            out[k] = {"median": None, "p95": None}
            continue
        out[k] = {"median": float(np.nanmedian(v)), "p95": float(np.nanpercentile(v, 95))}
    return out


def _print_summary(payload: dict) -> None:
    """Frames, statuses and residuals as tables (stdout)."""
    from rich.markup import escape
    from rich.table import Table

    out = make_console()
    out.print(f"wrote {escape(payload['output'])}: {payload['frames']} frames at {payload['fps']:g} Hz")
    out.print(status_table({"labels": payload["status"]}))
    print_verdict(out, payload.get("verdict"))
    t = Table(title="residuals")
    for col in ("residual", "median", "p95"):
        t.add_column(col)
    for k, v in payload["diagnostics"].items():
        t.add_row(k, fmt(v["median"]), fmt(v["p95"]))
    out.print(t)
    for n in payload.get("notes", []):
        out.print(f"note: {escape(n)}")


def register(app: typer.Typer) -> None:
    """Add ``h2h retarget`` to the top-level app."""

    @app.command("retarget")
    def retarget(
        skeleton: Path | None = typer.Argument(None, help="skeleton.npz (schema h2h.skeleton/1)."),
        out: Path = typer.Option(
            ..., "-o", "--out", help="Output labels.npz (or hand.npz with --hand-keypoints)."
        ),
        hand_keypoints: Path | None = typer.Option(
            None,
            "--hand-keypoints",
            help="Bare hand sequence (.pkl list of 21x3 arrays / .npy / .npz), metres.",
        ),
        side: str = typer.Option("right", "--side", help="Robot hand for --hand-keypoints: left or right."),
        fps: float = typer.Option(30.0, "--fps", help="Frame rate of --hand-keypoints [Hz]."),
        robot: str | None = typer.Option(None, "--robot", help=ROBOT_HELP),
        smooth_hz: float | None = typer.Option(None, "--smooth-hz", help="Low-pass cutoff [Hz] (0: off)."),
        json_out: bool = typer.Option(False, "--json", help="Print frames, fps and diagnostics as JSON."),
        objects_npz: Path | None = typer.Option(
            None,
            "--objects",
            help="objects.npz (meshes, poses, contacts; same world as the input, e.g. from "
            "`h2h import dexycb`): contact fingertips are retargeted onto the object surfaces.",
        ),
    ) -> None:
        """Retarget a 3D human skeleton (or one bare hand) to a robot's action space (PrimeU by default)."""

        require_positive(fps=fps)
        if smooth_hz is not None and smooth_hz < 0:
            raise typer.BadParameter(f"must be >= 0 (0: off), got {smooth_hz:g}", param_hint="'--smooth-hz'")

        model = RobotModel.from_embodiment(load_robot(robot))
        objects = None
        if objects_npz is not None:
            objects = load_objects(objects_npz)
        if hand_keypoints is not None:
            if side not in ("left", "right"):
                raise RetargetError(f"--side must be 'left' or 'right', got {side!r}")
            kp = load_hand_keypoints(hand_keypoints)
            j = ("left", "right").index(side)
            idx = model.hand_joints(j)
            res = retarget_hand_keypoints(
                kp,
                model.hands[j],
                fps=fps,
                **model.limits(idx),
                smooth_cutoff_hz=0.0 if smooth_hz is None else smooth_hz,
                objects=objects,
            )
            res.save(out)
            payload = {
                "output": str(out),
                "frames": int(res.q.shape[0]),
                "fps": res.fps,
                "side": side,
                "hand_scale": res.hand_scale,
                "status": status_counts(res.status, LABEL_STATUSES),
                "verdict": clip_verdict(res.status),
                "diagnostics": _summary({"fingertip_error_mm": res.fingertip_error_mm}),
            }
        else:
            if skeleton is None:
                raise RetargetError("give a skeleton.npz or --hand-keypoints FILE")

            skel = Skeleton.load(skeleton)
            cfg = RetargetConfig() if smooth_hz is None else RetargetConfig(smooth_cutoff_hz=smooth_hz)
            with progress() as bar:  # frames, advanced as the batched stages finish
                task = bar.add_task("retarget", total=skel.num_frames)
                labels = retarget_skeleton(
                    skel, model, cfg, objects=objects, progress=lambda n: bar.update(task, completed=n)
                )
            labels.save(out)
            diag = {k: v for k, v in labels.diagnostics.items() if np.asarray(v).dtype != bool}
            rates = {
                k: float(np.asarray(v).mean())
                for k, v in labels.diagnostics.items()
                if np.asarray(v).dtype == bool
            }
            payload = {
                "output": str(out),
                "frames": labels.num_frames,
                "fps": labels.fps,
                "status": status_counts(labels.status, LABEL_STATUSES),
                "verdict": labels.verdict,
                "calibration": {k: v for k, v in labels.calibration.items() if k.endswith("scale")},
                "diagnostics": _summary(diag),
                "active_fraction": rates,
                "robot": model.name,
                "notes": list(model.notes),
            }
        if json_out:
            print_json(payload)
        else:
            _print_summary(payload)
