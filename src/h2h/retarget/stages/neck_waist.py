"""Stage 4: neck and waist. An SO(3) residual against the semantic head and torso frames.

For the neck (3 joints, head link in the torso frame) and the waist (3 joints, torso link in
the pelvis frame), Eq. ``part_ik`` with

    r(q) = w Log(R_b(q)^T R_b*)

and the exact Jacobian ``-J_l^{-1}(r) R_b^T J_ang`` (:func:`h2h.retarget.lm.orientation_residual`),
plus ``lam ||q - q_prev||^2``. With 3 joints and 3 residuals the problem is square; the temporal
term keeps it well posed near singular configurations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from h2h.retarget.task import PointTask


@dataclass(frozen=True)
class NeckWaistWeights:
    """``head``, ``torso`` orientation weights [1/rad]; ``lam`` temporal weight."""

    head: float = 0.05
    torso: float = 0.05
    lam: float = 1e-5


def fill_neck_waist_task(
    task: PointTask,
    neck_rows: np.ndarray,
    waist_rows: np.ndarray,
    head_R: np.ndarray,
    torso_R: np.ndarray,
    head_valid: np.ndarray,
    torso_valid: np.ndarray,
    weights: NeckWaistWeights,
    has_neck: bool = True,
    has_waist: bool = True,
) -> None:
    """Write head (torso frame) and torso (pelvis frame) orientation targets ``(T, 3, 3)``.

    A robot without a neck (or waist) has an empty chain there: its rows get zero weight, so the
    solver has nothing to iterate on (a residual no joint can lower would run LM to its limit).
    """
    task.w[neck_rows] = 0.0
    task.w[waist_rows] = 0.0
    task.w_ori[neck_rows] = weights.head * head_valid * has_neck
    task.w_ori[waist_rows] = weights.torso * torso_valid * has_waist
    task.R_target[neck_rows] = head_R
    task.R_target[waist_rows] = torso_R
