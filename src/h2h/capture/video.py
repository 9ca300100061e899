"""Video probing and decoding with PyAV, and time alignment of several streams.

Frame times always come from presentation timestamps (``frame.pts * time_base``), never from
``index / fps``, so variable-rate and dropped-frame videos keep their true timing.

Alignment (:func:`align_streams`): each stream ``s`` has frame times ``ts_s`` (seconds, its own
clock) and an offset ``o_s`` such that the frame's time on the common clock is ``ts_s + o_s``.
The output timeline is ``t_out = t0 + k / output_fps`` over the span covered by all streams (or
the union of the streams' own times when ``output_fps`` is None). For every output time the
nearest frame of each stream is chosen; if it is further than ``tolerance_s`` away the index is
``-1`` (a gap, reported as dropped). A stream frame chosen for two output times is reported as
duplicated; a frame chosen for none is reported as skipped.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.atomic import atomic_path
from h2h.errors import UnknownNameError, VideoError


class VideoInfo(NamedTuple):
    """What :func:`probe` reports about a video's first video stream.

    Attributes:
        path: the file.
        fps: average frame rate [Hz] (from the container; 0 when unknown).
        num_frames: frame count from the container (0 when the container does not say).
        width: decoded frame width [px] (after rotation metadata, if any).
        height: decoded frame height [px].
        codec: codec name, e.g. ``"h264"``, ``"vp9"``.
        duration: duration [s] (0 when unknown).
        rotation_deg: display rotation from the stream metadata [deg] (0 when none). Frames are
            returned as stored; a non-zero value is reported so callers can decide.
    """

    path: Path
    fps: float
    num_frames: int
    width: int
    height: int
    codec: str
    duration: float
    rotation_deg: float = 0.0


def _open(path: str | os.PathLike):
    import av

    path = Path(path)
    if not path.is_file():
        raise VideoError(f"video file not found: {path}")
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise VideoError(f"{path}: cannot open as a video ({exc})") from exc
    if not container.streams.video:
        container.close()
        raise VideoError(f"{path}: has no video stream")
    return container


def _rotation_deg(stream, frame=None) -> float:
    """Display rotation [deg]: the decoded frame's display matrix (PyAV >= 14), else metadata."""
    rot = getattr(frame, "rotation", None) if frame is not None else None
    if rot:
        return float(rot)
    meta = stream.metadata.get("rotate") if stream.metadata else None
    try:
        return float(meta) if meta is not None else 0.0
    except ValueError:
        return 0.0


def probe(path: str | os.PathLike, decode_check: bool = True) -> VideoInfo:
    """Read a video's stream properties (and decode its first frame when ``decode_check``).

    Args:
        path: video file.
        decode_check: also decode the first frame, so a file with a valid header but broken
            data is rejected here.

    Raises:
        VideoError: the file is missing, not a video, or its first frame does not decode.
    """
    import av

    path = Path(path)
    container = _open(path)
    try:
        s = container.streams.video[0]
        fps = float(s.average_rate) if s.average_rate else (float(s.guessed_rate) if s.guessed_rate else 0.0)
        if s.duration is not None and s.time_base is not None:
            duration = float(s.duration * s.time_base)
        elif container.duration is not None:
            duration = container.duration / 1_000_000
        else:
            duration = 0.0
        width, height = int(s.codec_context.width), int(s.codec_context.height)
        codec = s.codec_context.name
        frame = None
        if decode_check:
            try:
                frame = next(container.decode(s))
            except StopIteration:
                raise VideoError(f"{path}: the video stream contains no decodable frame") from None
            except (av.FFmpegError, ValueError) as exc:
                raise VideoError(f"{path}: the first frame does not decode ({exc})") from exc
            width, height = frame.width, frame.height
        if width <= 0 or height <= 0:
            raise VideoError(f"{path}: frame size unknown ({width}x{height})")
        return VideoInfo(
            path, fps, int(s.frames or 0), width, height, codec, duration, _rotation_deg(s, frame)
        )
    finally:
        container.close()


class VideoReader:
    """Decode a video once, in order, yielding ``(frame_index, pts_s, rgb)``.

    ``rgb`` is a (H, W, 3) uint8 array. ``pts_s`` is the presentation time in seconds relative
    to the stream's start time. Decoding uses PyAV with ``thread_type = "AUTO"``. Iterating a
    second time raises :class:`VideoError` (decode-once semantics: read what you need in one pass).

    Example::

        with VideoReader("cam01.mp4") as reader:
            for i, t_s, rgb in reader:
                ...
    """

    def __init__(self, path: str | os.PathLike, threads: int = 0, format: str = "rgb24"):
        """Open the file.

        Args:
            path: video file.
            threads: decoder threads (0 = FFmpeg's choice; use 1-2 per process when several
                processes decode in parallel).
            format: pixel format of the yielded arrays: ``"rgb24"`` (H, W, 3), ``"bgr24"``
                (H, W, 3, for OpenCV) or ``"gray"`` (H, W).
        """
        if format not in ("rgb24", "bgr24", "gray"):
            raise UnknownNameError("pixel format", format, ("rgb24", "bgr24", "gray"))
        self.format = format
        self.path = Path(path)
        self.info = probe(self.path, decode_check=False)
        self._threads = threads
        self._consumed = False
        self._container = None

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release the decoder."""
        if self._container is not None:
            self._container.close()
            self._container = None

    def __iter__(self) -> Iterator[tuple[int, float, np.ndarray]]:
        import av

        if self._consumed:
            raise VideoError(f"{self.path}: VideoReader iterates once; open a new reader to decode again")
        self._consumed = True
        self._container = _open(self.path)
        s = self._container.streams.video[0]
        s.thread_type = "AUTO"
        if self._threads:
            s.codec_context.thread_count = self._threads
        tb = float(s.time_base) if s.time_base else 0.0
        start = s.start_time or 0
        fps = self.info.fps or 30.0
        index = 0
        last_t = -np.inf
        try:
            for frame in self._container.decode(s):
                if frame.pts is not None and tb > 0:
                    t_s = (frame.pts - start) * tb
                else:  # no timestamps at all: fall back on the nominal rate, explicitly
                    t_s = index / fps
                if t_s <= last_t:
                    raise VideoError(
                        f"{self.path}: presentation timestamps are not increasing at frame {index} "
                        f"({t_s:.6f}s after {last_t:.6f}s); remux the video (ffmpeg -i in -c copy out.mp4)"
                    )
                last_t = t_s
                yield index, float(t_s), frame.to_ndarray(format=self.format)
                index += 1
        except (av.FFmpegError, ValueError) as exc:
            raise VideoError(f"{self.path}: decoding failed at frame {index} ({exc})") from exc
        finally:
            self.close()
        if index == 0:
            raise VideoError(f"{self.path}: the video stream contains no decodable frame")


def timestamps(path: str | os.PathLike) -> np.ndarray:
    """(N,) presentation times [s] of every frame, relative to the stream start.

    Demuxes packets only (no decoding) and sorts their pts, so it is fast.

    Raises:
        VideoError: the file cannot be opened or has no timestamped packets.
    """
    import av

    path = Path(path)
    container = _open(path)
    try:
        s = container.streams.video[0]
        tb = float(s.time_base) if s.time_base else 0.0
        start = s.start_time or 0
        pts = [p.pts for p in container.demux(s) if p.pts is not None and p.size > 0]
    except (av.FFmpegError, ValueError) as exc:
        raise VideoError(f"{path}: cannot read packets ({exc})") from exc
    finally:
        container.close()
    if not pts or tb <= 0:
        raise VideoError(
            f"{path}: no presentation timestamps; remux the video (ffmpeg -i in -c copy out.mp4)"
        )
    t = (np.sort(np.asarray(pts, dtype=np.int64)) - start) * tb
    if np.any(np.diff(t) <= 0):
        raise VideoError(f"{path}: duplicate presentation timestamps; remux the video")
    return t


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
        nearest = nearest_frame(t, t_out)
        err = np.abs(t[nearest] - t_out)
        ok = err <= tol + 1e-9
        index = np.where(ok, nearest, -1)
        err = np.where(ok, err, np.nan)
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


def encode_mp4(
    path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float, crf: int = 23, preset: str = "veryfast"
) -> tuple[Path, int, tuple[int, int]]:
    """Encode RGB uint8 frames (all the same size) to an H.264 MP4, atomically.

    Odd sizes are padded by one pixel (yuv420p needs even sizes). Returns ``(path, n, (w, h))``.
    """
    import av

    path = Path(path)
    n, size = 0, (0, 0)
    with atomic_path(path, suffix=".mp4") as tmp:
        container = av.open(str(tmp), mode="w")
        try:
            stream = None
            for rgb in frames:
                rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
                h, w = rgb.shape[:2]
                if h % 2 or w % 2:
                    rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
                    h, w = rgb.shape[:2]
                if stream is None:
                    stream = container.add_stream(
                        "libx264", rate=Fraction(float(fps)).limit_denominator(1001)
                    )
                    stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
                    stream.options = {"crf": str(crf), "preset": preset}
                    size = (w, h)
                elif (w, h) != size:
                    raise VideoError(f"frame {n} is {w}x{h}, the video is {size[0]}x{size[1]}")
                for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                    container.mux(packet)
                n += 1
            if stream is None:
                raise VideoError(f"no frames to write to {path}")
            for packet in stream.encode():
                container.mux(packet)
        finally:
            container.close()
    return path, n, size


def write_synthetic_video(
    path: str | os.PathLike,
    frame_pts: np.ndarray | int,
    width: int = 64,
    height: int = 48,
    rate: int = 30,
    codec: str = "mpeg4",
    frames_rgb: np.ndarray | None = None,
    rotation_deg: float = 0.0,
) -> Path:
    """SYNTHETIC: write a small test video with chosen presentation timestamps.

    Args:
        path: output file (the container is picked from its suffix, e.g. ``.mp4``).
        frame_pts: (N,) increasing integer pts in units of ``1/rate`` s (gaps = dropped
            frames), or a frame count N for ``0..N-1``.
        width, height: frame size [px] (even numbers for yuv420p).
        rate: time base denominator and nominal rate [Hz].
        codec: FFmpeg encoder name.
        frames_rgb: optional (N, H, W, 3) uint8 frames; default: frame ``i`` is uniform gray
            ``(20 i) mod 256`` with a white square whose column encodes ``i``.
        rotation_deg: display rotation written into the stream (0 = none).

    Returns:
        ``path``.
    """
    import av

    pts = np.arange(frame_pts) if np.isscalar(frame_pts) else np.asarray(frame_pts, dtype=np.int64)
    path = Path(path)
    with atomic_path(path) as tmp:
        container = av.open(str(tmp), "w")
        try:
            stream = container.add_stream(codec, rate=rate)
            stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
            stream.time_base = Fraction(1, rate)
            if rotation_deg:
                stream.set_display_rotation(rotation_deg)
            for i, p in enumerate(pts):
                if frames_rgb is not None:
                    img = np.ascontiguousarray(frames_rgb[i], dtype=np.uint8)
                else:
                    img = np.full((height, width, 3), (20 * i) % 256, np.uint8)
                    x = (4 * i) % max(width - 4, 1)
                    img[: height // 4, x : x + 4] = 255
                frame = av.VideoFrame.from_ndarray(img, format="rgb24")
                frame.pts = int(p)
                frame.time_base = Fraction(1, rate)
                for pkt in stream.encode(frame):
                    container.mux(pkt)
            for pkt in stream.encode():
                container.mux(pkt)
        finally:
            container.close()
    return path
