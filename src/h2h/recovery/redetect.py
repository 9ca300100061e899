"""A second hand-detection pass where the fitted 3D hand says the hand is.

The first pass (perception) looks for each hand around the pose wrist of every frame, with
MediaPipe's palm detector in front of the landmark model. On fast motion the palm detector can
miss a hand in every view at once (pose2sim-single: frames 16, 23, 25-27 right, 89 and 91
left): no view observes it, and the articulated fit has to place it (``model_filled``). After the
fit the 3D hand is known well enough to say where to look: its wrist hangs at an observed arm,
and the temporal prior carries the palm and fingers across the gap.

1. :func:`missing_hand_requests`: every (frame, hand) no view observed, and every view whose
   frame has the demonstrator and sees the model's hand inside the image: the model's 21 hand
   keypoints projected into that view (with its refined camera), and the hand's scale there
   (its palm length at its depth, ``f * |middle_mcp - wrist| / z`` [px], not foreshortened).
2. A finder runs a detector on each request (:func:`video_hand_finder`: the hand landmark model
   alone, :class:`h2h.perception.hand_landmarks.HandLandmarkModel`, on MediaPipe's tracking box of
   the predicted keypoints at ``box_scales``, the next box only when the last found nothing
   acceptable) and keeps the first candidate :func:`palm_gate` accepts. The image comes from the
   first pass's crop around that view's pose wrist when it kept one that holds the boxes
   (:class:`h2h.perception.hand_landmarks.HandCrops`), else from decoding the frame again.
3. The gate is a reprojection test against the model: the median distance of the candidate's
   palm points (wrist, index / middle / ring / pinky MCP) from their projections must be at most
   ``max_palm_error`` palm lengths. The palm is what the model knows (the wrist from the arm,
   the palm's pose from the neighbouring frames); the fingers' angles across a gap are a guess,
   so they are not tested. Another hand (the demonstrator's other one, a bystander's) sits
   elsewhere and fails the test.
4. :func:`insert_detections` writes the accepted hands into copies of the views, in the view's
   own left/right slot (the clip's left/right decision of :mod:`h2h.recovery.laterality` undone),
   and marks them (``ViewKeypoints.extra["hand_redetected"]``, (T, 2) for the left / right slot).
   The recovery is then fitted again on those views (:func:`h2h.recovery.pipeline.redetect_and_refit`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from h2h.artifacts import HAND_KEYPOINTS, KEYPOINT_NAMES, ViewKeypoints, hand_slice
from h2h.capture.video import decode_frames
from h2h.perception.hand_landmarks import INPUT_PX, HandCrops, HandLandmarkModel, hand_box_from_keypoints
from h2h.perception.worker import DetectionPool
from h2h.recovery.stack import Recovery

SIDES = ("left", "right")
_PALM = tuple(HAND_KEYPOINTS.index(n) for n in ("wrist", "index_mcp", "middle_mcp", "ring_mcp", "pinky_mcp"))
_MIDDLE_MCP = HAND_KEYPOINTS.index("middle_mcp")


class HandRequest(NamedTuple):
    """Look for the subject's ``side`` hand in ``camera``'s video frame ``frame_index``."""

    t: int  # output frame
    camera: str
    row: int  # row of the camera's ViewKeypoints
    frame_index: int  # decode index in the camera's video
    side: str  # the subject's side
    slot: str  # the view's own label of that hand (differs where the view's labels are swapped)
    uv_pred_px: np.ndarray  # (21, 2) the model's hand keypoints projected into the view
    palm_px: float  # palm length (wrist -> middle MCP) at the hand's depth [px]


class HandCandidate(NamedTuple):
    """A detected hand: (21, 2) full-image px, (21, 3) hand world landmarks [m] (NaN if none), score."""

    uv_px: np.ndarray
    world_m: np.ndarray
    score: float


#: A finder: one accepted candidate (or None) per request; ``accept(request, uv_px)`` is the gate.
Gate = Callable[[HandRequest, np.ndarray], bool]
Finder = Callable[[Sequence[HandRequest], Gate], list[HandCandidate | None]]


def missing_hand_requests(rec: Recovery, views: Mapping[str, ViewKeypoints]) -> list[HandRequest]:
    """Requests for every (frame, modelled hand) no view observed (step 1 of the module docstring)."""
    sk = rec.skeleton
    filled = sk.extra.get("model_filled")
    if filled is None or str(sk.extra.get("model_subject", "")) != "body":
        return []
    swapped = sk.extra["left_right_swapped"]  # (C, T)
    out: list[HandRequest] = []
    for side in (str(s) for s in np.atleast_1d(sk.extra["model_hands"])):
        hs = hand_slice(side)
        unseen = filled[:, hs.start + 1:hs.stop].all(1) & sk.valid[:, hs].all(1)  # the wrist is the arm's
        for t in np.flatnonzero(unseen):
            X = sk.positions_m[t, hs]  # (21, 3)
            palm_m = float(np.linalg.norm(X[_MIDDLE_MCP] - X[0]))
            for c, cam in enumerate(rec.cameras):
                row = int(rec.stack.row[c, t])
                if row < 0:
                    continue
                z = float(cam.world_to_cam(X[0])[2])
                uv = cam.project(X)
                W, H = cam.image_size
                if z <= 0 or not np.isfinite(uv).all() or not (0 <= uv[0, 0] < W and 0 <= uv[0, 1] < H):
                    continue
                slot = SIDES[1 - SIDES.index(side)] if swapped[c, t] else side
                index = int(views[cam.name].frame_index[row])
                palm_px = float(cam.K[0, 0]) * palm_m / z
                out.append(HandRequest(int(t), cam.name, row, index, side, slot, uv, palm_px))
    return out


def palm_gate(max_palm_error: float) -> Gate:
    """Accept a candidate whose palm points lie within ``max_palm_error`` palm lengths (median).
    A partial of a module function, so that it pickles (a :class:`DetectionPool` process runs it)."""
    return functools.partial(_palm_within, max_palm_error)


def _palm_within(max_palm_error: float, req: HandRequest, uv_px: np.ndarray) -> bool:
    e = palm_error(req, uv_px)
    return bool(np.isfinite(e) and e <= max_palm_error)


def palm_error(req: HandRequest, uv_px: np.ndarray) -> float:
    """Median palm-point distance from the prediction, in palm lengths (what :func:`palm_gate` tests)."""
    d = np.linalg.norm(np.asarray(uv_px)[list(_PALM)] - req.uv_pred_px[list(_PALM)], axis=-1)
    return float(np.median(d) / req.palm_px)


def video_hand_finder(videos: Mapping[str, str | os.PathLike], box_scales: Sequence[float] = (2.0, 2.6),
                      model_complexity: int = 1, stats: dict[str, float] | None = None,
                      crops: Mapping[str, HandCrops] | None = None,
                      pool: DetectionPool | None = None) -> Finder:
    """A :data:`Finder` on the exo videos: a request is run on the first pass's crop of its frame
    when one holds all its boxes (``crops``, per camera: :class:`h2h.perception.hand_landmarks.HandCrops`,
    the same landmarks as on the decoded frame); each view's other requested frames are decoded in
    one sweep, each from the last keyframe before it (:func:`h2h.capture.video.decode_frames`).
    ``pool``: :func:`find_hands` runs in one of its processes (they have MediaPipe loaded; this
    process may not have: ~0.5 CPU-s to import it), with only the crops the requests use."""

    def find(requests: Sequence[HandRequest], accept) -> list[HandCandidate | None]:
        if not requests:
            return []
        regions = [_kept_region(crops, r, box_scales, INPUT_PX) for r in requests]
        job = (dict(videos), list(requests), regions, accept, tuple(box_scales), model_complexity)
        out, counts = find_hands(*job) if pool is None else pool.run(find_hands, *job)
        if stats is not None:
            stats.update(counts)
        return out

    return find


def find_hands(videos: Mapping[str, str | os.PathLike], requests: Sequence[HandRequest],
               regions: Sequence[tuple[np.ndarray, tuple[int, int]] | None], accept: Gate,
               box_scales: Sequence[float], model_complexity: int) -> tuple[list[HandCandidate | None], dict]:
    """:func:`video_hand_finder`'s search: ``(one candidate or None per request, its counts)``. Each
    request runs the landmark model on its ``regions`` entry (a first-pass crop and its origin), or
    on its frame decoded from ``videos`` where that is None; box scales in order, until one's
    landmarks pass ``accept``."""
    out: list[HandCandidate | None] = [None] * len(requests)
    cpu = {"model_load": -time.process_time(), "landmark_model": 0.0}
    model = HandLandmarkModel(model_complexity, INPUT_PX)
    cpu["model_load"] += time.process_time()
    counts = {"calls": 0, "found": 0, "from_crops": 0}
    decoded = {"decoded": 0}

    def run(i: int, image: np.ndarray, origin: tuple[int, int]) -> None:
        t0 = time.process_time()
        for scale in box_scales:
            counts["calls"] += 1
            hit = model.detect(image, hand_box_from_keypoints(requests[i].uv_pred_px, scale), origin)
            if hit is None:
                continue
            counts["found"] += 1
            if accept(requests[i], hit[0]):
                out[i] = HandCandidate(*hit)
                break
        cpu["landmark_model"] += time.process_time() - t0

    try:
        to_decode = []
        for i, kept in enumerate(regions):
            if kept is None:
                to_decode.append(i)
                continue
            counts["from_crops"] += 1
            run(i, kept[0], kept[1])
        for cam in sorted({requests[i].camera for i in to_decode}):
            mine = [i for i in to_decode if requests[i].camera == cam]
            frames = sorted({requests[i].frame_index for i in mine})
            for index, rgb in decode_frames(videos[cam], frames, counts=decoded):
                for i in (i for i in mine if requests[i].frame_index == index):
                    run(i, rgb, (0, 0))
    finally:
        model.close()
    return out, dict(landmark_model_calls=counts["calls"], landmark_model_hands_found=counts["found"],
                     requests_from_crops=counts["from_crops"],
                     videos_decoded=len({requests[i].camera for i in to_decode}),
                     frames_decoded=decoded["decoded"],
                     cpu_s_model_load=cpu["model_load"], cpu_s_landmark_model=cpu["landmark_model"])


def _kept_region(crops: Mapping[str, HandCrops] | None, r: HandRequest, box_scales: Sequence[float],
                 input_px: int) -> tuple[np.ndarray, tuple[int, int]] | None:
    """The first pass's crop of the request's frame and view slot, if it holds every box it tries."""
    kept = crops.get(r.camera) if crops else None
    if kept is None:
        return None
    regions = [kept.region(r.frame_index, r.slot, hand_box_from_keypoints(r.uv_pred_px, s), input_px)
               for s in box_scales]
    return regions[0] if all(reg is not None for reg in regions) else None


def insert_detections(views: Mapping[str, ViewKeypoints], requests: Sequence[HandRequest],
                      found: Sequence[HandCandidate | None]) -> dict[str, ViewKeypoints]:
    """Copies of the views with the accepted hands written in (step 4 of the module docstring)."""
    out: dict[str, ViewKeypoints] = {}
    for name, v in views.items():
        hits = [(r, h) for r, h in zip(requests, found, strict=True) if h is not None and r.camera == name]
        if not hits:
            out[name] = v
            continue
        uv, conf, world = v.uv_px.copy(), v.confidence.copy(), v.world_landmarks_m.copy()
        marked = np.array(v.extra.get("hand_redetected", np.zeros((v.num_frames, 2), bool)), bool, copy=True)
        for r, h in hits:
            sl = hand_slice(r.slot)
            uv[r.row, sl] = h.uv_px
            conf[r.row, sl] = h.score
            body_wrist = world[r.row, KEYPOINT_NAMES.index(f"{r.slot}_wrist")]
            if np.isfinite(h.world_m).all() and np.isfinite(body_wrist).all():
                world[r.row, sl] = h.world_m - h.world_m[0] + body_wrist
            marked[r.row, SIDES.index(r.slot)] = True
        out[name] = dataclasses.replace(v, uv_px=uv, confidence=conf, world_landmarks_m=world,
                                        extra={**v.extra, "hand_redetected": marked})
    return out


def redetect_hands(
    rec: Recovery, views: Mapping[str, ViewKeypoints], find: Finder, max_palm_error: float
) -> tuple[dict[str, ViewKeypoints], list[HandRequest], dict[str, Any]]:
    """Steps 1-4: ``(views with the accepted hands, the requests, a report)``; views unchanged if none."""
    cpu0 = time.process_time()
    requests = missing_hand_requests(rec, views)
    stats: dict[str, Any] = {}
    found = find(requests, palm_gate(max_palm_error)) if requests else []
    any_found = any(h is not None for h in found)
    new_views = insert_detections(views, requests, found) if any_found else dict(views)
    hands = {(r.t, r.side) for r in requests}
    recovered = {(r.t, r.side) for r, h in zip(requests, found, strict=True) if h is not None}
    stats.update(
        hands_unseen=len(hands),
        view_frames_searched=len(requests),
        detections_accepted=int(sum(h is not None for h in found)),
        hands_recovered=len(recovered),
        frames_recovered={s: sorted(int(t) for t, side in recovered if side == s) for s in SIDES},
        frames_still_unseen={s: sorted(int(t) for t, side in hands - recovered if side == s) for s in SIDES},
        palm_error_accepted=[round(palm_error(r, h.uv_px), 3) for r, h in zip(requests, found, strict=True)
                             if h is not None],
        max_palm_error=max_palm_error,
        cpu_s_search=time.process_time() - cpu0,
    )
    return new_views, requests, stats
