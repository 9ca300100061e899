"""Video I/O with PyAV: probing, decoding in order, random access by time, and H.264 encoding.

Frame times always come from presentation timestamps (``frame.pts * time_base``), never from
``index / fps``, so variable-rate and dropped-frame videos keep their true timing. Matching
frames of several streams in time is :mod:`h2h.capture.timeline`.
"""

from __future__ import annotations

import bisect
import os
from collections.abc import Callable, Iterable, Iterator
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
                processes decode in parallel); also the pixel-format conversion's threads when
                given (1: no threads at all, the least CPU per frame).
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
                yield index, float(t_s), frame.to_ndarray(format=self.format, threads=self._threads)
                index += 1
        except (av.FFmpegError, ValueError) as exc:
            raise VideoError(f"{self.path}: decoding failed at frame {index} ({exc})") from exc
        finally:
            self.close()
        if index == 0:
            raise VideoError(f"{self.path}: the video stream contains no decodable frame")


def decode_all(path: str | os.PathLike, threads: int = 0) -> int:
    """Decode every frame of the first video stream (no pixel conversion); returns the count.

    Slower than :func:`probe` (which decodes one frame) but catches a file that is corrupted or
    cut mid-stream, which a probe and the packet timestamps do not see.

    Raises:
        VideoError: naming the first frame that does not decode.
    """
    import av

    container = _open(path)
    n = 0
    try:
        s = container.streams.video[0]
        s.thread_type = "AUTO"
        if threads:
            s.codec_context.thread_count = threads
        for _ in container.decode(s):
            n += 1
    except (av.FFmpegError, ValueError) as exc:
        raise VideoError(f"{path}: decoding failed at frame {n} ({exc})") from exc
    finally:
        container.close()
    if n == 0:
        raise VideoError(f"{path}: the video stream contains no decodable frame")
    return n


def decode_frames(path: str | os.PathLike, indices, threads: int = 1,
                  counts: dict[str, int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(index, rgb)`` for the frames ``indices`` (presentation order, as :class:`VideoReader`
    counts them), in increasing order.

    Each wanted frame is decoded from the last keyframe at or before it (one seek per run of wanted
    frames that a keyframe separates from the last one decoded), so a late frame costs at most the
    frames since its keyframe, not the whole video before it. Frames are matched by their
    presentation timestamps. The frames decoded on the way are never converted to RGB (the
    conversion is ~40 % of a 1080x1920 frame's decode CPU). ``counts["decoded"]`` (when given) is
    increased by the number of frames decoded.

    Raises:
        VideoError: the file does not decode, or has fewer frames than the last one asked for.
    """
    import av

    wanted = sorted({int(i) for i in indices})
    if not wanted:
        return
    counts = {} if counts is None else counts
    counts.setdefault("decoded", 0)
    container = _open(path)
    try:
        s = container.streams.video[0]
        if threads:
            s.codec_context.thread_count = threads
        pts, key_pts = _packet_times(container, s)
        if wanted[-1] >= len(pts):
            raise VideoError(f"{path}: the video has {len(pts)} frames; frame {wanted[-1]} was asked for")
        index_of = {p: i for i, p in enumerate(pts)}
        k = 0
        while k < len(wanted):
            start = _key_before(key_pts, pts[wanted[k]], pts[0])
            container.seek(int(start), stream=s, backward=True, any_frame=False)
            for frame in container.decode(s):
                counts["decoded"] += 1
                i = index_of.get(frame.pts, -1)
                if i < wanted[k]:
                    continue
                if i > wanted[k]:
                    raise VideoError(f"{path}: frame {wanted[k]} did not decode after a seek to its keyframe")
                yield i, frame.to_ndarray(format="rgb24", threads=threads)
                k += 1
                if k == len(wanted) or _key_before(key_pts, pts[wanted[k]], pts[0]) > frame.pts:
                    break  # done, or a later keyframe is nearer the next wanted frame: seek there
            else:
                if k < len(wanted):
                    raise VideoError(f"{path}: the video ends before frame {wanted[k]}")
    except (av.FFmpegError, ValueError) as exc:
        near = wanted[min(k, len(wanted) - 1)]
        raise VideoError(f"{path}: decoding failed near frame {near} ({exc})") from exc
    finally:
        container.close()


def _packet_times(container, stream) -> tuple[list[int], list[int]]:
    """Sorted presentation times of all frames and of the keyframes, in ``stream.time_base`` units
    (packets demuxed, nothing decoded)."""
    pts, key = [], []
    for p in container.demux(stream):
        if p.pts is None or p.size == 0:
            continue
        pts.append(int(p.pts))
        if p.is_keyframe:
            key.append(int(p.pts))
    if not pts:
        raise VideoError(
            f"{container.name}: no presentation timestamps; remux the video (ffmpeg -i in -c copy out.mp4)")
    return sorted(pts), sorted(key)


def _key_before(key_pts: list[int], t: int, first: int) -> int:
    """The last keyframe time <= ``t`` (``first`` when none)."""
    j = bisect.bisect_right(key_pts, t)
    return key_pts[j - 1] if j else first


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


def encode_mp4(
    path: str | os.PathLike,
    frames: Iterable[np.ndarray],
    fps: float,
    crf: int = 23,
    preset: str = "veryfast",
    *,
    codec: str = "libx264",
    gop: int | None = None,
    b_frames: int | None = None,
    size: tuple[int, int] | None = None,
    on_frame: Callable[[int, np.ndarray], None] | None = None,
) -> tuple[Path, int, tuple[int, int]]:
    """Encode RGB uint8 frames (all the same size) to an H.264 MP4, atomically; frame k at k / fps.

    Args:
        path: output file (``.mp4``).
        frames: (H, W, 3) uint8 RGB frames.
        fps: frame rate [Hz].
        crf, preset: x264 quality and speed.
        codec: FFmpeg encoder name.
        gop: keyframe interval [frames] (None: the encoder's default).
        b_frames: number of B-frames (None: the encoder's default; 0 for exact random access).
        size: ``(width, height)`` every frame must have; None: the first frame's size, odd sizes
            padded by one pixel (yuv420p needs even sizes).
        on_frame: optional ``on_frame(k, rgb)`` called with each frame before it is encoded.

    Returns:
        ``(path, n, (w, h))``.

    Raises:
        VideoError: a frame of another size or dtype, or no frames at all.
    """
    import av

    path = Path(path)
    rate = Fraction(float(fps)).limit_denominator(1001)
    options = {"crf": str(crf), "preset": preset}
    if gop is not None:
        options["g"] = str(gop)
    if b_frames is not None:
        options["bf"] = str(b_frames)
    n, required = 0, size
    with atomic_path(path, suffix=".mp4") as tmp:
        container = av.open(str(tmp), mode="w", format="mp4")
        try:
            stream = None
            for rgb in frames:
                rgb = _even_rgb(rgb, n, required)
                h, w = rgb.shape[:2]
                if on_frame is not None:
                    on_frame(n, rgb)
                if stream is None:
                    stream = container.add_stream(codec, rate=rate, options=options)
                    stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
                    size = (w, h)
                elif (w, h) != size:
                    raise VideoError(f"frame {n} is {w}x{h}, the video is {size[0]}x{size[1]}")
                frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
                frame.pts, frame.time_base = n, 1 / rate
                for packet in stream.encode(frame):
                    container.mux(packet)
                n += 1
            if stream is None:
                raise VideoError(f"no frames to write to {path}")
            for packet in stream.encode():
                container.mux(packet)
        finally:
            container.close()
    return path, n, size


def _even_rgb(rgb: np.ndarray, k: int, size: tuple[int, int] | None) -> np.ndarray:
    """Frame ``k`` as contiguous uint8 RGB: checked against ``size``, or padded to even sides."""
    rgb = np.asarray(rgb)
    if size is not None:
        w, h = size
        if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
            raise VideoError(
                f"video frame {k} has shape {rgb.shape} dtype {rgb.dtype}, expected ({h}, {w}, 3) uint8"
            )
        return np.ascontiguousarray(rgb)
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    h, w = rgb.shape[:2]
    if h % 2 or w % 2:
        rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return rgb


def probe_stream_info(path: str | os.PathLike) -> dict:
    """``video.*`` info entries read from an encoded file (as LeRobot's get_video_info does)."""
    import av

    with av.open(str(path)) as container:
        s = container.streams.video[0]
        return {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec.canonical_name,
            "video.pix_fmt": s.pix_fmt,
            "video.fps": int(s.base_rate),
            "video.channels": 3,
            "has_audio": len(container.streams.audio) > 0,
        }


class VideoFrameReader:
    """Random access to frames of one MP4 by timestamp (seek to keyframe, decode forward).

    Keeps the container open; consecutive requests inside the same GOP decode forward without
    seeking again. Use one reader per worker process.
    """

    def __init__(self, path: str | os.PathLike, tolerance_s: float):
        import av

        self.path = Path(path)
        self.tolerance_s = float(tolerance_s)
        try:
            self._container = av.open(str(self.path))
        except (av.FFmpegError, OSError) as exc:
            raise VideoError(f"{self.path}: cannot open video ({exc})") from exc
        self._stream = self._container.streams.video[0]  # single-threaded: safe across fork()
        self._tb = float(self._stream.time_base)
        self._iter: Iterator | None = None
        self._last: tuple[float, np.ndarray] | None = None

    def close(self) -> None:
        self._container.close()

    def _frames(self) -> Iterator[tuple[float, np.ndarray]]:
        # threads=1: swscale's thread pool deadlocks in a fork()ed DataLoader worker once the
        # parent process has converted a frame.
        for frame in self._container.decode(self._stream):
            yield float(frame.pts * self._tb), frame.to_ndarray(format="rgb24", threads=1)

    def frame_at(self, t_s: float) -> np.ndarray:
        """The (H, W, 3) uint8 frame whose pts is within ``tolerance_s`` of ``t_s`` [s]."""
        if self._last is not None and abs(self._last[0] - t_s) <= self.tolerance_s:
            return self._last[1]
        if self._last is None or t_s < self._last[0] or t_s - self._last[0] > 1.0:
            self._container.seek(
                int(max(t_s - self.tolerance_s, 0.0) / self._tb),
                stream=self._stream,
                backward=True,
                any_frame=False,
            )
            self._iter = self._frames()
        assert self._iter is not None
        for pts, rgb in self._iter:
            self._last = (pts, rgb)
            if abs(pts - t_s) <= self.tolerance_s:
                return rgb
            if pts > t_s + self.tolerance_s:
                break
        self._last = None
        raise VideoError(f"{self.path}: no frame within {self.tolerance_s * 1e3:.1f} ms of t={t_s:.4f}s")


def read_all_frames(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Decode every frame: ``(pts_s (N,), rgb (N, H, W, 3) uint8)``. For tests and small files."""
    import av

    with av.open(str(path)) as container:
        s = container.streams.video[0]
        tb = float(s.time_base)
        pts, frames = [], []
        for frame in container.decode(s):
            pts.append(frame.pts * tb)
            frames.append(frame.to_ndarray(format="rgb24", threads=1))
    return np.asarray(pts), np.stack(frames)
