"""Per-subject bone lengths and a soft bone-length consistency correction.

The skeleton is a forest over :data:`~h2h.artifacts.keypoints.KEYPOINT_NAMES`: each arm
(shoulder -> elbow -> wrist) and each hand (hand wrist -> the 5 finger chains, MediaPipe
topology). :data:`BONES` lists ``(parent, child)`` pairs in topological order.

Subject bone length: ``L_b = median_t ||X_child(t) - X_parent(t)||`` over frames where both ends
are valid (robust to outlier frames).

Soft correction, per frame and bone in topological order (parents first)::

    d      = X_child - X_parent             (the measured bone vector)
    l      = ||d||
    l'     = (1 - alpha) l + alpha L_b      (alpha in [0, 1]; 1 = rigid lengths)
    X'_child = X'_parent + d / l * l'       (X' = corrected position; a root keeps its place)

The direction of every bone is kept; its length is pulled towards the subject's median. A
child whose parent is invalid is left as it is. With ``alpha = 1`` every corrected bone has
exactly the median length.
"""

from __future__ import annotations

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES

_HAND_CHAINS = (
    ("wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip"),
    ("wrist", "index_mcp", "index_pip", "index_dip", "index_tip"),
    ("wrist", "middle_mcp", "middle_pip", "middle_dip", "middle_tip"),
    ("wrist", "ring_mcp", "ring_pip", "ring_dip", "ring_tip"),
    ("wrist", "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip"),
)


def _bones() -> tuple[tuple[str, str], ...]:
    out: list[tuple[str, str]] = []
    for side in ("left", "right"):
        out += [(f"{side}_shoulder", f"{side}_elbow"), (f"{side}_elbow", f"{side}_wrist")]
    for side in ("left", "right"):
        for chain in _HAND_CHAINS:
            pairs = zip(chain[:-1], chain[1:], strict=True)
            out += [(f"{side}_hand_{a}", f"{side}_hand_{b}") for a, b in pairs]
    return tuple(out)


#: (parent, child) keypoint names, parents before children.
BONES: tuple[tuple[str, str], ...] = _bones()


def _bone_index(names: tuple[str, ...]) -> np.ndarray:
    idx = {n: i for i, n in enumerate(names)}
    return np.array([(idx[a], idx[b]) for a, b in BONES if a in idx and b in idx], dtype=np.int64)


def bone_lengths(positions_m: np.ndarray, valid: np.ndarray,
                 keypoint_names: tuple[str, ...] = KEYPOINT_NAMES) -> np.ndarray:
    """Median length of each bone of :data:`BONES` [m] (NaN where never observed).

    Args:
        positions_m: (T, K, 3) positions [m].
        valid: (T, K) bool.
        keypoint_names: names of the K keypoints.

    Returns:
        (B,) median bone lengths, in :data:`BONES` order.
    """
    bi = _bone_index(keypoint_names)
    d = np.linalg.norm(positions_m[:, bi[:, 1]] - positions_m[:, bi[:, 0]], axis=-1)  # (T, B)
    ok = valid[:, bi[:, 0]] & valid[:, bi[:, 1]]
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(np.where(ok, d, np.nan), axis=0)


def correct_bone_lengths(positions_m: np.ndarray, valid: np.ndarray, lengths_m: np.ndarray,
                         alpha: float = 0.5, keypoint_names: tuple[str, ...] = KEYPOINT_NAMES) -> np.ndarray:
    """Pull every bone's length towards ``lengths_m`` by the fraction ``alpha`` (see module doc).

    Vectorized over frames; loops over the B bones in topological order.

    Args:
        positions_m: (T, K, 3) positions [m].
        valid: (T, K) bool.
        lengths_m: (B,) target lengths (NaN: leave that bone alone).
        alpha: correction strength in [0, 1].
        keypoint_names: names of the K keypoints.

    Returns:
        (T, K, 3) corrected positions (invalid keypoints unchanged).
    """
    bi = _bone_index(keypoint_names)
    out = np.array(positions_m, dtype=np.float64, copy=True)
    for b, (p, c) in enumerate(bi):
        L = lengths_m[b]
        if not np.isfinite(L):
            continue
        d = positions_m[:, c] - positions_m[:, p]  # original bone vector (T, 3), direction kept
        length = np.linalg.norm(d, axis=-1)
        ok = valid[:, p] & valid[:, c] & (length > 1e-9)
        new_len = (1 - alpha) * length + alpha * L
        shifted = out[:, p] + d / np.where(ok, length, 1.0)[:, None] * new_len[:, None]
        out[:, c] = np.where(ok[:, None], shifted, out[:, c])
    return out
