"""Left/right consistency across views: undo the 2D detector's left/right label swaps.

Single-view 2D detectors (MediaPipe included) assume a person facing the camera; in views
from behind they often label the person's left side as the right one, on most frames of the clip
or in short runs. A triangulation mixing swapped and unswapped views lands between the two arms.
Left/right is decided once per person and view, in 3D across the views, over the whole clip; a
view departs from its clip decision only on runs of frames whose evidence clearly says so:

1. Relative labelling, per frame. For every pattern ``p`` of swapped views (``2^(C-1)``
   patterns, view 0 kept as is; for ``C > 6`` the clip decision of step 2 and its one-view
   changes), triangulate the paired body keypoints (shoulders, elbows, wrists, hips, eyes, ears,
   mouth corners) with plain weighted DLT and score the frame by the truncated reprojection error
   ``mean min(err, cap_px)`` over views and keypoints, plus how far its arm bones are from the
   clip's lengths (two views cannot see a swap of points on the same epipolar lines; the swapped
   labels then give arms of the wrong length).
2. Clip decision, per view: the pattern with the lowest score summed over the clip (a vote of all
   frames, each view's labels swapped or not).
3. Mirror, per clip: swapping *all* views gives the mirror-image skeleton, which reprojects
   equally well, so steps 1-2 cannot tell the person's left from right. Chirality decides once:
   with the world Z axis up, the person's forward direction is ``f = (X_lsh - X_rsh) x z``, and
   the face (mean of the eyes, ears and mouth corners) lies in front of the shoulders; the median
   of ``(X_face - X_mid) . f`` over the clip's frames must be > 0, else every view's clip label is
   inverted.
4. Per frame: a Viterbi path over the patterns, each frame's score its cost and ``switch_px`` the
   cost of each change, so a view departs from the clip decision only on a run of frames where
   another pattern is clearly better (single-frame flicker is not followed). Of the two absolute
   labellings of a frame's relative pattern (it and its mirror), the one that departs from the
   clip labels in the fewest views is taken; a tie (2 views; or half the views of an even count)
   is broken by that frame's chirality, else by the clip's.

Swapping exchanges every ``left*`` keypoint with its ``right*`` twin (``mouth_left`` with
``mouth_right``, the whole ``left_hand_*`` block with ``right_hand_*``), in ``uv``,
``confidence`` and world landmarks alike (:func:`swap_sides`).
"""

from __future__ import annotations

import itertools
import warnings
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
    clip_swapped: np.ndarray  # (C,) bool: the per-view decision for the whole clip (steps 2-3)
    score_px: np.ndarray  # (T,) truncated mean reprojection error of the chosen pattern [px]
    score_unswapped_px: np.ndarray  # (T,) the same for the detector's own labels
    face_forward_m: float  # clip median of the face's offset in front of the shoulders, clip labels [m]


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


def _viterbi(cost: np.ndarray, switch: float) -> np.ndarray:
    """(T,) state index of the cheapest path through ``cost`` (S, T) with ``switch`` per change."""
    S, T = cost.shape
    acc = cost[:, 0].copy()
    back = np.zeros((S, T), np.int64)
    for t in range(1, T):
        stay = acc
        best = int(np.argmin(acc))
        move = acc[best] + switch
        back[:, t] = np.where(stay <= move, np.arange(S), best)
        acc = np.minimum(stay, move) + cost[:, t]
    path = np.zeros(T, np.int64)
    path[-1] = int(np.argmin(acc))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[path[t], t]
    return path


def _face_forward(X: np.ndarray) -> np.ndarray:
    """(T,) offset of the face in front of the shoulders [m] from paired-body points (T, S, 3)."""
    names = [KEYPOINT_NAMES[i] for i in _PAIRED_BODY]
    g = {n: j for j, n in enumerate(names)}
    lsh, rsh = X[:, g["left_shoulder"]], X[:, g["right_shoulder"]]
    face_pts = np.stack([X[:, g[n]] for n in ("left_eye", "right_eye", "left_ear", "right_ear",
                                                "mouth_left", "mouth_right")])  # (6, T, 3)
    n_face = np.isfinite(face_pts).all(-1).sum(0)  # (T,)
    face = np.nansum(np.nan_to_num(face_pts, nan=0.0), axis=0) / np.maximum(n_face, 1)[:, None]
    face[n_face == 0] = np.nan
    fwd = np.cross(lsh - rsh, np.array([0.0, 0.0, 1.0]))
    fwd /= np.linalg.norm(fwd, axis=-1, keepdims=True)
    return np.einsum("ti,ti->t", face - 0.5 * (lsh + rsh), fwd)


_ARM_BONES = tuple((f"{s}_{a}", f"{s}_{b}") for s in ("left", "right")
                   for a, b in (("shoulder", "elbow"), ("elbow", "wrist")))


def _bone_cost(X: np.ndarray, ref: int, px_per_m: float, cap_m: float) -> np.ndarray:
    """(P, T) mean over the arm bones of ``min(|L - L_clip|, cap_m) * px_per_m``.

    ``X`` (P, T, S, 3): the paired-body points of each pattern; ``L_clip`` the median bone length
    under pattern ``ref``. Two views cannot see a swap of left/right points that lie on the same
    epipolar lines (both labellings reproject), but the swapped one has arms of the wrong length.
    """
    names = [KEYPOINT_NAMES[i] for i in _PAIRED_BODY]
    g = {n: j for j, n in enumerate(names)}
    L = np.stack([np.linalg.norm(X[:, :, g[a]] - X[:, :, g[b]], axis=-1) for a, b in _ARM_BONES], -1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ref_len = np.nanmedian(L[ref], axis=0)  # (B,)
        d = np.minimum(np.abs(L - ref_len), cap_m) * px_per_m  # (P, T, B)
        return np.where(np.isfinite(d).any(-1), np.nanmean(d, axis=-1), 0.0)


def _clip_pattern(xy, w, Rt, f, cap_px) -> np.ndarray:
    """C > 6: the clip decision by greedy search (flip one view's whole-clip label while it helps)."""
    C, T = w.shape[:2]
    chosen = np.zeros(C, bool)
    for _ in range(2):
        for c in range(1, C):
            trial = chosen.copy()
            trial[c] = ~trial[c]
            s_now = _frame_scores(xy, w, Rt, f, np.repeat(chosen[:, None], T, 1), cap_px)
            s_try = _frame_scores(xy, w, Rt, f, np.repeat(trial[:, None], T, 1), cap_px)
            if np.sum(s_try[np.isfinite(s_try)]) < np.sum(s_now[np.isfinite(s_now)]):
                chosen = trial
    return chosen


def resolve_left_right(
    cameras: Sequence[CameraCalibration],
    uv_px: np.ndarray,
    confidence: np.ndarray,
    cap_px: float = 60.0,
    switch_px: float = 10.0,
    tie_m: float = 0.02,
    bone_px_per_m: float = 100.0,
) -> LeftRight:
    """Find, per view, whether the detector swapped the person's left and right (module docstring).

    Args:
        cameras: C >= 2 cameras.
        uv_px: (C, T, K, 2) detections [px].
        confidence: (C, T, K).
        cap_px: reprojection errors are truncated at this value in the score [px].
        switch_px: cost of a change of the per-frame pattern, in score units [px]: a run of k
            frames departs from its neighbours only if another pattern is better by more than
            ``2 switch_px`` summed over the run.
        tie_m: a frame's own chirality breaks a tie only when its face is this far in front of
            or behind the shoulders [m].
        bone_px_per_m: each pattern's frame score also counts how far its arm bones are from
            the clip's lengths, 1 cm as 1 px by default (:func:`_bone_cost`).

    Returns:
        :class:`LeftRight`; apply it with :func:`swap_sides`.
    """
    C, T = confidence.shape[:2]
    if C < 2:
        z = np.zeros((C, T), bool)
        return LeftRight(z, np.zeros(C, bool), np.full(T, np.nan), np.full(T, np.nan), float("nan"))
    Rt, f = camera_arrays(cameras)
    xy = undistort_views(cameras, uv_px)
    w = np.where(np.isfinite(xy).all(-1), np.asarray(confidence, float), 0.0)
    if C <= 6:
        patterns = np.array([(0, *bits) for bits in itertools.product((0, 1), repeat=C - 1)], bool)
    else:
        clip = _clip_pattern(xy, w, Rt, f, cap_px)
        single = np.repeat(clip[None], C, 0)
        single[np.arange(1, C), np.arange(1, C)] ^= True
        patterns = np.concatenate([clip[None], single[1:]])
    scores, points = _pattern_scores(xy, w, Rt, f, patterns, cap_px)  # (P, T)
    seen = np.isfinite(scores).all(0)  # frames where every pattern has a score
    X = np.stack(points)  # (P, T, S, 3)
    cost = np.where(seen[None], scores, 0.0)
    cost = cost + np.where(seen[None], _bone_cost(X, int(np.argmin(cost.sum(1))), bone_px_per_m, 0.3), 0.0)
    clip_p = int(np.argmin(cost.sum(1)))
    side = _face_forward(X[clip_p])
    side_ok = side[np.isfinite(side)]
    face_fwd = float(np.median(side_ok)) if side_ok.size else float("nan")
    mirror = bool(face_fwd < 0)  # NaN (no face anywhere): keep the detector's labels of view 0
    clip = patterns[clip_p] ^ mirror  # (C,) absolute clip labels
    path = _viterbi(cost, switch_px)
    rel = patterns[path].T  # (C, T) relative to view 0
    # of rel and its mirror, the one departing from the clip labels in the fewest views
    d_keep = (rel != clip[:, None]).sum(0)
    d_flip = (~rel != clip[:, None]).sum(0)
    own = _face_forward(X[path, np.arange(T)])
    tie_flip = np.where(np.abs(np.nan_to_num(own)) > tie_m, own < 0, mirror)
    flip = np.where(d_keep == d_flip, tie_flip, d_flip < d_keep)
    chosen = rel ^ flip[None]
    face_chosen = -face_fwd if mirror else face_fwd  # mirroring the labels negates the offset
    return LeftRight(chosen, clip, scores[path, np.arange(T)], scores[0], face_chosen)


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
