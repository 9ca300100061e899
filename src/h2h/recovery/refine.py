"""Refine camera extrinsics from the demonstrator's own 2D keypoints (self-calibration).

A lab calibration can be slightly off for the video stream actually recorded: on pose2sim-single
the Qualisys extrinsics (imported exactly as Pose2Sim does) leave a steady detection-minus-
projection bias of about (+20, +5) px in cam01 and (+22, +17) px in cam03 over the whole clip;
rotating the cameras by 0.4-1.0 deg removes it (LOO shoulders 22 -> 11 px, measured with
``benchmarks/bench_recovery.py``). This stage nudges each camera so that the views agree on
the given keypoints (the pipeline passes the body model's arm keypoints and the hand model's
palm), while a prior keeps it near the given calibration (and, with translations free, fixes the
gauge: one similarity transform of every camera and point leaves the image
residuals unchanged).

Model. Camera ``c`` gets a small rotation ``w_c`` (rotation vector, about its optical centre)
and, optionally (``translation=True``), a translation ``d_c`` [m], both in its camera frame::

    x_cam' = exp([w_c]) x_cam + d_c   ->   R_c' = E_c R_c,   t_c' = E_c t_c + d_c

Cost (variable projection: the 3D points are not parameters, they are the confidence-weighted
DLT of all views for the current poses, :func:`~h2h.recovery.triangulation.triangulate_normalized`
without view dropping)::

    sum_{c, n} rho(f_c ||x_cn - proj(R_c' X_n + t_c')||)            [px, Huber rho, scale 10 px]
      + sum_c N_obs * (||w_c|| / sigma_rot)^2 [+ N_obs * (||d_c|| / sigma_m)^2]  (prior, px^2)

with ``x_cn`` the undistorted normalized detections (distortion is independent of the pose, so
undistortion happens once). The prior weight ``N_obs`` makes one sigma cost as much as 1 px of
RMS error over all observations. Solved with ``scipy.optimize.least_squares`` (TRF), with forward-
difference Jacobians that re-solve only the changed camera's share of the DLT normal equations.

Honesty. The refined calibration is fitted to keypoints, so evaluating the leave-one-view-out
error on the SAME frames would be optimistic. :func:`h2h.recovery.pipeline.recover_from_views`
therefore cross-fits: it refines on one half of the clip and measures LOO on the other half, and
the reverse (``refine_extrinsics`` takes the ``frames`` to fit on).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from h2h.capture.calibration import CameraCalibration
from h2h.errors import RecoveryError
from h2h.kinematics import lie
from h2h.recovery.triangulation import (
    camera_arrays,
    dlt_normal_terms,
    solve_normal,
    triangulate_normalized,
    undistort_views,
)

#: Default prior sigmas: rotation [deg] and translation [m] per camera.
DEFAULT_SIGMA_DEG = 1.0
DEFAULT_SIGMA_M = 0.05


class Refinement(NamedTuple):
    """Output of :func:`refine_extrinsics`."""

    cameras: list[CameraCalibration]  # refined, same order and intrinsics
    rotation_deg: np.ndarray  # (C,) |w_c| applied [deg]
    translation_m: np.ndarray  # (C, 3) d_c applied, camera frame [m]
    rms_before_px: float  # robust-free RMS reprojection error of the fit set, before
    rms_after_px: float  # ... and after
    median_before_px: float
    median_after_px: float
    num_observations: int


def apply_delta(camera: CameraCalibration, w: np.ndarray, d: np.ndarray) -> CameraCalibration:
    """``camera`` with ``R' = exp([w]) R`` and ``t' = exp([w]) t + d`` (camera-frame deltas)."""

    E = lie.so3_exp(np.asarray(w, np.float64))
    R = E @ np.asarray(camera.R_cam_world)
    u, _, vt = np.linalg.svd(R)  # keep it an exact rotation
    return CameraCalibration(camera.name, camera.image_size, camera.K, camera.dist, u @ vt,
                             E @ np.asarray(camera.t_cam_world) + np.asarray(d, np.float64))


def refine_extrinsics(
    cameras: Sequence[CameraCalibration],
    uv_px: np.ndarray,
    confidence: np.ndarray,
    keypoints: Sequence[int] | None = None,
    frames: np.ndarray | None = None,
    sigma_deg: float = DEFAULT_SIGMA_DEG,
    sigma_m: float = DEFAULT_SIGMA_M,
    translation: bool = False,
    huber_px: float = 10.0,
    min_views: int = 3,
) -> Refinement:
    """Refine every camera's pose so that the views agree on the given keypoints.

    Args:
        cameras: C >= 3 calibrated cameras.
        uv_px: (C, T, K, 2) detections [px] (NaN where missing).
        confidence: (C, T, K) weights (0 where missing).
        keypoints: indices into K to fit on (default: all).
        frames: indices or a (T,) bool mask of the frames to fit on (default: all).
        sigma_deg, sigma_m: prior sigmas of each camera's rotation [deg] / translation [m].
        translation: also refine the translations (default: rotations only, 3 parameters per
            camera; on pose2sim-single the 6-parameter fit changed between the two halves of
            the clip, i.e. it fitted the motion, while the rotations agreed to ~0.1 deg).
        huber_px: Huber loss scale [px].
        min_views: only points seen by at least this many views enter the fit.

    Returns:
        :class:`Refinement` with the refined cameras and the fit statistics.

    Raises:
        RecoveryError: fewer than 3 cameras, or fewer than 20 usable points.
    """
    from scipy.optimize import least_squares

    C = len(cameras)
    if C < 3:
        raise RecoveryError(f"extrinsic refinement needs >= 3 cameras (got {C}); use the calibration as is")
    uv = np.asarray(uv_px, np.float64)
    w8 = np.asarray(confidence, np.float64)
    if frames is not None:
        uv, w8 = uv[:, frames], w8[:, frames]
    if keypoints is not None:
        uv, w8 = uv[:, :, list(keypoints)], w8[:, :, list(keypoints)]
    uv = uv.reshape(C, -1, 2)  # (C, N, 2)
    w8 = np.where(np.isfinite(uv).all(-1), np.nan_to_num(w8.reshape(C, -1)), 0.0)
    keep = (w8 > 0).sum(0) >= min_views
    uv, w8 = uv[:, keep], w8[:, keep]
    N = uv.shape[1]
    if N < 20:
        raise RecoveryError(
            f"extrinsic refinement needs >= 20 points seen by >= {min_views} views, got {N}; "
            "the demonstrator must be visible in most views"
        )
    xy = undistort_views(cameras, uv)  # (C, N, 2)
    Rt0, focal = camera_arrays(cameras)
    seen = w8 > 0  # (C, N)
    n_obs = int(seen.sum())
    P = 6 if translation else 3  # parameters per camera
    prior = np.sqrt(n_obs) * np.concatenate([np.full(3, 1.0 / np.radians(sigma_deg)),
                                             np.full(3, 1.0 / sigma_m)])[:P]

    def split(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = p.reshape(C, P)
        return q[:, :3], (q[:, 3:] if translation else np.zeros((C, 3)))  # (C, 3) each

    def pose(p: np.ndarray, c: int) -> np.ndarray:
        """Camera ``c``'s (3, 4) ``[R | t]`` at the parameters ``p``."""
        q = p.reshape(C, P)[c]
        E = lie.so3_exp(q[:3])
        t = E @ Rt0[c, :, 3] + (q[3:] if translation else 0.0)
        return np.concatenate([E @ Rt0[c, :, :3], t[:, None]], axis=1)

    def poses(p: np.ndarray) -> np.ndarray:
        return np.stack([pose(p, c) for c in range(C)])

    def image_terms(Rt: np.ndarray, X: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """(n_obs, 2) residuals [px] of the points X (N, 3) valid where ``ok``."""
        Xc = np.einsum("cij,nj->cni", Rt[:, :, :3], np.nan_to_num(X)) + Rt[:, None, :, 3]  # (C, N, 3)
        z = np.maximum(Xc[..., 2:3], 1e-6)
        r = (Xc[..., :2] / z - np.nan_to_num(xy)) * focal[:, None, None]  # (C, N, 2) px
        return np.where((seen & ok[None])[..., None], r, 0.0)[seen]

    def image_residuals(p: np.ndarray) -> np.ndarray:
        Rt = poses(p)
        tri = triangulate_normalized(xy, w8, Rt, focal, drop_outliers=False)
        return image_terms(Rt, tri.points_m, tri.valid)

    def stacked(p: np.ndarray, image: np.ndarray) -> np.ndarray:
        r = image.ravel()
        # Huber on the image term only (soft_l1/huber in least_squares would also damp the prior).
        a = np.abs(r)
        r = np.where(a <= huber_px, r, np.sign(r) * np.sqrt(np.maximum(2 * huber_px * a - huber_px**2, 0.0)))
        return np.concatenate([r, (p.reshape(C, P) * prior).ravel()])

    def residuals(p: np.ndarray) -> np.ndarray:
        return stacked(p, image_residuals(p))

    a_dlt = np.where(seen, w8 * focal[:, None], 0.0)  # the DLT's row weights (triangulate_normalized's)

    def jacobian(p: np.ndarray) -> np.ndarray:
        """Forward differences (steps as least_squares' own, ``diff_step`` 1e-6): a parameter of
        camera c changes only c's share of the DLT normal equations, so each column re-solves
        the 3x3 systems with that share replaced instead of triangulating from scratch."""
        Rt = poses(p)
        tri = triangulate_normalized(xy, w8, Rt, focal, drop_outliers=False)
        ok = tri.valid
        r0 = stacked(p, image_terms(Rt, tri.points_m, ok))
        M_c, rhs_c = dlt_normal_terms(xy, a_dlt, Rt)
        M, rhs = M_c.sum(0), rhs_c.sum(0)
        J = np.empty((r0.size, p.size))
        for j in range(p.size):
            c = j // P
            h = 1e-6 * max(1.0, abs(p[j])) * (1.0 if p[j] >= 0 else -1.0)
            pj = p.copy()
            pj[j] += h
            Rt_j = Rt.copy()
            Rt_j[c] = pose(pj, c)
            Mj, rj = dlt_normal_terms(xy[c:c + 1], a_dlt[c:c + 1], Rt_j[c:c + 1])
            X = solve_normal(M - M_c[c] + Mj[0], rhs - rhs_c[c] + rj[0], ok)
            J[:, j] = (stacked(pj, image_terms(Rt_j, X, ok)) - r0) / (pj[j] - p[j])
        return J

    def stats(p: np.ndarray) -> tuple[float, float]:
        e = np.linalg.norm(image_residuals(p), axis=-1)
        return float(np.sqrt(np.mean(e**2))), float(np.median(e))

    p0 = np.zeros(P * C)
    rms0, med0 = stats(p0)
    sol = least_squares(residuals, p0, jac=jacobian, method="trf", x_scale=1e-2, max_nfev=100)
    rms1, med1 = stats(sol.x)
    w, d = split(sol.x)
    refined = [apply_delta(cam, w[c], d[c]) for c, cam in enumerate(cameras)]
    rot_deg = np.degrees(np.linalg.norm(w, axis=1))
    return Refinement(refined, rot_deg, d.copy(), rms0, rms1, med0, med1, n_obs)
