"""Single-view fallback: place metric world landmarks in the camera frame from 2D detections.

When a keypoint is seen by one exo camera only, triangulation is impossible. MediaPipe gives
*world landmarks* ``L_i`` (metres, hip-centred, camera-aligned axes: x right, y down, z away
from the camera) for each detection. Their shape is metric but their placement is unknown. We
model the camera-frame points as a scaled, translated copy of that shape::

    X_i = s L_i + t                      (camera frame, metres)

The scale ``s`` comes from bone lengths: ``s = median_b (L_b^subject / ||L_child - L_parent||)``
over the body bones of :data:`~h2h.recovery.bones.BONES` visible in the frame, where
``L_b^subject`` are the subject's bone lengths from the triangulated frames (or ``s = 1`` when
no subject lengths are known: MediaPipe's shape is already roughly metric). Depth follows from
``s``: a larger body at the same image size must be further away.

Given ``s``, the translation ``t`` makes the projections ``(X_i,x / X_i,z, X_i,y / X_i,z)`` match
the undistorted detections ``(x_i, y_i)``. Multiplying out the projection gives two equations
per keypoint that are linear in ``t`` (a PnP with known metric shape and fixed rotation)::

    t_x - x_i t_z = s (x_i L_i,z - L_i,x),     t_y - y_i t_z = s (y_i L_i,z - L_i,y)

solved by confidence-weighted least squares (3x3 normal equations), batched over frames.
Finally ``X_world = R^T (X - t_cam_world)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.artifacts import BODY_KEYPOINTS, KEYPOINT_NAMES
from h2h.capture.calibration import CameraCalibration
from h2h.recovery.bones import BONES, _bone_index


class MonocularPlacement(NamedTuple):
    """Result of :func:`place_monocular`."""

    points_world_m: np.ndarray  # (T, K, 3) NaN where not placed
    valid: np.ndarray  # (T, K) bool
    scale: np.ndarray  # (T,) s (NaN where the frame was not solved)
    t_cam_m: np.ndarray  # (T, 3) translation of the shape in the camera frame [m]
    reprojection_px: np.ndarray  # (T, K) error of the placed points in this camera [px]


def shape_scale(landmarks_m: np.ndarray, lm_valid: np.ndarray, subject_lengths_m: np.ndarray | None,
                keypoint_names: tuple[str, ...] = KEYPOINT_NAMES) -> np.ndarray:
    """Per-frame scale ``s`` (T,) of the landmark shape from body bone lengths (1 if unknown)."""
    T = landmarks_m.shape[0]
    if subject_lengths_m is None:
        return np.ones(T)
    bi = _bone_index(keypoint_names)
    present = [(a, b) for a, b in BONES if a in keypoint_names and b in keypoint_names]
    body = np.array([a in BODY_KEYPOINTS and b in BODY_KEYPOINTS for a, b in present])
    bi, L = bi[body], np.asarray(subject_lengths_m, float)[body]
    d = np.linalg.norm(landmarks_m[:, bi[:, 1]] - landmarks_m[:, bi[:, 0]], axis=-1)  # (T, B)
    ok = lm_valid[:, bi[:, 0]] & lm_valid[:, bi[:, 1]] & (d > 1e-6) & np.isfinite(L)[None]
    with np.errstate(all="ignore"):
        ratio = np.where(ok, L[None] / np.where(ok, d, 1.0), np.nan)
    s = np.ones(T)
    has = ok.any(axis=1)
    if has.any():
        s[has] = np.nanmedian(ratio[has], axis=1)
    return s


def place_monocular(
    camera: CameraCalibration,
    uv_px: np.ndarray,
    confidence: np.ndarray,
    landmarks_m: np.ndarray,
    subject_lengths_m: np.ndarray | None = None,
    keypoint_names: tuple[str, ...] = KEYPOINT_NAMES,
    min_points: int = 3,
) -> MonocularPlacement:
    """Place each frame's world landmarks in the world from one calibrated view (module doc).

    Args:
        camera: the ``CameraCalibration`` of the view.
        uv_px: (T, K, 2) detections [px] (NaN where missing).
        confidence: (T, K) in [0, 1].
        landmarks_m: (T, K, 3) MediaPipe-style world landmarks (camera-aligned axes) [m].
        subject_lengths_m: (B,) subject bone lengths (:func:`h2h.recovery.bones.bone_lengths`)
            or None (scale 1).
        keypoint_names: the K names.
        min_points: frames with fewer keypoints having both a detection and a landmark are not
            placed.

    Returns:
        :class:`MonocularPlacement`; a keypoint is valid where its landmark is known and its
        frame was solved.
    """
    T, K, _ = landmarks_m.shape
    L = np.asarray(landmarks_m, np.float64)
    lm_ok = np.isfinite(L).all(-1)  # (T, K)
    uv = np.asarray(uv_px, np.float64)
    xy = np.asarray(camera.undistort_points(uv), np.float64)  # (T, K, 2)
    w = np.where(lm_ok & np.isfinite(xy).all(-1), np.nan_to_num(np.asarray(confidence, float)), 0.0)
    s = shape_scale(L, lm_ok, subject_lengths_m, keypoint_names)  # (T,)
    Ls = np.nan_to_num(L) * s[:, None, None]  # (T, K, 3)
    x, y = np.nan_to_num(xy[..., 0]), np.nan_to_num(xy[..., 1])
    # Rows of A t = b: [1, 0, -x] t = x Lz - Lx ; [0, 1, -y] t = y Lz - Ly  (scaled shape)
    A = np.zeros((T, K, 2, 3))
    A[..., 0, 0] = 1.0
    A[..., 0, 2] = -x
    A[..., 1, 1] = 1.0
    A[..., 1, 2] = -y
    b = np.stack([x * Ls[..., 2] - Ls[..., 0], y * Ls[..., 2] - Ls[..., 1]], axis=-1)  # (T, K, 2)
    W = w[..., None] ** 2  # (T, K, 1)
    M = np.einsum("tkri,tkr,tkrj->tij", A, np.broadcast_to(W, b.shape), A)  # (T, 3, 3)
    rhs = np.einsum("tkri,tkr,tkr->ti", A, np.broadcast_to(W, b.shape), b)  # (T, 3)
    solved = ((w > 0).sum(axis=1) >= min_points)
    M = np.where(solved[:, None, None], M, np.eye(3))
    t = np.linalg.solve(M, rhs[..., None])[..., 0]  # (T, 3)
    X_cam = Ls + t[:, None, :]  # (T, K, 3)
    solved &= t[:, 2] > 0  # the body must lie in front of the camera
    valid = lm_ok & solved[:, None]
    R, tc = camera.R_cam_world, camera.t_cam_world
    X_world = (X_cam - tc) @ R  # R^T (X - t) for row vectors
    X_world[~valid] = np.nan
    uv_hat = camera.project(X_world)
    err = np.linalg.norm(uv_hat - uv, axis=-1)
    err = np.where(valid & (w > 0), err, np.nan)
    return MonocularPlacement(X_world, valid, np.where(solved, s, np.nan),
                              np.where(solved[:, None], t, np.nan), err.astype(np.float32))
