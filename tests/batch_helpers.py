"""Tiny SYNTHETIC sessions for the batch tests."""

from __future__ import annotations

from pathlib import Path

from h2h.synthetic.ego_session import save_synthetic_ego_exo_session

FPS = 15


def synthetic_video_session(folder: Path, motion: str = "grasp", seed: int = 0, seconds: float = 1.0) -> Path:
    """A SYNTHETIC ego-exo session folder (2 stick-figure views, 15 Hz); returns its ``session.yaml``."""
    return save_synthetic_ego_exo_session(folder, motion, seed=seed, seconds=seconds, fps=FPS)
