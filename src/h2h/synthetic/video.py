"""SYNTHETIC test videos with chosen presentation timestamps (dropped frames, rotations)."""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from h2h.atomic import atomic_path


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
