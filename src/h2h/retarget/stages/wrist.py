"""Stage 3: wrist refinement with guarded acceptance (Eq. ``guarded_accept``).

After the arm solve the 3 wrist joints (roll, pitch, yaw) are refined alone, shoulder and elbow
fixed, on the stage residual

    E(q) = ||w_w (p_wrist(q) - y_w)||^2 + ||w_o Log(R_hand(q)^T R_h*)||^2

with a larger orientation weight than the arm stage. The refinement ``q~`` replaces the arm
solution ``q_base`` only when ``E(q~) < E(q_base) - eps``; otherwise ``q_base`` is kept, so a
local solver failure never degrades a good label.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WristWeights:
    """``wrist`` [1/m], ``palm`` [1/rad], acceptance margin ``eps``, LM ``iterations``."""

    wrist: float = 1.0
    palm: float = 0.3
    eps: float = 1e-12
    iterations: int = 3


def guarded_accept(
    q_base: np.ndarray, q_new: np.ndarray, E_base: np.ndarray, E_new: np.ndarray, eps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. ``guarded_accept``: per problem, ``q_new`` if ``E_new < E_base - eps`` else ``q_base``.

    Args:
        q_base, q_new: ``(B, n)`` baseline and refined solutions.
        E_base, E_new: ``(B,)`` stage residuals.
        eps: required improvement.

    Returns:
        ``q (B, n)`` and the ``accepted (B,)`` decisions.
    """
    accepted = np.asarray(E_new) < np.asarray(E_base) - eps
    return np.where(accepted[:, None], q_new, q_base), accepted
