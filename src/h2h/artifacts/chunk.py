"""The action chunk: H future-relative actions per frame, and its default horizon.

For an episode of T joint vectors q_0..q_{T-1} and horizon H the chunk at frame t is

    A_h = q_{min(t+h, T-1)} - q_t,        h = 1..H

i.e. future-relative; past the end of the episode the last state is repeated, so the padded
entries equal q_{T-1} - q_t, and ``is_pad[t, h-1] = (t + h > T - 1)`` marks them invalid.
The absolute chunk is recovered exactly as ``q_t + A_h``. The dataset's training tuples, the
chunk loader and the policy's synthetic chunks use :func:`chunk_indices`; the tokenizer's
absolute windows of H consecutive frames are :func:`window_starts`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.errors import DatasetError

#: Default chunk length H [frames] (policy, chunk loader, tokenizer).
DEFAULT_HORIZON = 40


class ActionChunks(NamedTuple):
    """Future-relative chunks of one episode.

    Attributes:
        actions: (T, H, J) A_h = q_{t+h} - q_t (end padded by repeating the last state).
        is_pad: (T, H) bool, True where t + h is past the last frame.
    """

    actions: np.ndarray
    is_pad: np.ndarray


def chunk_indices(num_frames: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices t+h clamped to the episode and the padding mask.

    Args:
        num_frames: T >= 1.
        horizon: H >= 1.

    Returns:
        ``(idx (T, H) int64, is_pad (T, H) bool)`` with ``idx[t, h-1] = min(t + h, T - 1)``.
    """
    if num_frames < 1 or horizon < 1:
        raise DatasetError(f"need at least one frame and horizon >= 1, got T={num_frames}, H={horizon}")
    raw = np.arange(num_frames)[:, None] + np.arange(1, horizon + 1)[None, :]  # (T, H)
    return np.minimum(raw, num_frames - 1), raw > num_frames - 1


def future_relative_chunks(q: np.ndarray, horizon: int = DEFAULT_HORIZON) -> ActionChunks:
    """Future-relative action chunks A_h = q_{t+h} - q_t for every frame of one episode.

    Args:
        q: (T, J) joint positions [rad] of one episode.
        horizon: chunk length H.
    """
    q = np.asarray(q)
    if q.ndim != 2:
        raise DatasetError(f"q must be (T, J), got shape {q.shape}")
    idx, is_pad = chunk_indices(len(q), horizon)
    return ActionChunks(q[idx] - q[:, None, :], is_pad)  # (T, H, J)


def next_target_actions(q: np.ndarray) -> np.ndarray:
    """The LeRobot ``action`` column: q_{t+1}, and q_{T-1} on the last frame. (T, J)."""
    q = np.asarray(q)
    return np.concatenate([q[1:], q[-1:]], axis=0)


def window_starts(num_frames: int, horizon: int, stride: int = 1) -> np.ndarray:
    """First frames of every window of ``horizon`` consecutive frames (step ``stride``) inside an
    episode of ``num_frames`` frames: ``(N,) int64``, empty when the episode is shorter than H."""
    if horizon < 1 or stride < 1:
        raise DatasetError(f"need horizon >= 1 and stride >= 1, got H={horizon}, stride={stride}")
    return np.arange(0, num_frames - horizon + 1, stride, dtype=np.int64)
