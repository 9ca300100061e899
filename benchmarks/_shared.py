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


def pose2sim_views(root: Path, calibration, keypoints: Path | None = None, save: Path | None = None,
                   perception=None) -> dict:
    """The 2D keypoints of ``pose2sim-single`` as ``h2h recover`` scores them, detected once.

    ``keypoints``: a folder of ``<camera>.npz`` (``ViewKeypoints``) to read instead of detecting
    (~3-4 CPU-minutes), e.g. one written by ``save``. Otherwise ``recover_session``'s own path runs
    (``h2h.recovery.pipeline.detect_and_recover``: the views detected, ``perception`` a
    ``PerceptionConfig``, default the pipeline's; the recovery; the second hand-detection pass on the
    first pass's crops, and the hands it accepts added); with ``save`` those views are written there
    for the next run.
    """
    from h2h.artifacts import ViewKeypoints

    if keypoints is not None:
        return {n: ViewKeypoints.load(Path(keypoints) / f"{n}.npz") for n in calibration.names}
    from h2h.capture.video import probe
    from h2h.recovery.config import RecoveryConfig
    from h2h.recovery.pipeline import detect_and_recover

    paths = {n: root / "videos" / f"{n}.mp4" for n in calibration.names}
    info = {n: probe(p) for n, p in paths.items()}  # one probe per view
    jobs = [(n, p, (info[n].width, info[n].height)) for n, p in paths.items()]
    views = detect_and_recover(paths, jobs, calibration, RecoveryConfig(), perception, workers=2).views
    if save is not None:
        Path(save).mkdir(parents=True, exist_ok=True)
        for n, v in views.items():
            v.save(Path(save) / f"{n}.npz")
    return views
