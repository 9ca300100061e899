"""Replay videos: q(t) on the robot's scene, and the side-by-side conversion video.

- :func:`write_replay_video` is a *kinematic* replay: for every label frame ``t`` the MJCF
  configuration is set to ``labels.q[t]`` (mapped by joint name, no dynamics) and rendered
  offscreen (EGL) with :class:`h2h.replay.render.SceneRenderer` from the scene's ``front`` and
  ``side`` cameras, tiled horizontally: ``(H, n_cams * W, 3)`` per frame.
- :func:`write_side_by_side` is the paper's "end-to-end conversion and replay" figure as a video:
  ``[recovered skeleton on exo view A | on exo view B | robot replay]`` at matched timestamps,
  each panel under a caption bar. The exo frame shown for label time ``t_s`` is the one whose
  session-clock time ``pts_i + offset_s`` is nearest, within half a frame period; where there is
  none, the panel says so (never a silently repeated frame).

Both write H.264 MP4 through PyAV atomically (:func:`h2h.atomic.atomic_path`), with the frame
status burnt in.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.artifacts import Labels, Session, Skeleton
from h2h.capture.calibration import Calibration
from h2h.capture.timeline import match_frames
from h2h.capture.video import VideoReader, encode_mp4, timestamps
from h2h.embodiment import load_robot
from h2h.errors import H2HError, UnknownNameError
from h2h.recovery.overlay import draw_view
from h2h.replay.render import SceneRenderer, side_by_side

#: Height of the caption bar above each side-by-side panel [px].
CAPTION_BAR_PX = 24
_STATUS_BGR = {"ok": (60, 200, 60), "degraded": (255, 170, 0), "failed": (230, 40, 40)}


class VideoResult(NamedTuple):
    """What a video writer produced."""

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    seconds: float  # wall time spent [s]


def _put_text(img: np.ndarray, text: str, row: int = 0, color=(255, 255, 255), bottom: bool = False) -> None:
    import cv2

    h = img.shape[0]
    scale = max(0.4, h / 900)
    y = int((row + 1) * 26 * scale * 1.2)
    if bottom:
        y = h - 8 - int(row * 26 * scale * 1.2)
    cv2.putText(img, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)


def _embodiment(embodiment, labels=None):
    """The given robot, else the one the labels were made for (``labels.robot``)."""
    if embodiment is not None:
        return embodiment
    return load_robot(None if labels is None else labels.robot)


def robot_frames(
    labels: Labels,
    cameras: Sequence[str] = ("front", "side"),
    width: int = 480,
    height: int = 360,
    embodiment=None,
    annotate: bool = True,
):
    """Yield ``(H, len(cameras) * W, 3)`` uint8 replay frames of ``labels.q``, one per label frame."""

    emb = _embodiment(embodiment, labels)
    labels.check_joint_order(emb.action_order)
    with SceneRenderer(emb.scene_path, emb.action_order, width, height) as r:
        for t in range(labels.num_frames):
            tiles = [r.render(labels.q[t], camera=c) for c in cameras]
            if annotate:
                st = str(labels.status[t])
                _put_text(
                    tiles[0],
                    f"t={labels.timestamps_s[t]:.2f}s  {st}",
                    0,
                    _STATUS_BGR.get(st, (255, 255, 255)),
                )
                for c, tile in zip(cameras, tiles, strict=True):
                    _put_text(tile, f"robot replay ({c})", 1)
            yield side_by_side(tiles)


def robot_stills(
    labels: Labels, indices: Sequence[int], embodiment=None, camera: str = "front", width: int = 320,
    height: int = 360,
) -> list[np.ndarray]:
    """(H, W, 3) uint8 robot images of some label frames (kinematic, one scene camera); [] when the
    labels are not in the embodiment's joint order. A ``robot_view`` for :func:`h2h.report.build_report`."""

    emb = _embodiment(embodiment)
    if tuple(emb.action_order) != tuple(labels.joint_names):
        return []
    with SceneRenderer(emb.scene_path, emb.action_order, width, height) as r:
        return [r.render(labels.q[int(t)], camera=camera) for t in indices]


def write_replay_video(
    labels: Labels,
    out_path: str | os.PathLike,
    cameras: Sequence[str] = ("front", "side"),
    width: int = 480,
    height: int = 360,
    embodiment=None,
    progress: Callable[[int, int], None] | None = None,
) -> VideoResult:
    """Kinematic MuJoCo replay of ``labels.q`` to an MP4.

    Args:
        labels: the retargeted labels.
        out_path: ``.mp4`` to write.
        cameras: scene cameras, tiled left to right (default front and side).
        width, height: size of each camera tile [px].
        embodiment: the robot (default: the robot named by ``labels.robot``).
        progress: optional ``progress(done, total)`` callback.

    Returns:
        :class:`VideoResult`.
    """
    import time

    t0 = time.perf_counter()
    T = labels.num_frames

    def gen():
        for t, img in enumerate(robot_frames(labels, cameras, width, height, embodiment)):
            if progress:
                progress(t + 1, T)
            yield img

    path, n, (w, h) = encode_mp4(out_path, gen(), labels.fps)
    return VideoResult(path, n, w, h, float(labels.fps), time.perf_counter() - t0)


def _resize_h(img: np.ndarray, height: int) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if h == height:
        return img
    return cv2.resize(img, (max(2, int(round(w * height / h))), height), interpolation=cv2.INTER_AREA)


def _caption(panel: np.ndarray, text: str, color=(235, 235, 235)) -> np.ndarray:
    """``panel`` with a dark caption bar above it: text never covers the source's own stamps."""
    import cv2

    w = panel.shape[1]
    scale = 0.5 if w >= 320 else 0.38
    bar_h = CAPTION_BAR_PX
    bar = np.full((bar_h, w, 3), 25, np.uint8)

    def width(t: str) -> int:
        return cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]

    if width(text) > w - 12:  # cut to the panel width rather than overflow it
        while len(text) > 1 and width(text + "...") > w - 12:
            text = text[:-1]
        text += "..."
    cv2.putText(bar, text, (6, bar_h - 8), cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)
    return np.concatenate([bar, panel], axis=0)


def _views_by_coverage(skel, cams: list[str]) -> list[str]:
    """Exo cameras sorted by how many skeleton keypoints each one saw (most first)."""
    names = list(skel.camera_names)
    counts = [
        int(((skel.views_used >> np.uint32(names.index(c))) & 1).sum()) if c in names else 0 for c in cams
    ]
    return [cams[i] for i in np.argsort(-np.asarray(counts), kind="stable")]


class _SteppedReader:
    """Frames of one video in order, fetched by index (indices never go back)."""

    def __init__(self, path):
        self._reader = VideoReader(path)
        self._it = iter(self._reader)
        self._index, self._rgb = -1, None

    def get(self, i: int) -> np.ndarray | None:
        while self._index < i:
            try:
                self._index, _, self._rgb = next(self._it)
            except StopIteration:
                return None
        return self._rgb if self._index == i else None

    def close(self) -> None:
        self._reader.close()


def exo_panel_height(image_sizes: Iterable[tuple[int, int]], height: int, min_width: int) -> int:
    """Height [px] of the side-by-side exo panels: at least ``height``, and tall enough that every
    view of ``image_sizes`` ((width, height) each) is at least ``min_width`` wide; even (H.264)."""
    ph = max([int(height)] + [int(np.ceil(min_width * h / w)) for w, h in image_sizes])
    return ph + ph % 2


def write_side_by_side(  # noqa: C901 - one decode-render-encode loop over the label frames
    out_path: str | os.PathLike,
    labels: Labels,
    skeleton: Skeleton,
    session: Session,
    camera: str | None = None,
    height: int = 360,
    robot_camera: str = "front",
    embodiment=None,
    progress: Callable[[int, int], None] | None = None,
    num_views: int = 2,
    min_panel_width: int | None = None,
) -> VideoResult:
    """``[skeleton on exo view A | skeleton on exo view B | robot replay]`` per label frame, to MP4.

    Each panel has a caption bar above it (camera, time, status), so no text covers the image or
    the source's own stamps. Different views are shown, never the same view twice.

    Args:
        out_path: ``.mp4`` to write.
        labels: the robot labels; skeleton: the skeleton they were retargeted from (same clock).
        session: the session (exo videos, offsets, calibration).
        camera: the first exo view (default: the one where most skeleton keypoints were seen); the
            others follow by coverage.
        height: least panel height [px]; panels keep their aspect ratio.
        robot_camera: scene camera for the robot panel.
        embodiment: the robot (default: the robot named by ``labels.robot``).
        progress: optional ``progress(done, total)`` callback (label frames).
        num_views: exo views shown (at most the session's).
        min_panel_width: least exo panel width [px] (default ``height``): a portrait view gets a
            taller panel instead of shrinking to a sliver.
    """
    import time

    t0 = time.perf_counter()
    skel = skeleton
    emb = _embodiment(embodiment, labels)
    labels.check_joint_order(emb.action_order)
    calib = Calibration.load(session.calibration_path)
    cams = list(session.exo_cameras)
    if camera is not None and camera not in cams:
        raise UnknownNameError("exo camera", camera, cams)
    order = _views_by_coverage(skel, cams)
    if camera is not None:
        order = [camera] + [c for c in order if c != camera]
    shown = order[: max(1, int(num_views))]
    T = labels.num_frames
    # skeleton frame for each label frame (same clock; normally identical timelines)
    sk_idx = match_frames(labels.timestamps_s, skel.timestamps_s, 0.5 / labels.fps + 1e-6)
    src_idx, sizes = {}, {}
    for c in shown:
        s = session.exo_stream(c)
        ft = timestamps(s.path) + float(s.offset_s)
        period = float(np.median(np.diff(ft))) if ft.size > 1 else 1.0 / labels.fps
        src_idx[c] = match_frames(labels.timestamps_s, ft, 0.5 * period + 1e-6)  # (T,)
        sizes[c] = calib[c].image_size
    ph = exo_panel_height(sizes.values(), height, height if min_panel_width is None else int(min_panel_width))
    widths = {c: max(2, int(round(sizes[c][0] * ph / sizes[c][1]))) for c in shown}
    rw = int(round(ph * 4 / 3))
    soft_status = {"monocular", "interpolated"}
    matched = [0]

    def exo_panel(c: str, t: int, rgb: np.ndarray | None) -> np.ndarray:
        stamp = f"{c}  t={labels.timestamps_s[t]:.2f}s"
        if rgb is None:
            return _caption(np.full((ph, widths[c], 3), 40, np.uint8), f"{stamp}: no exo frame at this time",
                            (255, 120, 120))
        k = sk_idx[t]
        if k < 0:
            return _caption(_resize_h(rgb, ph), f"{stamp}: no skeleton frame")
        uv = calib[c].project(skel.positions_m[k])  # (K, 2)
        soft = np.full(skel.valid[k].shape, str(skel.frame_status[k]) in soft_status)
        over = draw_view(rgb, uv, skel.valid[k], soft, None, None, "")
        return _caption(_resize_h(over, ph), f"{stamp}: skeleton {skel.frame_status[k]}")

    def gen():
        readers = {c: _SteppedReader(session.exo_stream(c).path) for c in shown}
        try:
            with SceneRenderer(emb.scene_path, emb.action_order, rw, ph) as renderer:
                for t in range(T):
                    panels = []
                    for c in shown:
                        i = int(src_idx[c][t])
                        rgb = readers[c].get(i) if i >= 0 else None
                        matched[0] += rgb is not None
                        panels.append(exo_panel(c, t, rgb))
                    st = str(labels.status[t])
                    robot = renderer.render(labels.q[t], camera=robot_camera)
                    panels.append(_caption(robot, f"robot replay ({robot_camera}): {st}",
                                           _STATUS_BGR.get(st, (255, 255, 255))))
                    if progress:
                        progress(t + 1, T)
                    yield np.concatenate(panels, axis=1)
        finally:
            for r in readers.values():
                r.close()
        if matched[0] == 0:
            raise H2HError(
                f"no exo frame of {', '.join(shown)} matches the label timestamps; is this the session "
                "the labels were made from?"
            )

    path, n, (w, h) = encode_mp4(out_path, gen(), labels.fps)
    return VideoResult(path, n, w, h, float(labels.fps), time.perf_counter() - t0)


__all__ = [
    "VideoResult",
    "encode_mp4",
    "robot_frames",
    "write_replay_video",
    "write_side_by_side",
]
