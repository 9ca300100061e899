"""Progress of an offline retargeting run, counted in frames.

Every stage of :func:`h2h.retarget.retargeter.retarget_skeleton` is batched over all ``T`` frames
(one LM call solves every frame), so there is no per-frame step to count inside a stage. Instead,
when a stage finishes, the callback is told ``round(T * share)`` frames, ``share`` being the part
of the run's CPU time spent up to the end of that stage (:data:`OFFLINE_SHARE`). The count is
monotone, ends at ``T`` exactly when the labels are built, and never runs ahead of the stages.
"""

from __future__ import annotations

from collections.abc import Callable

FrameProgress = Callable[[int], None]  # frames done so far, 0..T

# Cumulative share of the CPU time of retarget_skeleton at the end of each stage (measured with
# time.process_time on a 600-frame synthetic round-trip clip, both bundled robots within 3 %):
# targets + calibration, coarse seed (cold solve of every stride-th frame + interpolation), the
# solve of every frame, give-way + smoothing + guard, diagnostics + statuses.
OFFLINE_SHARE = {"targets": 0.06, "seed": 0.37, "solve": 0.82, "smooth": 0.90, "status": 1.0}


class StageProgress:
    """Tells ``progress`` the frames done as stages finish (``None``: does nothing)."""

    __slots__ = ("_progress", "_T", "_done")

    def __init__(self, progress: FrameProgress | None, T: int):
        self._progress, self._T, self._done = progress, int(T), 0

    def share(self, share: float) -> None:
        """``share`` (0..1) of the run is done: report ``round(T * share)`` frames if that is more."""
        if self._progress is None:
            return
        n = min(self._T, round(self._T * share))
        if n > self._done:
            self._done = n
            self._progress(n)

    def stage(self, name: str) -> None:
        """Stage ``name`` of :data:`OFFLINE_SHARE` is done."""
        self.share(OFFLINE_SHARE[name])
