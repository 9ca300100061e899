"""Left/right consistency across views: undo per-view left/right label swaps of the 2D detector.

Single-view 2D detectors (MediaPipe included) assume a person facing the camera; in views
from behind they often label the person's left side as the right one. A triangulation mixing
swapped and unswapped views lands between the two arms. We detect and undo this per frame:

1. Relative labelling. For every pattern ``p`` of swapped views (``2^(C-1)`` patterns, view 0
   kept as is; greedy per-view search when ``C > 6``), triangulate the paired body keypoints
   (shoulders, elbows, wrists, hips, eyes, ears, mouth corners) with plain weighted DLT and
   score the frame by the truncated reprojection error ``sum min(err, cap_px)`` over views
   and keypoints. The pattern with the lowest score wins.
2. Global labelling. Swapping *all* views gives the mirror-image skeleton, which reprojects
   equally well, so step 1 cannot tell the person's left from right. Chirality decides: with
   the world Z axis up, the person's forward direction is ``f = (X_lsh - X_rsh) x z``, and the
   face (mean of the eyes, ears and mouth corners) lies in front of the shoulders,
   ``(X_face - X_mid) . f > 0``.
   If it is behind, every view's swap flag is inverted. Frames without a face keep the
   pattern that swaps the fewest views.
3. Temporal majority over a short window (``window`` frames) removes single-frame flicker of
   each view's flag.

Swapping exchanges every ``left*`` keypoint with its ``right*`` twin (``mouth_left`` with
``mouth_right``, the whole ``left_hand_*`` block with ``right_hand_*``), in ``uv``,
``confidence`` and world landmarks alike (:func:`swap_sides`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES
from h2h.capture.calibration import CameraCalibration
from h2h.recovery.triangulation import camera_arrays, triangulate_normalized, undistort_views


def _mirror_name(n: str) -> str:
    if "left" in n:
        return n.replace("left", "right")
    if "right" in n:
        return n.replace("right", "left")
    return n


#: Permutation of the K keypoints that exchanges the person's left and right.
SWAP_PERMUTATION: np.ndarray = np.array([KEYPOINT_NAMES.index(_mirror_name(n)) for n in KEYPOINT_NAMES])

_PAIRED_BODY = np.array([i for i, n in enumerate(KEYPOINT_NAMES)
                         if ("left" in n or "right" in n) and "hand" not in n])


class LeftRight(NamedTuple):
    """Result of :func:`resolve_left_right`."""

    swapped: np.ndarray  # (C, T) bool: this view's labels were swapped in this frame
    score_px: np.ndarray  # (T,) truncated mean reprojection error of the chosen pattern [px]
    score_unswapped_px: np.ndarray  # (T,) the same for the detector's own labels


def swap_sides(values: np.ndarray, swapped: np.ndarray) -> np.ndarray:
    """Exchange left and right keypoints where ``swapped``.

    Args:
        values: (C, T, K, ...) per-view keypoint arrays (uv, confidence, landmarks).
        swapped: (C, T) bool.

    Returns:
        A copy with ``values[c, t] = values[c, t, SWAP_PERMUTATION]`` where ``swapped[c, t]``.
    """
    out = np.array(values, copy=True)
    out[swapped] = out[swapped][:, SWAP_PERMUTATION]
    return out


def _pattern_scores(xy: np.ndarray, w: np.ndarray, Rt: np.ndarray, f: np.ndarray, patterns: np.ndarray,
                    cap_px: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """Score (P, T) of every swap pattern (P, C); also the triangulated points per pattern."""
    C, T, _K, _ = xy.shape
    sub = _PAIRED_BODY
    xs = xy[:, :, SWAP_PERMUTATION][:, :, sub]  # swapped labels  (C, T, S, 2)
    ws = w[:, :, SWAP_PERMUTATION][:, :, sub]
    x0, w0 = xy[:, :, sub], w[:, :, sub]
    scores, points = [], []
    for p in patterns:
        sel = p.astype(bool)[:, None, None]
        xp = np.where(sel[..., None], xs, x0)
        wp = np.where(sel, ws, w0)
        tri = triangulate_normalized(xp, wp, Rt, f, drop_outliers=False)
        err = np.where(np.isfinite(tri.per_view_error_px) & (wp > 0), tri.per_view_error_px, np.nan)
        err = np.minimum(err, cap_px)
        n = np.isfinite(err).sum(axis=(0, 2))
        s = np.where(n > 0, np.nansum(err, axis=(0, 2)) / np.maximum(n, 1), np.inf)
        # frames where fewer keypoints triangulate are penalized (a view cannot "win" by hiding)
        s = s + cap_px * (1.0 - n / max(1, np.max(n)))
        scores.append(s)
        points.append(tri.points_m)
    return np.stack(scores), points


def _majority(flags: np.ndarray, window: int) -> np.ndarray:
    """Sliding-window majority of a (T,) bool array (odd window; edges use the shorter window)."""
    if window <= 1:
        return flags
    h = window // 2
    c = np.concatenate([[0], np.cumsum(flags.astype(int))])
    T = len(flags)
    lo = np.clip(np.arange(T) - h, 0, T)
    hi = np.clip(np.arange(T) + h + 1, 0, T)
    return (c[hi] - c[lo]) * 2 > (hi - lo)


def resolve_left_right(
    cameras: Sequence[CameraCalibration],
    uv_px: np.ndarray,
    confidence: np.ndarray,
    cap_px: float = 60.0,
    window: int = 5,
) -> LeftRight:
    """Find, per frame and view, whether the detector swapped the person's left and right.

    Args:
        cameras: C >= 2 cameras.
        uv_px: (C, T, K, 2) detections [px].
        confidence: (C, T, K).
        cap_px: reprojection errors are truncated at this value in the score [px].
        window: temporal majority window [frames] for the per-view flags.

    Returns:
        :class:`LeftRight`; apply it with :func:`swap_sides`.
    """
    C, T = confidence.shape[:2]
    if C < 2:
        z = np.zeros((C, T), bool)
        return LeftRight(z, np.full(T, np.nan), np.full(T, np.nan))
    Rt, f = camera_arrays(cameras)
    xy = undistort_views(cameras, uv_px)
    w = np.where(np.isfinite(xy).all(-1), np.asarray(confidence, float), 0.0)
    if C <= 6:
        patterns = np.array([(0, *bits) for bits in itertools.product((0, 1), repeat=C - 1)], bool)
        scores, points = _pattern_scores(xy, w, Rt, f, patterns, cap_px)
        best = np.argmin(scores, axis=0)  # (T,)
        chosen = patterns[best].T.copy()  # (C, T)
        X = np.stack(points)[best, np.arange(T)]  # (T, S, 3)
        score = scores[best, np.arange(T)]
        base = scores[0]
    else:  # greedy: flip one view at a time while it helps
        chosen = np.zeros((C, T), bool)
        for _ in range(2):
            for c in range(1, C):
                trial = chosen.copy()
                trial[c] = ~trial[c]
                s_now = _frame_scores(xy, w, Rt, f, chosen, cap_px)
                s_try = _frame_scores(xy, w, Rt, f, trial, cap_px)
                chosen = np.where(s_try < s_now, trial, chosen)
        score, X = _frame_scores(xy, w, Rt, f, chosen, cap_px, return_points=True)
        base = _frame_scores(xy, w, Rt, f, np.zeros((C, T), bool), cap_px)
    # Global chirality per frame (the points are the paired-body subset).
    names = [KEYPOINT_NAMES[i] for i in _PAIRED_BODY]
    g = {n: j for j, n in enumerate(names)}
    lsh, rsh = X[:, g["left_shoulder"]], X[:, g["right_shoulder"]]
    face_pts = np.stack([X[:, g[n]] for n in ("left_eye", "right_eye", "left_ear", "right_ear",
                                                "mouth_left", "mouth_right")])  # (6, T, 3)
    n_face = np.isfinite(face_pts).all(-1).sum(0)  # (T,)
    face = np.nansum(np.nan_to_num(face_pts, nan=0.0), axis=0) / np.maximum(n_face, 1)[:, None]
    face[n_face == 0] = np.nan
    fwd = np.cross(lsh - rsh, np.array([0.0, 0.0, 1.0]))
    side = np.einsum("ti,ti->t", face - 0.5 * (lsh + rsh), fwd)
    flip = np.where(np.isfinite(side), side < 0, chosen.sum(0) > C / 2)
    chosen ^= flip[None]
    for c in range(C):
        chosen[c] = _majority(chosen[c], window)
    return LeftRight(chosen, score, base)


def _frame_scores(xy, w, Rt, f, chosen, cap_px, return_points=False):
    """Per-frame score of an arbitrary (C, T) swap assignment (used by the greedy search)."""
    xs = swap_sides(xy, chosen)
    ws = swap_sides(w, chosen)
    sub = _PAIRED_BODY
    tri = triangulate_normalized(xs[:, :, sub], ws[:, :, sub], Rt, f, drop_outliers=False)
    err = np.minimum(np.where(ws[:, :, sub] > 0, tri.per_view_error_px, np.nan), cap_px)
    n = np.isfinite(err).sum(axis=(0, 2))
    s = np.where(n > 0, np.nansum(err, axis=(0, 2)) / np.maximum(n, 1), np.inf)
    return (s, tri.points_m) if return_points else s
