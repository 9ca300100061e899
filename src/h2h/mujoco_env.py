"""MuJoCo, imported with a headless GL backend.

MuJoCo chooses its OpenGL backend (``MUJOCO_GL``) once, when it is first imported, so whichever
module imports it first decides whether rendering works later in the process: compiling a robot's
MJCF on first use (``--robot g1_brainco``) before a replay is rendered left the backend at GLFW,
which fails without a display. Every import goes through :func:`import_mujoco`, which defaults
``MUJOCO_GL`` to ``egl`` (set it to ``osmesa`` or ``glfw`` to choose another).
"""

from __future__ import annotations

import os
from types import ModuleType


def import_mujoco() -> ModuleType:
    """The ``mujoco`` module, ``MUJOCO_GL`` defaulting to ``egl`` before its first import."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco  # lazy: the GL backend must be chosen first

    return mujoco
