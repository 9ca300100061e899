"""EgoDex (Apple Vision Pro egocentric manipulation, 30 Hz, 1080p) -> ``skeleton.npz`` + ego video.

Layout of one episode (``N.hdf5`` next to ``N.mp4``, usually in a folder per task)::

    /transforms/<joint>     (T, 4, 4)  pose of the joint in the ARKit world frame (metres, Y up),
                                       including ``camera`` (the wearer's head camera)
    /confidences/<joint>    (T,)       tracking confidence 0..1 (no entry for ``camera``)
    /camera/intrinsic       (3, 3)     of the ego video
    attrs["llm_description"]           the task description: the episode's instruction

Joints (ARKit / visionOS skeleton, humanoid-rig naming: a joint sits where its segment starts):
``hip``, ``spine1..7``, ``neck1..4``, ``leftShoulder`` (clavicle root), ``leftArm`` (shoulder,
start of the upper arm), ``leftForearm`` (elbow), ``leftHand`` (wrist), and per finger
``left<Finger>Metacarpal`` (carpometacarpal), ``…Knuckle`` (MCP), ``…IntermediateBase`` (PIP),
``…IntermediateTip`` (DIP), ``…Tip``; the thumb has ``leftThumbKnuckle`` (CMC),
``…IntermediateBase`` (MCP), ``…IntermediateTip`` (IP), ``…Tip`` and no metacarpal. The same
with ``right``.

Mapping to the h2h layout: ``left_shoulder <- leftArm``, ``left_elbow <- leftForearm``,
``left_wrist`` and ``left_hand_wrist <- leftHand``, fingers as above (the finger metacarpal
joints are not in the MediaPipe layout and are not used), ``pinky <- LittleFinger``. EgoDex has
one ``hip`` joint (the pelvis pose) and no left/right hip joints: ``left_hip``/``right_hip`` are
placed at the pelvis +/- :data:`HIP_HALF_WIDTH_M` along the pelvis axis that points to the
subject's left (the axis of the ``hip`` rotation, with its sign, most parallel to the
right-to-left shoulder line over the episode; the mid-hip point is the measured pelvis, the
width is nominal). When no axis is parallel to the shoulders (mean cosine below
:data:`MIN_HIP_AXIS_COSINE`) the hips stay unknown. The face keypoints (nose, eyes,
ears, mouth corners) are not tracked; they are placed from the ``camera`` pose with the
canonical head layout :data:`h2h.artifacts.keypoints.HEAD_LAYOUT_M` (the head camera looks along
its -z axis with +y up, ARKit convention; mid-ears 8.5 cm behind the camera), and the
provenance says so (``derived_keypoints``, as are the hips). Positions are rotated from ARKit's
Y up to h2h's Z up. Confidences become the keypoint confidences; keypoints below
``min_confidence`` are unknown.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from h2h.artifacts.keypoints import HEAD_LAYOUT_M
from h2h.errors import ImportFormatError
from h2h.importers._common import ImportResult, build_skeleton, ego_alignment, require_file, write_import

FPS = 30.0
UP_AXIS = "y"  # ARKit world
SIDES = ("left", "right")
#: MediaPipe hand keypoint -> EgoDex joint suffix (after ``left``/``right``).
HAND_JOINTS: dict[str, str] = {
    "wrist": "Hand",
    "thumb_cmc": "ThumbKnuckle",
    "thumb_mcp": "ThumbIntermediateBase",
    "thumb_ip": "ThumbIntermediateTip",
    "thumb_tip": "ThumbTip",
    **{
        f"{ours}_{j}": f"{theirs}Finger{suffix}"
        for ours, theirs in (("index", "Index"), ("middle", "Middle"), ("ring", "Ring"), ("pinky", "Little"))
        for j, suffix in (
            ("mcp", "Knuckle"),
            ("pip", "IntermediateBase"),
            ("dip", "IntermediateTip"),
            ("tip", "Tip"),
        )
    },
}
#: h2h body keypoint -> EgoDex joint suffix.
ARM_JOINTS: dict[str, str] = {"shoulder": "Arm", "elbow": "Forearm", "wrist": "Hand"}
CAMERA = "camera"
#: Axes of the anatomical head frame (x forward, y left, z up) in the ARKit camera frame
#: (x right, y up, looking along -z): columns are head x, y, z.
R_CAM_HEAD = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
HIP = "hip"
#: Half the distance between the hip joint centres [m] (ANSUR II ~50th percentile: 0.18 m apart).
HIP_HALF_WIDTH_M = 0.09
#: Least mean cosine between a pelvis axis and the shoulder line to place the hips from it.
MIN_HIP_AXIS_COSINE = 0.7
#: The head camera sits at the eyes; the head layout's origin (mid-ears) is this far behind [m].
MID_EARS_BEHIND_CAMERA_M = HEAD_LAYOUT_M["left_eye"][0]


def joint_map() -> dict[str, str]:
    """h2h keypoint name -> EgoDex joint name, for every mapped keypoint."""
    out: dict[str, str] = {}
    for s in SIDES:
        for ours, theirs in ARM_JOINTS.items():
            out[f"{s}_{ours}"] = f"{s}{theirs}"
        for ours, theirs in HAND_JOINTS.items():
            out[f"{s}_hand_{ours}"] = f"{s}{theirs}"
    return out


def _head_keypoints(T_world_cam: np.ndarray) -> dict[str, np.ndarray]:
    """Face keypoints (T, 3) in the ARKit world from the head camera poses (T, 4, 4)."""
    R_world_head = T_world_cam[:, :3, :3] @ R_CAM_HEAD  # (T, 3, 3)
    forward = R_world_head[:, :, 0]
    mid_ears = T_world_cam[:, :3, 3] - MID_EARS_BEHIND_CAMERA_M * forward
    return {
        name: mid_ears + np.einsum("tij,j->ti", R_world_head, np.asarray(xyz))
        for name, xyz in HEAD_LAYOUT_M.items()
    }


def _hip_keypoints(T_world_hip: np.ndarray, l_sh: np.ndarray, r_sh: np.ndarray) -> tuple[dict, dict]:
    """``left_hip``/``right_hip`` (T, 3) from the pelvis poses (T, 4, 4), and how they were placed.

    The lateral axis is the column of the pelvis rotation (with its sign) most parallel, on
    average, to the right-to-left shoulder line; ``{}`` when none has mean cosine >=
    :data:`MIN_HIP_AXIS_COSINE`.
    """
    line = l_sh - r_sh
    line = line / np.linalg.norm(line, axis=-1, keepdims=True)  # (T, 3)
    cos = np.einsum("tic,ti->tc", T_world_hip[:, :3, :3], line)  # (T, 3): each axis vs the shoulder line
    mean = np.nanmean(cos, axis=0)
    axis = int(np.nanargmax(np.abs(mean)))
    sign = float(np.sign(mean[axis]))
    facts = {"hip_axis": f"{'+-'[sign < 0]}{'xyz'[axis]}", "hip_axis_mean_cosine": float(abs(mean[axis])),
             "hip_half_width_m": HIP_HALF_WIDTH_M}
    if not abs(mean[axis]) >= MIN_HIP_AXIS_COSINE:
        return {}, {**facts, "hips": "unknown: no pelvis axis is parallel to the shoulders"}
    left = sign * T_world_hip[:, :3, axis]  # (T, 3) unit, towards the subject's left
    p = T_world_hip[:, :3, 3]
    return {"left_hip": p + HIP_HALF_WIDTH_M * left, "right_hip": p - HIP_HALF_WIDTH_M * left}, facts


def _read_float64(group, name: str, path: Path) -> np.ndarray | None:
    """``group/name`` read whole as float64 (HDF5 converts while reading), or None when absent.

    h5py's low-level calls: the high-level ``group.get(name)[()]`` costs ~4x the CPU per dataset
    (an EgoDex episode has ~100 small datasets: ~30 of ~110 CPU-ms per 1,800-frame import).
    """
    import h5py

    key = name.encode()
    if not group.id.links.exists(key):
        return None
    where = f"{path}: /{group.name.strip('/')}/{name}"
    try:
        ds = h5py.h5d.open(group.id, key)
    except (KeyError, ValueError, TypeError) as exc:  # a group or a broken link, not a dataset
        raise ImportFormatError(f"{where} is not a readable dataset ({exc})") from exc
    out = np.empty(ds.shape, np.float64)
    try:
        ds.read(h5py.h5s.ALL, h5py.h5s.ALL, out)
    except (OSError, TypeError, ValueError) as exc:
        raise ImportFormatError(f"{where} is not numeric or cannot be read ({exc})") from exc
    return out


def _read_transforms(f, path: Path, names: list[str]) -> dict[str, np.ndarray]:
    group = f["transforms"]
    out = {}
    T = None
    for name in names:
        a = _read_float64(group, name, path)
        if a is None:
            continue
        if a.ndim != 3 or a.shape[1:] != (4, 4):
            raise ImportFormatError(f"{path}: /transforms/{name} has shape {a.shape}, expected (T, 4, 4)")
        if T is not None and a.shape[0] != T:
            raise ImportFormatError(
                f"{path}: /transforms/{name} has {a.shape[0]} frames, other joints have {T}"
            )
        T = a.shape[0]
        out[name] = a
    return out


def _instruction(f, path: Path, given: str | None) -> str:
    if given:
        return given
    raw = f.attrs.get("llm_description")
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    if raw is None or not str(raw).strip():
        raise ImportFormatError(
            f"{path}: has no 'llm_description' attribute (the task instruction); pass --instruction TEXT"
        )
    return str(raw).strip()


def import_egodex(
    hdf5: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    video: str | os.PathLike | None = None,
    instruction: str | None = None,
    min_confidence: float = 0.0,
    fps: float = FPS,
) -> ImportResult:
    """Import one EgoDex episode (see the module docstring for the layout and the mapping).

    Args:
        hdf5: ``N.hdf5``.
        out_dir: output folder (``skeleton.npz``, ``session.yaml``, ``import.json``).
        video: the ego video; default ``N.mp4`` next to the file when it exists (none otherwise).
        instruction: overrides ``llm_description``.
        min_confidence: keypoints whose EgoDex confidence is lower are unknown.
        fps: pose rate [Hz] (EgoDex: 30, one pose per video frame).
    """
    import h5py

    path = require_file(hdf5, "EgoDex episode")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ImportFormatError(f"{path}: not an HDF5 file ({exc})") from exc
    with f:
        if "transforms" not in f or not isinstance(f["transforms"], h5py.Group):
            raise ImportFormatError(f"{path}: no /transforms group; is this an EgoDex episode?")
        jm = joint_map()
        wanted = sorted(set(jm.values())) + [CAMERA, HIP]
        tf = _read_transforms(f, path, wanted)
        missing = [n for n in sorted(set(jm.values())) if n not in tf]
        if len(missing) == len(set(jm.values())):
            raise ImportFormatError(
                f"{path}: /transforms has none of the EgoDex arm/hand joints (e.g. 'leftHand'); "
                f"found {sorted(f['transforms'].keys())[:8]}"
            )
        conf_group = f["confidences"] if "confidences" in f else None
        named, conf = {}, {}
        for ours, theirs in jm.items():
            if theirs not in tf:
                continue
            named[ours] = tf[theirs][:, :3, 3]
            c = _read_float64(conf_group, theirs, path) if conf_group is not None else None
            if c is not None:
                c = c.reshape(-1)
                if c.shape != (named[ours].shape[0],):
                    raise ImportFormatError(
                        f"{path}: /confidences/{theirs} has shape {c.shape}, "
                        f"expected ({named[ours].shape[0]},)"
                    )
                conf[ours] = c
        derived, hip_facts = [], {}
        if CAMERA in tf:
            named.update(_head_keypoints(tf[CAMERA]))
            derived = sorted(HEAD_LAYOUT_M)
        if HIP in tf and "left_shoulder" in named and "right_shoulder" in named:
            hips, hip_facts = _hip_keypoints(tf[HIP], named["left_shoulder"], named["right_shoulder"])
            named.update(hips)
            derived += sorted(hips)
            c = _read_float64(conf_group, HIP, path) if conf_group is not None and hips else None
            if c is not None:
                c = c.reshape(-1)
                conf.update({k: c for k in hips} if c.shape == (len(tf[HIP]),) else {})
        intrinsic = np.asarray(f["camera/intrinsic"][()], float) if "camera/intrinsic" in f else None
        text = _instruction(f, path, instruction)
    T = len(next(iter(named.values())))
    video_path = Path(video) if video is not None else path.with_suffix(".mp4")
    if video is not None:
        require_file(video_path, "ego video")
    ego_idx, offset, facts = (None, 0.0, {})
    if video_path.is_file():
        ego_idx, offset, facts = ego_alignment(video_path, T)
    else:
        video_path = None
    provenance = {
        "format": "egodex",
        "file": str(path.resolve()),
        "joints_missing": missing,
        "derived_keypoints": derived,
        "derived_from": {"face": "camera pose + canonical head layout", "hips": "hip pose + nominal width"},
        **hip_facts,
        "camera_intrinsic": intrinsic.tolist() if intrinsic is not None else None,
        "min_confidence": float(min_confidence),
        **facts,
    }
    skel = build_skeleton(
        named,
        fps,
        "egodex",
        provenance,
        confidence=conf,
        min_confidence=min_confidence,
        up_axis=UP_AXIS,
        ego_frame_index=ego_idx,
    )
    return write_import(out_dir, skel, text, video_path, offset)


def discover(root: str | os.PathLike) -> list[Path]:
    """Every ``*.hdf5`` episode under ``root`` (sorted), or ``[root]`` for one file."""
    root = Path(root)
    return [root] if root.is_file() else sorted(root.rglob("*.hdf5"))
