"""Atomic writes: write to a temporary sibling, then rename, so a crash never leaves a
half-written file or folder behind.

Use :func:`atomic_path` for one file and :func:`atomic_dir` for a folder (a dataset). The
versioned ``.npz`` artifacts build on :func:`save_npz_atomic` (:mod:`h2h.artifacts.npz`).
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import tempfile
import zipfile
import zlib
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


#: zlib level of compressed ``.npz`` files: level 1 writes h2h's float arrays in ~60% of the CPU
#: of numpy's default (6) for ~5% more bytes (1,800-frame labels: 57 vs 96 ms, 584 vs 554 kB).
NPZ_COMPRESSLEVEL = 1
#: ``compressed="auto"``: a member is deflated only when its first this many bytes deflate to
#: less than :data:`NPZ_AUTO_MAX_RATIO` of their size (smaller members: always deflated).
NPZ_AUTO_SAMPLE_BYTES = 1 << 16
NPZ_AUTO_MAX_RATIO = 0.5


def _worth_deflating(data: memoryview) -> bool:
    """Whether deflating ``data`` pays: a sample of it shrinks to under half (see ``"auto"``)."""
    if len(data) <= NPZ_AUTO_SAMPLE_BYTES:
        return True
    sample = data[:NPZ_AUTO_SAMPLE_BYTES]
    return len(zlib.compress(sample, NPZ_COMPRESSLEVEL)) < NPZ_AUTO_MAX_RATIO * len(sample)


def save_npz_atomic(path: str | os.PathLike, *, compressed: bool | str = True, **arrays: np.ndarray) -> Path:
    """An ``.npz`` (as ``np.savez``; deflated at :data:`NPZ_COMPRESSLEVEL` when ``compressed``)
    through :func:`atomic_path`; ``np.load`` reads it.

    ``compressed="auto"`` deflates each member only where it pays (:func:`_worth_deflating`):
    flags, codes and mostly-constant diagnostics shrink 10-200x, while float trajectories
    (a robot's ``q``) shrink by ~40% for most of the CPU of the whole write (1,800-frame labels:
    ~19 vs ~41 CPU-ms, 1.0 vs 0.6 MB) and are stored.

    Returns ``path``. Compressing float arrays costs ~20x the CPU of writing them for about half
    the size (a 1,800-frame skeleton: 0.23 s vs 0.01 s, 2.1 vs 3.9 MB at numpy's level 6).
    """
    path = Path(path)
    if compressed == "auto":
        return _save_npz_auto(path, arrays)
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    level = NPZ_COMPRESSLEVEL if compressed else None
    with atomic_path(path, suffix=".npz") as tmp:
        with zipfile.ZipFile(tmp, "w", compression=method, compresslevel=level, allowZip64=True) as zf:
            for name, value in arrays.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=True)  # as np.savez
    return path


def _save_npz_auto(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    """:func:`save_npz_atomic` with ``compressed="auto"``: each member stored or deflated."""
    with atomic_path(path, suffix=".npz") as tmp:
        with zipfile.ZipFile(tmp, "w", allowZip64=True) as zf:
            for name, value in arrays.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=True)  # as np.savez
                data = buf.getbuffer()
                deflate = _worth_deflating(data)
                zf.writestr(
                    f"{name}.npy", data,
                    compress_type=zipfile.ZIP_DEFLATED if deflate else zipfile.ZIP_STORED,
                    compresslevel=NPZ_COMPRESSLEVEL if deflate else None,
                )
    return path
