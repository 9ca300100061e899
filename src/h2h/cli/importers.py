"""``h2h import FORMAT SRC -o OUT``: existing motion (EgoDex, SMPL-X/H, MANO, DexYCB, Ego-Exo4D) -> skeleton.
"""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.console import console, print_json
from h2h.importers import import_source


def register(app: typer.Typer) -> None:
    """Add ``h2h import`` to the top-level app."""

    @app.command("import")
    def import_(
        fmt: str = typer.Argument(
            ..., metavar="FORMAT", help="egodex | smplx | smplh | mano | dexycb | egoexo4d"
        ),
        src: Path = typer.Argument(
            ..., help="the source file (EgoDex .hdf5, joints .npz/.npy, .pkl, body .json)"
        ),
        out_dir: Path = typer.Option(..., "-o", "--out", help="output folder (skeleton.npz, session.yaml)"),
        instruction: str | None = typer.Option(
            None, "--instruction", help="task text (overrides the file's)"
        ),
        fps: float | None = typer.Option(None, "--fps", help="frame rate [Hz] (overrides the file's)"),
        up_axis: str | None = typer.Option(
            None, "--up-axis", help="the source's up axis: z, y, x, -z, -y, -x"
        ),
        side: str | None = typer.Option(None, "--side", help="MANO / DexYCB: left or right hand"),
        hand: Path | None = typer.Option(None, "--hand", help="Ego-Exo4D: the take's hand annotation JSON"),
        video: Path | None = typer.Option(
            None, "--video", help="the ego video (EgoDex default: N.mp4 beside N.hdf5)"
        ),
        min_confidence: float | None = typer.Option(
            None, "--min-confidence", help="EgoDex: keypoints with a lower confidence are unknown"
        ),
        as_json: bool = typer.Option(False, "--json", help="print what was written as JSON"),
    ) -> None:
        """Import existing motion as a skeleton session that `h2h convert` and `h2h batch` read."""

        options = dict(
            instruction=instruction,
            fps=fps,
            up_axis=up_axis,
            side=side,
            hand=hand,
            video=video,
            min_confidence=min_confidence,
        )
        res = import_source(fmt, src, out_dir, **options)
        status = {s: int((res.skeleton.frame_status == s).sum()) for s in ("ok", "partial", "failed")}
        payload = {
            "format": fmt,
            "source": str(src),
            "out_dir": str(res.out_dir),
            "skeleton": str(res.skeleton_path),
            "session": str(res.session_path),
            "ego_video": str(res.ego_video) if res.ego_video else None,
            "frames": res.skeleton.num_frames,
            "fps": res.skeleton.fps,
            "frame_status": status,
        }
        if as_json:
            print_json(payload)
            return
        console.print(
            f"[bold]{payload['frames']} frames[/] at {payload['fps']:g} Hz from {fmt} -> {res.skeleton_path} "
            f"(frame status {status}); convert with: h2h convert {res.session_path} -o OUT"
        )
