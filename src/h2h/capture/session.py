"""A capture session: ``session.yaml`` naming the videos, the calibration and the instruction.

Layout (paths are relative to the folder holding ``session.yaml``; absolute paths also work)::

    h2h_session: 1
    instruction: "pour water into the cup"
    calibration: calib.toml
    ego: {path: ego.mp4, offset_s: 0.0}              # optional
    exo:
      - {camera: cam01, path: cam01.mp4, offset_s: 0.0}
    wrist: [{name: left, path: wrist_left.mp4, offset_s: 0.0}]   # optional
    output_fps: null        # default: the ego rate, else the first exo rate
    keypoints: {cam01: cam01_keypoints.npz}                       # optional

``offset_s`` is added to a stream's presentation times to put it on the common clock
(see :func:`h2h.capture.video.align_streams`).
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from h2h.errors import H2HError, SessionError, VideoError

FORMAT_VERSION = 1


@dataclass(frozen=True)
class Stream:
    """One video stream of a session.

    Attributes:
        name: camera name (exo), side (wrist) or ``"ego"``.
        path: absolute path of the video.
        offset_s: added to the stream's timestamps to reach the common clock [s].
    """

    name: str
    path: Path
    offset_s: float = 0.0


@dataclass(frozen=True)
class Session:
    """A parsed ``session.yaml`` with every path resolved to an absolute path.

    Attributes:
        root: folder of the ``session.yaml`` (relative paths are resolved against it).
        instruction: the task instruction text.
        exo: exo camera streams (>= 1), ``name`` = calibration camera name.
        calibration_path: the native calibration TOML.
        ego: the ego (policy observation) stream, or None.
        wrist: wrist camera streams.
        output_fps: output rate [Hz], None = ego rate (else first exo rate).
        keypoints: ``{camera: path}`` of precomputed 2D keypoint files.
    """

    root: Path
    instruction: str
    exo: tuple[Stream, ...]
    calibration_path: Path
    ego: Stream | None = None
    wrist: tuple[Stream, ...] = ()
    output_fps: float | None = None
    keypoints: dict[str, Path] = field(default_factory=dict)
    path: Path | None = None

    @property
    def exo_cameras(self) -> tuple[str, ...]:
        """Exo camera names, in session order."""
        return tuple(s.name for s in self.exo)

    def exo_stream(self, camera: str) -> Stream:
        """The exo stream of ``camera`` (unknown -> :class:`UnknownNameError`)."""
        from h2h.errors import UnknownNameError

        for s in self.exo:
            if s.name == camera:
                return s
        raise UnknownNameError("exo camera", camera, self.exo_cameras)

    def streams(self) -> list[Stream]:
        """All streams: ego first (if any), then exo, then wrist."""
        return ([self.ego] if self.ego else []) + list(self.exo) + list(self.wrist)

    def load_calibration(self):
        """The session's :class:`~h2h.capture.calibration.Calibration`, restricted to the exo cameras."""
        from h2h.capture.calibration import Calibration

        return Calibration.load(self.calibration_path)

    # --- yaml -------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> Session:
        """Parse ``session.yaml``; raises :class:`SessionError` naming the bad field."""
        import yaml

        path = Path(path).resolve()
        if not path.is_file():
            raise SessionError(f"session file not found: {path}")
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise SessionError(f"{path}: not valid YAML ({exc})") from exc
        if not isinstance(data, dict):
            raise SessionError(f"{path}: expected a mapping with instruction, calibration and exo")
        try:
            return cls.from_dict(data, root=path.parent, path=path)
        except SessionError as exc:
            raise SessionError(f"{path}: {exc}") from exc

    @classmethod
    def from_dict(cls, data: Mapping, root: str | os.PathLike, path: Path | None = None) -> Session:
        """Build from the yaml mapping; relative paths are resolved against ``root``."""
        root = Path(root).resolve()
        version = data.get("h2h_session", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise SessionError(f"unsupported h2h_session version {version!r} (expected {FORMAT_VERSION})")
        _reject_unknown_keys(data, _TOP_KEYS, "")

        def resolve(p: object, what: str) -> Path:
            if not isinstance(p, str | os.PathLike) or not str(p):
                raise SessionError(f"{what}: expected a file path, got {p!r}")
            q = Path(p).expanduser()
            return Path(os.path.normpath(q if q.is_absolute() else (root / q)))

        def stream(entry: object, what: str, name_key: str | None, default_name: str) -> Stream:
            if isinstance(entry, str):
                entry = {"path": entry}
            _reject_unknown_keys(entry, ("path", "offset_s", *((name_key,) if name_key else ())), what)
            if not isinstance(entry, Mapping) or "path" not in entry:
                raise SessionError(f"{what}: expected {{path: ..., offset_s: ...}}, got {entry!r}")
            name = str(entry.get(name_key, default_name)) if name_key else default_name
            try:
                offset = float(entry.get("offset_s", 0.0) or 0.0)
            except (TypeError, ValueError):
                raise SessionError(
                    f"{what}: offset_s must be a number, got {entry.get('offset_s')!r}"
                ) from None
            return Stream(name, resolve(entry["path"], f"{what}.path"), offset)

        instruction = data.get("instruction")
        if not isinstance(instruction, str):
            raise SessionError("'instruction' is missing or not text")
        if "calibration" not in data:
            raise SessionError("'calibration' is missing (path of the calibration TOML)")
        exo_raw = data.get("exo")
        if not isinstance(exo_raw, Sequence) or isinstance(exo_raw, str) or len(exo_raw) == 0:
            raise SessionError("'exo' must list at least one {camera, path} entry")
        exo = []
        for i, e in enumerate(exo_raw):
            default = Path(str(e.get("path", f"exo{i}") if isinstance(e, Mapping) else e)).stem
            exo.append(stream(e, f"exo[{i}]", "camera", default))
        names = [s.name for s in exo]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SessionError(f"exo camera names must be unique; repeated: {dup}")
        ego = stream(data["ego"], "ego", None, "ego") if data.get("ego") else None
        wrist_raw = data.get("wrist") or []
        if not isinstance(wrist_raw, Sequence) or isinstance(wrist_raw, str):
            raise SessionError("'wrist' must be a list of {name, path} entries")
        wrist = tuple(stream(w, f"wrist[{i}]", "name", f"wrist{i}") for i, w in enumerate(wrist_raw))
        fps = data.get("output_fps")
        if fps is not None:
            try:
                fps = float(fps)
            except (TypeError, ValueError):
                raise SessionError(f"output_fps must be a number or null, got {fps!r}") from None
            if fps <= 0:
                raise SessionError(f"output_fps must be > 0, got {fps}")
        kp_raw = data.get("keypoints") or {}
        if not isinstance(kp_raw, Mapping):
            raise SessionError("'keypoints' must map exo camera names to keypoint files")
        bad_kp = sorted(set(kp_raw) - set(names))
        if bad_kp:
            raise SessionError(f"keypoints given for unknown exo cameras {bad_kp}; exo cameras are {names}")
        keypoints = {str(k): resolve(v, f"keypoints.{k}") for k, v in kp_raw.items()}
        return cls(
            root=root,
            instruction=instruction,
            exo=tuple(exo),
            calibration_path=resolve(data["calibration"], "calibration"),
            ego=ego,
            wrist=wrist,
            output_fps=fps,
            keypoints=keypoints,
            path=path,
        )

    def to_dict(self, relative_to: str | os.PathLike | None = None) -> dict:
        """The yaml mapping; paths relative to ``relative_to`` (default ``root``) when close by."""
        base = Path(relative_to).resolve() if relative_to is not None else self.root

        def rel(p: Path) -> str:
            # Relative inside the session folder or next to it; absolute for far-away files.
            try:
                r = os.path.relpath(p, base)
            except ValueError:  # different drive
                return str(p)
            return str(p) if r.startswith(os.path.join(os.pardir, os.pardir)) else r

        out: dict = {
            "h2h_session": FORMAT_VERSION,
            "instruction": self.instruction,
            "calibration": rel(self.calibration_path),
        }
        if self.ego is not None:
            out["ego"] = {"path": rel(self.ego.path), "offset_s": self.ego.offset_s}
        out["exo"] = [{"camera": s.name, "path": rel(s.path), "offset_s": s.offset_s} for s in self.exo]
        if self.wrist:
            out["wrist"] = [{"name": s.name, "path": rel(s.path), "offset_s": s.offset_s} for s in self.wrist]
        out["output_fps"] = self.output_fps
        if self.keypoints:
            out["keypoints"] = {k: rel(v) for k, v in self.keypoints.items()}
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``session.yaml`` atomically, with paths relative to its folder."""
        import yaml

        from h2h.atomic import atomic_path

        path = Path(path).resolve()
        text = yaml.safe_dump(self.to_dict(relative_to=path.parent), sort_keys=False, allow_unicode=True)
        with atomic_path(path) as tmp:
            tmp.write_text(text)
        return path


_TOP_KEYS = ("h2h_session", "instruction", "calibration", "ego", "exo", "wrist", "output_fps", "keypoints")


def _reject_unknown_keys(entry: object, valid: Sequence[str], where: str) -> None:
    """A :class:`SessionError` naming each unknown key of a mapping, with the closest valid key.

    Unknown keys are never ignored: a typo such as ``ofset_s`` would silently drop the offset.
    """
    if not isinstance(entry, Mapping):
        return
    unknown = [str(k) for k in entry if k not in valid]
    if not unknown:
        return
    hints = []
    for k in unknown:
        close = difflib.get_close_matches(k, valid, n=1, cutoff=0.6)
        hints.append(f"{k!r} (did you mean {close[0]!r}?)" if close else repr(k))
    prefix = f"{where}: " if where else ""
    raise SessionError(f"{prefix}unknown key {', '.join(hints)}; valid keys are {', '.join(valid)}")


def make_session(
    exo: Mapping[str, str | os.PathLike] | Iterable[str | os.PathLike],
    calibration: str | os.PathLike,
    instruction: str,
    ego: str | os.PathLike | None = None,
    wrist: Mapping[str, str | os.PathLike] | None = None,
    offsets_s: Mapping[str, float] | None = None,
    output_fps: float | None = None,
    keypoints: Mapping[str, str | os.PathLike] | None = None,
    root: str | os.PathLike = ".",
) -> Session:
    """Build a :class:`Session` in memory (call :meth:`Session.save` to write it).

    Args:
        exo: ``{camera: path}``, or paths (camera name = file stem).
        calibration: the calibration TOML.
        instruction: task instruction text.
        ego: optional ego video.
        wrist: optional ``{name: path}`` wrist videos.
        offsets_s: optional ``{stream name: offset [s]}`` (``"ego"`` for the ego stream).
        output_fps: output rate [Hz] or None.
        keypoints: optional ``{camera: keypoint file}``.
        root: folder relative paths are resolved against (the future ``session.yaml`` folder).
    """
    root_p = Path(root).resolve()
    if not isinstance(exo, Mapping):
        items = [(Path(p).stem, p) for p in exo]
        names = [n for n, _ in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SessionError(f"two exo videos share the file stem(s) {dup}; name them with --exo NAME=PATH")
        exo = dict(items)
    offsets_s = dict(offsets_s or {})
    data: dict = {
        "instruction": instruction,
        "calibration": str(Path(calibration).resolve()),
        "exo": [
            {"camera": n, "path": str(Path(p).resolve()), "offset_s": float(offsets_s.get(n, 0.0))}
            for n, p in exo.items()
        ],
        "output_fps": output_fps,
    }
    if ego is not None:
        data["ego"] = {"path": str(Path(ego).resolve()), "offset_s": float(offsets_s.get("ego", 0.0))}
    if wrist:
        data["wrist"] = [
            {"name": n, "path": str(Path(p).resolve()), "offset_s": float(offsets_s.get(n, 0.0))}
            for n, p in wrist.items()
        ]
    if keypoints:
        data["keypoints"] = {k: str(Path(v).resolve()) for k, v in keypoints.items()}
    return Session.from_dict(data, root=root_p)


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
            "calibration": str(self.session.calibration_path),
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


def check_session(
    session: Session | str | os.PathLike, raise_on_error: bool = False, decode: bool = True
) -> SessionReport:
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
        session: a :class:`Session` or the path of a ``session.yaml``.
        raise_on_error: raise :class:`SessionError` listing all problems instead of returning.
    """
    from h2h.capture.calibration import Calibration
    from h2h.capture.video import decode_all, nominal_fps, probe, timestamps

    if not isinstance(session, Session):
        session = Session.load(session)
    errors: list[str] = []
    calib = None
    try:
        calib = Calibration.load(session.calibration_path)
    except H2HError as exc:
        errors.append(str(exc))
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
    from h2h.capture.video import align_streams, timestamps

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
