"""Every per-frame status of the artifacts, defined once.

A status says what is true of one frame; consumers count them with :func:`status_counts`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: ``ViewKeypoints.status`` (2D keypoints of one view), see :mod:`h2h.artifacts.view_keypoints`.
VIEW_STATUSES: tuple[str, ...] = ("ok", "no_person", "lost", "rejected_by_mask", "skipped")

#: ``Skeleton.frame_status`` (3D skeleton), see :mod:`h2h.artifacts.skeleton`.
FRAME_STATUSES: tuple[str, ...] = ("ok", "monocular", "interpolated", "partial", "failed")

#: ``Labels.status`` (robot joint labels), see :mod:`h2h.artifacts.labels`; the dataset's
#: ``quality.status`` column stores the index into this tuple.
LABEL_STATUSES: tuple[str, ...] = ("ok", "degraded", "failed")


def status_counts(status: np.ndarray, statuses: Sequence[str]) -> dict[str, int]:
    """``{status: number of frames}`` for every name in ``statuses`` (zeros included)."""
    status = np.asarray(status)
    return {s: int((status == s).sum()) for s in statuses}
