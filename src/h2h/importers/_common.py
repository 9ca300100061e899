"""What every importer shares: named 3D keypoints -> :class:`Skeleton`, up-axis conversion,
provenance, and the output folder (``skeleton.npz`` + ``session.yaml`` + ``import.json``).

An imported skeleton uses the human keypoint layout of :data:`h2h.artifacts.keypoints.KEYPOINT_NAMES`
(body, then ``left_hand_*``, ``right_hand_*`` in MediaPipe hand order). Keypoints a format does
not have stay invalid (NaN), never filled.

Frame statuses of an imported skeleton (the source is a measured 3D pose, not a triangulation):

- ``ok``: every keypoint of both arms (shoulder, elbow, wrist) and both hands (21 each) is known;
- ``partial``: some of those are missing (the reason names the parts: ``"missing: left hand"``);
- ``failed``: no keypoint is known (the reason says why, e.g. no annotation for this frame).

The output folder::

    skeleton.npz    schema h2h.skeleton/1 (uncompressed), ``source`` = the format name,
                    ``extra_provenance_json``
    session.yaml    ``skeleton: skeleton.npz`` (+ ``ego`` when the source has an ego video), the
                    instruction and ``output_fps``: what ``h2h convert`` and ``h2h batch`` read
    import.json     the provenance (source file, format, conversions, counts), for people
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import yaml

from h2h.artifacts import HAND_KEYPOINTS, KEYPOINT_NAMES, Skeleton
from h2h.artifacts.skeleton import points_finite
from h2h.atomic import atomic_path
from h2h.capture.video import timestamps
from h2h.console import to_jsonable
from h2h.errors import ImportFormatError

#: Up axes a source may name; the importer rotates the source so that this axis becomes +Z.
UP_AXES: tuple[str, ...] = ("z", "y", "x", "-z", "-y", "-x")

# R_zup_src (3, 3) per source up axis: a proper rotation taking the named axis to +Z.
_R_ZUP_FROM = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # Rx(+90 deg): y -> z
    "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),  # Ry(-90 deg): x -> z
    "-z": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),  # Rx(180 deg)
    "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # Rx(-90 deg): -y -> z
    "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),  # Ry(+90 deg): -x -> z
}

#: Parts whose keypoints must all be known for an ``ok`` frame, by part name.
REQUIRED_PARTS: dict[str, tuple[str, ...]] = {
    "left arm": ("left_shoulder", "left_elbow", "left_wrist"),
    "right arm": ("right_shoulder", "right_elbow", "right_wrist"),
    "left hand": tuple(f"left_hand_{n}" for n in HAND_KEYPOINTS),
    "right hand": tuple(f"right_hand_{n}" for n in HAND_KEYPOINTS),
}

_KP = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
_PART_IDX = {part: np.array([_KP[n] for n in names]) for part, names in REQUIRED_PARTS.items()}


class ImportResult(NamedTuple):
    """What an importer wrote.

    Attributes:
        out_dir: the output folder.
        skeleton_path: ``out_dir/skeleton.npz``.
        session_path: ``out_dir/session.yaml`` (a skeleton session).
        skeleton: the skeleton written.
        ego_video: the source's ego video, or None.
        provenance: what ``import.json`` holds.
    """

    out_dir: Path
    skeleton_path: Path
    session_path: Path
    skeleton: Skeleton
    ego_video: Path | None
    provenance: dict[str, Any]


def R_zup_from(up_axis: str) -> np.ndarray:
    """``R_zup_src (3, 3)``: the rotation taking a source whose up axis is ``up_axis`` to Z up."""
    key = str(up_axis).strip().lower().lstrip("+")
    if key not in _R_ZUP_FROM:
        raise ImportFormatError(f"unknown up axis {up_axis!r}; name one of {', '.join(UP_AXES)}")
    return _R_ZUP_FROM[key]


def frame_statuses(
    valid: np.ndarray, empty_reason: str = "no keypoint known"
) -> tuple[np.ndarray, np.ndarray]:
    """``(status (T,), reason (T,))`` of an imported skeleton from ``valid (T, K)`` (module docstring)."""
    T = valid.shape[0]
    parts = list(_PART_IDX)
    missing = np.stack([~valid[:, _PART_IDX[p]].all(axis=1) for p in parts], axis=1)  # (T, P)
    code = missing.astype(np.int64) @ (1 << np.arange(len(parts)))  # (T,) which parts are missing
    status = np.where(code > 0, "partial", "ok").astype(object)
    reason = np.full(T, "", dtype=object)
    for c in np.unique(code[code > 0]):  # one text per combination of missing parts
        reason[code == c] = "missing: " + ", ".join(p for i, p in enumerate(parts) if c >> i & 1)
    empty = ~valid.any(axis=1)
    status[empty], reason[empty] = "failed", empty_reason
    return status.astype(str), reason.astype(str)


def build_skeleton(
    named_m: Mapping[str, np.ndarray],
    fps: float,
    source: str,
    provenance: Mapping[str, Any],
    *,
    confidence: Mapping[str, np.ndarray] | None = None,
    min_confidence: float = 0.0,
    up_axis: str = "z",
    timestamps_s: np.ndarray | None = None,
    ego_frame_index: np.ndarray | None = None,
    empty_reason: str = "no keypoint known",
) -> Skeleton:
    """A :class:`Skeleton` from ``{keypoint name: (T, 3) positions [m]}`` in the source frame.

    Args:
        named_m: positions per :data:`KEYPOINT_NAMES` name (others are an error); NaN = unknown.
        fps: frame rate [Hz].
        source: the format name (``skeleton.source``).
        provenance: JSON-ready description of where the motion came from (stored in the npz).
        confidence: optional ``{name: (T,)}`` in 0..1 (default 1 where known).
        min_confidence: keypoints with a lower confidence are unknown (confidence 0 always is).
        up_axis: the source's up axis (:data:`UP_AXES`); positions are rotated to Z up.
        timestamps_s: (T,) frame times; default ``arange(T) / fps``.
        ego_frame_index: (T,) ego video frame of each skeleton frame (-1: none).
        empty_reason: status reason of frames with no known keypoint.
    """
    unknown = sorted(set(named_m) - set(KEYPOINT_NAMES))
    if unknown:
        raise ImportFormatError(f"internal mapping names unknown keypoints {unknown}")
    if not named_m:
        raise ImportFormatError(f"{source}: no keypoint of the h2h layout found in the file")
    T = len(next(iter(named_m.values())))
    if T == 0:
        raise ImportFormatError(f"{source}: the file has no frames")
    if fps is None or not np.isfinite(fps) or fps <= 0:
        raise ImportFormatError(f"{source}: frame rate must be > 0 Hz, got {fps}")
    K = len(KEYPOINT_NAMES)
    # keypoint-major while filling (each keypoint's track is one contiguous block)
    P_src = np.full((K, T, 3), np.nan)  # (K, T, 3) source frame
    c_src = np.zeros((K, T))  # confidences as given (1 where none is given); 0 for absent keypoints
    for name, xyz in named_m.items():
        xyz = np.asarray(xyz, np.float64)
        if xyz.shape != (T, 3):
            raise ImportFormatError(f"{source}: keypoint {name!r} has shape {xyz.shape}, expected ({T}, 3)")
        k = _KP[name]
        P_src[k] = xyz
        c_src[k] = 1.0 if confidence is None or name not in confidence else confidence[name]
    conf = np.clip(np.nan_to_num(c_src.T, nan=0.0), 0.0, 1.0).astype(np.float32)  # (T, K)
    # (K, T, 3) @ R^T: K products of (T, 3) by (3, 3), not T of (K, 3); then frame-major (T, K, 3)
    P = np.ascontiguousarray((P_src @ R_zup_from(up_axis).T).transpose(1, 0, 2))  # Z up
    valid = points_finite(P) & (conf > 0.0) & (conf >= float(min_confidence))
    conf = np.where(valid, np.maximum(conf, 1e-3), 0.0).astype(np.float32)
    P[~valid] = np.nan  # unknown keypoints are NaN, never a value
    status, reason = frame_statuses(valid, empty_reason)
    t = np.arange(T) / float(fps) if timestamps_s is None else np.asarray(timestamps_s, np.float64)
    prov = dict(provenance)
    prov.update(source=source, up_axis=str(up_axis), fps=float(fps), frames=int(T))
    return Skeleton(
        timestamps_s=t,
        positions_m=P,
        valid=valid,
        confidence=conf,
        frame_status=status,
        fps=float(fps),
        frame_status_reason=reason,
        ego_frame_index=None if ego_frame_index is None else np.asarray(ego_frame_index, np.int64),
        source=source,
        extra={"provenance_json": np.array(json.dumps(to_jsonable(prov)))},
    )


def provenance_of(skeleton: Skeleton) -> dict[str, Any]:
    """The provenance an importer stored in ``skeleton`` ({} for a recovered skeleton)."""
    raw = skeleton.extra.get("provenance_json")
    return json.loads(str(raw)) if raw is not None else {}


def ego_alignment(video: Path, T: int) -> tuple[np.ndarray, float, dict[str, Any]]:
    """Pair skeleton frame t with ego frame t (the formats record one pose per video frame).

    Returns:
        ``(ego_frame_index (T,), offset_s, facts)``: frames past the video's end get -1; the
        offset puts the video's first frame at t = 0 on the skeleton clock.
    """

    ts = timestamps(video)
    n = int(ts.size)
    idx = np.where(np.arange(T) < n, np.arange(T), -1).astype(np.int64)
    facts = {"ego_video": str(video), "ego_frames": n}
    if n < T:
        facts["frames_without_ego"] = int(T - n)
    return idx, (0.0 - float(ts[0])) if n else 0.0, facts


def write_import(
    out_dir: str | os.PathLike,
    skeleton: Skeleton,
    instruction: str,
    ego_video: Path | None = None,
    ego_offset_s: float = 0.0,
) -> ImportResult:
    """Write ``skeleton.npz``, ``import.json`` and (last) ``session.yaml`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if skeleton.frame_status.size and (skeleton.frame_status == "failed").all():
        raise ImportFormatError(
            f"{skeleton.source}: no frame has a usable keypoint; check the file and the joint layout"
        )
    skel_path = skeleton.save(out / "skeleton.npz", compressed=False)  # CPU over disk: stages re-read it
    prov = provenance_of(skeleton)
    counts = {s: int((skeleton.frame_status == s).sum()) for s in ("ok", "partial", "failed")}
    with atomic_path(out / "import.json") as tmp:
        tmp.write_text(json.dumps({**prov, "instruction": instruction, "frame_status": counts}, indent=2))
    session: dict[str, Any] = {
        "h2h_session": 1,
        "instruction": instruction,
        "skeleton": "skeleton.npz",
        "output_fps": float(skeleton.fps),
    }
    if ego_video is not None:
        session["ego"] = {"path": str(Path(ego_video).resolve()), "offset_s": float(ego_offset_s)}
    with atomic_path(out / "session.yaml") as tmp:
        tmp.write_text(yaml.safe_dump(session, sort_keys=False, allow_unicode=True))
    return ImportResult(out, skel_path, out / "session.yaml", skeleton, ego_video, prov)


def require_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path; :class:`ImportFormatError` when it is not a file."""
    p = Path(path)
    if not p.is_file():
        raise ImportFormatError(f"{what} not found: {p}")
    return p
