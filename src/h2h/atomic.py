"""Atomic writes: write to a temporary sibling, then rename, so a crash never leaves a
half-written file or folder behind.

Use :func:`atomic_path` for one file and :func:`atomic_dir` for a folder (a dataset).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it over ``path``.

    On any exception the temporary file is removed and ``path`` is untouched.
    ``suffix`` defaults to the suffix of ``path`` (some writers, e.g. PyAV, pick the format
    from it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; a finished file gets normal permissions
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder next to ``path``; on success it replaces ``path`` whole.

    The previous content of ``path`` (if any) is kept until the new folder is complete, then
    swapped out with two renames, and removed. On failure ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700
    try:
        yield tmp
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            old.rmdir()
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def save_npz_atomic(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """``np.savez_compressed`` through :func:`atomic_path`. Returns ``path``."""
    path = Path(path)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return path


def load_versioned_npz(
    path: str | os.PathLike,
    schema_version: str,
    required: tuple[str, ...],
    error: type[Exception],
    kind: str,
    fix_hint: str,
) -> dict[str, np.ndarray]:
    """Read a ``.npz`` written by one of h2h's ``save`` methods and check its schema.

    Args:
        path: the file.
        schema_version: the ``schema_version`` value this reader understands.
        required: keys that must be present.
        error: exception class to raise (an :class:`h2h.errors.H2HError` subclass).
        kind: what the file holds, for messages (e.g. ``"skeleton"``).
        fix_hint: how to regenerate a file with the right version.

    Returns:
        All arrays of the file, loaded into memory (the file is closed).
    """
    path = Path(path)
    if not path.exists():
        raise error(f"{kind} file {path} does not exist")
    if not path.is_file():
        raise error(f"{kind} file {path} is a folder, not an .npz file")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic not in (b"PK\x03\x04", b"PK\x05\x06"):  # an .npz is a zip archive
        raise error(f"{path} is not an .npz file (not a zip archive); give the {kind} .npz that h2h wrote")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise error(f"{path} is not a readable .npz file ({type(exc).__name__}); give the {kind} .npz "
                    "that h2h wrote") from exc
    with data:
        version = str(data["schema_version"]) if "schema_version" in data else "<missing>"
        if version != schema_version:
            raise error(f"{path} has {kind} schema version {version!r}, this h2h reads {schema_version!r}; "
                        f"{fix_hint}")
        missing = [k for k in required if k not in data]
        if missing:
            raise error(f"{path} lacks required keys {missing}")
        return {k: data[k] for k in data.files}
