"""Ego-Exo4D egopose annotations (body and/or hand JSON of one take) -> ``skeleton.npz``.

Layout of an annotation file (``annotations/ego_pose/<split>/{body,hand}/annotation/<take_uid>.json``)::

    {"<frame_number>": [{"annotation3D": {"<joint>": {"x": .., "y": .., "z": .., ...}, ...},
                         "annotation2D": {...}}],
     ...}

(a frame may also be the object itself instead of a one-element list). Body files name the 17
COCO joints (``nose``, ``left-eye`` ... ``right-ankle``; ``-`` and ``_`` are both accepted), hand
files 21 joints per hand (``right_wrist``, ``right_thumb_1..4``, ``right_index_1..4``,
``right_middle_1..4``, ``right_ring_1..4``, ``right_pinky_1..4``, the same with ``left_``:
MediaPipe order). Positions are metres in the take's world frame (gravity-aligned, Z up by
default; name another with ``up_axis``). A joint missing from a frame is unknown.

Annotated frames may be sparse: the output timeline steps by the greatest common divisor of the
frame-number gaps (``fps / step`` Hz); frames on that timeline without an annotation are
``failed`` ("no annotation for this frame"), so the timeline stays uniform and nothing is filled.
"""

from __future__ import annotations

import json
import math
import os
from functools import reduce
from pathlib import Path

import numpy as np

from h2h.artifacts import HAND_KEYPOINTS, KEYPOINT_NAMES
from h2h.errors import ImportFormatError
from h2h.importers._common import ImportResult, build_skeleton, ego_alignment, require_file, write_import
from h2h.perception.importers import COCO_BODY

FPS = 30.0  # frame-aligned take videos
UP_AXIS = "z"
_EGOEXO_HAND = ("wrist",) + tuple(f"{f}_{i}" for f in ("thumb", "index", "middle", "ring", "pinky")
                                  for i in (1, 2, 3, 4))  # fmt: skip


def joint_map() -> dict[str, tuple[str, ...]]:
    """Ego-Exo4D joint name (``_`` form) -> the h2h keypoints it gives.

    The body's ``left-wrist`` and the hand's ``left_wrist`` have the same name once ``-`` is
    ``_``: it is the same point and gives both ``left_wrist`` and ``left_hand_wrist`` (the later
    file, the hand annotation, wins where both have it).
    """
    out = {n: (n,) for n in COCO_BODY if n in KEYPOINT_NAMES}
    for s in ("left", "right"):
        for theirs, ours in zip(_EGOEXO_HAND, HAND_KEYPOINTS, strict=True):
            out[f"{s}_{theirs}"] = (f"{s}_hand_{ours}",)
        out[f"{s}_wrist"] = (f"{s}_wrist", f"{s}_hand_wrist")
    return out


def _load(path: Path) -> dict[int, dict]:
    """``{frame_number: annotation3D}`` of one file."""
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ImportFormatError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict) or not data:
        raise ImportFormatError(f"{path}: expected {{frame_number: [{{annotation3D: ...}}]}}, got no frames")
    out: dict[int, dict] = {}
    for key, entry in data.items():
        try:
            frame = int(key)
        except ValueError:
            raise ImportFormatError(f"{path}: frame key {key!r} is not a frame number") from None
        if isinstance(entry, list):
            entry = entry[0] if entry else {}
        if not isinstance(entry, dict) or not isinstance(entry.get("annotation3D", {}), dict):
            raise ImportFormatError(f"{path}: frame {key}: expected an object with 'annotation3D'")
        out[frame] = entry.get("annotation3D", {})
    return out


def _xyz(value, path: Path, frame: int, joint: str) -> np.ndarray:
    if not isinstance(value, dict):
        raise ImportFormatError(f"{path}: frame {frame} joint {joint!r}: expected {{x, y, z}}, got {value!r}")
    try:
        return np.array([float(value[c]) if value.get(c) is not None else np.nan for c in "xyz"])
    except (TypeError, ValueError) as exc:
        raise ImportFormatError(
            f"{path}: frame {frame} joint {joint!r}: non-numeric coordinate ({exc})"
        ) from exc


def import_egoexo4d(
    body: str | os.PathLike | None,
    out_dir: str | os.PathLike,
    *,
    hand: str | os.PathLike | None = None,
    instruction: str | None = None,
    fps: float = FPS,
    up_axis: str = UP_AXIS,
    video: str | os.PathLike | None = None,
) -> ImportResult:
    """Import the body and/or hand annotation of one take (see the module docstring).

    Args:
        body: body annotation JSON (or a file holding body and hand joints together); None = hands only.
        out_dir: output folder.
        hand: hand annotation JSON of the same take.
        instruction: the task text (Ego-Exo4D keeps it in takes.json; default: the take's scenario-free
            description "the recorded Ego-Exo4D activity").
        fps: rate of the frame numbers [Hz] (30 for the frame-aligned videos).
        up_axis: the world's up axis.
        video: the take's ego (Aria RGB, frame-aligned) video: frame n of the annotation is its frame n.
    """
    files = [require_file(p, "Ego-Exo4D annotation") for p in (body, hand) if p is not None]
    if not files:
        raise ImportFormatError("give a body and/or a hand annotation JSON")
    jm = joint_map()
    frames: dict[int, dict[str, np.ndarray]] = {}
    unknown: set[str] = set()
    for path in files:
        for frame, ann in _load(path).items():
            slot = frames.setdefault(frame, {})
            for joint, value in ann.items():
                name = str(joint).replace("-", "_")
                if name not in jm:
                    unknown.add(name)
                    continue
                xyz = _xyz(value, path, frame, str(joint))
                for ours in jm[name]:
                    slot[ours] = xyz
    numbers = sorted(frames)
    step = reduce(math.gcd, np.diff(numbers).tolist(), 0) or 1
    timeline = np.arange(numbers[0], numbers[-1] + 1, step)  # (T,) frame numbers
    T = len(timeline)
    row = {int(n): i for i, n in enumerate(timeline)}
    named: dict[str, np.ndarray] = {}
    for frame, joints in frames.items():
        for name, xyz in joints.items():
            named.setdefault(name, np.full((T, 3), np.nan))[row[frame]] = xyz
    if not named:
        raise ImportFormatError(
            f"{files[0]}: no known joint in 'annotation3D' (found {sorted(unknown)[:6]}); "
            "expected COCO body names (left-shoulder, ...) or hand names (right_wrist, right_thumb_1, ...)"
        )
    video_path = Path(video) if video is not None else None
    ego_idx, offset, facts = (None, 0.0, {})
    if video_path is not None:
        require_file(video_path, "ego video")
        ego_idx, offset, facts = ego_alignment(video_path, int(timeline[-1]) + 1)
        ego_idx = ego_idx[timeline]  # frame n of the video is at n / fps
    provenance = {
        "format": "egoexo4d",
        "files": [str(p.resolve()) for p in files],
        "annotated_frames": len(numbers),
        "frame_step": int(step),
        "first_frame": int(numbers[0]),
        "ignored_joints": sorted(unknown),
        "instruction_source": "given" if instruction else "default (takes.json holds the task)",
        **facts,
    }
    skel = build_skeleton(
        named,
        fps / step,
        "egoexo4d",
        provenance,
        up_axis=up_axis,
        timestamps_s=timeline / float(fps),
        ego_frame_index=ego_idx,
        empty_reason="no annotation for this frame",
    )
    text = instruction or "the recorded Ego-Exo4D activity"
    return write_import(out_dir, skel, text, video_path, offset)


def discover(root: str | os.PathLike) -> list[Path]:
    """Body annotation files under ``root`` (``body/annotation/*.json``), else every ``*.json``."""
    root = Path(root)
    if root.is_file():
        return [root]
    body = sorted(
        p for p in root.rglob("*.json") if p.parent.name == "annotation" and p.parent.parent.name == "body"
    )
    return body or sorted(root.rglob("*.json"))


def hand_file_for(body: Path) -> Path | None:
    """The hand annotation of the same take as ``body`` (``../../hand/annotation/<uid>.json``), if any."""
    if body.parent.name == "annotation" and body.parent.parent.name == "body":
        cand = body.parent.parent.parent / "hand" / "annotation" / body.name
        return cand if cand.is_file() else None
    return None
