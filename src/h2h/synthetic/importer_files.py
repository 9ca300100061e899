"""SYNTHETIC source files in each importer's documented layout (:mod:`h2h.importers`), from known keypoints.

For tests and benchmarks: give (T, 57, 3) keypoints [m, Z up] in the h2h layout (e.g.
:func:`h2h.synthetic.capture.synthetic_keypoints`); each writer produces the file the format's
documentation describes, so importing it must give the keypoints back. Everything written here
is synthetic motion and says so in its text fields.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np

from h2h.artifacts.keypoints import KEYPOINT_NAMES, hand_slice
from h2h.importers import egodex, smpl
from h2h.importers._common import R_zup_from
from h2h.retarget import convention as cv

IDX = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
_FACE = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")


def to_source_frame(P_zup: np.ndarray, up_axis: str) -> np.ndarray:
    """Positions in a source frame whose up axis is ``up_axis`` (the inverse of the importers' rotation)."""
    return P_zup @ R_zup_from(up_axis)


def _poses(p: np.ndarray) -> np.ndarray:
    out = np.tile(np.eye(4), (len(p), 1, 1))
    out[:, :3, 3] = p
    return out


def _pelvis_poses(kp: np.ndarray, R_zup_src: np.ndarray) -> np.ndarray:
    """(T, 4, 4) pelvis poses in the source frame: at mid-hips, x axis to the subject's RIGHT, y up."""
    left = kp[:, IDX["left_hip"]] - kp[:, IDX["right_hip"]]
    left /= np.linalg.norm(left, axis=-1, keepdims=True)
    up = np.broadcast_to([0.0, 0.0, 1.0], left.shape)
    up = up - np.sum(up * left, -1, keepdims=True) * left
    up /= np.linalg.norm(up, axis=-1, keepdims=True)
    x = -left
    R_world = np.stack([x, up, np.cross(x, up)], axis=-1)  # (T, 3, 3) columns x, y, z (Z-up world)
    out = np.tile(np.eye(4), (len(kp), 1, 1))
    out[:, :3, :3] = R_zup_src.T @ R_world
    out[:, :3, 3] = (0.5 * (kp[:, IDX["left_hip"]] + kp[:, IDX["right_hip"]])) @ R_zup_src
    return out


def write_egodex(
    path: str | Path,
    kp: np.ndarray,
    description: str | None = "pick up the cup (synthetic)",
    confidence: float = 0.9,
    drop: tuple[str, ...] = (),
) -> Path:
    """An EgoDex ``N.hdf5`` (ARKit, Y up) of ``kp``; the head camera from the keypoints' head frame."""
    import h5py

    path = Path(path)
    src = to_source_frame(kp, egodex.UP_AXIS)
    with h5py.File(path, "w") as f:
        if description is not None:
            f.attrs["llm_description"] = description
        tg, cg = f.create_group("transforms"), f.create_group("confidences")
        for ours, theirs in egodex.joint_map().items():
            if theirs in tg or theirs in drop:
                continue
            tg[theirs] = _poses(src[:, IDX[ours]])
            cg[theirs] = np.full(len(kp), confidence)
        for extra in ("neck1", "spine1", "leftShoulder", "leftIndexFingerMetacarpal"):
            tg[extra] = _poses(0.9 * src[:, IDX["left_shoulder"]])
            cg[extra] = np.full(len(kp), 0.5)
        tg[egodex.HIP] = _pelvis_poses(kp, R_zup_from(egodex.UP_AXIS))
        cg[egodex.HIP] = np.full(len(kp), confidence)
        head = cv.head_frame(*(kp[:, IDX[n]] for n in _FACE))
        R_world_head = head.R @ cv.head_frame_offset().T  # anatomical head frame, Z up world
        R = R_zup_from(egodex.UP_AXIS)
        cam = np.tile(np.eye(4), (len(kp), 1, 1))
        cam[:, :3, :3] = R.T @ (R_world_head @ egodex.R_CAM_HEAD.T)
        cam[:, :3, 3] = (head.origin + egodex.MID_EARS_BEHIND_CAMERA_M * R_world_head[:, :, 0]) @ R
        tg[egodex.CAMERA] = cam
        f["camera/intrinsic"] = np.array([[736.6, 0, 960], [0, 736.6, 540], [0, 0, 1.0]])
    return path


def smpl_joints(
    kp: np.ndarray, model: str, num_joints: int, up_axis: str, side: str | None = None, seed: int = 0
) -> np.ndarray:
    """(T, J, 3) joints of ``model`` holding ``kp`` where the h2h layout maps (others: near the chest)."""
    rng = np.random.default_rng(seed)
    src = to_source_frame(kp, up_axis)
    out = src[:, IDX["left_shoulder"]][:, None] + rng.normal(0, 0.05, (len(kp), num_joints, 3))
    for ours, j in smpl.h2h_mapping(model, num_joints, side).items():
        out[:, j] = src[:, IDX[ours]]
    return out


def write_smpl(
    path: str | Path,
    kp: np.ndarray,
    model: str = "smplx",
    num_joints: int = 127,
    up_axis: str = "y",
    fps: float = 30.0,
    instruction: str = "stir the pot (synthetic)",
    side: str | None = None,
) -> Path:
    """A joints ``.npz`` (``joints``, ``fps``, ``up_axis``, ``instruction``[, ``side``])."""
    path = Path(path)
    arrays = dict(
        joints=smpl_joints(kp, model, num_joints, up_axis, side),
        fps=np.array(float(fps)),
        up_axis=np.array(up_axis),
        instruction=np.array(instruction),
    )
    if side:
        arrays["side"] = np.array(side)
    np.savez(path, **arrays)
    return path


def write_dexycb(path: str | Path, kp: np.ndarray, side: str = "right", up_axis: str = "-y") -> Path:
    """A DexYCB-style hand pickle of one hand of ``kp``."""
    path = Path(path)
    joints = to_source_frame(kp[:, hand_slice(side)], up_axis).astype(np.float32)
    with open(path, "wb") as fh:
        pickle.dump({"world_hand_joints": joints, "object_poses": np.tile(np.eye(4), (len(kp), 1, 1))}, fh)
    return path


_COCO17 = ("nose", "left-eye", "right-eye", "left-ear", "right-ear", "left-shoulder", "right-shoulder",
           "left-elbow", "right-elbow", "left-wrist", "right-wrist", "left-hip", "right-hip", "left-knee",
           "right-knee", "left-ankle", "right-ankle")  # fmt: skip
_HAND21 = ("wrist",) + tuple(
    f"{f}_{i}" for f in ("thumb", "index", "middle", "ring", "pinky") for i in (1, 2, 3, 4)
)


def write_egoexo4d(
    root: str | Path,
    kp: np.ndarray,
    frames: list[int] | None = None,
    take: str = "take1",
    split: str = "train",
) -> tuple[Path, Path]:
    """Body and hand annotation JSON of one take under ``root/ego_pose/<split>/{body,hand}/annotation``.

    Frame ``n`` holds ``kp[n % T]``; ``frames`` default every frame. Knees and ankles (not in the
    h2h layout) are put below the hips.
    """
    T = len(kp)
    frames = list(range(T)) if frames is None else frames
    body, hand = {}, {}
    for n in frames:
        p = kp[n % T]
        b = {}
        for name in _COCO17:
            ours = name.replace("-", "_")
            xyz = p[IDX[ours]] if ours in IDX else p[IDX["left_hip"]] - np.array([0.0, 0.0, 0.4])
            b[name] = {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2]), "num_views_for_3d": 3}
        body[str(n)] = [{"annotation3D": b, "annotation2D": {}}]
        h = {}
        for s in ("left", "right"):
            for i, name in enumerate(_HAND21):
                xyz = p[hand_slice(s)][i]
                h[f"{s}_{name}"] = {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2])}
        hand[str(n)] = [{"annotation3D": h}]
    base = Path(root) / "ego_pose" / split
    bp, hp = base / "body" / "annotation" / f"{take}.json", base / "hand" / "annotation" / f"{take}.json"
    for p, d in ((bp, body), (hp, hand)):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(d))
    return bp, hp
