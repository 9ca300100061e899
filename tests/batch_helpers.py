"""Tiny SYNTHETIC sessions for the batch tests (2 stick-figure exo views with precomputed 2D
keypoints, a synthetic ego video) and importer fixtures built from the documented layouts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from h2h.capture.video import encode_mp4
from h2h.synthetic.capture import make_synthetic_capture, save_synthetic_session

FPS = 15


def synthetic_video_session(
    folder: Path,
    motion: str = "grasp",
    seed: int = 0,
    seconds: float = 1.0,
    ego_hw: tuple[int, int] = (48, 64),
) -> Path:
    """A SYNTHETIC ego-exo session folder; returns its ``session.yaml``."""
    cap = make_synthetic_capture(
        motion, seconds=seconds, fps=FPS, num_cameras=2, image_size=(160, 120), seed=seed
    )
    path = save_synthetic_session(cap, folder)
    T = cap.skeleton_gt.num_frames
    h, w = ego_hw
    frames = (np.full((h, w, 3), (8 * t) % 255, np.uint8) for t in range(T))
    encode_mp4(folder / "ego_synthetic.mp4", frames, FPS, preset="ultrafast")
    data = yaml.safe_load(path.read_text())
    data["ego"] = {"path": "ego_synthetic.mp4", "offset_s": 0.0}
    data["output_fps"] = FPS
    path.write_text(yaml.safe_dump(data))
    return path
