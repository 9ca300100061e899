"""The ``objects.npz`` format: the objects a person handles, and which keypoints touch them.

Optional input to retargeting (:mod:`h2h.retarget.contact`): when a source knows the object
geometry and the contacts (DexYCB, a mocap rig with tracked objects), the hand stage makes the
fingertips that the human had in contact touch the object's surface.

Each object is one rigid triangle mesh with a pose per frame, in the **same world frame as the
keypoints** it goes with (a ``skeleton.npz``, or a bare hand keypoint clip), and a per-frame
contact flag per named keypoint (``{side}_hand_{finger}_tip`` and the other names of
:data:`h2h.artifacts.KEYPOINT_NAMES`).

Schema ``h2h.objects/1`` (N objects, T frames, C contact keypoints; ``i`` = object index):

============================  ===========  =====================================================
key                           shape/dtype  meaning
============================  ===========  =====================================================
``schema_version``            () str       ``"h2h.objects/1"``
``names``                     (N,) str     object names
``contact_keypoints``         (C,) str     keypoint names the contact flags refer to
``vertices_m_{i}``            (V_i, 3) f64 mesh vertices in the object frame [m]
``faces_{i}``                 (F_i, 3) i64 triangles (vertex indices)
``T_world_obj_{i}``           (T, 4, 4)    object pose per frame; NaN where unknown
``contact_{i}``               (T, C) bool  keypoint ``c`` touches object ``i`` at frame ``t``
============================  ===========  =====================================================
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from h2h.artifacts.keypoints import KEYPOINT_NAMES
from h2h.artifacts.npz import load_versioned_npz, save_versioned_npz
from h2h.errors import ObjectsFormatError

SCHEMA_VERSION = "h2h.objects/1"


@dataclass(frozen=True)
class ObjectTrack:
    """One rigid object over a clip: mesh (object frame), pose per frame, contacts per keypoint.

    Attributes:
        name: the object's name.
        vertices_m: ``(V, 3)`` mesh vertices in the object frame [m].
        faces: ``(F, 3)`` triangle vertex indices.
        T_world_obj: ``(T, 4, 4)`` pose per frame (NaN rows: the pose is unknown at that frame).
        contact_keypoints: ``(C,)`` keypoint names the contact flags refer to.
        contact: ``(T, C)`` bool, keypoint ``c`` touches the object at frame ``t``.
    """

    name: str
    vertices_m: np.ndarray
    faces: np.ndarray
    T_world_obj: np.ndarray
    contact_keypoints: tuple[str, ...]
    contact: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "vertices_m", np.asarray(self.vertices_m, np.float64))
        object.__setattr__(self, "faces", np.asarray(self.faces, np.int64))
        object.__setattr__(self, "T_world_obj", np.asarray(self.T_world_obj, np.float64))
        object.__setattr__(self, "contact_keypoints", tuple(str(n) for n in self.contact_keypoints))
        object.__setattr__(self, "contact", np.asarray(self.contact, bool))
        self.validate()

    @property
    def num_frames(self) -> int:
        return int(self.T_world_obj.shape[0])

    def validate(self) -> None:
        """Shapes, face indices in range, known keypoint names, metric-looking meshes."""
        V, F, P = self.vertices_m, self.faces, self.T_world_obj
        if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3 or not np.isfinite(V).all():
            raise ObjectsFormatError(
                f"object {self.name!r}: vertices_m must be finite (V >= 3, 3), got {V.shape}"
            )
        if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or F.min() < 0 or F.max() >= len(V):
            raise ObjectsFormatError(
                f"object {self.name!r}: faces must be (F, 3) indices into the {len(V)} vertices"
            )
        if P.ndim != 3 or P.shape[1:] != (4, 4):
            raise ObjectsFormatError(f"object {self.name!r}: T_world_obj must be (T, 4, 4), got {P.shape}")
        if self.contact.shape != (P.shape[0], len(self.contact_keypoints)):
            raise ObjectsFormatError(
                f"object {self.name!r}: contact has shape {self.contact.shape}, expected "
                f"({P.shape[0]}, {len(self.contact_keypoints)}) (frames, contact keypoints)"
            )
        unknown = sorted(set(self.contact_keypoints) - set(KEYPOINT_NAMES))
        if unknown:
            raise ObjectsFormatError(f"object {self.name!r}: unknown contact keypoints {unknown[:4]}")
        extent = float(np.ptp(V, axis=0).max())
        if extent > 5.0:
            raise ObjectsFormatError(
                f"object {self.name!r} is {extent:.3g} across: vertices_m must be metres, not millimetres"
            )

    def vertices_world(self, t: int) -> np.ndarray:
        """``(V, 3)`` vertices at frame ``t`` in the world frame (NaN when the pose is unknown)."""
        T = self.T_world_obj[t]
        return self.vertices_m @ T[:3, :3].T + T[:3, 3]


def save_objects(path: str | os.PathLike, objects: tuple[ObjectTrack, ...] | list[ObjectTrack]) -> Path:
    """Write ``objects`` as ``objects.npz`` (schema :data:`SCHEMA_VERSION`), atomically."""
    objects = tuple(objects)
    if not objects:
        raise ObjectsFormatError("no objects to write")
    names = objects[0].contact_keypoints
    if any(o.contact_keypoints != names for o in objects):
        raise ObjectsFormatError("all objects of one file share the same contact_keypoints")
    arrays: dict[str, np.ndarray] = {
        "names": np.array([o.name for o in objects], dtype=str),
        "contact_keypoints": np.array(names, dtype=str),
    }
    for i, o in enumerate(objects):
        arrays[f"vertices_m_{i}"] = o.vertices_m
        arrays[f"faces_{i}"] = o.faces
        arrays[f"T_world_obj_{i}"] = o.T_world_obj
        arrays[f"contact_{i}"] = o.contact
    return save_versioned_npz(path, SCHEMA_VERSION, arrays)


def load_objects(path: str | os.PathLike) -> tuple[ObjectTrack, ...]:
    """Read an ``objects.npz`` written by :func:`save_objects`.

    Raises:
        ObjectsFormatError: missing file, other schema version, missing keys or bad shapes.
    """
    d = load_versioned_npz(
        path, SCHEMA_VERSION, ("names", "contact_keypoints"), ObjectsFormatError, "objects",
        "write it again with h2h.artifacts.objects.save_objects",
    )  # fmt: skip
    names = tuple(str(n) for n in d["contact_keypoints"])
    out = []
    for i, name in enumerate(d["names"]):
        keys = [f"vertices_m_{i}", f"faces_{i}", f"T_world_obj_{i}", f"contact_{i}"]
        missing = [k for k in keys if k not in d]
        if missing:
            raise ObjectsFormatError(f"{path} lacks keys {missing} of object {i}")
        out.append(ObjectTrack(str(name), *(d[k] for k in keys[:3]), names, d[keys[3]]))
    return tuple(out)
