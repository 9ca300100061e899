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

A *skeleton session* starts from motion that already exists (``h2h import`` writes one)::

    h2h_session: 1
    instruction: "pick up the cup"
    skeleton: skeleton.npz                            # replaces exo + calibration
    ego: {path: /data/egodex/0.mp4, offset_s: 0.0}    # optional
    output_fps: 30.0

Its ``recover`` stage reads the skeleton instead of recovering one; ``exo`` and ``calibration``
are optional (give both or neither) and only used by the exo-video stages (replay, recording).

``offset_s`` is added to a stream's presentation times to put it on the common clock
(see :func:`h2h.capture.video.align_streams`). Checking the files and aligning the streams
are capture's job (:mod:`h2h.capture.session`); this module only holds the value.
"""

from __future__ import annotations

import difflib
import hashlib
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from h2h.atomic import atomic_path
from h2h.errors import SessionError, UnknownNameError

FORMAT_VERSION = 1


#: libyaml's parser when PyYAML has it (the same safe constructors; ~10x less CPU per session.yaml
#: than the pure-Python parser: a batch task parses one per session)
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(text: str):  # noqa: ANN201 - whatever the YAML holds
    """``yaml.safe_load(text)``, parsed by libyaml when available."""
    return yaml.load(text, Loader=_SAFE_LOADER)  # noqa: S506 - a safe loader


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
        skeleton: a given ``skeleton.npz`` (a skeleton session), or None.
    """

    root: Path
    instruction: str
    exo: tuple[Stream, ...]
    calibration_path: Path | None
    ego: Stream | None = None
    wrist: tuple[Stream, ...] = ()
    output_fps: float | None = None
    keypoints: dict[str, Path] = field(default_factory=dict)
    path: Path | None = None
    skeleton: Path | None = None

    @property
    def exo_cameras(self) -> tuple[str, ...]:
        """Exo camera names, in session order."""
        return tuple(s.name for s in self.exo)

    def exo_stream(self, camera: str) -> Stream:
        """The exo stream of ``camera`` (unknown -> :class:`UnknownNameError`)."""
        for s in self.exo:
            if s.name == camera:
                return s
        raise UnknownNameError("exo camera", camera, self.exo_cameras)

    def streams(self) -> list[Stream]:
        """All streams: ego first (if any), then exo, then wrist."""
        return ([self.ego] if self.ego else []) + list(self.exo) + list(self.wrist)

    # --- yaml -------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> Session:
        """Parse ``session.yaml``; raises :class:`SessionError` naming the bad field."""
        path = Path(path).resolve()
        if not path.is_file():
            raise SessionError(f"session file not found: {path}")
        try:
            data = load_yaml(path.read_text())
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

        instruction = data.get("instruction")
        if not isinstance(instruction, str):
            raise SessionError("'instruction' is missing or not text")
        skeleton = _resolve(data["skeleton"], "skeleton", root) if data.get("skeleton") is not None else None
        if skeleton is not None and bool(data.get("exo")) != ("calibration" in data):
            raise SessionError("a skeleton session takes 'exo' and 'calibration' together or neither")
        if "calibration" not in data and skeleton is None:
            raise SessionError("'calibration' is missing (path of the calibration TOML)")
        exo = _exo_streams(data.get("exo"), root, optional=skeleton is not None)
        names = [s.name for s in exo]
        ego = _stream(data["ego"], "ego", None, "ego", root) if data.get("ego") else None
        wrist_raw = data.get("wrist") or []
        if not isinstance(wrist_raw, Sequence) or isinstance(wrist_raw, str):
            raise SessionError("'wrist' must be a list of {name, path} entries")
        wrist = tuple(_stream(w, f"wrist[{i}]", "name", f"wrist{i}", root) for i, w in enumerate(wrist_raw))
        fps = _output_fps(data.get("output_fps"))
        kp_raw = data.get("keypoints") or {}
        if not isinstance(kp_raw, Mapping):
            raise SessionError("'keypoints' must map exo camera names to keypoint files")
        bad_kp = sorted(set(kp_raw) - set(names))
        if bad_kp:
            raise SessionError(f"keypoints given for unknown exo cameras {bad_kp}; exo cameras are {names}")
        keypoints = {str(k): _resolve(v, f"keypoints.{k}", root) for k, v in kp_raw.items()}
        calib = data.get("calibration")
        calibration_path = _resolve(calib, "calibration", root) if "calibration" in data else None
        return cls(
            root=root,
            instruction=instruction,
            exo=exo,
            calibration_path=calibration_path,
            ego=ego,
            wrist=wrist,
            output_fps=fps,
            keypoints=keypoints,
            path=path,
            skeleton=skeleton,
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

        out: dict = {"h2h_session": FORMAT_VERSION, "instruction": self.instruction}
        if self.skeleton is not None:
            out["skeleton"] = rel(self.skeleton)
        if self.calibration_path is not None:
            out["calibration"] = rel(self.calibration_path)
        if self.ego is not None:
            out["ego"] = {"path": rel(self.ego.path), "offset_s": self.ego.offset_s}
        if self.exo:
            out["exo"] = [{"camera": s.name, "path": rel(s.path), "offset_s": s.offset_s} for s in self.exo]
        if self.wrist:
            out["wrist"] = [{"name": s.name, "path": rel(s.path), "offset_s": s.offset_s} for s in self.wrist]
        out["output_fps"] = self.output_fps
        if self.keypoints:
            out["keypoints"] = {k: rel(v) for k, v in self.keypoints.items()}
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``session.yaml`` atomically, with paths relative to its folder."""
        path = Path(path).resolve()
        text = yaml.safe_dump(self.to_dict(relative_to=path.parent), sort_keys=False, allow_unicode=True)
        with atomic_path(path) as tmp:
            tmp.write_text(text)
        return path


def _resolve(p: object, what: str, root: Path) -> Path:
    """A session file path, relative ones resolved against ``root``."""
    if not isinstance(p, str | os.PathLike) or not str(p):
        raise SessionError(f"{what}: expected a file path, got {p!r}")
    q = Path(p).expanduser()
    return Path(os.path.normpath(q if q.is_absolute() else (root / q)))


def _stream(entry: object, what: str, name_key: str | None, default_name: str, root: Path) -> Stream:
    """One ``{path, offset_s}`` entry (or a bare path) of the yaml."""
    if isinstance(entry, str):
        entry = {"path": entry}
    _reject_unknown_keys(entry, ("path", "offset_s", *((name_key,) if name_key else ())), what)
    if not isinstance(entry, Mapping) or "path" not in entry:
        raise SessionError(f"{what}: expected {{path: ..., offset_s: ...}}, got {entry!r}")
    name = str(entry.get(name_key, default_name)) if name_key else default_name
    try:
        offset = float(entry.get("offset_s", 0.0) or 0.0)
    except (TypeError, ValueError):
        raise SessionError(f"{what}: offset_s must be a number, got {entry.get('offset_s')!r}") from None
    return Stream(name, _resolve(entry["path"], f"{what}.path", root), offset)


def _exo_streams(exo_raw: object, root: Path, optional: bool = False) -> tuple[Stream, ...]:
    """The ``exo`` list: at least one entry (none needed when ``optional``: a skeleton session),
    unique camera names (default: the file stem)."""
    if optional and not exo_raw:
        return ()
    if not isinstance(exo_raw, Sequence) or isinstance(exo_raw, str) or len(exo_raw) == 0:
        raise SessionError("'exo' must list at least one {camera, path} entry (or give a 'skeleton')")
    exo = []
    for i, e in enumerate(exo_raw):
        default = Path(str(e.get("path", f"exo{i}") if isinstance(e, Mapping) else e)).stem
        exo.append(_stream(e, f"exo[{i}]", "camera", default, root))
    names = [s.name for s in exo]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SessionError(f"exo camera names must be unique; repeated: {dup}")
    return tuple(exo)


def _output_fps(fps: object) -> float | None:
    """``output_fps``: a positive number or null."""
    if fps is None:
        return None
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise SessionError(f"output_fps must be a number or null, got {fps!r}") from None
    if fps <= 0:
        raise SessionError(f"output_fps must be > 0, got {fps}")
    return fps


_FINGERPRINT_BYTES = 1 << 20  # head and tail of each file read for its fingerprint


def _file_fingerprint(path: Path, h) -> None:
    """Size plus the first and last MiB of a file (videos can be gigabytes); '<missing>' if absent."""
    if not path.is_file():
        h.update(b"<missing>")
        return
    size = path.stat().st_size
    h.update(str(size).encode())
    with open(path, "rb") as fh:
        h.update(fh.read(_FINGERPRINT_BYTES))
        if size > 2 * _FINGERPRINT_BYTES:
            fh.seek(-_FINGERPRINT_BYTES, os.SEEK_END)
            h.update(fh.read())


def session_fingerprint(session: Session) -> str:
    """sha256 of what a session's skeleton and labels are made from: each stream's role, name,
    offset and file content (size, first and last MiB), the calibration file, the keypoint files,
    a given skeleton file and the output rate.

    Paths and the instruction are left out: a session folder may move, and its task text may be
    corrected, without making its labels another session's.
    """
    h = hashlib.sha256(b"h2h.session/1")
    roles = ([("ego", session.ego)] if session.ego else []) + [("exo", s) for s in session.exo] + [
        ("wrist", s) for s in session.wrist
    ]
    for role, s in roles:
        h.update(f"|{role}:{s.name}:{float(s.offset_s)!r}:".encode())
        _file_fingerprint(Path(s.path), h)
    if session.calibration_path is not None:
        h.update(b"|calibration:")
        _file_fingerprint(Path(session.calibration_path), h)
    if session.skeleton is not None:  # a skeleton session: its given skeleton.npz
        h.update(b"|skeleton:")
        _file_fingerprint(Path(session.skeleton), h)
    for cam in sorted(session.keypoints):
        h.update(f"|keypoints:{cam}:".encode())
        _file_fingerprint(Path(session.keypoints[cam]), h)
    h.update(f"|fps:{session.output_fps!r}".encode())
    return h.hexdigest()


_TOP_KEYS = (
    "h2h_session", "instruction", "calibration", "ego", "exo", "wrist", "output_fps", "keypoints", "skeleton",
)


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
