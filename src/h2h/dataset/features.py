"""LeRobot v3.0 feature schema built from an embodiment.

Every feature declares ``dtype``, ``shape`` and ``names`` (one name per dimension), so a column
describes itself. The joint names come from the embodiment's action order
(``embodiment.yaml``); h2h never hard-codes them here.

=============================  ========  =========  =============================================
key                            dtype     shape      meaning
=============================  ========  =========  =============================================
``observation.state``          float32   (J,)       retargeted joint positions q_t [rad]
``action``                     float32   (J,)       next target q_{t+1} [rad] (last frame: q_{T-1})
``quality.status``             int64     (1,)       per-frame label status, index into
                                                    :data:`QUALITY_STATUS_NAMES`
``observation.images.ego``     video     (H, W, 3)  ego (head) camera frame, optional
``observation.images.wrist_*`` video     (H, W, 3)  wrist camera frames, optional
``timestamp``                  float32   (1,)       frame_index / fps [s]
``frame_index`` ...            int64     (1,)       LeRobot bookkeeping columns
=============================  ========  =========  =============================================
"""

from __future__ import annotations

from collections.abc import Sequence

from h2h.artifacts import LABEL_STATUSES
from h2h.embodiment import load_robot
from h2h.errors import DatasetError

CODEBASE_VERSION = "v3.0"
STATE = "observation.state"
ACTION = "action"
QUALITY_STATUS = "quality.status"
EGO_IMAGE = "observation.images.ego"
WRIST_IMAGE_PREFIX = "observation.images.wrist_"

#: ``quality.status`` value -> name: the labels.npz statuses (:data:`h2h.artifacts.status.LABEL_STATUSES`).
QUALITY_STATUS_NAMES: tuple[str, ...] = LABEL_STATUSES

#: LeRobot's bookkeeping columns, identical in every v3.0 dataset.
DEFAULT_FEATURES: dict[str, dict] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def embodiment_joint_names(robot: str | None = None) -> tuple[str, ...]:
    """A robot's joint names in action order (``embodiment.yaml``; default robot when None)."""

    return tuple(load_robot(robot).action_order)


def video_feature(height: int, width: int) -> dict:
    """A LeRobot ``video`` feature of ``height`` x ``width`` RGB frames (info filled at write)."""
    if height <= 0 or width <= 0 or height % 2 or width % 2:
        raise DatasetError(
            f"video frames must have positive even height and width (yuv420p), got "
            f"{height}x{width}; pass an even --image-size such as 480x640"
        )
    return {"dtype": "video", "shape": [int(height), int(width), 3], "names": ["height", "width", "channels"]}


def build_features(
    joint_names: Sequence[str],
    ego_image_hw: tuple[int, int] | None = None,
    wrist_image_hw: dict[str, tuple[int, int]] | None = None,
) -> dict[str, dict]:
    """The dataset's feature dictionary (``meta/info.json['features']``).

    Args:
        joint_names: the J joint names in action order (e.g. :func:`embodiment_joint_names`).
        ego_image_hw: (height, width) [px] of the stored ego frames; None = no ego image feature.
        wrist_image_hw: ``{side: (height, width)}`` of wrist views (feature
            ``observation.images.wrist_<side>``); None or empty = none.

    Returns:
        ``{key: {"dtype", "shape", "names"}}`` in LeRobot's order (data columns, videos, then
        the default bookkeeping columns).
    """
    names = [str(n) for n in joint_names]
    if len(set(names)) != len(names) or not names:
        raise DatasetError(
            f"joint names must be non-empty and unique, got {len(names)} names ({len(set(names))} unique)"
        )
    J = len(names)
    feats: dict[str, dict] = {
        STATE: {"dtype": "float32", "shape": [J], "names": list(names)},
        ACTION: {"dtype": "float32", "shape": [J], "names": list(names)},
        QUALITY_STATUS: {
            "dtype": "int64",
            "shape": [1],
            "names": ["status"],
            "labels": list(QUALITY_STATUS_NAMES),
        },
    }
    if ego_image_hw is not None:
        feats[EGO_IMAGE] = video_feature(*ego_image_hw)
    for side, hw in sorted((wrist_image_hw or {}).items()):
        feats[WRIST_IMAGE_PREFIX + side] = video_feature(*hw)
    feats.update({k: dict(v) for k, v in DEFAULT_FEATURES.items()})
    return feats


def video_keys(features: dict[str, dict]) -> list[str]:
    """Keys of the ``video`` features, in feature order."""
    return [k for k, ft in features.items() if ft["dtype"] == "video"]


def schema_of(features: dict[str, dict]) -> dict[str, tuple]:
    """What must match for two datasets to be appendable: ``{key: (dtype, shape, names)}``."""
    return {
        k: (ft["dtype"], tuple(ft["shape"]), tuple(ft["names"]) if ft.get("names") else None)
        for k, ft in features.items()
    }


def describe_mismatch(existing: dict[str, dict], new: dict[str, dict]) -> str | None:
    """A one-line description of how ``new`` differs from ``existing`` (None when compatible)."""
    a, b = schema_of(existing), schema_of(new)
    if set(a) != set(b):
        only_old, only_new = sorted(set(a) - set(b)), sorted(set(b) - set(a))
        return f"feature keys differ: only in the dataset {only_old}, only in the new episodes {only_new}"
    for k in a:
        if a[k][0] != b[k][0] or a[k][1] != b[k][1]:
            return (
                f"feature {k!r}: dataset has dtype {a[k][0]} shape {list(a[k][1])}, new episodes have "
                f"dtype {b[k][0]} shape {list(b[k][1])}"
            )
        if a[k][2] != b[k][2]:
            na, nb = a[k][2] or (), b[k][2] or ()
            diff = [i for i, (x, y) in enumerate(zip(na, nb, strict=False)) if x != y]
            where = (
                f"first difference at {diff[0]}: {na[diff[0]]!r} vs {nb[diff[0]]!r}"
                if diff
                else f"{len(na)} vs {len(nb)} names"
            )
            return f"feature {k!r} names differ ({where})"
    return None
