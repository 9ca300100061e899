"""Precomputed 2D keypoints: COCO-WholeBody 133 JSON, and our own npz (:class:`ViewKeypoints`).

COCO-WholeBody keypoint layout (133, full-image pixels, subject's left/right):

=========  =======  =======================================================================
index      count    part
=========  =======  =======================================================================
0-16       17       body (COCO order: nose, left_eye, right_eye, left_ear, right_ear,
                    left/right shoulder, elbow, wrist, hip, knee, ankle)
17-22      6        feet
23-90      68       face (iBUG 300-W order; 48 = mouth corner on the subject's right,
                    54 = on the subject's left)
91-111     21       left hand (wrist, thumb 1-4, index 1-4, middle, ring, pinky: MediaPipe order)
112-132    21       right hand
=========  =======  =======================================================================

Accepted JSON files, per frame (a folder of ``*.json`` sorted by name, one per frame, or one
file holding a list of frames, or ``{"frames": [...]}``); a frame is any of:

- OpenPose style: ``{"people": [{"pose_keypoints_2d": [x, y, score] * 133}, ...]}``
  (what Pose2Sim writes for RTMPose whole-body);
- MMPose style: a list of ``{"keypoints": [[x, y], ...] (133), "keypoint_scores": [...]}``;
- COCO annotation style: ``{"keypoints": 17*3, "foot_kpts": 6*3, "face_kpts": 68*3,
  "lefthand_kpts": 21*3, "righthand_kpts": 21*3}`` (one object or a list of them).

When a frame has several people, the demonstrator is the largest, most confident person in
the first frame, then the person whose box centre is nearest the previous one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from h2h.artifacts import BODY_KEYPOINTS, KEYPOINT_NAMES, ViewKeypoints
from h2h.atomic import atomic_path
from h2h.errors import KeypointsFormatError

NUM_COCO_WHOLEBODY = 133
#: The 17 COCO body keypoint names, in COCO order.
COCO_BODY: tuple[str, ...] = (
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
)
_FACE0, _LHAND0, _RHAND0 = 23, 91, 112
_COCO_EXTRA = {"mouth_right": _FACE0 + 48, "mouth_left": _FACE0 + 54}


def coco_wholebody_index() -> np.ndarray:
    """(K,) index into the 133 COCO-WholeBody keypoints for each of our :data:`KEYPOINT_NAMES`."""
    out = []
    for name in BODY_KEYPOINTS:
        out.append(COCO_BODY.index(name) if name in COCO_BODY else _COCO_EXTRA[name])
    out += list(range(_LHAND0, _LHAND0 + 21)) + list(range(_RHAND0, _RHAND0 + 21))
    assert len(out) == len(KEYPOINT_NAMES)
    return np.array(out, np.int64)


def _people_in_frame(frame, where: str) -> list[np.ndarray]:
    """Every person in one JSON frame as a (133, 3) array ``x, y, score``."""
    people = []
    if isinstance(frame, dict) and "people" in frame:
        for p in frame["people"]:
            arr = np.asarray(p.get("pose_keypoints_2d", []), np.float64)
            people.append(arr)
    elif isinstance(frame, dict) and "keypoints" in frame and "lefthand_kpts" in frame:
        arr = np.concatenate(
            [
                np.asarray(frame[k], np.float64).ravel()
                for k in ("keypoints", "foot_kpts", "face_kpts", "lefthand_kpts", "righthand_kpts")
            ]
        )
        people.append(arr)
    elif isinstance(frame, list):
        for p in frame:
            if isinstance(p, dict) and "keypoint_scores" in p:
                kp = np.asarray(p["keypoints"], np.float64).reshape(-1, 2)[:, :2]  # (133, 2)
                sc = np.asarray(p["keypoint_scores"], np.float64).reshape(-1, 1)  # (133, 1)
                if len(kp) != len(sc):
                    raise KeypointsFormatError(f"{where}: {len(kp)} keypoints but {len(sc)} scores")
                people.append(np.concatenate([kp, sc], axis=1).ravel())
            else:
                people += _people_in_frame(p, where)
    elif isinstance(frame, dict) and "keypoints" in frame:
        kp = np.asarray(frame["keypoints"], np.float64)
        sc = frame.get("keypoint_scores")
        if sc is not None:
            kp = np.concatenate([kp.reshape(-1, 2), np.asarray(sc, np.float64).reshape(-1, 1)], axis=1)
        people.append(kp.ravel())
    else:
        raise KeypointsFormatError(
            f"{where}: not a COCO-WholeBody frame (expected 'people' with 'pose_keypoints_2d', a list of "
            "{'keypoints', 'keypoint_scores'}, or a COCO annotation with 'lefthand_kpts'...)"
        )
    out = []
    for arr in people:
        if arr.size != NUM_COCO_WHOLEBODY * 3:
            raise KeypointsFormatError(
                f"{where}: a person has {arr.size} values, expected {NUM_COCO_WHOLEBODY} x 3 (x, y, score); "
                "only the 133-keypoint COCO-WholeBody layout is supported"
            )
        out.append(arr.reshape(NUM_COCO_WHOLEBODY, 3))  # (133, 3)
    return out


def _read_frames(path: Path) -> list:
    def load(p: Path):
        try:
            return json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise KeypointsFormatError(f"{p} is not readable JSON: {exc}") from exc

    if path.is_dir():
        files = sorted(path.glob("*.json"))
        if not files:
            raise KeypointsFormatError(f"{path} holds no *.json keypoint files")
        return [load(f) for f in files]
    if not path.exists():
        raise KeypointsFormatError(f"keypoints file {path} does not exist")
    data = load(path)
    if isinstance(data, dict) and "frames" in data:
        return list(data["frames"])
    if isinstance(data, dict) and "annotations" in data:  # COCO file: one frame per image_id
        by_image: dict = {}
        for ann in data["annotations"]:
            by_image.setdefault(ann.get("image_id", 0), []).append(ann)
        return [by_image[k] for k in sorted(by_image)]
    if isinstance(data, list):
        return data
    return [data]


def _box(kp: np.ndarray, min_score: float) -> np.ndarray | None:
    ok = kp[:, 2] >= min_score
    if ok.sum() < 2:
        return None
    return np.array([kp[ok, 0].min(), kp[ok, 1].min(), kp[ok, 0].max(), kp[ok, 1].max()])


def import_coco_wholebody(
    path: str | os.PathLike,
    camera: str,
    image_size: tuple[int, int],
    timestamps_s: np.ndarray | None = None,
    fps: float | None = None,
    min_score: float = 0.3,
) -> ViewKeypoints:
    """Read COCO-WholeBody 133 keypoints (one JSON frame per video frame) as :class:`ViewKeypoints`.

    Args:
        path: a JSON file or a folder of per-frame JSON files (see the module docstring).
        camera: camera name.
        image_size: ``(width, height)`` px.
        timestamps_s: (T,) frame times in seconds; default ``frame / fps``.
        fps: frame rate (Hz), used when ``timestamps_s`` is None (then required).
        min_score: keypoints with a lower score are missing (confidence 0, uv NaN).

    Returns:
        ViewKeypoints with ``source="coco_wholebody"``, no world landmarks (NaN), status ``ok``
        where the demonstrator's body was found, else ``no_person``.
    """
    path = Path(path)
    frames = _read_frames(path)
    T = len(frames)
    if T == 0:
        raise KeypointsFormatError(f"{path} has no frames")
    if timestamps_s is None:
        if fps is None or fps <= 0:
            raise KeypointsFormatError("give timestamps_s or a positive fps to import keypoints")
        timestamps_s = np.arange(T) / float(fps)
    timestamps_s = np.asarray(timestamps_s, np.float64)
    if timestamps_s.shape != (T,):
        raise KeypointsFormatError(f"{path} has {T} frames but {timestamps_s.shape[0]} timestamps were given")
    vk = ViewKeypoints.empty(camera, image_size, T, source="coco_wholebody")
    vk.timestamps_s[:] = timestamps_s
    sel = coco_wholebody_index()
    prev_center: np.ndarray | None = None
    for t, frame in enumerate(frames):
        people = _people_in_frame(frame, f"{path} frame {t}")
        boxes = [_box(p, min_score) for p in people]
        cand = [(p, b) for p, b in zip(people, boxes, strict=True) if b is not None]
        if not cand:
            vk.status[t], vk.status_reason[t] = "no_person", "no person with keypoints above min_score"
            continue
        if prev_center is None:
            def key(pb):
                p, b = pb
                return (b[2] - b[0]) * (b[3] - b[1]) * float(np.mean(p[:, 2]))

            person, box = max(cand, key=key)
        else:
            person, box = min(
                cand, key=lambda pb: float(np.hypot(*(0.5 * (pb[1][:2] + pb[1][2:]) - prev_center)))
            )
        prev_center = 0.5 * (box[:2] + box[2:])
        kp = person[sel]  # (K, 3)
        ok = (kp[:, 2] >= min_score) & np.isfinite(kp[:, :2]).all(axis=1)
        vk.uv_px[t] = np.where(ok[:, None], kp[:, :2], np.nan)
        vk.confidence[t] = np.where(ok, np.clip(kp[:, 2], 1e-3, 1.0), 0.0)
        vk.box_xyxy[t] = box
        body_ok = ok[[KEYPOINT_NAMES.index("left_shoulder"), KEYPOINT_NAMES.index("right_shoulder")]].any()
        vk.status[t] = "ok" if body_ok else "no_person"
        vk.status_reason[t] = "" if body_ok else "no shoulder above min_score"
    vk.validate()
    return vk


def export_coco_wholebody(vk: ViewKeypoints, path: str | os.PathLike) -> Path:
    """Write ``vk`` as one OpenPose-style COCO-WholeBody JSON (``{"frames": [...]}``), atomically.

    Keypoints we do not have (feet, most of the face) are written as ``0, 0, 0``; a frame
    without the demonstrator has no people.
    """
    sel = coco_wholebody_index()
    frames = []
    for t in range(vk.num_frames):
        ok = vk.confidence[t] > 0
        if not ok.any():
            frames.append({"people": []})
            continue
        kp = np.zeros((NUM_COCO_WHOLEBODY, 3))
        kp[sel[ok], :2] = vk.uv_px[t][ok]
        kp[sel[ok], 2] = vk.confidence[t][ok]
        frames.append({"people": [{"pose_keypoints_2d": [float(v) for v in kp.ravel()]}]})
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps({"frames": frames}))
    return path


def load_keypoints(
    path: str | os.PathLike,
    camera: str | None = None,
    image_size: tuple[int, int] | None = None,
    **coco_options,
) -> ViewKeypoints:
    """Read 2D keypoints of one view: our npz (:meth:`ViewKeypoints.load`) or COCO-WholeBody JSON.

    Args:
        path: ``.npz`` (own format), ``.json`` file or folder of per-frame JSON files.
        camera: camera name (required for JSON; checked against the npz when given).
        image_size: ``(width, height)`` px (required for JSON; checked against the npz when given).
        **coco_options: passed to :func:`import_coco_wholebody` (``timestamps_s``, ``fps``, ``min_score``).
    """
    path = Path(path)
    if path.suffix == ".npz":
        vk = ViewKeypoints.load(path)
        if camera is not None and vk.camera != camera:
            raise KeypointsFormatError(f"{path} holds keypoints of camera {vk.camera!r}, expected {camera!r}")
        if image_size is not None and tuple(vk.image_size) != tuple(image_size):
            raise KeypointsFormatError(
                f"{path} has image size {vk.image_size}, expected {tuple(image_size)} (width, height)"
            )
        return vk
    if camera is None or image_size is None:
        raise KeypointsFormatError(f"importing {path} as COCO-WholeBody needs the camera name and image size")
    return import_coco_wholebody(path, camera, image_size, **coco_options)


__all__ = [
    "NUM_COCO_WHOLEBODY",
    "coco_wholebody_index",
    "export_coco_wholebody",
    "import_coco_wholebody",
    "load_keypoints",
]
