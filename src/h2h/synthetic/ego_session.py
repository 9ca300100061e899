"""A small SYNTHETIC ego-exo session on disk: stick-figure exo views with their precomputed 2D
keypoints (:func:`h2h.synthetic.capture.save_synthetic_session`) plus a SYNTHETIC ego video (flat
frames whose brightness encodes the frame number). Cheap to make and to convert: for batch tests
and benchmarks, where the detector is not what is measured."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from h2h.capture.video import encode_mp4
from h2h.synthetic.capture import make_synthetic_capture, save_synthetic_session

EGO_VIDEO = "ego_synthetic.mp4"


def save_synthetic_ego_exo_session(
    folder: str | os.PathLike,
    motion: str = "grasp",
    seed: int = 0,
    seconds: float = 1.0,
    fps: int = 15,
    exo_size: tuple[int, int] = (160, 120),
    ego_hw: tuple[int, int] = (48, 64),
    num_cameras: int = 2,
) -> Path:
    """Write the session into ``folder``; returns its ``session.yaml`` (``output_fps`` = ``fps``).

    Args:
        exo_size: exo (width, height) [px]; ego_hw: ego (height, width) [px].
    """
    folder = Path(folder)
    cap = make_synthetic_capture(
        motion, seconds=seconds, fps=fps, num_cameras=num_cameras, image_size=exo_size, seed=seed
    )
    path = save_synthetic_session(cap, folder)
    T = cap.skeleton_gt.num_frames
    h, w = ego_hw
    frames = (np.full((h, w, 3), (8 * t + 40 * seed) % 255, np.uint8) for t in range(T))
    encode_mp4(folder / EGO_VIDEO, frames, fps, preset="ultrafast")
    data = yaml.safe_load(path.read_text())
    data.update(ego={"path": EGO_VIDEO, "offset_s": 0.0}, output_fps=fps)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
