"""Where the benchmarks find ``../shared/data`` (the third-party test data; never copied in)."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def shared_data() -> Path | None:
    """``$H2H_SHARED/data``, ``../shared/data`` or ``../../shared/data``; None when absent."""
    env = os.environ.get("H2H_SHARED")
    for c in ([Path(env)] if env else []) + [REPO.parent / "shared", REPO.parent.parent / "shared"]:
        if (c / "data").is_dir():
            return c / "data"
    return None


def pose2sim_calibration(root: Path):
    """The Qualisys calibration of ``pose2sim-single`` (``root``), image sizes fitted to its videos."""
    from h2h.capture.importers import fit_image_sizes, import_calibration
    from h2h.capture.video import probe

    calib = import_calibration(root / "calibration" / "Calib.qca.txt", "qualisys")
    videos = {n: root / "videos" / f"{n}.mp4" for n in calib.names}
    return fit_image_sizes(calib, {n: (probe(p).width, probe(p).height) for n, p in videos.items()})
