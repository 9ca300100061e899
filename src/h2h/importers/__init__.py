"""Importers: motion that already exists -> a first-class ``skeleton.npz`` (+ the ego video).

Each format has its own module with ``import_*`` (one source item -> an output folder with
``skeleton.npz``, ``session.yaml``, ``import.json``; see :mod:`h2h.importers._common`) and
``discover`` (a dataset root -> its source items, what ``h2h batch`` runs over):

==========  ====================================  ===========================================
format      source item                           module
==========  ====================================  ===========================================
egodex      ``N.hdf5`` (+ ``N.mp4``)              :mod:`h2h.importers.egodex`
smplx       ``.npz``/``.npy`` joints (T, 127, 3)  :mod:`h2h.importers.smpl`
smplh       ``.npz``/``.npy`` joints (T, 73, 3)   :mod:`h2h.importers.smpl`
mano        ``.npz``/``.npy`` joints (T, 21, 3)   :mod:`h2h.importers.smpl`
dexycb      DexYCB-style hand ``.pkl``            :mod:`h2h.importers.dexycb`
egoexo4d    egopose body (+ hand) JSON            :mod:`h2h.importers.egoexo4d`
==========  ====================================  ===========================================
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from h2h.errors import ConfigError, UnknownNameError
from h2h.importers import dexycb, egodex, egoexo4d, smpl
from h2h.importers._common import UP_AXES, ImportResult, build_skeleton, provenance_of

FORMATS: tuple[str, ...] = ("egodex", "smplx", "smplh", "mano", "dexycb", "egoexo4d")
_SMPL_OPTIONS = frozenset({"fps", "up_axis", "instruction", "side", "video"})
#: The options each format's importer takes.
OPTIONS: dict[str, frozenset[str]] = {
    "egodex": frozenset({"video", "instruction", "min_confidence", "fps"}),
    "smplx": _SMPL_OPTIONS,
    "smplh": _SMPL_OPTIONS,
    "mano": _SMPL_OPTIONS,
    "dexycb": frozenset({"side", "instruction", "fps", "up_axis"}),
    "egoexo4d": frozenset({"hand", "instruction", "fps", "up_axis", "video"}),
}


def _check(fmt: str) -> str:
    key = str(fmt).lower()
    if key not in FORMATS:
        raise UnknownNameError("import format", fmt, FORMATS)
    return key


def import_source(
    fmt: str, src: str | os.PathLike, out_dir: str | os.PathLike, **options: Any
) -> ImportResult:
    """Import one source item of format ``fmt`` into ``out_dir``; ``options`` go to the format's importer.

    ``None`` values are dropped; an option the format does not take (:data:`OPTIONS`) is a
    :class:`~h2h.errors.ConfigError`.
    """
    key = _check(fmt)
    opts = {k: v for k, v in options.items() if v is not None}
    extra = sorted(set(opts) - OPTIONS[key])
    if extra:
        raise ConfigError(f"format {key!r} does not take {extra}; it takes {sorted(OPTIONS[key])}")
    if key == "egodex":
        return egodex.import_egodex(src, out_dir, **opts)
    if key in smpl.MODELS:
        return smpl.import_smpl(src, out_dir, key, **opts)
    if key == "dexycb":
        return dexycb.import_dexycb(src, out_dir, **opts)
    src = Path(src)
    opts.setdefault("hand", egoexo4d.hand_file_for(src))
    return egoexo4d.import_egoexo4d(src, out_dir, **opts)


def discover(fmt: str, root: str | os.PathLike) -> list[Path]:
    """The source items of format ``fmt`` under ``root`` (sorted; ``[root]`` for one file)."""
    key = _check(fmt)
    module = {"egodex": egodex, "dexycb": dexycb, "egoexo4d": egoexo4d}.get(key, smpl)
    return module.discover(root)


__all__ = [
    "FORMATS",
    "OPTIONS",
    "UP_AXES",
    "ImportResult",
    "build_skeleton",
    "discover",
    "import_source",
    "provenance_of",
]
