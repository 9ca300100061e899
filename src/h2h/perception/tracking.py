"""Demonstrator tracking: find the people in a view, pick the demonstrator, keep its identity.

Finding people. MediaPipe Pose detects one person per call, so :class:`PersonFinder` runs it
(static mode) on the downscaled full frame until it finds nobody more, then once on each of a
few overlapping tiles, greying out each person it finds so the next call finds another. It is
only run while acquiring the demonstrator (a few frames at the start) and to re-acquire after
a loss, so its cost (~0.1-0.8 s CPU per frame searched) is paid rarely. The acquisition's later
frames search the full frame and only the tiles where its first frame found somebody the full
frame had not (pose2sim-single: 2-3 pose calls instead of 8 on the second frame). Every finder of
a process shares one static-mode graph (:func:`static_pose_graph`): it keeps no state from image
to image, and building a graph and its first inference cost ~0.15 s CPU, once per process instead
of once per view.

Choosing the demonstrator. People found in the acquisition frames are linked into tracks by
box IoU. A track's score is the sum over its frames (so people seen more often count more) of

    score = (area / image_area) ** 0.5 * (1 - d_center)

where ``d_center`` is the box centre's distance to the image centre divided by half the image
diagonal: the most central and largest person wins. A seed box overrides: the track with the
highest IoU with it wins.

Keeping identity. :class:`DemonstratorTracker` gives the detector a crop around the last box;
a detection is accepted only if its box centre moved less than ``max_center_jump`` box heights
and its height changed by less than a factor 2. Otherwise the frame is ``lost`` and the
tracker asks for a re-acquisition, matched to the last accepted box.
"""

from __future__ import annotations

import atexit
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from h2h.native_log import quiet_native_logs
from h2h.perception.backend import Box
from h2h.perception.mediapipe_backend import crop_resized

_STATIC_POSE: list[Any] = []  # the process's static-mode graph, once made


def static_pose_graph():
    """The process's MediaPipe Pose graph in static mode (model_complexity=1, no segmentation,
    MediaPipe's default detection confidence 0.5).

    Static mode runs the person detector and the landmark model on each image alone (no
    tracking, no smoothing), so one graph serves every caller in turn with the same results as a
    fresh one; it is closed when the process exits.
    """
    if not _STATIC_POSE:
        import mediapipe as mp

        with quiet_native_logs():  # MediaPipe's C++ log lines (shown with --verbose)
            _STATIC_POSE.append(mp.solutions.pose.Pose(
                static_image_mode=True,
                model_complexity=1,
                enable_segmentation=False,
                min_detection_confidence=0.5,
            ))
        atexit.register(_close_static_pose)
    return _STATIC_POSE[0]


def _close_static_pose() -> None:
    while _STATIC_POSE:
        graph = _STATIC_POSE.pop()
        with quiet_native_logs():
            graph.close()


class PersonFinder:
    """All people in a frame, via MediaPipe Pose (static, model_complexity=1) on the frame and tiles
    (the process's shared graph, :func:`static_pose_graph`).

    Args:
        max_side_px: the full frame (and each tile) is downscaled to this longer side.
        max_people: stop after this many people.
        tiles: ``(rows, cols)`` grid of overlapping tiles searched after the full frame.
        min_visibility: landmarks below this visibility do not count for the box.
        min_height_px: smaller boxes are discarded (false positives on clutter).
    """

    def __init__(
        self,
        max_side_px: int = 640,
        max_people: int = 4,
        tiles: tuple[int, int] = (3, 2),
        min_visibility: float = 0.5,
        min_height_px: float = 100.0,
    ):
        self.max_side_px = max_side_px
        self.max_people = max_people
        self.tiles = tiles
        self.min_visibility = min_visibility
        self.min_height_px = min_height_px
        self.tiles_with_people: list[int] = []
        self._pose = static_pose_graph()

    def _regions(self, W: int, H: int) -> list[Box]:
        rows, cols = self.tiles
        regions = [Box(0.0, 0.0, float(W), float(H))]
        if rows * cols > 1:
            tw, th = W / cols * 1.5 if cols > 1 else W, H / rows * 1.5 if rows > 1 else H
            for r in range(rows):
                for c in range(cols):
                    x0 = 0.0 if cols == 1 else c * (W - tw) / (cols - 1)
                    y0 = 0.0 if rows == 1 else r * (H - th) / (rows - 1)
                    regions.append(Box(x0, y0, x0 + tw, y0 + th))
        return regions

    def find(self, rgb: np.ndarray, tiles: Sequence[int] | None = None) -> list[Box]:
        """Boxes (full-image px) around each person found, most prominent first.

        ``tiles``: which tiles (indices 1.. into the regions after the full frame) to search
        after the full frame; None = all. :attr:`tiles_with_people` are then the tiles that
        found somebody the full frame had not.
        """

        H, W = rgb.shape[:2]
        work = rgb.copy()
        found: list[Box] = []
        self.tiles_with_people: list[int] = []
        regions = self._regions(W, H)
        search = range(len(regions)) if tiles is None else [0, *sorted(set(tiles) - {0})]
        for r in search:
            region = regions[r]
            # the full frame is searched until empty; each tile once (cost: one pose call per tile)
            for _ in range(self.max_people if r == 0 else 1):
                if len(found) >= self.max_people:
                    return found
                crop, used = crop_resized(work, region, self.max_side_px)
                with quiet_native_logs():
                    res = self._pose.process(crop)
                if res.pose_landmarks is None:
                    break
                lm = np.array([(p.x, p.y, p.visibility) for p in res.pose_landmarks.landmark])  # (33, 3)
                seen = lm[:, 2] >= self.min_visibility
                if seen.sum() < 4:
                    break
                u = used.x0 + lm[seen, 0] * used.width
                v = used.y0 + lm[seen, 1] * used.height
                box = Box(float(u.min()), float(v.min()), float(u.max()), float(v.max())).clip(W, H)
                if box.area <= 0:
                    break
                grey = box.expand(1.15).clip(W, H)
                work[int(grey.y0) : int(np.ceil(grey.y1)), int(grey.x0) : int(np.ceil(grey.x1))] = 127
                if box.height < self.min_height_px or any(box.iou(b) > 0.3 for b in found):
                    continue
                found.append(box)
                if r > 0 and r not in self.tiles_with_people:
                    self.tiles_with_people.append(r)
        return found

    def close(self) -> None:
        """Nothing to release: the graph is the process's (:func:`static_pose_graph`)."""


def prominence(box: Box, width: int, height: int) -> float:
    """``sqrt(area / image_area) * (1 - d_center)``; see the module docstring."""
    cx, cy = box.center
    half_diag = 0.5 * float(np.hypot(width, height))
    d = float(np.hypot(cx - 0.5 * width, cy - 0.5 * height)) / half_diag
    return float(np.sqrt(box.area / (width * height))) * max(0.0, 1.0 - d)


class Track(NamedTuple):
    """People boxes linked over acquisition frames, with their mean prominence score."""

    boxes: tuple[Box, ...]
    score: float


def link_tracks(
    frames_boxes: Sequence[Sequence[Box]], width: int, height: int, min_iou: float = 0.2
) -> list[Track]:
    """Greedy IoU linking of per-frame people boxes into tracks, sorted by score (best first)."""
    tracks: list[list[Box]] = []
    for boxes in frames_boxes:
        free = list(boxes)
        for tr in tracks:
            if not free:
                break
            ious = [tr[-1].iou(b) for b in free]
            j = int(np.argmax(ious))
            if ious[j] >= min_iou:
                tr.append(free.pop(j))
        tracks.extend([b] for b in free)
    out = [
        Track(tuple(tr), float(np.mean([prominence(b, width, height) for b in tr])) * len(tr))
        for tr in tracks
    ]
    # score: mean prominence weighted by how often the person was seen
    return sorted(out, key=lambda t: -t.score)


def choose_demonstrator(
    frames_boxes: Sequence[Sequence[Box]], width: int, height: int, seed_box: Box | None = None
) -> tuple[Track | None, list[Track]]:
    """The demonstrator's track over the acquisition frames, and all tracks (best first).

    Args:
        frames_boxes: per acquisition frame, the people boxes found.
        width: image width, px.
        height: image height, px.
        seed_box: overrides the automatic choice: the track overlapping it most wins.

    Returns:
        ``(track, tracks)``; ``track`` is None when nobody was found (or nobody overlaps the
        seed box).
    """
    tracks = link_tracks(frames_boxes, width, height)
    if not tracks:
        return None, tracks
    if seed_box is not None:
        best = max(tracks, key=lambda t: max(seed_box.iou(b) for b in t.boxes))
        if max(seed_box.iou(b) for b in best.boxes) <= 0:
            return None, tracks
        return best, tracks
    return tracks[0], tracks


class DemonstratorTracker:
    """Keeps the demonstrator's box from frame to frame and checks identity.

    Args:
        box: the demonstrator's initial box (full-image px).
        width: image width, px.
        height: image height, px.
        crop_scale: the detector ROI is the box scaled by this.
        max_center_jump: identity check, in box heights per frame.
        min_roi_px: the ROI's sides are at least this long.
    """

    def __init__(
        self,
        box: Box,
        width: int,
        height: int,
        crop_scale: float = 1.35,
        max_center_jump: float = 0.35,
        min_roi_px: float = 160.0,
    ):
        self.box = box
        self.width, self.height = width, height
        self.crop_scale = crop_scale
        self.max_center_jump = max_center_jump
        self.min_roi_px = min_roi_px
        self.misses = 0

    def roi(self) -> Box:
        """Detector ROI: the last box expanded (more after each missed frame), clipped to the image."""
        grow = self.crop_scale * (1.25 ** min(self.misses, 4))
        return self.box.expand(grow, self.min_roi_px).clip(self.width, self.height)

    def matches(self, box: Box, tolerance: float = 1.0) -> bool:
        """Whether ``box`` is plausibly the tracked person (centre jump and size change)."""
        h = max(self.box.height, 1.0)
        (cx, cy), (px, py) = box.center, self.box.center
        jump = float(np.hypot(cx - px, cy - py)) / h
        size = max(box.height, 1.0) / h
        return jump <= self.max_center_jump * tolerance * (1 + self.misses) and 0.5 <= size <= 2.0

    def accept(self, box: Box, size_smoothing: float = 0.5) -> None:
        """The detection in this frame is the demonstrator: follow it.

        The centre follows the detection; the width and height are smoothed exponentially
        (``size <- a * size + (1 - a) * new``, ``a = size_smoothing``) so that one bad detection
        (a limb flung out, a landmark extrapolated off-body) does not blow up the next crop.
        """
        a = size_smoothing if self.misses == 0 else 0.0
        w = a * self.box.width + (1 - a) * box.width
        h = a * self.box.height + (1 - a) * box.height
        cx, cy = box.center
        self.box = Box(cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h)
        self.misses = 0

    def miss(self) -> None:
        """Nothing (or somebody else) was detected in this frame."""
        self.misses += 1

    def reacquire(self, candidates: Sequence[Box]) -> Box | None:
        """The candidate nearest the last accepted box (centre within 1.5 box heights), or None.

        Sizes are not compared: after a loss the last box may be a poor one.
        """
        h = max(self.box.height, 1.0)
        ok = [b for b in candidates if np.hypot(*np.subtract(b.center, self.box.center)) <= 1.5 * h]
        if not ok:
            return None
        return max(
            ok,
            key=lambda b: (
                self.box.iou(b)
                - 0.1 * np.hypot(*np.subtract(b.center, self.box.center)) / max(self.box.height, 1.0)
            ),
        )
