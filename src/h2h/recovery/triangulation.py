"""Multi-view triangulation: confidence-weighted DLT with greedy outlier-view rejection.

Each exo camera ``c`` has a world -> camera pose ``[R_c | t_c]`` and a detection ``(u, v)`` px
with confidence ``w_c``. After undistortion (``CameraCalibration.undistort_points``) the
detection is a normalized image point ``x_c = (x, y)`` with ``x = X_cam / Z_cam``. For a world
point ``X`` and camera rows ``r_1, r_2, r_3`` of ``[R_c | t_c]`` the DLT constraints are

    (x r_3 - r_1) . [X; 1] = 0,      (y r_3 - r_2) . [X; 1] = 0.

Each residual equals ``Z_cam * (x - x_proj)``: depth times the normalized reprojection error.
We weight the two rows of camera ``c`` by ``a_c = w_c * f_c`` (confidence times the focal length
in px) so that residuals are comparable across cameras (depth times pixel error), and solve the
inhomogeneous weighted least squares for ``X`` (the homogeneous coordinate fixed to 1, exact for
any finite point) through its 3x3 normal equations::

    A_c = [x r_3 - r_1; y r_3 - r_2][:, :3],  b_c = -[x r_3 - r_1; y r_3 - r_2][:, 3]
    (sum_c a_c^2 A_c^T A_c) X = sum_c a_c^2 A_c^T b_c

All ``N = T * K`` problems are solved at once (batched ``np.linalg.solve``); no Python loop
over points.

Outlier views: while the worst view's reprojection error of a point exceeds ``threshold_px``
and at least 3 views are in use (so >= 2 remain after dropping), drop that view and re-solve the
affected points. This loop runs at most ``C - 2`` times over the still-affected subset.

Reprojection errors are measured in undistorted pixels: ``f_c * ||x_c - proj_c(X)||``
(``f_c`` = mean of fx, fy), which equals the distorted-pixel error to first order for the
small distortions of real lenses. A point with fewer than 2 usable views, a degenerate geometry
(near-parallel rays) or a point behind a used camera is returned invalid (NaN position, 0 views).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from h2h.capture.calibration import CameraCalibration
from h2h.errors import RecoveryError

#: Default worst-view reprojection error above which a view is dropped [px].
DEFAULT_THRESHOLD_PX = 15.0


class Triangulation(NamedTuple):
    """Result of :func:`triangulate_normalized` / :func:`triangulate_pixels`; leading shape ``S``."""

    points_m: np.ndarray  # (*S, 3) world frame, metres; NaN where not valid
    valid: np.ndarray  # (*S,) bool
    reprojection_px: np.ndarray  # (*S,) mean error over the views used [px]; NaN where not valid
    views_used: np.ndarray  # (*S,) uint32 bitmask over cameras (bit c = camera c)
    num_views: np.ndarray  # (*S,) int, number of views used (0 where not valid)
    per_view_error_px: np.ndarray  # (C, *S) reprojection error in every camera with a detection


def dlt_normal_terms(xy: np.ndarray, a: np.ndarray, Rt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each camera's share of the weighted inhomogeneous DLT's normal equations ``M X = rhs``.

    Args:
        xy: (C, N, 2) normalized image points (any value where ``a == 0``).
        a: (C, N) row weights (0 = view not used).
        Rt: (C, 3, 4) world -> camera ``[R | t]``.

    Returns:
        ``M_c`` (C, N, 3, 3) and ``rhs_c`` (C, N, 3); ``M = M_c.sum(0)``, ``rhs = rhs_c.sum(0)``.
    """
    x = np.nan_to_num(xy[..., 0])[..., None]  # (C, N, 1)
    y = np.nan_to_num(xy[..., 1])[..., None]
    r1, r2, r3 = Rt[:, None, 0, :], Rt[:, None, 1, :], Rt[:, None, 2, :]  # (C, 1, 4)
    rows = np.stack([x * r3 - r1, y * r3 - r2], axis=2) * a[..., None, None]  # (C, N, 2, 4)
    At = np.swapaxes(rows[..., :3], -1, -2)  # (C, N, 3, 2)
    return At @ rows[..., :3], -(At @ rows[..., 3:])[..., 0]


def solve_normal(M: np.ndarray, rhs: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(N, 3) solutions of the (N, 3, 3) systems ``M X = rhs`` where ``ok``, NaN elsewhere."""
    X = np.linalg.solve(np.where(ok[:, None, None], M, np.eye(3)), rhs[..., None])[..., 0]
    X[~ok] = np.nan
    return X


def _solve(xy: np.ndarray, a: np.ndarray, Rt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted inhomogeneous DLT for N points (arguments as :func:`dlt_normal_terms`).

    Returns:
        ``X`` (N, 3) and ``ok`` (N,) bool (well-conditioned and >= 2 views).
    """
    M_c, rhs_c = dlt_normal_terms(xy, a, Rt)
    M, rhs = M_c.sum(0), rhs_c.sum(0)  # (N, 3, 3), (N, 3)
    n_views = (a > 0).sum(axis=0)
    # Conditioning: smallest/largest eigenvalue of M; parallel rays make it ~0.
    eig = np.linalg.eigvalsh(M)  # (N, 3) ascending
    ok = (n_views >= 2) & (eig[:, 0] > 1e-9 * np.maximum(eig[:, 2], 1e-300))
    return solve_normal(M, rhs, ok), ok


def _errors(X: np.ndarray, xy: np.ndarray, Rt: np.ndarray, focal_px: np.ndarray) -> np.ndarray:
    """Reprojection error [px] of X (N, 3) in every camera -> (C, N); inf behind a camera."""
    Xc = np.einsum("cij,nj->cni", Rt[:, :, :3], X) + Rt[:, None, :, 3]  # (C, N, 3)
    z = Xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = Xc[..., :2] / z[..., None]
        err = np.linalg.norm(proj - xy, axis=-1) * focal_px[:, None]
    return np.where(z > 1e-6, err, np.inf)


def triangulate_normalized(
    xy_norm: np.ndarray,
    weights: np.ndarray,
    Rt: np.ndarray,
    focal_px: np.ndarray,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    drop_outliers: bool = True,
    huber_px: float | None = None,
    irls_iterations: int = 3,
) -> Triangulation:
    """Triangulate many points from C views with confidence weights and outlier-view dropping.

    Args:
        xy_norm: (C, *S, 2) undistorted normalized image coordinates (NaN where not detected).
        weights: (C, *S) detector confidences in [0, 1]; 0 (or NaN xy) means "not detected".
        Rt: (C, 3, 4) world -> camera extrinsics ``[R | t]`` (metres).
        focal_px: (C,) focal length per camera [px], converts normalized to pixel errors.
        threshold_px: drop the worst view while its error exceeds this [px] and >= 3 views remain.
        drop_outliers: set False for plain weighted DLT.
        huber_px: after dropping, re-weight the remaining views by the Huber weight of their
            error, ``min(1, huber_px / err_c)`` (IRLS, ``irls_iterations`` times); None = off.
        irls_iterations: IRLS rounds when ``huber_px`` is set.

    Returns:
        :class:`Triangulation` with leading shape ``S``.
    """
    xy_norm = np.asarray(xy_norm, np.float64)
    weights = np.asarray(weights, np.float64)
    Rt = np.asarray(Rt, np.float64)
    focal_px = np.asarray(focal_px, np.float64).reshape(-1)
    C = Rt.shape[0]
    if xy_norm.shape[0] != C or weights.shape != xy_norm.shape[:-1] or focal_px.shape != (C,):
        raise RecoveryError(
            f"triangulation inputs disagree: xy {xy_norm.shape}, weights {weights.shape}, "
            f"{C} cameras, focal {focal_px.shape}; expected (C, ..., 2), (C, ...), (C, 3, 4), (C,)"
        )
    if C > 32:
        raise RecoveryError(f"at most 32 cameras are supported (views_used is a uint32 bitmask), got {C}")
    S = xy_norm.shape[1:-1]
    xy = xy_norm.reshape(C, -1, 2)  # (C, N, 2)
    w = weights.reshape(C, -1)
    N = xy.shape[1]
    active = np.isfinite(xy).all(-1) & np.isfinite(w) & (w > 0)  # (C, N)
    a = np.where(active, np.nan_to_num(w) * focal_px[:, None], 0.0)
    X, ok = _solve(xy, a, Rt)
    if drop_outliers and C >= 3:
        todo = np.arange(N)
        for _ in range(C - 2):
            err = _errors(X[todo], xy[:, todo], Rt, focal_px)  # (C, n)
            err = np.where(active[:, todo], err, -np.inf)
            worst = np.argmax(err, axis=0)  # (n,)
            worst_err = err[worst, np.arange(len(todo))]
            drop = ok[todo] & (worst_err > threshold_px) & (active[:, todo].sum(0) >= 3)
            if not drop.any():
                break
            todo, worst = todo[drop], worst[drop]
            active[worst, todo] = False
            a[worst, todo] = 0.0
            X[todo], ok[todo] = _solve(xy[:, todo], a[:, todo], Rt)
    if huber_px is not None and huber_px > 0:
        a_base = a.copy()
        for _ in range(int(irls_iterations)):
            e = _errors(np.nan_to_num(X), xy, Rt, focal_px)  # (C, N)
            with np.errstate(divide="ignore", invalid="ignore"):
                hw = np.where(e > huber_px, huber_px / e, 1.0)  # Huber weight of the squared residual
            a = np.where(active, a_base * np.sqrt(np.nan_to_num(hw)), 0.0)
            X2, ok2 = _solve(xy, a, Rt)
            X = np.where(ok2[:, None], X2, X)
    err_all = _errors(np.nan_to_num(X), xy, Rt, focal_px)  # (C, N)
    err_all = np.where(np.isfinite(xy).all(-1) & ok[None], err_all, np.nan)
    in_front = np.all(~active | (err_all < np.inf), axis=0)
    ok &= in_front
    used = active & ok[None]
    n_used = used.sum(0)
    with np.errstate(invalid="ignore"):
        reproj = np.where(used, err_all, 0.0).sum(0) / np.maximum(n_used, 1)
    reproj = np.where(ok, reproj, np.nan)
    bits = (used.astype(np.uint32) << np.arange(C, dtype=np.uint32)[:, None]).sum(0).astype(np.uint32)
    X = np.where(ok[:, None], X, np.nan)
    return Triangulation(
        points_m=X.reshape(*S, 3),
        valid=ok.reshape(S),
        reprojection_px=reproj.reshape(S),
        views_used=bits.reshape(S),
        num_views=n_used.reshape(S),
        per_view_error_px=err_all.reshape(C, *S),
    )


def camera_arrays(cameras: Sequence[CameraCalibration]) -> tuple[np.ndarray, np.ndarray]:
    """``Rt`` (C, 3, 4) and ``focal_px`` (C,) of a list of ``CameraCalibration``."""
    Rt = np.stack([np.hstack([np.asarray(c.R_cam_world, float), np.asarray(c.t_cam_world, float)[:, None]])
                   for c in cameras])
    focal = np.array([0.5 * (float(c.K[0][0]) + float(c.K[1][1])) for c in cameras])
    return Rt, focal


def undistort_views(cameras: Sequence[CameraCalibration], uv_px: np.ndarray) -> np.ndarray:
    """Undistort (C, *S, 2) pixel detections to normalized coordinates (NaN stays NaN)."""
    uv_px = np.asarray(uv_px, np.float64)
    out = np.full(uv_px.shape, np.nan)
    for c, cam in enumerate(cameras):  # loop over cameras only; each call is vectorized
        flat = uv_px[c].reshape(-1, 2)
        good = np.isfinite(flat).all(-1)
        res = np.full(flat.shape, np.nan)
        if good.any():
            res[good] = np.asarray(cam.undistort_points(flat[good]), np.float64).reshape(-1, 2)
        out[c] = res.reshape(uv_px.shape[1:])
    return out


def triangulate_pixels(
    cameras: Sequence[CameraCalibration],
    uv_px: np.ndarray,
    confidence: np.ndarray,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
    drop_outliers: bool = True,
    huber_px: float | None = None,
) -> Triangulation:
    """Undistort pixel detections of C calibrated cameras, then :func:`triangulate_normalized`.

    Args:
        cameras: C ``CameraCalibration`` objects, in the order of ``uv_px``'s first axis.
        uv_px: (C, *S, 2) detections in full-image pixels (NaN where not detected).
        confidence: (C, *S) in [0, 1] (0 where not detected).
        threshold_px: outlier-view threshold [px].
        drop_outliers: set False for plain weighted DLT.
        huber_px: optional Huber IRLS re-weighting scale [px] (see :func:`triangulate_normalized`).
    """
    Rt, focal = camera_arrays(cameras)
    xy = undistort_views(cameras, uv_px)
    return triangulate_normalized(xy, confidence, Rt, focal, threshold_px, drop_outliers, huber_px)


def triangulate_point_reference(
    xy_norm: np.ndarray, weights: np.ndarray, Rt: np.ndarray, focal_px: np.ndarray,
    threshold_px: float = DEFAULT_THRESHOLD_PX,
) -> tuple[np.ndarray, int]:
    """Slow per-point reference of :func:`triangulate_normalized` (for tests).

    Args:
        xy_norm: (C, 2); weights: (C,); Rt: (C, 3, 4); focal_px: (C,).

    Returns:
        ``(X (3,), views_used bitmask)``; X is NaN when not triangulable.
    """
    C = len(Rt)
    active = [bool(np.isfinite(xy_norm[c]).all() and weights[c] > 0) for c in range(C)]

    def solve(act: list[bool]) -> np.ndarray | None:
        rows, rhs = [], []
        for c in range(C):
            if not act[c]:
                continue
            a = weights[c] * focal_px[c]
            x, y = xy_norm[c]
            for r in (x * Rt[c, 2] - Rt[c, 0], y * Rt[c, 2] - Rt[c, 1]):
                rows.append(a * r[:3])
                rhs.append(-a * r[3])
        if len(rows) < 4:
            return None
        return np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]

    X = solve(active)
    while X is not None and sum(active) >= 3:
        errs = []
        for c in range(C):
            if not active[c]:
                errs.append(-np.inf)
                continue
            Xc = Rt[c, :, :3] @ X + Rt[c, :, 3]
            e = np.inf if Xc[2] <= 1e-6 else focal_px[c] * np.linalg.norm(Xc[:2] / Xc[2] - xy_norm[c])
            errs.append(e)
        worst = int(np.argmax(errs))
        if errs[worst] <= threshold_px:
            break
        active[worst] = False
        X = solve(active)
    if X is None:
        return np.full(3, np.nan), 0
    return X, int(sum(1 << c for c in range(C) if active[c]))
