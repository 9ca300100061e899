"""Kinematic convention: body-part frames built from skeleton keypoints (batched over frames).

All frames are right-handed rotation matrices ``R_world_frame (T, 3, 3)`` (columns = frame axes
in world coordinates) with an origin ``(T, 3)`` [m]. Axes follow the robot base: x forward,
y left, z up. The same functions are applied to human keypoints and to robot keypoints (FK), so
any fixed offset between a keypoint frame and a robot link is a constant the calibration absorbs.

Frames:
- **root / pelvis**: origin mid-hip, ``y = ortho(l_hip - r_hip, z_world)``, ``z = z_world``.
  When the hips are not visible the chest is used instead (mid-shoulder, shoulder line).
- **torso**: origin mid-shoulder, ``y = normalize(l_sh - r_sh)``, ``z = ortho(mid_sh - mid_hip, y)``
  (world up when the hips are missing), ``x = y x z``.
- **neck**: the rotation half-way (slerp 0.5) between torso and head, origin mid-shoulder.
- **head** (semantic): origin mid-ears, ``y = normalize(l_ear - r_ear)`` (eyes if ears are
  missing), ``x = ortho(nose - mid_ears, y)``, ``z = x x y``. The nose sits below the ear line,
  so this frame is pitched relative to the anatomical head frame; :data:`HEAD_LAYOUT_M` is the
  canonical layout used to remove that constant offset (:func:`head_frame_offset`).
- **palm** per hand: origin wrist, ``x = normalize(middle_mcp - wrist)``,
  ``y = s ortho(index_mcp - pinky_mcp, x)`` with ``s = +1`` (left) / ``-1`` (right), ``z = x x y``
  (the palm normal, out of the palm, for both hands).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from h2h.artifacts.keypoints import HEAD_LAYOUT_M
from h2h.kinematics import lie


class Frame(NamedTuple):
    """``R (T, 3, 3)`` world <- frame and ``origin (T, 3)`` [m]; ``valid (T,)`` bool."""

    R: np.ndarray
    origin: np.ndarray
    valid: np.ndarray


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    return v / np.where(n > 1e-12, n, np.nan)


def _ortho(v: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Unit component of ``v`` orthogonal to unit ``axis`` (NaN if degenerate)."""
    return _normalize(v - np.sum(v * axis, axis=-1, keepdims=True) * axis)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` for ``(..., 3)`` arrays (cheaper than ``np.cross`` on small batches)."""
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def frame_from_xy(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Rotation with columns ``x, y, x cross y`` (x, y orthonormal) ``(T, 3) -> (T, 3, 3)``."""
    return np.stack([x, y, _cross(x, y)], axis=-1)


def frame_from_yz(y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Rotation with columns ``y cross z, y, z`` ``(T, 3) -> (T, 3, 3)``."""
    return np.stack([_cross(y, z), y, z], axis=-1)


def _finite(*arrs: np.ndarray) -> np.ndarray:
    out = np.ones(arrs[0].shape[0], bool)
    for a in arrs:
        out &= np.isfinite(a).reshape(a.shape[0], -1).all(axis=1)
    return out


def palm_frame(
    wrist: np.ndarray, index_mcp: np.ndarray, middle_mcp: np.ndarray, pinky_mcp: np.ndarray, side: str
) -> Frame:
    """Palm frame from the wrist and the index, middle and pinky MCPs (each ``(T, 3)`` [m])."""
    s = 1.0 if side == "left" else -1.0
    x = _normalize(middle_mcp - wrist)
    y = s * _ortho(index_mcp - pinky_mcp, x)
    R = frame_from_xy(x, y)
    return Frame(R, wrist, _finite(R, wrist))


def root_frame(l_hip: np.ndarray, r_hip: np.ndarray, l_sh: np.ndarray, r_sh: np.ndarray) -> Frame:
    """Root (pelvis) frame from the hips, falling back to the chest per frame. ``valid`` is False
    only when neither pair is visible."""
    z = np.broadcast_to(np.array([0.0, 0.0, 1.0]), l_hip.shape)
    hips = _finite(l_hip, r_hip)
    a = np.where(hips[:, None], l_hip, l_sh)
    b = np.where(hips[:, None], r_hip, r_sh)
    y = _ortho(a - b, z)
    R = frame_from_yz(y, z)
    return Frame(R, 0.5 * (a + b), _finite(R, a, b))


def torso_frame(l_sh: np.ndarray, r_sh: np.ndarray, l_hip: np.ndarray, r_hip: np.ndarray) -> Frame:
    """Torso frame from shoulders and hips (world up replaces the spine when hips are missing)."""
    y = _normalize(l_sh - r_sh)
    mid_sh = 0.5 * (l_sh + r_sh)
    spine = mid_sh - 0.5 * (l_hip + r_hip)
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), spine.shape)
    spine = np.where(_finite(spine)[:, None], spine, up)
    z = _ortho(spine, y)
    R = frame_from_yz(y, z)
    return Frame(R, mid_sh, _finite(R, mid_sh))


def head_frame(
    nose: np.ndarray, l_eye: np.ndarray, r_eye: np.ndarray, l_ear: np.ndarray, r_ear: np.ndarray
) -> Frame:
    """Semantic head frame from eyes, ears and nose (each ``(T, 3)``); ears fall back to eyes."""
    ears = _finite(l_ear, r_ear)
    a = np.where(ears[:, None], l_ear, l_eye)
    b = np.where(ears[:, None], r_ear, r_eye)
    y = _normalize(a - b)
    mid = 0.5 * (a + b)
    x = _ortho(nose - mid, y)
    R = frame_from_xy(x, y)
    return Frame(R, mid, _finite(R, mid))


def head_frame_offset() -> np.ndarray:
    """``R_anatomical_semantic (3, 3)``: the semantic head frame of :data:`HEAD_LAYOUT_M`.

    The anatomical head orientation is ``R_semantic @ head_frame_offset().T``.
    """
    return _head_frame_offset().copy()


@functools.lru_cache(maxsize=1)
def _head_frame_offset() -> np.ndarray:
    L = {k: np.array(v)[None] for k, v in HEAD_LAYOUT_M.items()}
    return head_frame(L["nose"], L["left_eye"], L["right_eye"], L["left_ear"], L["right_ear"]).R[0]


def slerp_half(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation half-way between ``Ra`` and ``Rb`` (``(T, 3, 3)``): ``Ra Exp(Log(Ra^T Rb) / 2)``."""

    w = lie.so3_log(np.swapaxes(Ra, -1, -2) @ Rb)
    return Ra @ lie.so3_exp(0.5 * w)
