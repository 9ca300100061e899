"""CLI: ``h2h session make|check`` and ``h2h calib import|charuco`` (see :mod:`h2h.capture`)."""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.artifacts import Session, make_session
from h2h.capture.charuco import CharucoBoard, calibrate_charuco
from h2h.capture.importers import fit_image_sizes, import_calibration
from h2h.capture.session import check_session
from h2h.capture.video import probe
from h2h.cli._options import require_positive
from h2h.console import console, make_console, print_json
from h2h.errors import ConfigError, UnknownNameError


def _split_named(item: str, what: str) -> tuple[str | None, str]:
    """``NAME=PATH`` -> (NAME, PATH); plain ``PATH`` -> (None, PATH)."""
    name, sep, path = item.partition("=")
    if sep and "/" not in name and "\\" not in name:  # a path may contain '=', a camera name not a '/'
        if not name or not path:
            raise ConfigError(f"{what} {item!r}: expected NAME=PATH or PATH")
        return name, path
    return None, item


def _parse_offsets(items: list[str]) -> dict[str, float]:
    out = {}
    for it in items:
        name, val = _split_named(it, "--offset")
        if name is None:
            raise ConfigError(f"--offset {it!r}: expected NAME=SECONDS (NAME = camera name or 'ego')")
        try:
            out[name] = float(val)
        except ValueError:
            raise ConfigError(f"--offset {it!r}: {val!r} is not a number of seconds") from None
    return out


def register(app: typer.Typer) -> None:  # noqa: C901 - registers the session and calib commands, each a closure
    """Add ``session`` and ``calib`` command groups to the top-level app."""
    session_app = typer.Typer(help="Capture sessions (session.yaml): make and check.", no_args_is_help=True)
    calib_app = typer.Typer(
        help="Camera calibration: import third-party files, ChArUco calibration.", no_args_is_help=True
    )
    app.add_typer(session_app, name="session")
    app.add_typer(calib_app, name="calib")

    @session_app.command("make")
    def session_make(
        exo: list[str] = typer.Option(
            ..., "--exo", help="exo video, PATH (camera = file stem) or NAME=PATH; repeat"
        ),
        calib: Path = typer.Option(..., "--calib", help="native calibration TOML (h2h calib import ...)"),
        instruction: str = typer.Option(..., "--instruction", help="task instruction text"),
        output: Path = typer.Option(..., "-o", "--out", help="session.yaml to write"),
        ego: Path | None = typer.Option(None, "--ego", help="ego video (policy observation)"),
        wrist: list[str] = typer.Option(
            [], "--wrist", help="wrist video NAME=PATH (e.g. left=wl.mp4); repeat"
        ),
        offset: list[str] = typer.Option([], "--offset", help="stream time offset NAME=SECONDS; repeat"),
        output_fps: float | None = typer.Option(
            None, "--fps", help="output rate [Hz] (default: ego, else first exo)"
        ),
        keypoints: list[str] = typer.Option(
            [], "--keypoints", help="precomputed 2D keypoints CAMERA=PATH; repeat"
        ),
        check: bool = typer.Option(
            True, "--check/--no-check",
            help="probe the videos (header, first frame, packet count) before writing; nothing is "
            "written when a check fails",
        ),
        json_out: bool = typer.Option(False, "--json", help="print the check summary as JSON"),
    ) -> None:
        """Write a session.yaml from videos, a calibration and an instruction."""

        require_positive(fps=output_fps)
        exo_map: dict[str, str] = {}
        for item in exo:
            name, path = _split_named(item, "--exo")
            name = name or Path(path).stem
            if name in exo_map:
                raise ConfigError(f"exo camera {name!r} given twice; name them with --exo NAME=PATH")
            exo_map[name] = path
        wrist_map = {}
        for i, item in enumerate(wrist):
            name, path = _split_named(item, "--wrist")
            wrist_map[name or f"wrist{i}"] = path
        kp_map = {}
        for item in keypoints:
            name, path = _split_named(item, "--keypoints")
            if name is None:
                raise ConfigError(f"--keypoints {item!r}: expected CAMERA=PATH")
            kp_map[name] = path
        sess = make_session(
            exo_map,
            calib,
            instruction,
            ego=ego,
            wrist=wrist_map or None,
            offsets_s=_parse_offsets(offset),
            output_fps=output_fps,
            keypoints=kp_map or None,
            root=Path(output).resolve().parent,
        )
        if check:  # before anything is written: a failed check leaves no session.yaml behind
            report = check_session(sess, decode=False)
            report.raise_for_errors()  # one `h2h: error:` line naming every problem
            _print_report(report, json_out)
        path = sess.save(output)
        if json_out and not check:
            print_json({"session": str(path)})
        elif not json_out:
            console.print(f"wrote {path}")
            if check:
                console.print(
                    f"probed only (header, first frame, packet count): run `h2h session check {path}` "
                    "to decode every frame"
                )

    @session_app.command("check")
    def session_check(
        session: Path = typer.Argument(..., help="session.yaml"),
        quick: bool = typer.Option(
            False, "--quick", help="probe only (header, first frame, packet count); do not decode every frame"
        ),
        json_out: bool = typer.Option(False, "--json", help="print the summary as JSON on stdout"),
    ) -> None:
        """Validate a session: every frame decodes, calibration covers the exo cameras, sizes and rates."""

        report = check_session(Session.load(session), decode=not quick)
        _print_report(report, json_out)
        report.raise_for_errors()

    @calib_app.command("import")
    def calib_import(
        file: Path = typer.Argument(..., help="calibration file to import"),
        format: str = typer.Option(..., "--format", "-f", help="qualisys | pose2sim | anipose | handpose3d"),
        output: Path = typer.Option(..., "-o", "--out", help="native calibration TOML to write"),
        videos: list[Path] = typer.Option(
            [],
            "--video",
            help="exo video named <camera>.<ext>: fit image_size to it when it is a small "
            "encoder crop (e.g. 1088 -> 1080 px); repeat",
        ),
        translation_scale: float | None = typer.Option(
            None, "--translation-scale",
            help="metres per translation unit (pose2sim/anipose: default 1; handpose3d: required)"
        ),
        json_out: bool = typer.Option(False, "--json", help="print a JSON summary on stdout"),
    ) -> None:
        """Convert a Qualisys .qca.txt, Pose2Sim or anipose calibration to the native TOML."""

        require_positive(translation_scale=translation_scale)

        fmt = format.lower()
        kwargs: dict = {}
        if fmt in ("pose2sim", "anipose"):
            kwargs["translation_scale"] = 1.0 if translation_scale is None else translation_scale
        if fmt == "handpose3d":  # the files hold neither the unit nor the image size
            kwargs["translation_scale"] = translation_scale
            kwargs["image_sizes"] = {v.stem: (probe(v).width, probe(v).height) for v in videos}
        calib = import_calibration(file, format, **kwargs)
        if videos and fmt != "handpose3d":
            sizes = {}
            for v in videos:
                if v.stem not in calib:
                    raise UnknownNameError("camera", v.stem, calib.names)
                info = probe(v)
                sizes[v.stem] = (info.width, info.height)
            calib = fit_image_sizes(calib, sizes)
        calib.save(output)
        _print_calibration(calib, output, json_out)

    @calib_app.command("charuco")
    def calib_charuco(
        views: list[str] = typer.Option(
            ...,
            "--view",
            help="CAMERA=VIDEO or CAMERA=IMAGE_FOLDER (sorted *.png/*.jpg), synchronized; repeat",
        ),
        output: Path = typer.Option(..., "-o", "--out", help="native calibration TOML to write"),
        squares_x: int = typer.Option(7, "--squares-x", min=2, help="board squares along x"),
        squares_y: int = typer.Option(5, "--squares-y", min=2, help="board squares along y"),
        square_m: float = typer.Option(0.04, "--square-m", help="square side [m]"),
        marker_m: float = typer.Option(0.03, "--marker-m", help="marker side [m]"),
        dictionary: str = typer.Option("DICT_5X5_100", "--dictionary", help="OpenCV ArUco dictionary name"),
        legacy: bool = typer.Option(False, "--legacy-pattern", help="pre-OpenCV-4.6 board layout (calib.io)"),
        stride: int = typer.Option(1, "--stride", min=1, help="use every N-th video frame"),
        min_corners: int = typer.Option(8, "--min-corners", min=1, help="ignore frames with fewer corners"),
        json_out: bool = typer.Option(False, "--json", help="print the report as JSON on stdout"),
    ) -> None:
        """Calibrate cameras (intrinsics + extrinsics, one world) from synchronized ChArUco views.

        The world is the board at the frame seen by the most cameras, lying face up (Z up).
        """

        require_positive(square_m=square_m, marker_m=marker_m)

        sources: dict[str, object] = {}
        for item in views:
            name, path = _split_named(item, "--view")
            p = Path(path)
            name = name or p.stem
            if p.is_dir():
                files = sorted(
                    q for q in p.iterdir() if q.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp")
                )
                if not files:
                    raise ConfigError(f"--view {item!r}: folder has no .png/.jpg images")
                sources[name] = files
            else:
                sources[name] = p
        board = CharucoBoard(squares_x, squares_y, square_m, marker_m, dictionary, legacy)
        calib, report = calibrate_charuco(sources, board, stride=stride, min_corners=min_corners)
        calib.save(output)
        if json_out:
            print_json({"output": str(output), **report.to_dict()})
        else:
            console.print(f"wrote {output}: {len(calib)} cameras, reprojection RMS {report.rms_px:.3f} px")
            for n, v in report.per_camera_rms_px.items():
                console.print(f"  {n}: RMS {v:.3f} px over {report.frames_used[n]} frames")


def _print_calibration(calib, output: Path, json_out: bool) -> None:
    rows = {
        n: {
            "image_size": list(c.image_size),
            "fx": float(c.K[0, 0]),
            "fy": float(c.K[1, 1]),
            "cx": float(c.K[0, 2]),
            "cy": float(c.K[1, 2]),
            "position_world_m": c.position_world_m.tolist(),
        }
        for n, c in calib.items()
    }
    if json_out:
        print_json({"output": str(output), "cameras": rows})
        return
    from rich.table import Table

    table = Table(title=f"{output} ({len(calib)} cameras)")
    for col in ("camera", "size", "fx", "fy", "cx", "cy", "position [m]"):
        table.add_column(col)
    for n, r in rows.items():
        table.add_row(
            n,
            "x".join(map(str, r["image_size"])),
            f"{r['fx']:.1f}",
            f"{r['fy']:.1f}",
            f"{r['cx']:.1f}",
            f"{r['cy']:.1f}",
            ", ".join(f"{v:.3f}" for v in r["position_world_m"]),
        )
    console.print(table)


def _print_report(report, json_out: bool) -> None:
    """The check table on stdout (it is the command's result; errors go to stderr as one line)."""

    console = make_console()

    if json_out:
        print_json(report.to_dict())
        return
    from rich.table import Table

    table = Table(title=f"session: {report.session.instruction!r}  output {report.output_fps:g} fps")
    for col in ("role", "name", "ok", "size", "fps", "frames", "decoded", "codec", "rot", "offset", "calib"):
        table.add_column(col, no_wrap=True)
    for s in report.streams:
        table.add_row(
            s.role,
            s.name,
            "yes" if s.ok else "NO",
            f"{s.width}x{s.height}" if s.ok else "-",
            f"{s.fps:g}",
            str(s.num_frames),
            "-" if not s.ok else "probed" if s.decoded_frames is None else str(s.decoded_frames),
            s.codec,
            f"{s.rotation_deg:g}",
            f"{s.offset_s:g}",
            "" if s.calibrated is None else ("yes" if s.calibrated else "NO"),
        )
    console.print(table)
    # Problems are not listed here: the caller raises them as one `h2h: error:` line.
