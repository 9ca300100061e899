"""Replay videos: q(t) on the PrimeU scene, and the side-by-side conversion video.

- :func:`write_replay_video` is a *kinematic* replay: for every label frame ``t`` the MJCF
  configuration is set to ``labels.q[t]`` (mapped by joint name, no dynamics) and rendered
  offscreen (EGL) with :class:`h2h.replay.render.SceneRenderer` from the scene's ``front`` and
  ``side`` cameras, tiled horizontally: ``(H, n_cams * W, 3)`` per frame.
- :func:`write_side_by_side` is the paper's "end-to-end conversion and replay" figure as a video:
  ``[source exo frame | recovered skeleton reprojected on it | robot replay]`` at matched
  timestamps. The exo frame shown for label time ``t_s`` is the one whose session-clock time
  ``pts_i + offset_s`` is nearest, within half a frame period; where there is none, the panel says
  so (never a silently repeated frame).

Both write H.264 MP4 through PyAV atomically (:func:`h2h.atomic.atomic_path`), with the frame
status burnt in.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.artifacts import Labels, Session, Skeleton
from h2h.capture.calibration import Calibration
from h2h.capture.timeline import match_frames
from h2h.capture.video import VideoReader, encode_mp4, timestamps
from h2h.embodiment import load_primeu
from h2h.errors import H2HError, UnknownNameError
from h2h.recovery.overlay import draw_view
from h2h.replay.render import SceneRenderer, side_by_side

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


def _embodiment(embodiment):
    if embodiment is not None:
        return embodiment

    return load_primeu()


def robot_frames(
    labels: Labels,
    cameras: Sequence[str] = ("front", "side"),
    width: int = 480,
    height: int = 360,
    embodiment=None,
    annotate: bool = True,
):
    """Yield ``(H, len(cameras) * W, 3)`` uint8 replay frames of ``labels.q``, one per label frame."""

    emb = _embodiment(embodiment)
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
        embodiment: the robot (default PrimeU).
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
) -> VideoResult:
    """``[source exo frame | skeleton reprojected on it | robot replay]`` per label frame, to MP4.

    Args:
        out_path: ``.mp4`` to write.
        labels: the robot labels; skeleton: the skeleton they were retargeted from (same clock).
        session: the session (exo videos, offsets, calibration).
        camera: exo camera to show (default: the one where most skeleton keypoints were seen).
        height: panel height [px]; panels keep their aspect ratio.
        robot_camera: scene camera for the robot panel.
        embodiment: the robot (default PrimeU).
        progress: optional ``progress(done, total)`` callback.
    """
    import time

    t0 = time.perf_counter()
    skel = skeleton
    emb = _embodiment(embodiment)
    labels.check_joint_order(emb.action_order)
    calib = Calibration.load(session.calibration_path)
    cams = list(session.exo_cameras)
    if camera is None:
        names = list(skel.camera_names)
        counts = [
            int(((skel.views_used >> np.uint32(names.index(c))) & 1).sum()) if c in names else 0 for c in cams
        ]
        camera = cams[int(np.argmax(counts))] if counts else cams[0]
    if camera not in cams:
        raise UnknownNameError("exo camera", camera, cams)
    stream = session.exo_stream(camera)
    cam = calib[camera]
    ft = timestamps(stream.path) + float(stream.offset_s)
    period = float(np.median(np.diff(ft))) if ft.size > 1 else 1.0 / labels.fps
    T = labels.num_frames
    src_idx = match_frames(labels.timestamps_s, ft, 0.5 * period + 1e-6)  # (T,)
    # skeleton frame for each label frame (same clock; normally identical timelines)
    sk_idx = match_frames(labels.timestamps_s, skel.timestamps_s, 0.5 / labels.fps + 1e-6)
    w_src, h_src = cam.image_size
    pw = max(2, int(round(w_src * height / h_src)))
    rw = int(round(height * 4 / 3))
    soft_status = {"monocular", "interpolated"}
    wanted: dict[int, list[int]] = {}
    for t, i in enumerate(src_idx):
        if i >= 0:
            wanted.setdefault(int(i), []).append(t)

    def blank(text: str) -> np.ndarray:
        img = np.full((height, pw, 3), 40, np.uint8)
        _put_text(img, text, 2, (255, 120, 120))
        return img

    def compose(t: int, rgb: np.ndarray | None, renderer) -> np.ndarray:
        if rgb is None:
            src = over = blank("no exo frame at this time")
        else:
            k = sk_idx[t]
            if k >= 0:
                uv = cam.project(skel.positions_m[k])  # (K, 2)
                ok = skel.valid[k]
                soft = np.full(ok.shape, str(skel.frame_status[k]) in soft_status)
                over = draw_view(
                    rgb, uv, ok, soft, None, None, f"recovered skeleton ({skel.frame_status[k]})"
                )
            else:
                over = rgb.copy()
            src = _resize_h(rgb.copy(), height)
            _put_text(src, f"source {camera}  t={labels.timestamps_s[t]:.2f}s", 0, bottom=True)
            over = _resize_h(over, height)
        robot = renderer.render(labels.q[t], camera=robot_camera)
        st = str(labels.status[t])
        _put_text(robot, f"robot replay: {st}", 0, _STATUS_BGR.get(st, (255, 255, 255)), bottom=True)
        if src.shape[1] != pw:
            src, over = (_resize_h(x, height)[:, :pw] for x in (src, over))
        return np.concatenate([src, over, robot], axis=1)

    def gen():
        done = 0
        with SceneRenderer(emb.scene_path, emb.action_order, rw, height) as renderer:
            pending = [t for t in range(T) if src_idx[t] < 0 and t < (min(wanted) if wanted else T)]
            for t in pending:
                yield compose(t, None, renderer)
            emitted = set(pending)
            with VideoReader(stream.path) as reader:
                for i, _, rgb in reader:
                    for t in wanted.get(i, ()):
                        # label frames with no source frame between the previous emitted one and t
                        for tb in range(max(emitted, default=-1) + 1, t):
                            if tb not in emitted:
                                emitted.add(tb)
                                yield compose(tb, None, renderer)
                        emitted.add(t)
                        done += 1
                        if progress:
                            progress(len(emitted), T)
                        yield compose(t, rgb, renderer)
                    if wanted and i >= max(wanted):
                        break
            for t in range(T):
                if t not in emitted:
                    emitted.add(t)
                    yield compose(t, None, renderer)
        if done == 0:
            raise H2HError(
                f"no frame of {stream.path} matches the label timestamps; is this the session "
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
