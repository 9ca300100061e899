"""The versioned ``.npz`` base of every h2h array artifact (keypoints, skeleton, labels).

Each artifact file holds a ``schema_version`` string (e.g. ``"h2h.skeleton/1"``) next to its
arrays; :func:`save_versioned_npz` writes it (atomically) and :func:`load_versioned_npz` refuses a
file of another version or one that lacks a required key, with the artifact's own error class.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from h2h.atomic import save_npz_atomic


def save_versioned_npz(path: str | os.PathLike, schema_version: str,
                       arrays: Mapping[str, np.ndarray], compressed: bool | str = True) -> Path:
    """Write ``arrays`` plus ``schema_version`` as a (compressed) ``.npz``, atomically. Returns ``path``.

    ``compressed``: True, False or ``"auto"`` (:func:`h2h.atomic.save_npz_atomic`)."""
    return save_npz_atomic(path, compressed=compressed, schema_version=np.array(schema_version), **arrays)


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
