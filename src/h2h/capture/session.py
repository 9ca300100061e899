"""Checking a capture session's files and aligning its streams on one clock.

The :class:`~h2h.artifacts.session.Session` value itself (``session.yaml``) lives in the
artifact layer (:mod:`h2h.artifacts.session`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

from h2h.artifacts.session import Session
from h2h.capture.calibration import Calibration
from h2h.capture.timeline import align_streams, nominal_fps
from h2h.capture.video import decode_all, probe, timestamps
from h2h.errors import H2HError, SessionError, VideoError


# --- check ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class StreamCheck:
    """Result of checking one stream (see :func:`check_session`)."""

    role: str  # "ego" | "exo" | "wrist"
    name: str
    path: Path
    ok: bool
    error: str = ""
    fps: float = 0.0
    num_frames: int = 0
    width: int = 0
    height: int = 0
    codec: str = ""
    duration_s: float = 0.0
    offset_s: float = 0.0
    calibrated: bool | None = None  # exo only
    rotation_deg: float = 0.0  # display rotation in the file's metadata (frames are decoded as stored)
    decoded_frames: int | None = None  # frames that decoded; None: probed only (first frame)


@dataclass(frozen=True)
class SessionReport:
    """What :func:`check_session` found.

    Attributes:
        session: the checked session.
        streams: one :class:`StreamCheck` per stream (ego, exo, wrist).
        errors: one line per problem (empty when the session is usable).
        output_fps: the resolved output rate [Hz] (0 when unknown).
    """

    session: Session
    streams: tuple[StreamCheck, ...]
    errors: tuple[str, ...]
    output_fps: float
    decoded: bool = False  # every frame of every stream was decoded (else: probed only)

    @property
    def ok(self) -> bool:
        return not self.errors

    def raise_for_errors(self) -> None:
        """Raise :class:`SessionError` with every problem on one line when not ok."""
        if self.errors:
            raise SessionError("; ".join(self.errors))

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {
            "ok": self.ok,
            "session": str(self.session.path or self.session.root),
            "instruction": self.session.instruction,
            "calibration": str(self.session.calibration_path) if self.session.calibration_path else None,
            "skeleton": str(self.session.skeleton) if self.session.skeleton else None,
            "output_fps": self.output_fps,
            "decoded_every_frame": self.decoded,
            "streams": [
                {
                    "role": s.role,
                    "name": s.name,
                    "path": str(s.path),
                    "ok": s.ok,
                    "error": s.error,
                    "fps": s.fps,
                    "frames": s.num_frames,
                    "width": s.width,
                    "height": s.height,
                    "codec": s.codec,
                    "duration_s": s.duration_s,
                    "offset_s": s.offset_s,
                    "calibrated": s.calibrated,
                    "rotation_deg": s.rotation_deg,
                    "decoded_frames": s.decoded_frames,
                }
                for s in self.streams
            ],
            "errors": list(self.errors),
        }


def check_session(session: Session, raise_on_error: bool = False, decode: bool = True) -> SessionReport:  # noqa: C901 - collects every problem of every stream in one pass (each check a short branch)
    """Validate a session: files exist and decode, calibration covers exo cameras at their sizes.

    Checks, collecting every problem (not just the first):

    - each video exists, opens with PyAV and its first frame decodes; its frame rate is known;
      it holds as many frames as its header lists (a file cut short is caught here);
    - with ``decode`` (the default), every frame decodes (a file corrupted mid-stream is caught
      here; without it, only the first frame was decoded and the report says so);
    - the calibration file loads and has every exo camera;
    - each exo video's decoded size equals the camera's calibrated ``image_size``;
    - each keypoint file exists.

    Args:
        session: the session (``Session.load(path)`` reads a ``session.yaml``).
        raise_on_error: raise :class:`SessionError` listing all problems instead of returning.
        decode: decode every frame of every stream (slower; False probes only).
    """
    errors: list[str] = []
    calib = None
    if session.calibration_path is not None:
        try:
            calib = Calibration.load(session.calibration_path)
        except H2HError as exc:
            errors.append(str(exc))
    if session.skeleton is not None and not session.skeleton.is_file():
        errors.append(f"skeleton not found: {session.skeleton}")
    checks: list[StreamCheck] = []
    roles = (
        ([("ego", session.ego)] if session.ego else [])
        + [("exo", s) for s in session.exo]
        + [("wrist", s) for s in session.wrist]
    )
    for role, s in roles:
        calibrated = (calib is not None and s.name in calib) if role == "exo" else None
        try:
            info = probe(s.path)
            ts = timestamps(s.path)  # demux only: the true frame count and the pts-based rate
            n = int(ts.size)
            fps = nominal_fps(ts) or info.fps
            if fps <= 0:
                raise SessionError(f"{role} {s.name!r} ({s.path}): frame rate unknown")
            if info.num_frames and n < info.num_frames:
                raise VideoError(
                    f"{s.path}: truncated: the header lists {info.num_frames} frames, the file holds {n}"
                )
            decoded = decode_all(s.path) if decode else None
            if decoded is not None and decoded < n:
                raise VideoError(f"{s.path}: only {decoded} of its {n} frames decode (cut short?)")
            checks.append(
                StreamCheck(
                    role,
                    s.name,
                    s.path,
                    ok=True,
                    fps=fps,
                    num_frames=n,
                    width=info.width,
                    height=info.height,
                    codec=info.codec,
                    duration_s=info.duration,
                    offset_s=s.offset_s,
                    calibrated=calibrated,
                    rotation_deg=info.rotation_deg,
                    decoded_frames=decoded,
                )  # fmt: skip
            )
        except H2HError as exc:
            msg = str(exc)
            if str(s.path) not in msg:
                msg = f"{s.path}: {msg}"
            errors.append(f"{role} {s.name!r}: {msg}")
            checks.append(
                StreamCheck(role, s.name, s.path, False, msg, offset_s=s.offset_s, calibrated=calibrated)
            )
    if calib is not None:
        exo_ok = {c.name: (c.width, c.height) for c in checks if c.role == "exo" and c.ok}
        try:
            calib.check_covers(session.exo_cameras, exo_ok)
        except H2HError as exc:
            rotated = [
                f"{c.name} ({c.rotation_deg:g} deg)" for c in checks if c.role == "exo" and c.rotation_deg
            ]
            hint = (
                f"; note: {', '.join(rotated)} carry display-rotation metadata and are decoded as stored, "
                "unrotated"
                if rotated
                else ""
            )
            errors.append(str(exc) + hint)
    for cam, p in session.keypoints.items():
        if not p.is_file():
            errors.append(f"keypoints for {cam!r} not found: {p}")
    out_fps = session.output_fps or 0.0
    if not out_fps:
        first = next((c for c in checks if c.ok and c.role in ("ego", "exo")), None)
        if session.ego is not None:
            first = next((c for c in checks if c.role == "ego"), None)
        out_fps = first.fps if first is not None and first.ok else 0.0
    report = SessionReport(session, tuple(checks), tuple(errors), float(out_fps), bool(decode))
    if raise_on_error:
        report.raise_for_errors()
    return report


def with_offsets(session: Session, offsets_s: Mapping[str, float]) -> Session:
    """A copy of ``session`` with some stream offsets replaced (``"ego"`` for the ego stream)."""
    ego = (
        replace(session.ego, offset_s=float(offsets_s["ego"]))
        if session.ego and "ego" in offsets_s
        else session.ego
    )
    exo = tuple(replace(s, offset_s=float(offsets_s.get(s.name, s.offset_s))) for s in session.exo)
    return replace(session, ego=ego, exo=exo)


def align_session(session: Session, tolerance_s: float | None = None, include_wrist: bool = False):
    """Time-align the session's streams (reads packet timestamps only, no decoding).

    Stream keys are ``"ego"``, the exo camera names, and ``"wrist_<name>"`` (when
    ``include_wrist``). The output rate is ``session.output_fps``, else the ego rate, else the
    first exo rate.

    Returns:
        :class:`h2h.capture.video.Alignment`.
    """
    ts: dict = {}
    offsets: dict = {}
    if session.ego is not None:
        ts["ego"], offsets["ego"] = timestamps(session.ego.path), session.ego.offset_s
    for s in session.exo:
        ts[s.name], offsets[s.name] = timestamps(s.path), s.offset_s
    if include_wrist:
        for s in session.wrist:
            ts[f"wrist_{s.name}"], offsets[f"wrist_{s.name}"] = timestamps(s.path), s.offset_s
    reference = "ego" if session.ego is not None else session.exo[0].name
    return align_streams(ts, offsets, session.output_fps, tolerance_s, reference=reference)
