"""Implementation of :func:`h2h.perception.detect.detect_view` (see there for the contract)."""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable

import numpy as np

from h2h.artifacts import ViewKeypoints, keypoint_index
from h2h.artifacts.view_keypoints import NUM_KEYPOINTS
from h2h.errors import NoPersonFoundError, PerceptionError
from h2h.native_log import quiet_native_logs
from h2h.perception.backend import Box
from h2h.perception.config import Frame, PerceptionConfig, check_rgb_frame
from h2h.perception.hand_landmarks import HandCrops
from h2h.perception.mask import PersonMasker, mask_from_probability, reject_outside_mask
from h2h.perception.registry import backend_options, make_backend
from h2h.perception.tracking import DemonstratorTracker, PersonFinder, choose_demonstrator


def run_view(
    frames: Iterable[Frame],
    camera: str,
    image_size: tuple[int, int],
    cfg: PerceptionConfig,
    timings: dict[str, float] | None = None,
    require_person: bool = True,
    hand_crops: HandCrops | None = None,
) -> ViewKeypoints:
    """Run the pipeline; MediaPipe graphs are closed however it ends.

    Their native log lines, some written by graph threads between calls, are hidden for the
    models' whole life (:func:`h2h.native_log.quiet_native_logs`; ``--verbose`` shows them).
    """
    resources: list = []
    with quiet_native_logs():
        try:
            return _run_view(frames, camera, image_size, cfg, timings, require_person, resources, hand_crops)
        finally:
            for r in resources:
                r.close()


def _run_view(  # noqa: C901 - the per-frame detector loop; tracker, masker and timings are its state
    frames: Iterable[Frame],
    camera: str,
    image_size: tuple[int, int],
    cfg: PerceptionConfig,
    timings: dict[str, float] | None,
    require_person: bool,
    resources: list,
    hand_crops: HandCrops | None = None,
) -> ViewKeypoints:
    W, H = int(image_size[0]), int(image_size[1])
    t_all = time.perf_counter()
    tm = {"decode_wait": 0.0, "track": 0.0, "pose": 0.0, "hands": 0.0, "mask": 0.0}
    it = iter(frames)
    t0 = time.perf_counter()
    buffer = list(itertools.islice(it, max(1, cfg.acquire_window)))
    tm["decode_wait"] += time.perf_counter() - t0
    if not buffer:
        raise PerceptionError(f"camera {camera!r}: no frames to detect keypoints in")

    backend = make_backend(cfg.backend, **backend_options(cfg))
    resources.append(backend)
    finder: PersonFinder | None = None
    masker: PersonMasker | None = None  # selfie segmentation, made on first use

    def person_mask(frame_index: int, rgb: np.ndarray, det, anchor: tuple[float, float]):
        nonlocal masker
        r_px = max(cfg.mask_dilate_px, cfg.mask_dilate_frac_value * tracker.box.height)
        if cfg.mask_source == "pose" and det.person_mask is not None:
            prob, roi = det.person_mask
            return mask_from_probability(prob, roi, cfg.mask_threshold_value, r_px, anchor, frame_index)
        if masker is None:  # selfie source, or a backend without its own segmentation
            masker = PersonMasker(
                cfg.mask_every_n,
                cfg.mask_input_px,
                cfg.mask_threshold_value,
                cfg.mask_dilate_px,
                cfg.mask_dilate_frac_value,
            )
            resources.append(masker)
        return masker.update(frame_index, rgb, tracker.roi(), anchor, tracker.box.height)

    seed = Box(*cfg.seed_box_xyxy) if cfg.seed_box_xyxy is not None else None

    def find(rgb: np.ndarray, tiles: list[int] | None = None) -> list[Box]:
        nonlocal finder
        if finder is None:
            finder = PersonFinder(tiles=cfg.finder_tiles, min_height_px=cfg.finder_min_height * H)
        return finder.find(rgb, tiles)

    # --- acquisition: choose the demonstrator on a few of the first frames
    t0 = time.perf_counter()
    picks = sorted(set(np.linspace(0, len(buffer) - 1, max(1, cfg.acquire_frames)).round().astype(int)))
    for i in picks:
        check_rgb_frame(buffer[i][2], buffer[i][0], camera, H, W)
    frames_boxes = []
    tiles = None  # all tiles on the first frame; later frames only those where it found somebody
    for i in picks:
        frames_boxes.append(find(buffer[i][2], tiles))
        tiles = finder.tiles_with_people if tiles is None else tiles
    chosen, tracks = choose_demonstrator(frames_boxes, W, H, seed)
    tracker = (
        DemonstratorTracker(chosen.boxes[0], W, H, cfg.crop_scale, cfg.max_center_jump)
        if chosen is not None
        else None
    )
    tm["track"] += time.perf_counter() - t0

    idx, ts, uv, conf, world, box, status, reason, rejected = ([] for _ in range(9))
    nan_uv = np.full((NUM_KEYPOINTS, 2), np.nan, np.float32)
    nan_w = np.full((NUM_KEYPOINTS, 3), np.nan, np.float32)
    zero_c = np.zeros(NUM_KEYPOINTS, np.float32)
    no_rej = np.zeros(NUM_KEYPOINTS, bool)
    nan_box = np.full(4, np.nan, np.float32)

    def record_missing(frame_index: int, t: float, st: str, why: str) -> None:
        idx.append(frame_index)
        ts.append(t)
        uv.append(nan_uv)
        conf.append(zero_c)
        world.append(nan_w)
        box.append(nan_box)
        status.append(st)
        reason.append(why)
        rejected.append(no_rej)

    def try_reacquire(rgb: np.ndarray) -> None:
        nonlocal tracker
        t0 = time.perf_counter()
        candidates = find(rgb)
        if tracker is None:
            tr, _ = choose_demonstrator([candidates], W, H, seed)
            if tr is not None:
                tracker = DemonstratorTracker(tr.boxes[0], W, H, cfg.crop_scale, cfg.max_center_jump)
        else:
            b = tracker.reacquire(candidates)
            if b is not None:
                tracker.misses = 0
                tracker.box = b
                backend.reset()
        tm["track"] += time.perf_counter() - t0

    def due_for_search(misses: int) -> bool:
        """Search the whole frame after ``reacquire_after`` misses, then every ``reacquire_every``."""
        k = misses - cfg.reacquire_after
        return k >= 0 and k % max(1, cfg.reacquire_every) == 0

    stream = itertools.chain(buffer, it)
    n = 0
    while True:
        t0 = time.perf_counter()
        item = next(stream, None)
        tm["decode_wait"] += time.perf_counter() - t0
        if item is None:
            break
        frame_index, t, rgb = item
        check_rgb_frame(rgb, frame_index, camera, H, W)
        n += 1
        if tracker is None:
            if n % cfg.reacquire_every == 0:
                try_reacquire(rgb)
            record_missing(frame_index, t, "no_person", "no person found in the view")
            continue
        roi = tracker.roi()
        pose_t, hands_t = backend.timings["pose"], backend.timings["hands"]
        det = backend.detect(rgb, roi)
        tm["pose"] += backend.timings["pose"] - pose_t
        tm["hands"] += backend.timings["hands"] - hands_t
        if not det.found or det.box_xyxy is None:
            tracker.miss()
            record_missing(frame_index, t, "no_person", "no body found in the demonstrator crop")
            if due_for_search(tracker.misses):
                try_reacquire(rgb)
            continue
        dbox = Box(*(float(v) for v in det.box_xyxy))
        if not tracker.matches(dbox):
            tracker.miss()
            if tracker.misses == 1:  # MediaPipe locked onto someone else: make it search again
                backend.reset()
            record_missing(
                frame_index, t, "lost", "the detected person is not the tracked demonstrator (identity jump)"
            )
            if due_for_search(tracker.misses):
                try_reacquire(rgb)
            continue
        tracker.accept(dbox)
        det = drop_outside_image(det, W, H)
        rej = no_rej
        st, why = "ok", ""
        if cfg.mask:
            t0 = time.perf_counter()
            anchor = torso_anchor(det.uv_px, det.confidence, dbox)
            pm = person_mask(frame_index, rgb, det, anchor)
            res = reject_outside_mask(det, pm, anchor)
            det, rej = res.detection, res.rejected
            if res.frame_rejected:
                st, why = (
                    "rejected_by_mask",
                    "most torso keypoints (shoulders, hips) fall outside the demonstrator's person mask",
                )
            tm["mask"] += time.perf_counter() - t0
        if hand_crops is not None:
            hand_crops.keep(frame_index, rgb, det.uv_px, det.confidence)
        idx.append(frame_index)
        ts.append(t)
        uv.append(det.uv_px)
        conf.append(det.confidence)
        world.append(det.world_landmarks_m)
        box.append(dbox.as_array())
        status.append(st)
        reason.append(why)
        rejected.append(rej)

    if require_person and not any(s == "ok" for s in status):
        raise NoPersonFoundError(
            f"camera {camera!r}: no demonstrator found in any of {n} frames; check that the person is in "
            "view or give a seed box (PerceptionConfig.seed_box_xyxy)"
        )
    vk = ViewKeypoints(
        camera=camera,
        image_size=(W, H),
        frame_index=np.array(idx, np.int64),
        timestamps_s=np.array(ts, np.float64),
        uv_px=np.stack(uv),  # (T, K, 2)
        confidence=np.stack(conf),  # (T, K)
        world_landmarks_m=np.stack(world),  # (T, K, 3)
        box_xyxy=np.stack(box),  # (T, 4)
        status=np.array(status, dtype=str),
        status_reason=np.array(reason, dtype=str),
        rejected_by_mask=np.stack(rejected),  # (T, K)
        source=cfg.backend,
        extra={"candidate_tracks_xyxy": _tracks_array(tracks)},
    )
    if timings is not None:
        tm["total"] = time.perf_counter() - t_all
        tm["frames"] = float(n)
        timings.update(tm)
    return vk


def drop_outside_image(det, width: int, height: int):
    """Keypoints MediaPipe extrapolated outside the image become missing (confidence 0, uv NaN)."""
    u, v = det.uv_px[:, 0], det.uv_px[:, 1]
    with np.errstate(invalid="ignore"):
        out = (det.confidence > 0) & ((u < 0) | (u > width - 1) | (v < 0) | (v > height - 1))
    if not out.any():
        return det
    uv, conf = det.uv_px.copy(), det.confidence.copy()
    uv[out] = np.nan
    conf[out] = 0.0
    return det._replace(uv_px=uv, confidence=conf)


def torso_anchor(uv_px: np.ndarray, confidence: np.ndarray, box: Box) -> tuple[float, float]:
    """Mean of the detected shoulders and hips (px), the point masks are propagated with.

    The torso moves with the person while arms and legs swing, so it is a better anchor than the
    box centre; falls back to the box centre when no torso keypoint is detected.
    """

    ids = [keypoint_index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")]
    ok = [i for i in ids if confidence[i] > 0]
    if not ok:
        return box.center
    c = uv_px[ok].mean(axis=0)
    return (float(c[0]), float(c[1]))


def _tracks_array(tracks) -> np.ndarray:
    """(N, 5) first box and score of each candidate track found at acquisition (best first)."""
    if not tracks:
        return np.zeros((0, 5), np.float32)
    return np.array([list(t.boxes[0]) + [t.score] for t in tracks], np.float32)
