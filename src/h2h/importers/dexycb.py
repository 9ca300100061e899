"""DexYCB-style hand pickles (as pyroki's ``retarget_helpers/hand`` ships them) -> ``skeleton.npz``.

Layout (a pickled ``dict``; only numpy arrays and lists are unpickled, nothing else):

- ``world_hand_joints`` (T, 21, 3) [m], MediaPipe hand order (wrist, thumb x4, index x4, middle
  x4, ring x4, little x4): the only key read for the motion;
- optional ``object_mesh_vertices`` (V, 3) [m], ``object_mesh_faces`` (F, 3), ``object_poses``
  (T, 4, 4) and ``contact_joint_indices`` (T lists of hand keypoint indices): the object and
  its contacts, written as ``objects.npz`` (:mod:`h2h.artifacts.objects`, rotated to Z up like
  the keypoints) for object-aware retargeting (``h2h retarget --objects``);
- optional ``world_hand_vertices``, ``hand_mesh_faces``, ``contact_object_points``,
  ``world2wrist``: counted in the provenance, not converted.

DexYCB records one hand per sequence and the pickle does not say which: ``side`` names it
(default ``right``). Its "world" is a capture camera's frame (OpenCV: y down), so the default up
axis is ``-y``; the body and the other hand stay unknown: a hand-only source, which retargeting
takes hand by hand (:func:`h2h.retarget.hand_only.retarget_hand_only`: the body holds home and
every label frame is ``degraded`` with that reason, or ``failed`` where the hand is missing).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np

from h2h.artifacts import HAND_KEYPOINTS
from h2h.artifacts.objects import ObjectTrack, save_objects
from h2h.errors import ImportFormatError
from h2h.importers._common import ImportResult, R_zup_from, build_skeleton, require_file, write_import

FPS = 30.0
UP_AXIS = "-y"
JOINTS_KEY = "world_hand_joints"
OBJECT_KEYS = ("object_mesh_vertices", "object_mesh_faces", "object_poses", "contact_joint_indices")


class _DataUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays, lists and dicts only (a data file must not run code)."""

    _ALLOWED = {
        ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"), ("builtins", "list"), ("builtins", "dict"),
        ("collections", "OrderedDict"),
    }  # fmt: skip

    def find_class(self, module: str, name: str):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to unpickle {module}.{name} (only numpy arrays are read)")


def read_pickle(path: Path) -> dict:
    """The pickle's dict, unpickled with :class:`_DataUnpickler`."""
    try:
        with open(path, "rb") as fh:
            data = _DataUnpickler(fh).load()
    except (pickle.UnpicklingError, EOFError, ValueError, AttributeError, IndexError) as exc:
        raise ImportFormatError(f"{path}: not a DexYCB hand pickle ({exc})") from exc
    if not isinstance(data, dict):
        raise ImportFormatError(
            f"{path}: expected a pickled dict with '{JOINTS_KEY}', got {type(data).__name__}"
        )
    return data


def import_dexycb(
    pkl: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    side: str = "right",
    instruction: str | None = None,
    fps: float = FPS,
    up_axis: str = UP_AXIS,
) -> ImportResult:
    """Import one DexYCB-style hand pickle (see the module docstring)."""
    path = require_file(pkl, "DexYCB hand pickle")
    if side not in ("left", "right"):
        raise ImportFormatError(f"side must be 'left' or 'right', got {side!r}")
    data = read_pickle(path)
    if JOINTS_KEY not in data:
        raise ImportFormatError(f"{path}: no '{JOINTS_KEY}' key; keys are {sorted(map(str, data))}")
    try:
        joints = np.asarray(data[JOINTS_KEY], np.float64)
    except (TypeError, ValueError) as exc:
        raise ImportFormatError(f"{path}: '{JOINTS_KEY}' is not a numeric array ({exc})") from exc
    if joints.ndim != 3 or joints.shape[1:] != (21, 3):
        raise ImportFormatError(f"{path}: '{JOINTS_KEY}' has shape {joints.shape}, expected (T, 21, 3)")
    named = {f"{side}_hand_{n}": joints[:, i] for i, n in enumerate(HAND_KEYPOINTS)}
    provenance = {
        "format": "dexycb",
        "file": str(path.resolve()),
        "side": side,
        "other_keys": sorted(str(k) for k in data if k != JOINTS_KEY),
        "has_object_poses": "object_poses" in data,
        "instruction_source": "given" if instruction else "default (the pickle names no task)",
    }
    skel = build_skeleton(named, fps, "dexycb", provenance, up_axis=up_axis)
    text = instruction or f"grasp the object with the {side} hand"
    obj = object_track(data, side, up_axis, path)
    if obj is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        save_objects(Path(out_dir) / "objects.npz", [obj])
    return write_import(out_dir, skel, text)


def object_track(
    data: dict, side: str, up_axis: str = UP_AXIS, path: Path | None = None
) -> ObjectTrack | None:
    """The pickle's object (mesh, poses, contacts) as an :class:`ObjectTrack` in the skeleton's
    Z-up world, or ``None`` when the pickle has no object. Contacts name ``{side}_hand_*``."""
    if not all(k in data for k in OBJECT_KEYS):
        return None
    R = np.eye(4)
    R[:3, :3] = R_zup_from(up_axis)
    try:
        poses = R @ np.asarray(data["object_poses"], np.float64)  # (T, 4, 4) Z-up world <- object
        V = np.asarray(data["object_mesh_vertices"], np.float64)
        F = np.rint(np.asarray(data["object_mesh_faces"], np.float64)).astype(np.int64)
        contact = np.zeros((len(poses), len(HAND_KEYPOINTS)), bool)
        for t, idx in enumerate(data["contact_joint_indices"][: len(poses)]):
            contact[t, np.asarray(idx, np.int64)] = True
    except (TypeError, ValueError, IndexError) as exc:
        raise ImportFormatError(f"{path}: the object keys {OBJECT_KEYS} cannot be read ({exc})") from exc
    names = tuple(f"{side}_hand_{n}" for n in HAND_KEYPOINTS)
    return ObjectTrack("object", V, F, poses, names, contact)


def discover(root: str | os.PathLike) -> list[Path]:
    """Every ``*.pkl`` under ``root`` (sorted), or ``[root]`` for one file."""
    root = Path(root)
    return [root] if root.is_file() else sorted(root.rglob("*.pkl"))
