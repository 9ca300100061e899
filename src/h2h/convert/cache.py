"""``OUT/.cache`` of ``h2h convert``: entries linked (not copied) into ``OUT``, and pruning.

Each stage writes its outputs into ``OUT/.cache/<stage>[@<robot>]-<key[:16]>/`` (see
:mod:`h2h.convert.pipeline`); :func:`link_into` puts them in ``OUT`` as hard links, so a
finished conversion holds one copy of each output on disk, not two. Every h2h writer replaces a
file by renaming a new one over it (:mod:`h2h.atomic`), never by writing into it, so a linked
output and its cache entry cannot drift apart. Where the file system cannot link (another
device, no hard links), the file is copied.

:func:`prune` removes the entries the last run of ``OUT`` does not use (``summary.json`` names
them), or all of them.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
from pathlib import Path
from typing import NamedTuple

from h2h.atomic import atomic_dir, atomic_path
from h2h.errors import H2HError

_NO_LINK = {errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP, errno.EOPNOTSUPP}


def _link_or_copy(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    try:
        os.link(src, dst)
    except OSError as exc:
        if exc.errno not in _NO_LINK:
            raise
        shutil.copy2(src, dst)


def link_into(src: Path, dst: Path) -> None:
    """Put the file or folder ``src`` at ``dst`` as hard links (copies where linking fails), atomically."""
    if src.is_dir():
        with atomic_dir(dst) as tmp:
            shutil.copytree(src, tmp, dirs_exist_ok=True, copy_function=_link_or_copy)
    elif not (dst.exists() and dst.samefile(src)):  # rename() of two links of one file is a no-op
        with atomic_path(dst, suffix=dst.suffix) as tmp:
            tmp.unlink()
            _link_or_copy(src, tmp)


class PruneResult(NamedTuple):
    """What :func:`prune` removed (or would remove with ``dry_run``).

    Attributes:
        removed: cache entry folders removed.
        kept: entries kept (used by the last run).
        freed_bytes: disk space given back: bytes of the removed files no output still links to.
    """

    removed: list[Path]
    kept: list[Path]
    freed_bytes: int


def _freed_bytes(entry: Path) -> int:
    total = 0
    for p in entry.rglob("*"):
        if p.is_file() and not p.is_symlink():
            st = p.stat()
            if st.st_nlink <= 1:
                total += st.st_size
    return total


def prune(out_dir: str | os.PathLike, everything: bool = False, dry_run: bool = False) -> PruneResult:
    """Remove the cache entries of ``out_dir/.cache`` that the last conversion does not use.

    Args:
        out_dir: a ``h2h convert`` output folder.
        everything: remove every entry (the next conversion then runs every stage again).
        dry_run: only report what would be removed.

    Raises:
        H2HError: ``out_dir`` has no ``.cache`` folder, or (without ``everything``) no readable
            ``summary.json`` saying which entries its last run used.
    """
    out = Path(out_dir)
    root = out / ".cache"
    if not root.is_dir():
        raise H2HError(f"{out} has no .cache folder; is it a `h2h convert` output folder?")
    used: set[str] = set()
    if not everything:
        try:
            used = set(json.loads((out / "summary.json").read_text()).get("cache", {}).values())
        except (OSError, ValueError) as exc:
            raise H2HError(
                f"cannot read {out / 'summary.json'} ({exc}); pass --all to remove every entry"
            ) from exc
    entries = sorted(p for p in root.iterdir() if p.is_dir())
    removed = [p for p in entries if p.name not in used]
    kept = [p for p in entries if p.name in used]
    freed = sum(_freed_bytes(p) for p in removed)
    if not dry_run:
        for p in removed:
            shutil.rmtree(p)
        with contextlib.suppress(OSError):
            root.rmdir()  # only when empty
    return PruneResult(removed, kept, freed)
