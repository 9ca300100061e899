"""What ``h2h batch SOURCES`` runs over: one :class:`SessionSpec` per session or importer source item.

Each SOURCE is one of:

- a folder: every ``session.yaml`` below it (sorted) is a session;
- a ``session.yaml`` file;
- a manifest, ``.csv`` (with a header row) or ``.jsonl`` (one JSON object per line), one row per
  session (``session: path/to/session.yaml``) or importer source (``format: egodex``,
  ``source: path``, and any importer option: ``instruction``, ``fps``, ``up_axis``, ``side``,
  ``hand``, ``video``, ``min_confidence``); an optional ``id`` names the row. Relative paths
  are relative to the manifest's folder;
- an importer's dataset root, ``FORMAT:PATH`` (e.g. ``egodex:/data/egodex/part1``): every source
  item :func:`h2h.importers.discover` finds there.

Session ids are the row's ``id``, else the path relative to the SOURCE (``/`` -> ``__``) with the
format as prefix for importer rows; they must be unique (they name ``OUT/sessions/<id>/``).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from h2h.errors import BatchError
from h2h.importers import FORMATS, OPTIONS, discover

_MANIFEST_SUFFIXES = (".csv", ".jsonl")
_FLOAT_OPTIONS = ("fps", "min_confidence")
_PATH_OPTIONS = ("hand", "video")


@dataclass(frozen=True)
class SessionSpec:
    """One unit of batch work.

    Attributes:
        id: unique, file-name safe session id.
        kind: ``"session"`` (a ``session.yaml``) or ``"import"`` (an importer source item).
        path: the ``session.yaml`` or the source item (absolute).
        format: importer format (``kind == "import"``), else ``""``.
        options: importer options (JSON-ready).
    """

    id: str
    kind: str
    path: Path
    format: str = ""
    options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "kind": self.kind,
            "path": str(self.path),
            "format": self.format,
            "options": dict(self.options),
        }

    def digest(self) -> str:
        """sha256 of what the spec says (not of the files: the convert cache hashes those)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def _safe_id(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", text.replace(os.sep, "__")).strip("._") or "session"
    return s[:120]


def _rel_id(path: Path, base: Path) -> str:
    try:
        rel = path.relative_to(base)
    except ValueError:
        rel = Path(path.name)
    return str(rel.parent if rel.name == "session.yaml" else rel.with_suffix(""))


def _session_folder(root: Path) -> list[SessionSpec]:
    found = sorted(root.rglob("session.yaml"))
    if not found:
        raise BatchError(
            f"{root}: no session.yaml found below this folder (give FORMAT:PATH for a dataset root)"
        )
    return [
        SessionSpec(_safe_id(_rel_id(p, root) if p.parent != root else root.name), "session", p.resolve())
        for p in found
    ]


def _row_spec(row: dict[str, Any], base: Path, where: str) -> SessionSpec:
    row = {str(k).strip(): v for k, v in row.items() if v not in (None, "")}
    given_id = row.pop("id", None)
    if "session" in row:
        extra = sorted(set(row) - {"session"})
        if extra:
            raise BatchError(f"{where}: a session row takes only 'session' and 'id', got {extra}")
        p = Path(str(row["session"])).expanduser()
        p = (p if p.is_absolute() else base / p).resolve()
        return SessionSpec(_safe_id(str(given_id) if given_id else _rel_id(p, base)), "session", p)
    if "format" not in row or "source" not in row:
        raise BatchError(f"{where}: each row needs 'session', or 'format' and 'source'; got {sorted(row)}")
    fmt = str(row.pop("format")).lower()
    if fmt not in FORMATS:
        raise BatchError(f"{where}: unknown import format {fmt!r}; valid formats are {', '.join(FORMATS)}")
    src = Path(str(row.pop("source"))).expanduser()
    src = (src if src.is_absolute() else base / src).resolve()
    bad = sorted(set(row) - OPTIONS[fmt])
    if bad:
        raise BatchError(f"{where}: format {fmt!r} does not take {bad}; it takes {sorted(OPTIONS[fmt])}")
    opts: dict[str, Any] = {}
    for k, v in row.items():
        if k in _FLOAT_OPTIONS:
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise BatchError(f"{where}: {k} must be a number, got {v!r}") from None
        elif k in _PATH_OPTIONS:
            q = Path(str(v)).expanduser()
            v = str((q if q.is_absolute() else base / q).resolve())
        opts[k] = v if isinstance(v, float) else str(v)
    sid = _safe_id(str(given_id) if given_id else f"{fmt}-{_rel_id(src, base)}")
    return SessionSpec(sid, "import", src, fmt, opts)


def _manifest(path: Path) -> list[SessionSpec]:
    base = path.parent.resolve()
    specs = []
    try:
        if path.suffix == ".csv":
            with open(path, newline="") as fh:
                for i, row in enumerate(csv.DictReader(fh), start=2):
                    specs.append(_row_spec(row, base, f"{path}:{i}"))
        else:
            for i, line in enumerate(path.read_text().splitlines(), start=1):
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                except json.JSONDecodeError as exc:
                    raise BatchError(f"{path}:{i}: not a JSON object ({exc.msg})") from None
                if not isinstance(row, dict):
                    raise BatchError(f"{path}:{i}: expected a JSON object, got {type(row).__name__}")
                specs.append(_row_spec(row, base, f"{path}:{i}"))
    except UnicodeDecodeError as exc:
        raise BatchError(f"{path}: not a text manifest ({exc})") from None
    if not specs:
        raise BatchError(f"{path}: the manifest has no rows")
    return specs


def _dataset_root(fmt: str, root: Path) -> list[SessionSpec]:
    if fmt not in FORMATS:
        raise BatchError(
            f"unknown import format {fmt!r} in '{fmt}:{root}'; valid formats are {', '.join(FORMATS)}"
        )
    if not root.exists():
        raise BatchError(f"{root}: not found")
    items = discover(fmt, root)
    if not items:
        raise BatchError(f"{root}: no {fmt} source files found")
    base = root if root.is_dir() else root.parent
    return [SessionSpec(_safe_id(f"{fmt}-{_rel_id(p, base)}"), "import", p.resolve(), fmt, {}) for p in items]


def collect_sources(sources: Sequence[str | os.PathLike]) -> list[SessionSpec]:
    """Every :class:`SessionSpec` of ``sources`` (see the module docstring), in order.

    Raises:
        BatchError: a SOURCE does not exist, a manifest row is malformed, or two ids collide.
    """
    if not sources:
        raise BatchError(
            "give at least one SOURCE (a folder of session.yaml files, a manifest or FORMAT:PATH)"
        )
    specs: list[SessionSpec] = []
    for raw in sources:
        text = str(raw)
        fmt, _, rest = text.partition(":")
        if rest and fmt.lower() in FORMATS and not Path(text).exists():
            specs += _dataset_root(fmt.lower(), Path(rest).expanduser())
            continue
        p = Path(text).expanduser()
        if p.is_dir():
            specs += _session_folder(p)
        elif p.is_file() and p.suffix in _MANIFEST_SUFFIXES:
            specs += _manifest(p)
        elif p.is_file() and p.suffix in (".yaml", ".yml"):
            specs.append(SessionSpec(_safe_id(p.parent.name), "session", p.resolve()))
        elif p.exists():
            raise BatchError(f"{p}: not a folder, session.yaml or manifest (.csv / .jsonl)")
        else:
            raise BatchError(
                f"SOURCE {text!r} not found (for a dataset root write FORMAT:PATH, e.g. egodex:{text})"
            )
    seen: dict[str, SessionSpec] = {}
    for s in specs:
        if s.id in seen:
            raise BatchError(
                f"two sources have the session id {s.id!r} ({seen[s.id].path} and {s.path}); "
                "give manifest rows an 'id'"
            )
        seen[s.id] = s
    return specs
