"""Forward kinematics (numpy, batched; torch, differentiable), site Jacobians and SO(3)/quaternion utilities.

``from h2h.kinematics import KinematicModel, NumpyFK, TorchFK, lie``. Names are loaded lazily,
so ``import h2h.kinematics`` imports neither torch nor the model code until first use.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from h2h.kinematics import lie
    from h2h.kinematics.model import CompiledTree, FrameRef, KinematicModel, Site
    from h2h.kinematics.numpy_fk import NumpyFK, SitePoses
    from h2h.kinematics.torch_fk import TorchFK
    from h2h.kinematics.urdf import URDFJoint, URDFRobot, parse_urdf

_EXPORTS = {
    "KinematicModel": "h2h.kinematics.model",
    "Site": "h2h.kinematics.model",
    "CompiledTree": "h2h.kinematics.model",
    "FrameRef": "h2h.kinematics.model",
    "NumpyFK": "h2h.kinematics.numpy_fk",
    "SitePoses": "h2h.kinematics.numpy_fk",
    "TorchFK": "h2h.kinematics.torch_fk",
    "URDFJoint": "h2h.kinematics.urdf",
    "URDFRobot": "h2h.kinematics.urdf",
    "parse_urdf": "h2h.kinematics.urdf",
}

__all__ = [
    "CompiledTree",
    "FrameRef",
    "KinematicModel",
    "NumpyFK",
    "Site",
    "SitePoses",
    "TorchFK",
    "URDFJoint",
    "URDFRobot",
    "lie",
    "parse_urdf",
]


def __getattr__(name: str) -> Any:
    if name == "lie":
        return importlib.import_module("h2h.kinematics.lie")
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'h2h.kinematics' has no attribute {name!r}")
