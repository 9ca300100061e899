"""SYNTHETIC human-derived labels: scripted synthetic demonstrators retargeted to the robot.

Stand-in for real human-derived data (``h2h demo`` / ``h2h convert`` datasets) in tests and in
``h2h tokenizer diagnose --synthetic-human``: each episode is
:func:`h2h.synthetic.capture.make_synthetic_capture` (ground-truth 3D keypoints of a scripted
demonstrator) -> :func:`h2h.retarget.retargeter.retarget_skeleton` -> ``Labels.q`` (T, 60).
Names, tasks and the dataset's ``robot_type`` say synthetic.
"""

from __future__ import annotations

import os

import numpy as np

from h2h.dataset.lerobot_v3 import EpisodeData, write_lerobot_v3
from h2h.embodiment import load_primeu
from h2h.retarget.retargeter import retarget_skeleton
from h2h.synthetic.capture import MOTIONS, make_synthetic_capture


def synthetic_human_episodes(num_episodes: int = 8, seed: int = 0, emb=None,
                             ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``num_episodes`` SYNTHETIC human-derived episodes ``(instruction, q (T, 60), status (T,))``.

    Motions cycle through :data:`h2h.synthetic.capture.MOTIONS`, each with its own seed.
    """

    if emb is None:
        emb = load_primeu()
    out = []
    for i in range(num_episodes):
        cap = make_synthetic_capture(motion=MOTIONS[i % len(MOTIONS)], seed=seed * 1000 + i)
        labels = retarget_skeleton(cap.skeleton_gt, emb)
        out.append((f"synthetic human: {cap.instruction}", np.asarray(labels.q), np.asarray(labels.status)))
    return out


def write_synthetic_human_dataset(root: str | os.PathLike, num_episodes: int = 8, seed: int = 0,
                                  emb=None):
    """Write :func:`synthetic_human_episodes` as a LeRobot v3 dataset (no video, 30 fps)."""

    if emb is None:
        emb = load_primeu()
    eps = synthetic_human_episodes(num_episodes, seed, emb)
    data = [EpisodeData(q=q, task=task, status=status) for task, q, status in eps]
    return write_lerobot_v3(root, data, emb.action_order, 30, robot_type="primeu_synthetic_human")
