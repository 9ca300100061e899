"""CLI: ``h2h recover SESSION.yaml -o skeleton.npz`` (see :mod:`h2h.recovery.pipeline`)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer

from h2h.artifacts import Session
from h2h.cli._options import require_positive
from h2h.cli._tables import per_view_table, reprojection_table, status_table
from h2h.console import make_console, print_json, progress
from h2h.perception.config import PerceptionConfig
from h2h.perception.worker import DetectionPool, pool_size
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.pipeline import recover_session

#: ``--detector-mode`` values (``PerceptionConfig.static``: False, True).
DETECTOR_MODES = ("tracking", "static")


def register(app: typer.Typer) -> None:
    """Add ``h2h recover`` to the top-level app."""

    @app.command("recover")
    def recover(
        session: Path = typer.Argument(..., help="session.yaml (h2h session make ...)"),
        output: Path = typer.Option(..., "-o", "--out", help="skeleton.npz to write."),
        overlay: Path | None = typer.Option(
            None, "--overlay", help="also write an .mp4 with the reprojected skeleton on the exo views"
        ),
        workers: int = typer.Option(2, "--workers", min=1, help="processes for per-view detection"),
        threshold_px: float = typer.Option(
            15.0, "--threshold-px", help="drop a keypoint's worst view while its error exceeds this [px]"
        ),
        no_smooth: bool = typer.Option(False, "--no-smooth", help="raw triangulation (no gap fill / filter)"),
        estimate_offsets: bool = typer.Option(
            False, "--estimate-offsets", help="estimate per-camera time offsets from keypoints (>= 3 views)"
        ),
        backend: str = typer.Option(
            "mediapipe_holistic", "--backend",
            help="2D keypoint backend: mediapipe_holistic, mediapipe_pose, onnx_simcc (an RTMPose-style "
            "model given with --backend-model)"
        ),
        backend_model: Path | None = typer.Option(
            None, "--backend-model", help="model file of the backend (onnx_simcc: an exported .onnx)"
        ),
        hands_only: bool = typer.Option(
            False, "--hands-only",
            help="close-range capture with no body in view: recover the hands only "
            "(MediaPipe Hands on whole frames)"
        ),
        no_model: bool = typer.Option(
            False, "--no-model", help="skip the articulated model fit (per-keypoint triangulation + filter)"
        ),
        detector_mode: str = typer.Option(
            "tracking", "--detector-mode",
            help="MediaPipe mode: tracking (each frame's body ROI comes from the last landmarks) or "
            "static (every frame detected on its own: more detector CPU; the trade measured on "
            "pose2sim-single is in the README)"
        ),
        pose_model_complexity: int = typer.Option(
            1, "--pose-model-complexity", min=0, max=2,
            help="MediaPipe pose landmark model: 0 lite, 1 full (shipped with the wheel), 2 heavy "
            "(0 and 2 are installed by `make pose-models`, part of `make setup`)"
        ),
        as_json: bool = typer.Option(False, "--json", help="print the summary as JSON on stdout"),
    ) -> None:
        """Recover the demonstrator's metric 3D upper-body + hand skeleton from the exo views."""

        require_positive(threshold_px=threshold_px)
        if detector_mode not in DETECTOR_MODES:
            raise typer.BadParameter(f"must be one of {', '.join(DETECTOR_MODES)}, got {detector_mode!r}",
                                     param_hint="'--detector-mode'")

        cfg = RecoveryConfig(threshold_px=threshold_px, smooth=not no_smooth,
                             estimate_offsets=estimate_offsets, subject="hands" if hands_only else "body",
                             model_fit=not no_model)
        model = str(backend_model) if backend_model else None
        perception = PerceptionConfig(backend=backend, backend_model=model, static=detector_mode == "static",
                                      subject=cfg.subject, pose_model_complexity=pose_model_complexity)
        sess = Session.load(session)
        # The detection processes start first (views with keypoint files given are not detected), so
        # that their start-up (~0.3 CPU-s each before a job) runs beside this process's checks of the
        # input (reading the calibration, decoding a frame of each video: ~0.2 CPU-s), not after them.
        size = pool_size(workers, sum(c not in sess.keypoints for c in sess.exo_cameras))
        with (DetectionPool(size) if size else contextlib.nullcontext()) as pool, progress() as bar:
            tasks: dict[str, int] = {}

            def note(stage: str, done: int, total: int) -> None:
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=max(total, 1))
                bar.update(tasks[stage], completed=done, total=max(total, 1))

            result = recover_session(sess, output, overlay=overlay, workers=workers, progress=note,
                                     config=cfg, perception=perception, pool=pool)
        s = result.summary
        if as_json:
            print_json(s)
            return

        out = make_console()
        out.print(f"[bold]{output}[/]: {s['frames']} frames at {s['fps']:.2f} Hz, {len(s['views'])} views")
        out.print(per_view_table(s["detection_rate"], s.get("keypoint_files", ())))
        out.print(reprojection_table(s["reprojection_px"], s["loo_reprojection_px"]))
        out.print(status_table({"skeleton": s["frame_status"]}))
        if s.get("model"):
            m = s["model"]
            res = ", ".join(f"{v}: {'-' if r is None else f'{r:.1f}'}"
                            for v, r in m["residual_px_per_view"].items())
            out.print(f"articulated model ({m['subject']}, hands {m['hands']}): residual per view [px] "
                      f"{res}; frames model-filled: {m['frames_model_filled_any']} of {m['frames']}")
        if s.get("fingertip_reprojection_px_view_dropped"):
            d = s["fingertip_reprojection_px_view_dropped"]
            out.print("fingertips with their view dropped from the fit [px]: "
                      + ", ".join(f"{k}: {'-' if v is None else f'{v:.1f}'}"
                                  for k, v in d.items() if k != "note"))
        if s.get("overlay_path"):
            out.print(f"overlay: {s['overlay_path']}")
