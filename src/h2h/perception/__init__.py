"""Per-view 2D perception: demonstrator tracking, person masks, body and hand keypoints, keypoint importers.

Public API (heavy dependencies such as MediaPipe are imported only when a detector is built)::

    from h2h.perception import ViewKeypoints, PerceptionConfig, detect_view
    from h2h.perception.importers import load_keypoints, import_coco_wholebody
"""

from h2h.artifacts import VIEW_STATUSES, ViewKeypoints
from h2h.perception.config import PerceptionConfig
from h2h.perception.detect import detect_view

__all__ = ["PerceptionConfig", "VIEW_STATUSES", "ViewKeypoints", "detect_view"]
