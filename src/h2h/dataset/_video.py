"""PyAV helpers for dataset videos: encode RGB frames to MP4, read frames back by timestamp.

Encoding: H.264 (libx264), yuv420p, no B-frames, keyframe every ``gop`` frames, frame k at
pts k / fps. LeRobot 0.6.1 decodes this with both of its backends (torchcodec and pyav).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from h2h.errors import DatasetError, VideoError


@dataclass(frozen=True)
class VideoEncoding:
    """Encoder settings, recorded in ``info.json`` as ``video.*`` entries.

    Attributes:
        codec: FFmpeg encoder name (libx264).
        crf: constant rate factor (lower = better quality, larger files).
        gop: keyframe interval [frames] (small = fast random access).
        preset: x264 speed preset.
    """

    codec: str = "libx264"
    crf: int = 18
    gop: int = 10
    preset: str = "veryfast"

    def info(self) -> dict:
        return {
            "video.g": self.gop,
            "video.crf": self.crf,
            "video.preset": self.preset,
            "video.fast_decode": 0,
            "video.video_backend": "pyav",
            "video.extra_options": {},
        }


def encode_frames(
    path: str | os.PathLike,
    frames: Iterable[np.ndarray],
    fps: int,
    height: int,
    width: int,
    encoding: VideoEncoding = VideoEncoding(),
    on_frame=None,
) -> int:
    """Encode RGB frames to ``path`` (MP4), frame k at time k / fps.

    Args:
        path: output file (must end in .mp4).
        frames: iterable of (height, width, 3) uint8 RGB frames.
        fps: frame rate [Hz].
        height, width: frame size [px] every frame must have.
        encoding: encoder settings.
        on_frame: optional callback ``on_frame(k, rgb)`` (used to sample frames for stats).

    Returns:
        The number of frames encoded.
    """
    import av

    n = 0
    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream(
            encoding.codec,
            rate=int(fps),
            options={"crf": str(encoding.crf), "g": str(encoding.gop), "preset": encoding.preset, "bf": "0"},
        )
        stream.width, stream.height, stream.pix_fmt = int(width), int(height), "yuv420p"
        tb = Fraction(1, int(fps))
        for rgb in frames:
            rgb = np.asarray(rgb)
            if rgb.shape != (height, width, 3) or rgb.dtype != np.uint8:
                raise DatasetError(
                    f"video frame {n} has shape {rgb.shape} dtype {rgb.dtype}, expected "
                    f"({height}, {width}, 3) uint8"
                )
            if on_frame is not None:
                on_frame(n, rgb)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts, frame.time_base = n, tb
            for packet in stream.encode(frame):
                container.mux(packet)
            n += 1
        for packet in stream.encode(None):
            container.mux(packet)
    return n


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
