"""The paper's training tuple (o_t, l, q_t, A*_{1:H}) with future-relative action chunks.

The chunk A*_{1:H} is :func:`h2h.artifacts.chunk.future_relative_chunks`; the per-frame LeRobot
``action`` column is the next target q_{t+1} (q_{T-1} on the last frame,
:func:`h2h.artifacts.chunk.next_target_actions`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.artifacts.chunk import DEFAULT_HORIZON, future_relative_chunks
from h2h.artifacts.labels import Labels


class TrainingTuples(NamedTuple):
    """All training tuples of one episode (the image o_t is referenced, not decoded).

    Attributes:
        instruction: the language instruction l.
        state: (T, J) q_t [rad].
        actions: (T, H, J) future-relative chunk A*_{1:H} [rad].
        is_pad: (T, H) bool validity mask (True = padded).
        ego_frame_index: (T,) ego video frame of o_t, -1 where none.
    """

    instruction: str
    state: np.ndarray
    actions: np.ndarray
    is_pad: np.ndarray
    ego_frame_index: np.ndarray


def build_training_tuples(labels: Labels, instruction: str, horizon: int = DEFAULT_HORIZON) -> TrainingTuples:
    """Training tuples of one retargeted episode.

    Args:
        labels: the retargeted episode.
        instruction: task text l.
        horizon: chunk length H.
    """
    chunks = future_relative_chunks(labels.q, horizon)
    return TrainingTuples(
        str(instruction),
        np.asarray(labels.q),
        chunks.actions,
        chunks.is_pad,
        np.asarray(labels.ego_frame_index, np.int64),
    )
