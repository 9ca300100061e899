"""The keypoint schema shared by every stage: K = 57 names (15 body, 21 left hand, 21 right hand).

Perception writes 2D keypoints in this order (:class:`h2h.artifacts.ViewKeypoints`), recovery
writes 3D ones (:class:`h2h.artifacts.Skeleton`) and retargeting reads them by name.
"""

from __future__ import annotations

import numpy as np

from h2h.errors import UnknownNameError

#: Upper-body keypoints (subject's left/right), a subset of MediaPipe Pose's 33.
BODY_KEYPOINTS: tuple[str, ...] = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
)

#: MediaPipe hand landmark order (21).
HAND_KEYPOINTS: tuple[str, ...] = (
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
    "index_mcp",
    "index_pip",
    "index_dip",
    "index_tip",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "middle_tip",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "ring_tip",
    "pinky_mcp",
    "pinky_pip",
    "pinky_dip",
    "pinky_tip",
)

#: All K = 15 + 2 * 21 = 57 keypoint names: body, then ``left_hand_*``, then ``right_hand_*``.
KEYPOINT_NAMES: tuple[str, ...] = (
    BODY_KEYPOINTS
    + tuple(f"left_hand_{n}" for n in HAND_KEYPOINTS)
    + tuple(f"right_hand_{n}" for n in HAND_KEYPOINTS)
)

#: Canonical head keypoints in the anatomical head frame (x forward, y left, z up) [m], origin
#: mid-ears: retargeting removes the constant offset of the semantic head frame with it; importers and
#: synthetic demonstrators place head keypoints by it.
HEAD_LAYOUT_M: dict[str, tuple[float, float, float]] = {
    "nose": (0.10, 0.0, -0.03),
    "left_eye": (0.085, 0.032, 0.0),
    "right_eye": (0.085, -0.032, 0.0),
    "left_ear": (0.0, 0.075, 0.0),
    "right_ear": (0.0, -0.075, 0.0),
    "mouth_left": (0.09, 0.025, -0.065),
    "mouth_right": (0.09, -0.025, -0.065),
}


_HAND_BONES = (
    ("wrist", "thumb_cmc"), ("thumb_cmc", "thumb_mcp"), ("thumb_mcp", "thumb_ip"),
    ("thumb_ip", "thumb_tip"),
    ("wrist", "index_mcp"), ("index_mcp", "index_pip"), ("index_pip", "index_dip"),
    ("index_dip", "index_tip"),
    ("wrist", "middle_mcp"), ("middle_mcp", "middle_pip"), ("middle_pip", "middle_dip"),
    ("middle_dip", "middle_tip"),
    ("wrist", "ring_mcp"), ("ring_mcp", "ring_pip"), ("ring_pip", "ring_dip"), ("ring_dip", "ring_tip"),
    ("wrist", "pinky_mcp"), ("pinky_mcp", "pinky_pip"), ("pinky_pip", "pinky_dip"),
    ("pinky_dip", "pinky_tip"),
    ("index_mcp", "middle_mcp"), ("middle_mcp", "ring_mcp"), ("ring_mcp", "pinky_mcp"),
)

#: Bones (pairs of keypoint names) for drawing: body, face, hands and the body-wrist -> hand-wrist links.
#: (The bone-length statistics use :data:`h2h.recovery.bones.BONES`, a parent -> child forest.)
DRAW_BONES: tuple[tuple[str, str], ...] = (
    ("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"),
    ("left_shoulder", "left_hip"), ("right_shoulder", "right_hip"),
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
    ("nose", "left_eye"), ("nose", "right_eye"), ("left_eye", "left_ear"), ("right_eye", "right_ear"),
    ("mouth_left", "mouth_right"),
    ("left_wrist", "left_hand_wrist"), ("right_wrist", "right_hand_wrist"),
) + tuple((f"left_hand_{a}", f"left_hand_{b}") for a, b in _HAND_BONES) \
  + tuple((f"right_hand_{a}", f"right_hand_{b}") for a, b in _HAND_BONES)


def keypoint_index(name: str) -> int:
    """Index of ``name`` in :data:`KEYPOINT_NAMES` (raises ``UnknownNameError``)."""
    try:
        return KEYPOINT_NAMES.index(name)
    except ValueError:
        raise UnknownNameError("keypoint", name, KEYPOINT_NAMES) from None


def bone_index_pairs(names: tuple[str, ...] = KEYPOINT_NAMES) -> np.ndarray:
    """(B, 2) int indices into ``names`` of the :data:`DRAW_BONES` whose both ends are in ``names``."""
    pos = {n: i for i, n in enumerate(names)}
    pairs = [(pos[a], pos[b]) for a, b in DRAW_BONES if a in pos and b in pos]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def hand_slice(side: str) -> slice:
    """Slice of the 21 hand keypoints of ``side`` ('left' or 'right') in KEYPOINT_NAMES."""
    start = keypoint_index(f"{side}_hand_wrist")
    return slice(start, start + 21)
