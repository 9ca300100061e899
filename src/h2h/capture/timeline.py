"""Frame and time matching: nearest frames, frames within a tolerance, and streams on one clock.

Alignment (:func:`align_streams`): each stream ``s`` has frame times ``ts_s`` (seconds, its own
clock) and an offset ``o_s`` such that the frame's time on the common clock is ``ts_s + o_s``.
The output timeline is ``t_out = t0 + k / output_fps`` over the span covered by all streams (or
the union of the streams' own times when ``output_fps`` is None). For every output time the
nearest frame of each stream is chosen; if it is further than ``tolerance_s`` away the index is
``-1`` (a gap, reported as dropped). A stream frame chosen for two output times is reported as
duplicated; a frame chosen for none is reported as skipped.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from h2h.errors import UnknownNameError, VideoError


@dataclass(frozen=True)
class StreamAlignment:
    """Per-stream result of :func:`align_streams`.

    Attributes:
        index: (T,) int64 frame index for each output time, -1 where no frame is within tolerance.
        error_s: (T,) f64 |stream time + offset - t_out| [s] (NaN where ``index`` is -1).
        num_dropped: output times with no frame within tolerance.
        num_duplicated: output times that reuse a frame already used by the previous output time.
        num_skipped: stream frames (within the output span) used by no output time.
        gaps: list of ``(start_s, end_s)`` spans of output time with no frame.
    """

    index: np.ndarray
    error_s: np.ndarray
    num_dropped: int
    num_duplicated: int
    num_skipped: int
    gaps: list[tuple[float, float]] = field(default_factory=list)


@dataclass(frozen=True)
class Alignment:
    """Output timeline and per-stream frame indices (see :func:`align_streams`).

    Attributes:
        t_out: (T,) output times [s] on the common clock.
        fps: output rate [Hz].
        streams: ``{name: StreamAlignment}``.
        tolerance_s: the tolerance used [s].
    """

    t_out: np.ndarray
    fps: float
    streams: dict[str, StreamAlignment]
    tolerance_s: float

    def index(self, name: str) -> np.ndarray:
        """(T,) frame indices of stream ``name`` (-1 = none)."""
        if name not in self.streams:
            raise UnknownNameError("stream", name, self.streams)
        return self.streams[name].index

    def report(self) -> dict:
        """JSON-ready summary: frames, fps, and dropped/duplicated/skipped per stream."""
        return {
            "frames": int(self.t_out.size),
            "fps": float(self.fps),
            "tolerance_s": float(self.tolerance_s),
            "streams": {
                n: {
                    "dropped": s.num_dropped,
                    "duplicated": s.num_duplicated,
                    "skipped": s.num_skipped,
                    "max_error_ms": float(np.nanmax(s.error_s) * 1e3)
                    if np.isfinite(s.error_s).any()
                    else None,
                    "gaps_s": [list(g) for g in s.gaps],
                }
                for n, s in self.streams.items()
            },
        }


def nominal_fps(t_s: np.ndarray) -> float:
    """Frame rate [Hz] from timestamps: 1 / median frame interval (0 for < 2 frames)."""
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.size < 2:
        return 0.0
    dt = np.median(np.diff(t_s))
    return float(1.0 / dt) if dt > 0 else 0.0


def nearest_frame(frame_t_s: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """(T,) index of the frame time nearest to each query time (ties go to the earlier frame).

    Args:
        frame_t_s: (N,) sorted frame times [s], N >= 1.
        t_s: (T,) query times [s].
    """
    ft = np.asarray(frame_t_s, np.float64)
    t = np.asarray(t_s, np.float64)
    if ft.size == 1:
        return np.zeros(t.shape, np.int64)
    j = np.clip(np.searchsorted(ft, t), 1, ft.size - 1)
    return np.where(np.abs(t - ft[j - 1]) <= np.abs(ft[j] - t), j - 1, j).astype(np.int64)


def match_frames(t_s: np.ndarray, frame_t_s: np.ndarray, tolerance_s: float) -> np.ndarray:
    """(T,) index of the frame nearest to each time ``t_s`` within ``tolerance_s``, else -1.

    Args:
        t_s: (T,) query times [s].
        frame_t_s: (N,) sorted frame times [s] (N = 0 gives all -1).
        tolerance_s: largest accepted |frame time - query time| [s].
    """
    t_s = np.asarray(t_s, np.float64)
    ft = np.asarray(frame_t_s, np.float64)
    if ft.size == 0:
        return np.full(t_s.shape, -1, np.int64)
    best = nearest_frame(ft, t_s)
    return np.where(np.abs(ft[best] - t_s) <= tolerance_s, best, -1).astype(np.int64)


def align_streams(
    stream_timestamps: Mapping[str, np.ndarray],
    offsets_s: Mapping[str, float] | None = None,
    output_fps: float | None = None,
    tolerance_s: float | None = None,
    reference: str | None = None,
) -> Alignment:
    """Align several streams on one output timeline by nearest timestamp.

    Args:
        stream_timestamps: ``{name: (N_s,) increasing frame times [s]}`` on each stream's clock.
        offsets_s: ``{name: offset [s]}`` added to that stream's times (default 0).
        output_fps: output rate [Hz]; None = the ``reference`` stream's nominal rate.
        tolerance_s: max |frame time - output time| to accept a frame [s]; None = half an output
            frame period.
        reference: stream whose rate is the default output rate (default: the first stream).
            The ego stream should be passed here when there is one.

    Returns:
        :class:`Alignment`. The output span is the intersection of the streams' (offset) spans.

    Raises:
        VideoError: no streams, empty / non-increasing timestamps, or streams that do not overlap.
    """
    if not stream_timestamps:
        raise VideoError("align_streams: no streams given")
    offsets_s = dict(offsets_s or {})
    names = list(stream_timestamps)
    ref = names[0] if reference is None else reference
    if ref not in stream_timestamps:
        raise UnknownNameError("stream", ref, names)
    shifted: dict[str, np.ndarray] = {}
    for n in names:
        t = np.asarray(stream_timestamps[n], dtype=np.float64).reshape(-1)
        if t.size == 0 or not np.all(np.isfinite(t)):
            raise VideoError(f"stream {n!r}: empty or non-finite timestamps")
        if np.any(np.diff(t) <= 0):
            raise VideoError(f"stream {n!r}: timestamps are not strictly increasing")
        shifted[n] = t + float(offsets_s.get(n, 0.0))
    fps = float(output_fps) if output_fps else nominal_fps(shifted[ref])
    if fps <= 0:
        raise VideoError(f"stream {ref!r}: frame rate unknown (fewer than 2 frames); set output_fps")
    period = 1.0 / fps
    tol = 0.5 * period if tolerance_s is None else float(tolerance_s)
    # Span covered by every stream (with half a frame of slack at each end).
    t0 = max(shifted[n][0] for n in names)
    t1 = min(shifted[n][-1] for n in names)
    if t1 < t0 - tol:
        spans = ", ".join(f"{n}: [{shifted[n][0]:.3f}, {shifted[n][-1]:.3f}]s" for n in names)
        raise VideoError(f"streams do not overlap in time ({spans}); check the offsets_s")
    n_out = max(int(np.floor((t1 - t0) / period + 1e-6)) + 1, 1)
    t_out = t0 + np.arange(n_out) * period  # (T,)
    out: dict[str, StreamAlignment] = {}
    for n in names:
        t = shifted[n]
        index = match_frames(t_out, t, tol + 1e-9)
        ok = index >= 0
        err = np.where(ok, np.abs(t[np.maximum(index, 0)] - t_out), np.nan)
        used = index[ok]
        dup = int(np.sum((index[1:] >= 0) & (index[1:] == index[:-1])))
        in_span = (t >= t_out[0] - tol) & (t <= t_out[-1] + tol)
        skipped = int(in_span.sum() - np.unique(used).size)
        gaps = []
        miss = ~ok
        k = 0
        while k < n_out:
            if miss[k]:
                k2 = k
                while k2 + 1 < n_out and miss[k2 + 1]:
                    k2 += 1
                gaps.append((float(t_out[k]), float(t_out[k2])))
                k = k2 + 1
            else:
                k += 1
        out[n] = StreamAlignment(index, err, int(miss.sum()), dup, max(skipped, 0), gaps)
    return Alignment(t_out, fps, out, tol)
