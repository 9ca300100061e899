"""``labels.npz`` + ``session.yaml`` -> one LeRobot v3.0 episode (what ``h2h export`` runs).

Each label frame t (time ``timestamps_s[t]`` on the session clock) is paired with the ego frame
``ego_frame_index[t]`` (or, where that is -1, the ego frame nearest in time). A stream frame i is
at ``pts_i + offset_s`` on the session clock; the pairing must agree within half an ego frame
period, otherwise the labels were made from another video and the export stops with a
:class:`~h2h.errors.DatasetError` before anything is written. Wrist views are paired by time.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from h2h.artifacts import Labels, Session, session_fingerprint
from h2h.capture.timeline import nearest_frame
from h2h.capture.video import VideoReader, timestamps
from h2h.dataset.features import EGO_IMAGE, WRIST_IMAGE_PREFIX, embodiment_joint_names
from h2h.dataset.lerobot_v3 import EpisodeData, ExportResult, write_lerobot_v3
from h2h.errors import DatasetError


def match_stream_frames(
    labels_t_s: np.ndarray,
    stream_pts_s: np.ndarray,
    offset_s: float,
    frame_index: np.ndarray | None = None,
    what: str = "ego video",
) -> np.ndarray:
    """The stream frame of every label frame, checked against the timestamps.

    Args:
        labels_t_s: (T,) label times on the session clock [s].
        stream_pts_s: (N,) stream presentation times [s] (stream clock).
        offset_s: added to ``stream_pts_s`` to reach the session clock [s].
        frame_index: (T,) frame indices given by the labels (-1 = none); None = match by time.
        what: stream name for error messages.

    Returns:
        (T,) int64 stream frame indices, non-decreasing.

    Raises:
        DatasetError: an index is out of range, a frame is further than half a frame period
            from its label time, or the pairing goes backwards in time.
    """
    t = np.asarray(labels_t_s, np.float64)
    pts = np.asarray(stream_pts_s, np.float64) + float(offset_s)
    if len(pts) == 0:
        raise DatasetError(f"{what} has no frames")
    period = float(np.median(np.diff(pts))) if len(pts) > 1 else 1.0
    tol = 0.5 * period + 1e-6
    idx = nearest_frame(pts, t)
    if frame_index is not None:
        given = np.asarray(frame_index, np.int64)
        if given.shape != t.shape:
            raise DatasetError(f"ego_frame_index has shape {given.shape}, expected {t.shape}")
        if (given >= len(pts)).any():
            bad = int(np.argmax(given >= len(pts)))
            raise DatasetError(
                f"labels frame {bad} refers to {what} frame {given[bad]}, but the video has only "
                f"{len(pts)} frames; the labels were made from another video"
            )
        idx = np.where(given >= 0, given, idx)
    err = np.abs(pts[idx] - t)
    if (err > tol).any():
        bad = int(np.argmax(err > tol))
        raise DatasetError(
            f"labels timestamps do not match the {what}: label frame {bad} is at {t[bad]:.4f}s but its "
            f"{what} frame {idx[bad]} is at {pts[idx[bad]]:.4f}s (offset {offset_s:+.4f}s, tolerance "
            f"{tol * 1e3:.1f} ms); "
            "re-run `h2h retarget` on this session or fix the stream offset in session.yaml"
        )
    if (np.diff(idx) < 0).any():
        raise DatasetError(
            f"{what} frames paired with the labels go backwards in time; labels must be in time order"
        )
    return idx


def _stream_frames(path: Path, indices: np.ndarray, out_hw: tuple[int, int] | None) -> Iterator[np.ndarray]:
    """Decode ``path`` once and yield frame ``indices[t]`` for every t (repeats allowed)."""
    import cv2

    want = iter(indices.tolist())
    nxt = next(want, None)
    with VideoReader(path) as reader:
        for i, _t, rgb in reader:
            while nxt is not None and nxt == i:
                if out_hw is not None and rgb.shape[:2] != tuple(out_hw):
                    rgb = cv2.resize(rgb, (out_hw[1], out_hw[0]), interpolation=cv2.INTER_AREA)
                yield rgb
                nxt = next(want, None)
            if nxt is None:
                return
    if nxt is not None:
        raise DatasetError(f"{path}: frame {nxt} could not be decoded")


class _FrameCounter:
    """Counts frames passing through generators and reports ``progress(done, total)``."""

    def __init__(self, progress: Callable[[int, int], None] | None, total: int):
        self.progress, self.total, self.done = progress, total, 0

    def wrap(self, frames: Iterator[np.ndarray]) -> Iterator[np.ndarray]:
        for f in frames:
            self.done += 1
            if self.progress:
                self.progress(min(self.done, self.total), self.total)
            yield f

    def finish(self) -> None:
        if self.progress:
            self.progress(self.total, self.total)


def _peek(frames: Iterator[np.ndarray]) -> tuple[tuple[int, int], Iterator[np.ndarray]]:
    first = next(frames)
    return first.shape[:2], itertools.chain([first], frames)


def check_labels_match_session(labels, session) -> None:
    """Raise :class:`DatasetError` when ``labels`` were made from another session.

    Labels carry the fingerprint of the session their skeleton was recovered from
    (:func:`h2h.artifacts.session_fingerprint`); labels without one (made from mocap or a bare hand)
    are checked on their frame rate only.
    """

    if labels.session_sha256:
        here = session_fingerprint(session)
        if here != labels.session_sha256:
            where = f" ({session.path})" if session.path else ""
            raise DatasetError(
                f"these labels were made from another session (fingerprint {labels.session_sha256[:12]}, "
                f"this session{where} is {here[:12]}): export them with the session.yaml they were "
                "recovered from, or run `h2h recover` and `h2h retarget` on this session"
            )
    if session.output_fps and abs(float(session.output_fps) - float(labels.fps)) > 1e-6 * labels.fps:
        raise DatasetError(
            f"labels are at {labels.fps:g} Hz but the session's output rate is {session.output_fps:g} Hz: "
            "they were made from another session or another rate"
        )


def export_labels(
    labels: Labels,
    session: Session,
    out_dir: str | os.PathLike,
    *,
    append: bool = False,
    image_size: tuple[int, int] | None = None,
    include_ego: bool = True,
    include_wrist: bool = True,
    joint_names: Sequence[str] | None = None,
    robot_type: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ExportResult:
    """Export one retargeted episode (labels + the session's ego/wrist videos) to a LeRobot v3.0 dataset.

    Args:
        labels: the retargeted episode.
        session: the session it was made from (instruction, ego and wrist videos).
        out_dir: dataset folder (created; with ``append`` it may exist).
        append: add the episode to an existing dataset (features must match).
        image_size: (height, width) [px] to resize video frames to; None = native size.
        include_ego: store the ego view as ``observation.images.ego`` when the session has one.
        include_wrist: store the wrist views as ``observation.images.wrist_<name>``.
        joint_names: action order to export; None = that of the robot the labels were made for
            (``labels.robot``, resolved by :func:`h2h.embodiment.load_robot`).
        robot_type: ``info.json`` robot_type; None = ``labels.robot``.
        progress: optional ``progress(done, total)`` in frames (label frames x video streams).
    """

    check_labels_match_session(labels, session)
    if joint_names is None:
        joint_names = embodiment_joint_names(labels.robot)
    labels.check_joint_order(tuple(joint_names))
    fps = float(labels.fps)
    t = labels.timestamps_s
    if len(t) > 1:
        dt = np.diff(t)
        if np.abs(dt - 1.0 / fps).max() > 0.25 / fps:
            raise DatasetError(
                f"labels are not on a uniform {fps:g} Hz timeline (frame steps from {dt.min():.4f}s "
                f"to {dt.max():.4f}s); LeRobot needs one frame every 1/fps s"
            )
    videos, video_hw = {}, {}
    streams = []
    if include_ego and session.ego is not None:
        streams.append((EGO_IMAGE, session.ego, labels.ego_frame_index, "ego video"))
    if include_wrist:
        for w in session.wrist:
            streams.append((WRIST_IMAGE_PREFIX + w.name, w, None, f"wrist video {w.name!r}"))
    total = len(t) * max(len(streams), 1)
    counted = _FrameCounter(progress, total)
    for key, stream, given, what in streams:
        idx = match_stream_frames(
            t, timestamps(stream.path), stream.offset_s, given, what=f"{what} {stream.path}"
        )
        hw, frames = _peek(counted.wrap(_stream_frames(stream.path, idx, image_size)))
        videos[key], video_hw[key] = frames, hw
    ep = EpisodeData(q=labels.q, task=session.instruction, status=labels.status, videos=videos)
    result = write_lerobot_v3(
        out_dir,
        [ep],
        joint_names,
        fps,
        append=append,
        video_hw=video_hw,
        robot_type=robot_type or labels.robot,
    )
    counted.finish()
    return result
