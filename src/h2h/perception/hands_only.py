"""Hands-only perception: close-range captures where no body is visible (table-top cameras).

The body pipeline (:mod:`h2h.perception._pipeline`) needs a person: it tracks the demonstrator's
body and looks for the hands around the pose wrists. A camera looking down at the hands sees no
body, so here MediaPipe Hands (``max_num_hands=2``, bundled ``model_complexity=1``) runs on the
whole frame, with its own tracking between frames.

Sides. The Hands classifier labels the hand as seen in a *mirrored* (selfie) image; exo cameras
are not mirrored, so its label is inverted (``mirrored=False``; on handpose3d-stereo a real right
hand is labelled "Left" on 374 of 378 frames of cam1). Per view, one label per *track* (frames where
a hand stays within ``track_radius`` hand sizes of where it was): the majority of the track's
frame labels, so a few flipped frames do not move the hand to the other slot. This is only the
view's guess; :mod:`h2h.recovery` decides left/right once per hand, in 3D, from its chirality.

Body keypoints stay missing (confidence 0), so recovery never invents a body. A frame with no hand
is ``no_person`` (reason: "no hand found").
"""

from __future__ import annotations

import time
from collections.abc import Iterable

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, ViewKeypoints, hand_slice
from h2h.errors import NoPersonFoundError, PerceptionError
from h2h.perception.config import check_rgb_frame
from h2h.perception.mediapipe_backend import _hand_indices, _landmarks_array

SIDES = ("left", "right")


def _detect_frames(
    frames, W: int, H: int, model_complexity: int, min_score: float, camera: str, tm: dict[str, float]
):
    """Per frame: list of hands ``(uv (21, 2), world (21, 3), score, label side)``."""
    import mediapipe as mp

    idx = _hand_indices()
    hands = mp.solutions.hands.Hands(
        static_image_mode=False,
        max_num_hands=2,
        model_complexity=model_complexity,
        min_detection_confidence=min_score,
        min_tracking_confidence=min_score,
    )
    out, fidx, ts = [], [], []
    try:
        it = iter(frames)
        while True:
            t0 = time.perf_counter()
            item = next(it, None)
            tm["decode_wait"] += time.perf_counter() - t0
            if item is None:
                break
            i, t, rgb = item
            check_rgb_frame(rgb, i, camera, H, W)
            t0 = time.perf_counter()
            res = hands.process(rgb)
            tm["hands"] += time.perf_counter() - t0
            found = []
            for j, lm in enumerate(res.multi_hand_landmarks or []):
                a = _landmarks_array(lm.landmark, with_visibility=False)[idx]
                uv = a[:, :2] * (W, H)
                cls = res.multi_handedness[j].classification[0]
                world = np.full((21, 3), np.nan)
                if res.multi_hand_world_landmarks and j < len(res.multi_hand_world_landmarks):
                    world = _landmarks_array(res.multi_hand_world_landmarks[j].landmark, False)[idx, :3]
                found.append((uv, world, float(cls.score), cls.label))
            out.append(found)
            fidx.append(i)
            ts.append(t)
    finally:
        hands.close()
    return out, np.array(fidx, np.int64), np.array(ts, np.float64)


def _tracks(per_frame: list, radius: float) -> list[list[tuple[int, int]]]:
    """Link hands of consecutive frames whose wrists stay within ``radius`` hand sizes."""
    tracks: list[list[tuple[int, int]]] = []
    open_: list[int] = []  # indices into tracks that reached the previous frame
    for f, found in enumerate(per_frame):
        nxt, used = [], set()
        for j, (uv, *_rest) in enumerate(found):
            size = max(float(np.linalg.norm(uv[9] - uv[0])), 1.0)
            best, best_d = None, radius
            for ti in open_:
                pf, pj = tracks[ti][-1]
                if ti in used or pf != f - 1:
                    continue
                d = float(np.linalg.norm(per_frame[pf][pj][0][0] - uv[0])) / size
                if d < best_d:
                    best, best_d = ti, d
            if best is None:
                tracks.append([(f, j)])
                best = len(tracks) - 1
            else:
                tracks[best].append((f, j))
            used.add(best)
            nxt.append(best)
        open_ = nxt
    return tracks


def detect_hands_view(
    frames: Iterable[tuple[int, float, np.ndarray]],
    camera: str,
    image_size: tuple[int, int],
    model_complexity: int = 1,
    min_score: float = 0.5,
    mirrored: bool = False,
    track_radius: float = 1.0,
    timings: dict[str, float] | None = None,
    require_hand: bool = True,
) -> ViewKeypoints:
    """Detect up to two hands per frame in one close-range view (see the module docstring).

    Args:
        frames: ``(frame_index, timestamp_s, rgb)`` items.
        camera: camera name; image_size: ``(width, height)``.
        model_complexity: MediaPipe Hands model (0 lite, 1 full; both bundled).
        min_score: detection / tracking confidence of the Hands graph.
        mirrored: the video is mirrored (a selfie view): MediaPipe's label is then the side.
        track_radius: wrist displacement between frames, in hand sizes, that still links a track.
        timings: filled with seconds per component (``decode_wait``, ``hands``, ``total``) and ``frames``.
        require_hand: raise :class:`NoPersonFoundError` when no frame has a hand.
    """
    W, H = int(image_size[0]), int(image_size[1])
    tm = {"decode_wait": 0.0, "hands": 0.0}
    t_all = time.perf_counter()
    per_frame, fidx, ts = _detect_frames(frames, W, H, model_complexity, min_score, camera, tm)
    T = len(per_frame)
    if T == 0:
        raise PerceptionError(f"camera {camera!r}: no frames to detect hands in")
    vk = ViewKeypoints.empty(camera, (W, H), T, source="mediapipe_hands")
    vk.frame_index, vk.timestamps_s = fidx, ts
    vk.status[:] = "no_person"
    vk.status_reason[:] = "no hand found"
    label_side = {"Left": "left", "Right": "right"} if mirrored else {"Left": "right", "Right": "left"}
    for track in _tracks(per_frame, track_radius):
        votes = [label_side.get(per_frame[f][j][3], "right") for f, j in track]
        side = max(SIDES, key=lambda s: (votes.count(s), s == "right"))
        sl = hand_slice(side)
        for f, j in track:
            uv, world, score, _ = per_frame[f][j]
            if vk.confidence[f, sl.start] >= max(score, 1e-3):
                continue  # the other track of the frame claimed this side with a higher score
            inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
            vk.uv_px[f, sl] = np.where(inside[:, None], uv, np.nan)
            vk.confidence[f, sl] = np.where(inside, min(max(score, 1e-3), 1.0), 0.0)
            vk.world_landmarks_m[f, sl] = world - world[0]  # wrist-centred, metres
            vk.status[f], vk.status_reason[f] = "ok", ""
    box = np.full((T, 4), np.nan, np.float32)
    have = vk.confidence > 0
    for f in np.flatnonzero(have.any(1)):
        p = vk.uv_px[f][have[f]]
        box[f] = (*p.min(0), *p.max(0))
    vk.box_xyxy = box
    vk.validate()
    if require_hand and not (vk.status == "ok").any():
        raise NoPersonFoundError(
            f"camera {camera!r}: no hand found in any of {T} frames; is this a hands-only "
            "capture with the hands in view?"
        )
    if timings is not None:
        tm["total"] = time.perf_counter() - t_all
        tm["frames"] = float(T)
        timings.update(tm)
    assert vk.uv_px.shape[1] == len(KEYPOINT_NAMES)
    return vk
