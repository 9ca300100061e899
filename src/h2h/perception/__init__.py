"""Per-view 2D perception: demonstrator tracking, person masks, body and hand keypoints, keypoint importers."""
