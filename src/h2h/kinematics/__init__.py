"""Forward kinematics (numpy, batched; torch, differentiable), site Jacobians and SO(3)/quaternion utilities.

``from h2h.kinematics import KinematicModel, NumpyFK, TorchFK, lie``. ``TorchFK`` is loaded on
first use, so ``import h2h.kinematics`` does not import torch.
"""

from __future__ import annotations

from typing import Any

import h2h.kinematics.lie as lie
from h2h.kinematics.model import CompiledTree, FrameRef, KinematicModel, Site
from h2h.kinematics.numpy_fk import NumpyFK, SitePoses
from h2h.kinematics.urdf import URDFJoint, URDFRobot, parse_urdf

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
    if name == "TorchFK":
        from h2h.kinematics.torch_fk import TorchFK  # lazy: torch

        return TorchFK
    raise AttributeError(f"module 'h2h.kinematics' has no attribute {name!r}")
