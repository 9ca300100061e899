"""The bottom layer: every artifact that passes between stages, as a typed value.

Each stage is a function from these values to these values; only ``convert``, ``batch`` and the
CLI read and write their files. Nothing here imports a stage package.

============================  ===================================================  ==================
module                        value                                                file
============================  ===================================================  ==================
:mod:`.keypoints`             the keypoint schema (57 names, bones, hand slices)   —
:mod:`.status`                every per-frame status tuple                         —
:mod:`.npz`                   the versioned ``.npz`` base                          —
:mod:`.session`               :class:`Session`, :class:`Stream`                    ``session.yaml``
:mod:`.view_keypoints`        :class:`ViewKeypoints` (2D, one view)                ``*_keypoints.npz``
:mod:`.skeleton`              :class:`Skeleton` (3D, world, metres)                ``skeleton.npz``
:mod:`.labels`                :class:`Labels` (robot joint labels)                 ``labels.npz``
:mod:`.objects`               :class:`ObjectTrack` (meshes, poses, contacts)       ``objects.npz``
:mod:`.chunk`                 the action chunk and :data:`DEFAULT_HORIZON`         —
============================  ===================================================  ==================
"""

from h2h.artifacts.chunk import DEFAULT_HORIZON, ActionChunks, chunk_indices, future_relative_chunks
from h2h.artifacts.keypoints import (
    BODY_KEYPOINTS,
    DRAW_BONES,
    HAND_KEYPOINTS,
    KEYPOINT_NAMES,
    bone_index_pairs,
    hand_slice,
    keypoint_index,
)
from h2h.artifacts.labels import Labels
from h2h.artifacts.session import Session, Stream, make_session, session_fingerprint
from h2h.artifacts.skeleton import Skeleton
from h2h.artifacts.status import FRAME_STATUSES, LABEL_STATUSES, VIEW_STATUSES, status_counts
from h2h.artifacts.view_keypoints import ViewKeypoints

__all__ = [
    "ActionChunks",
    "BODY_KEYPOINTS",
    "DEFAULT_HORIZON",
    "DRAW_BONES",
    "FRAME_STATUSES",
    "HAND_KEYPOINTS",
    "KEYPOINT_NAMES",
    "LABEL_STATUSES",
    "Labels",
    "Session",
    "Skeleton",
    "Stream",
    "VIEW_STATUSES",
    "ViewKeypoints",
    "bone_index_pairs",
    "chunk_indices",
    "future_relative_chunks",
    "hand_slice",
    "keypoint_index",
    "make_session",
    "session_fingerprint",
    "status_counts",
]
