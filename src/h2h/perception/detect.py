"""Per-view perception pipeline: track the demonstrator, detect 2D keypoints, mask-check them.

``detect_view(frames, camera, image_size, config) -> ViewKeypoints`` is the one entry point.
It is a plain function of picklable arguments, so recovery can run each view in its own
process (``concurrent.futures.ProcessPoolExecutor``) with a frame iterator created inside
the worker.

Per frame::

    roi      = tracker.roi()                      # demonstrator box from the last frames, expanded
    det      = backend.detect(rgb, roi)           # body + hands (+ hand refinement on wrist crops)
    accepted = tracker.update(det)                # identity check: the detection must match the track
    mask     = masker.mask(rgb, roi) every N      # person mask on a small crop, reused in between
    det      = reject_outside_mask(det, mask)     # keypoints outside the mask get confidence 0
"""

from __future__ import annotations

from collections.abc import Iterable

from h2h.artifacts import ViewKeypoints
from h2h.perception._pipeline import run_view
from h2h.perception.config import Frame, PerceptionConfig
from h2h.perception.hand_landmarks import HandCrops
from h2h.perception.hands_only import detect_hands_view


def detect_view(
    frames: Iterable[Frame],
    camera: str,
    image_size: tuple[int, int],
    config: PerceptionConfig | None = None,
    timings: dict[str, float] | None = None,
    require_person: bool = True,
    hand_crops: HandCrops | None = None,
) -> ViewKeypoints:
    """Detect the demonstrator's 57 keypoints in every frame of one view.

    Args:
        frames: iterable of ``(frame_index, timestamp_s, rgb)`` with ``rgb`` (H, W, 3) uint8 RGB.
        camera: camera name (stored in the result).
        image_size: ``(width, height)`` in pixels; every frame must have this size.
        config: options; defaults to :class:`PerceptionConfig()`.
        timings: if given, filled with total seconds per component (``decode_wait``: time spent
            pulling frames from ``frames``; ``track``, ``pose``, ``hands``, ``mask``, ``total``)
            and ``frames``.
        require_person: raise :class:`NoPersonFoundError` when no frame has the demonstrator;
            with False such a view is returned with every status ``no_person``.
        hand_crops: if given (body subject), filled with the image around each pose wrist whose
            hand was not found, for the second hand pass of recovery (:mod:`h2h.recovery.redetect`),
            which then need not decode those frames again.

    Returns:
        :class:`ViewKeypoints` with one row per input frame, in input order.

    Raises:
        NoPersonFoundError: no person was found in any frame of the view (``require_person``).
        PerceptionError: a frame has the wrong size or dtype.
    """
    config = config or PerceptionConfig()
    if config.subject == "hands":
        return detect_hands_view(frames, camera, image_size, timings=timings, require_hand=require_person)
    return run_view(frames, camera, image_size, config, timings, require_person, hand_crops)
