"""SO(3) and unit-quaternion utilities (numpy, batched; torch versions of exp/log at the end).

Conventions
-----------
- Rotation matrices ``R`` are ``(..., 3, 3)`` and act on column vectors: ``x_a = R_a_b @ x_b``.
- Rotation vectors ``omega = theta * axis`` are ``(..., 3)`` in [rad].
- Quaternions are ``wxyz`` (scalar first), ``(..., 4)``. ``q`` and ``-q`` are the same rotation
  (double cover); :func:`matrix_to_quat` returns the representative with ``w >= 0``.
- ``rpy`` follows URDF: ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (fixed-axis x, then y, then z).

Maths
-----
exp (Rodrigues):  ``R = I + sin(t)/t [w]x + (1 - cos t)/t^2 [w]x^2``,  ``t = |w|``.
log:  ``t = arccos((tr R - 1)/2)``, ``w = t / (2 sin t) * vee(R - R^T)``. Near ``t = 0`` the
Taylor series of ``t / (2 sin t)`` is used; near ``t = pi`` (where ``R - R^T`` vanishes) the
axis is read from the quaternion of ``R`` instead, which stays well conditioned.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from h2h.errors import KinematicsError

if TYPE_CHECKING:
    import torch

_EPS_SMALL = 1e-6
_COS_3 = float(np.cos(3.0))


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` with ``[v]x @ u = v x u``.

    Args:
        v: ``(..., 3)`` vectors.

    Returns:
        ``(..., 3, 3)`` skew-symmetric matrices.
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`skew` applied to the skew part of ``S``. ``(..., 3, 3) -> (..., 3)``."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], axis=-1
    )


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues), exact to machine precision near 0.

    Args:
        omega: ``(..., 3)`` rotation vectors ``theta * axis`` [rad].

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    omega = np.asarray(omega, dtype=float)
    theta2 = np.sum(omega * omega, axis=-1)
    theta = np.sqrt(theta2)
    small = theta < _EPS_SMALL
    safe = np.where(small, 1.0, theta)
    # a = sin(t)/t, b = (1 - cos t)/t^2 with Taylor expansions for t -> 0
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = skew(omega)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix, robust near 0 and near pi.

    When every angle is below 3 rad: ``w = t / (2 sin t) vee(R - R^T)``, ``t = arccos((tr R - 1) / 2)``
    (Taylor ``1/2 + t^2/12`` near 0; the factor is flat in ``t``, so the arccos error near 0 does
    not reach ``w``). Otherwise the quaternion route (:func:`matrix_to_quat`), well conditioned near
    pi. (The compiled retargeting kernels mirror this in ``h2h.retarget.fast._so3_log``.)

    Args:
        R: ``(..., 3, 3)`` rotation matrices.

    Returns:
        ``(..., 3)`` rotation vectors with angle in ``[0, pi]`` [rad].
    """
    R = np.asarray(R, dtype=float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    c = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    if not np.all(c > _COS_3):
        return quat_to_rotvec(matrix_to_quat(R))
    t = np.arccos(c)
    small = t < 1e-4
    k = np.where(small, 0.5 + t * t / 12.0, t / (2.0 * np.sin(np.where(small, 1.0, t))))
    v = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1
    )  # (..., 3) vee(R - R^T)
    return k[..., None] * v


def so3_left_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse left Jacobian of SO(3) at rotation vectors ``phi (..., 3)``.

    ``J_l^{-1}(phi) = I - 1/2 [phi]x + (1/t^2 - (1 + cos t) / (2 t sin t)) [phi]x^2``, ``t = |phi|``
    (Taylor coefficient ``1/12 + t^2/720`` near 0). It satisfies
    ``Log(exp(d) exp(phi)) = phi + J_l^{-1}(phi) d + O(d^2)``.
    """
    t = np.linalg.norm(phi, axis=-1)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    coef = np.where(
        small,
        1.0 / 12.0 + t**2 / 720.0,
        1.0 / ts**2 - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(np.where(small, 1.0, ts))),
    )
    K = skew(phi)
    return np.eye(3) - 0.5 * K + coef[..., None, None] * (K @ K)


def quat_to_rotvec(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation vector of a unit quaternion ``(..., 4) -> (..., 3)``, angle in ``[0, pi]``.

    Uses ``theta = 2 atan2(|v|, |w|)`` (well conditioned everywhere) and the sign of ``w`` to
    pick the short way round.
    """
    q = np.asarray(quat_wxyz, dtype=float)
    q = np.where(q[..., :1] < 0.0, -q, q)  # w >= 0 -> theta in [0, pi]
    w, v = q[..., 0], q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    theta = 2.0 * np.arctan2(n, w)
    small = n < _EPS_SMALL
    safe_n = np.where(small, 1.0, n)
    # theta / n -> 2 / w (1 + n^2 / (3 w^2) ...) for n -> 0
    w_safe = np.where(small, w, 1.0)
    scale = np.where(small, 2.0 / w_safe * (1.0 - n * n / (3.0 * w_safe * w_safe)), theta / safe_n)
    return scale[..., None] * v


def rotvec_to_quat(omega: np.ndarray) -> np.ndarray:
    """Unit quaternion (wxyz) of a rotation vector ``(..., 3) -> (..., 4)``."""
    omega = np.asarray(omega, dtype=float)
    theta = np.linalg.norm(omega, axis=-1)
    small = theta < _EPS_SMALL
    safe = np.where(small, 1.0, theta)
    s = np.where(small, 0.5 - theta * theta / 48.0, np.sin(0.5 * safe) / safe)
    return np.concatenate([np.cos(0.5 * theta)[..., None], s[..., None] * omega], axis=-1)


def quat_normalize(quat_wxyz: np.ndarray) -> np.ndarray:
    """Unit-norm quaternion; raises :class:`h2h.errors.KinematicsError` on a zero quaternion."""

    q = np.asarray(quat_wxyz, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0.0):
        raise KinematicsError("cannot normalize a zero quaternion; give a non-zero (w, x, y, z)")
    return q / n


def quat_conj(quat_wxyz: np.ndarray) -> np.ndarray:
    """Conjugate ``(w, -x, -y, -z)``; the inverse rotation for unit quaternions."""
    q = np.asarray(quat_wxyz, dtype=float)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_mul(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``), broadcasting over ``...``."""
    a = np.asarray(a_wxyz, dtype=float)
    b = np.asarray(b_wxyz, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (normalized first), ``(..., 4) -> (..., 3, 3)``."""
    w, x, y, z = np.moveaxis(quat_normalize(quat_wxyz), -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return R.reshape(R.shape[:-1] + (3, 3))  # (..., 3, 3)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (wxyz, ``w >= 0``) of a rotation matrix (Shepperd's method).

    Picks, per matrix, the largest of ``4w^2, 4x^2, 4y^2, 4z^2`` as the pivot, so the square
    root is never taken of a small number (robust at 180 degrees).

    Args:
        R: ``(..., 3, 3)`` rotation matrices.

    Returns:
        ``(..., 4)`` quaternions.
    """
    R = np.asarray(R, dtype=float)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    # candidates, each proportional to the quaternion (scaled by 4*pivot component)
    cands = np.stack(
        [
            np.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            np.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            np.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )  # (..., 4, 4)
    diag = np.stack([cands[..., 0, 0], cands[..., 1, 1], cands[..., 2, 2], cands[..., 3, 3]], -1)
    pick = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, pick[..., None, None], axis=-2)[..., 0, :]  # (..., 4)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF ``rpy`` [rad] to ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``. ``(..., 3) -> (..., 3, 3)``."""
    rpy = np.asarray(rpy, dtype=float)
    cr, cp, cy = np.cos(rpy[..., 0]), np.cos(rpy[..., 1]), np.cos(rpy[..., 2])
    sr, sp, sy = np.sin(rpy[..., 0]), np.sin(rpy[..., 1]), np.sin(rpy[..., 2])
    R = np.stack(
        [
            cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr,
        ],
        axis=-1,
    )  # fmt: skip
    return R.reshape(R.shape[:-1] + (3, 3))  # (..., 3, 3)


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rpy_to_matrix`; pitch in ``[-pi/2, pi/2]``. ``(..., 3, 3) -> (..., 3)``.

    At gimbal lock (``|pitch| = pi/2``) roll is set to 0 and yaw absorbs the rotation.
    """
    R = np.asarray(R, dtype=float)
    pitch = np.arctan2(-R[..., 2, 0], np.hypot(R[..., 0, 0], R[..., 1, 0]))
    lock = np.hypot(R[..., 0, 0], R[..., 1, 0]) < 1e-9
    roll = np.where(lock, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(lock, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def random_rotations(n: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """``n`` uniformly random rotation matrices ``(n, 3, 3)`` (normalized Gaussian quaternions)."""
    rng = np.random.default_rng() if rng is None else rng
    return quat_to_matrix(rng.normal(size=(n, 4)))


# --- torch versions (imported lazily; used by policy losses) -------------------------------------
def torch_so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Torch :func:`so3_exp`: ``(..., 3) -> (..., 3, 3)``, differentiable, safe at 0."""
    import torch

    theta2 = (omega * omega).sum(-1)
    small = theta2 < _EPS_SMALL**2
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    safe = safe2.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(safe)) / safe2)
    x, y, z = omega.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(omega.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def torch_matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Torch :func:`matrix_to_quat` (Shepperd pivoting, ``w >= 0``): ``(..., 3, 3) -> (..., 4)``."""
    import torch

    m = R
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    cands = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )  # (..., 4, 4)
    diag = torch.diagonal(cands, dim1=-2, dim2=-1)  # (..., 4)
    pick = diag.argmax(-1)
    q = torch.gather(cands, -2, pick[..., None, None].expand(pick.shape + (1, 4)))[..., 0, :]
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def torch_so3_log(R: torch.Tensor) -> torch.Tensor:
    """Torch :func:`so3_log`: ``(..., 3, 3) -> (..., 3)``, via the quaternion (robust near pi)."""
    import torch

    q = torch_matrix_to_quat(R)
    w, v = q[..., 0], q[..., 1:]
    n2 = (v * v).sum(-1)
    small = n2 < _EPS_SMALL**2
    n = torch.where(small, torch.ones_like(n2), n2).sqrt()
    theta = 2.0 * torch.atan2(n, w)
    scale = torch.where(small, 2.0 / w * (1.0 - n2 / (3.0 * w * w)), theta / n)
    return scale[..., None] * v


def axis_rotation(axis: int, a: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` about coordinate axis ``axis`` (0 x, 1 y, 2 z) by angles
    ``a (...)`` [rad]."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., j, j], R[..., i, j], R[..., j, i] = c, c, -s, s
    return R
