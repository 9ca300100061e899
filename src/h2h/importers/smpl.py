"""SMPL-X / SMPL-H / MANO joint arrays (ARCTIC, H2O, GRAB, OakInk, AMASS-derived data) -> ``skeleton.npz``.

Input: the joint positions a body model outputs, already posed (no SMPL model files needed):

- ``.npy``: one array ``(T, J, 3)`` [m];
- ``.npz``: ``joints (T, J, 3)`` [m], optional ``fps`` (Hz), ``up_axis`` (``"y"``, ``"z"``, ...),
  ``instruction`` (text), ``side`` (MANO: ``"left"``/``"right"``), ``ego_video`` (path);
  options given to :func:`import_smpl` override them. The frame rate and the up axis must be
  named somewhere (file or option): there is no default for either.

The joint order is the ``smplx`` package's ``JOINT_NAMES`` for each model's output joints:

==========  =====================================================================================
model       J (output joints)
==========  =====================================================================================
smplx       127 = 55 model joints (22 body, jaw, 2 eyes, 15 + 15 hand) + 5 face keypoints
            (nose, right/left eye, right/left ear) + 6 feet + 10 vertex-based fingertips +
            51 face landmarks; 144 with the 17 face-contour landmarks; 55 (model joints only)
smplh       73 = 52 model joints (22 body, 15 + 15 hand) + 5 face + 6 feet + 10 fingertips; 52
mano        21 = wrist, index1-3, middle1-3, pinky1-3, ring1-3, thumb1-3, then the vertex-based
            tips thumb, index, middle, ring, pinky; 16 (no tips)
==========  =====================================================================================

Mapping to the h2h layout: body joints by name (``left_shoulder``, ``left_elbow``, ``left_wrist``,
``left_hip``, ``nose``, ``left_eye``, ``left_ear``, ...; SMPL has no mouth corners), the hand wrist
is the body wrist, ``thumb_cmc/mcp/ip <- thumb1/2/3``, ``<finger>_mcp/pip/dip <- <finger>1/2/3``,
``<finger>_tip`` and ``thumb_tip`` <- the vertex-based tips. Without tips (55/52/16 joints) the
tips stay unknown. MANO is one hand (``side``): the body and the other hand stay unknown.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from h2h.errors import ImportFormatError
from h2h.importers._common import ImportResult, build_skeleton, ego_alignment, require_file, write_import

_BODY22 = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)  # fmt: skip
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # smplx hand joint order


def _hand15(side: str) -> tuple[str, ...]:
    return tuple(f"{side}_{f}{i}" for f in _FINGERS for i in (1, 2, 3))


_FACE5 = ("nose", "right_eye", "left_eye", "right_ear", "left_ear")
_FEET6 = ("left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel")
_TIPS10 = tuple(f"{s}_{f}" for s in ("left", "right") for f in ("thumb", "index", "middle", "ring", "pinky"))

#: ``smplx.joint_names.JOINT_NAMES`` for the first 76 SMPL-X output joints (the rest are face landmarks).
SMPLX_JOINT_NAMES: tuple[str, ...] = (
    _BODY22
    + ("jaw", "left_eye_smplhf", "right_eye_smplhf")
    + _hand15("left")
    + _hand15("right")
    + _FACE5
    + _FEET6
    + _TIPS10
)
#: The 73 SMPL-H output joints.
SMPLH_JOINT_NAMES: tuple[str, ...] = _BODY22 + _hand15("left") + _hand15("right") + _FACE5 + _FEET6 + _TIPS10
#: The 21 MANO output joints (``smplx`` order, without the side prefix).
MANO_JOINT_NAMES: tuple[str, ...] = (
    ("wrist",) + tuple(f"{f}{i}" for f in _FINGERS for i in (1, 2, 3))
    + ("thumb", "index", "middle", "ring", "pinky")
)  # fmt: skip

#: Accepted joint counts per model -> how many leading names of the model's list they cover.
JOINT_COUNTS: dict[str, dict[int, int]] = {
    "smplx": {127: 76, 144: 76, 55: 55},
    "smplh": {73: 73, 52: 52},
    "mano": {21: 21, 16: 16},
}
MODELS: tuple[str, ...] = tuple(JOINT_COUNTS)

_HAND_MAP = {  # h2h hand keypoint -> smplx hand joint (without side)
    "thumb_cmc": "thumb1", "thumb_mcp": "thumb2", "thumb_ip": "thumb3", "thumb_tip": "thumb",
    **{f"{f}_{k}": f"{f}{i}" for f in ("index", "middle", "ring", "pinky")
       for k, i in (("mcp", 1), ("pip", 2), ("dip", 3))},
    **{f"{f}_tip": f for f in ("index", "middle", "ring", "pinky")},
}  # fmt: skip
_BODY_MAP = {n: n for n in (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
)}  # fmt: skip


def joint_names(model: str, num_joints: int) -> tuple[str, ...]:
    """The names of the first joints of ``model``'s output with ``num_joints`` joints."""
    if model not in JOINT_COUNTS:
        raise ImportFormatError(f"unknown body model {model!r}; use one of {', '.join(MODELS)}")
    counts = JOINT_COUNTS[model]
    if num_joints not in counts:
        guess = [m for m, c in JOINT_COUNTS.items() if num_joints in c]
        hint = f" (that is a {guess[0]} joint count)" if guess else ""
        raise ImportFormatError(
            f"{model} joint arrays have {' or '.join(map(str, counts))} joints, got {num_joints}{hint}"
        )
    full = {"smplx": SMPLX_JOINT_NAMES, "smplh": SMPLH_JOINT_NAMES, "mano": MANO_JOINT_NAMES}[model]
    return full[: counts[num_joints]]


def h2h_mapping(model: str, num_joints: int, side: str | None = None) -> dict[str, int]:
    """h2h keypoint name -> index into the ``(J, 3)`` joint array."""
    names = joint_names(model, num_joints)
    pos = {n: i for i, n in enumerate(names)}
    out: dict[str, int] = {}
    if model == "mano":
        if side not in ("left", "right"):
            raise ImportFormatError(f"MANO is one hand: name its side (left or right), got {side!r}")
        out[f"{side}_hand_wrist"] = pos["wrist"]
        for ours, theirs in _HAND_MAP.items():
            if theirs in pos:
                out[f"{side}_hand_{ours}"] = pos[theirs]
        return out
    for ours, theirs in _BODY_MAP.items():
        if theirs in pos:
            out[ours] = pos[theirs]
    for s in ("left", "right"):
        out[f"{s}_hand_wrist"] = pos[f"{s}_wrist"]
        for ours, theirs in _HAND_MAP.items():
            if f"{s}_{theirs}" in pos:
                out[f"{s}_hand_{ours}"] = pos[f"{s}_{theirs}"]
    return out


def _scalar(data, key: str):
    if key not in data:
        return None
    v = np.asarray(data[key])
    return v.item() if v.ndim == 0 else v.reshape(-1)[0].item()


def _read(path: Path) -> tuple[np.ndarray, dict]:
    try:
        if path.suffix == ".npy":
            return np.load(path, allow_pickle=False), {}
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                key = next((k for k in ("joints", "joints3d", "keypoints3d") if k in data), None)
                if key is None:
                    raise ImportFormatError(
                        f"{path}: no 'joints' array (T, J, 3); keys are {sorted(data.files)}"
                    )
                meta = {k: _scalar(data, k) for k in ("fps", "up_axis", "instruction", "side", "ego_video")}
                return np.asarray(data[key]), {k: v for k, v in meta.items() if v is not None}
    except (ValueError, OSError, EOFError) as exc:
        raise ImportFormatError(f"{path}: not a readable numpy file ({exc})") from exc
    raise ImportFormatError(f"{path}: expected a .npy or .npz joint array")


def import_smpl(
    path: str | os.PathLike,
    out_dir: str | os.PathLike,
    model: str,
    *,
    fps: float | None = None,
    up_axis: str | None = None,
    instruction: str | None = None,
    side: str | None = None,
    video: str | os.PathLike | None = None,
) -> ImportResult:
    """Import SMPL-X / SMPL-H / MANO joint positions (see the module docstring).

    Args:
        path: ``.npy`` or ``.npz``.
        out_dir: output folder.
        model: ``smplx``, ``smplh`` or ``mano``.
        fps, up_axis, instruction, side: override (or supply) the file's values.
        video: an ego video recorded with the motion (one frame per pose), if any.
    """
    path = require_file(path, f"{model} joint file")
    joints, meta = _read(path)
    if joints.ndim != 3 or joints.shape[-1] != 3:
        raise ImportFormatError(f"{path}: joints have shape {joints.shape}, expected (T, J, 3)")
    if not np.issubdtype(joints.dtype, np.floating):
        raise ImportFormatError(f"{path}: joints have dtype {joints.dtype}, expected floats (metres)")
    fps = fps if fps is not None else meta.get("fps")
    if fps is None:
        raise ImportFormatError(f"{path}: the frame rate is not in the file; pass --fps HZ")
    up = up_axis if up_axis is not None else meta.get("up_axis")
    if up is None:
        raise ImportFormatError(
            f"{path}: the up axis is not in the file; pass --up-axis (y for SMPL/AMASS-style y up)"
        )
    side = side if side is not None else meta.get("side")
    text = instruction or meta.get("instruction")
    if not text:
        raise ImportFormatError(f"{path}: no instruction in the file; pass --instruction TEXT")
    mapping = h2h_mapping(model, joints.shape[1], side)
    named = {ours: joints[:, j] for ours, j in mapping.items()}
    video_path = (
        Path(video) if video is not None else (Path(meta["ego_video"]) if "ego_video" in meta else None)
    )
    if video_path is not None and not video_path.is_absolute():
        video_path = path.parent / video_path
    ego_idx, offset, facts = (None, 0.0, {})
    if video_path is not None:
        require_file(video_path, "ego video")
        ego_idx, offset, facts = ego_alignment(video_path, joints.shape[0])
    provenance = {
        "format": model,
        "file": str(path.resolve()),
        "num_joints": int(joints.shape[1]),
        "side": side if model == "mano" else None,
        **facts,
    }
    skel = build_skeleton(named, float(fps), model, provenance, up_axis=str(up), ego_frame_index=ego_idx)
    return write_import(out_dir, skel, str(text), video_path, offset)


def discover(root: str | os.PathLike) -> list[Path]:
    """Every ``*.npz`` / ``*.npy`` under ``root`` (sorted), or ``[root]`` for one file."""
    root = Path(root)
    if root.is_file():
        return [root]
    return sorted(p for p in root.rglob("*") if p.suffix in (".npz", ".npy") and p.is_file())
