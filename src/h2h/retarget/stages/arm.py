"""Stage 2: arms. Damped (LM) Jacobian IK over the 7 arm joints.

Targets (torso link frame, from :mod:`h2h.retarget.targets`): wrist position ``y_w``, elbow
position ``y_e`` (shoulder-relative, arm-scaled) and the hand-root (palm) orientation ``R_h*``.
Per arm, Eq. ``part_ik`` with

    r(q) = [ w_w (p_wrist(q) - y_w) ;  w_e (p_elbow(q) - y_e) ;  w_o Log(R_hand(q)^T R_h*) ]

plus ``lam ||q - q_prev||^2`` and the joint-limit box. The arm shares one batched LM call with
the neck and waist (:mod:`h2h.retarget.stages.neck_waist`): their problems are independent, so
stacking them changes nothing but speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from h2h.retarget.chain import ChainStack
from h2h.retarget.task import PointTask

#: Point indices in the arm chain (see :mod:`h2h.retarget.model`).
HAND, WRIST, ELBOW, SHOULDER = 0, 1, 2, 3


@dataclass(frozen=True)
class ArmWeights:
    """``wrist``, ``elbow`` [1/m]; ``palm`` orientation [1/rad]; ``lam`` temporal weight."""

    wrist: float = 1.0
    elbow: float = 0.3
    palm: float = 0.05
    lam: float = 1e-5


def fill_arm_task(
    task: PointTask,
    rows: np.ndarray,
    wrist: np.ndarray,
    elbow: np.ndarray,
    hand_R: np.ndarray,
    arm_valid: np.ndarray,
    palm_valid: np.ndarray,
    weights: ArmWeights,
) -> None:
    """Write arm targets into stack rows ``rows (T, 2)`` (left, right).

    Args:
        task: a :class:`PointTask` with 2 position rows and ``ori_point = HAND``.
        rows: stack element of each (frame, side).
        wrist, elbow: ``(T, 2, 3)`` targets [m] (torso frame).
        hand_R: ``(T, 2, 3, 3)`` hand-root orientation targets (torso frame).
        arm_valid, palm_valid: ``(T, 2)`` masks; invalid rows get zero weight.
    """
    task.C[rows, 0, WRIST] = 1.0
    task.C[rows, 1, ELBOW] = 1.0
    task.t[rows, 0] = np.where(np.isfinite(wrist), wrist, 0.0)
    task.t[rows, 1] = np.where(np.isfinite(elbow), elbow, 0.0)
    task.w[rows, 0] = weights.wrist * arm_valid
    task.w[rows, 1] = weights.elbow * arm_valid
    task.w_ori[rows] = weights.palm * palm_valid
    task.R_target[rows] = hand_R


_SEED_AXES = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1], [1, 0, 0], [0, 1, 0]], float)


def _rx(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _ry(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rz(a: np.ndarray) -> np.ndarray:
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _pick_branches(a: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Per frame pick branch ``a`` or ``b`` (``(T, k)``): inside the limits first, then the one
    closest to the previous frame's pick (temporal continuity; a cheap scalar pass over frames)."""

    def excess(x: np.ndarray) -> np.ndarray:
        return (np.maximum(lower - x, 0) + np.maximum(x - upper, 0)).sum(-1)

    ea, eb = excess(a), excess(b)
    out = np.where((eb < ea - 1e-9)[:, None], b, a)
    amb = np.abs(ea - eb) <= 1e-9
    prev = np.clip(0.0, lower, upper)  # the first frame: the branch closest to the rest posture
    for t in range(a.shape[0]):
        if amb[t]:
            out[t] = b[t] if np.sum((b[t] - prev) ** 2) < np.sum((a[t] - prev) ** 2) else a[t]
        prev = out[t]
    return out


def arm_seed(
    chain,
    R_hand_rest: np.ndarray,
    shoulder: np.ndarray,
    elbow: np.ndarray,
    wrist: np.ndarray,
    hand_R: np.ndarray,
) -> np.ndarray | None:  # noqa: ANN001 - chain: h2h.retarget.chain.Chain
    """Analytic seed for a pitch-roll-yaw / pitch / roll-pitch-yaw arm hanging along -z at rest.

    With upper-arm direction ``u`` and forearm direction ``f`` (torso frame):
    ``roll = asin(u_y)``, ``pitch = atan2(-u_x, -u_z)``, ``elbow = -angle(u, f)``,
    ``yaw = atan2(f'_y, f'_x)`` with ``f' = (Ry(pitch) Rx(roll))^T f``; the wrist angles are the
    Z-X-Y Euler angles of ``R_fore^T R_hand* R_hand_rest^T``. Returns ``None`` when the chain's
    axes do not follow this layout (the caller then seeds from the previous/home posture).

    Args:
        chain: the arm chain; R_hand_rest: ``(3, 3)`` hand root orientation at q = 0 (torso frame).
        shoulder: ``(3,)``; elbow, wrist: ``(T, 3)`` targets [m]; hand_R: ``(T, 3, 3)`` targets.

    Returns:
        ``(T, 7)`` [rad], clipped to the limits, or ``None``.
    """
    if (
        chain.n != 7
        or not np.allclose(chain.axis, _SEED_AXES)
        or not np.allclose(chain.T_fixed[:, :3, :3], np.eye(3), atol=1e-9)
    ):
        return None
    u = elbow - shoulder
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)
    f = wrist - elbow
    f = f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
    roll_a = np.arcsin(np.clip(u[:, 1], -1, 1))
    pitch_a = np.arctan2(-u[:, 0], -u[:, 2])
    # the second shoulder branch (pitch + pi, pi - roll) points the upper arm the same way
    roll_b = np.where(roll_a >= 0, np.pi, -np.pi) - roll_a
    pitch_b = np.where(pitch_a > 0, pitch_a - np.pi, pitch_a + np.pi)
    pitch, roll = _pick_branches(
        np.stack([pitch_a, roll_a], -1), np.stack([pitch_b, roll_b], -1), chain.lower[:2], chain.upper[:2]
    ).T
    el = -np.arccos(np.clip(np.sum(u * f, -1), -1, 1))
    R_sh = _ry(pitch) @ _rx(roll)
    fl = np.einsum("tji,tj->ti", R_sh, f)
    yaw = np.arctan2(fl[:, 1], fl[:, 0])
    R_fore = R_sh @ _rz(yaw) @ _ry(el)
    Rw = np.swapaxes(R_fore, 1, 2) @ hand_R @ R_hand_rest.T
    wp = np.arcsin(np.clip(Rw[:, 2, 1], -1, 1))
    wy = np.arctan2(-Rw[:, 2, 0], Rw[:, 2, 2])
    wr = np.arctan2(-Rw[:, 0, 1], Rw[:, 1, 1])
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    wa = np.stack([wr, wp, wy], -1)
    wb = np.stack([wrap(wr + np.pi), np.where(wp >= 0, np.pi, -np.pi) - wp, wrap(wy + np.pi)], -1)
    wr, wp, wy = _pick_branches(wa, wb, chain.lower[4:], chain.upper[4:]).T
    q = np.stack([pitch, roll, yaw, el, wr, wp, wy], -1)
    return np.clip(np.nan_to_num(q), chain.lower, chain.upper)


def numeric_arm_seed(
    chain,
    wrist: np.ndarray,
    elbow: np.ndarray,
    hand_R: np.ndarray,
    arm_valid: np.ndarray,
    palm_valid: np.ndarray,
    weights: ArmWeights,
    starts: int = 12,
    iterations: int = 12,
    seed: int = 0,
) -> np.ndarray:  # noqa: ANN001 - chain: h2h.retarget.chain.Chain
    """Multi-start seed for any arm (when :func:`arm_seed`'s axis layout does not apply).

    Solves the arm task (Eq. ``part_ik``, this stage's weights) from the rest posture and
    ``starts - 1`` fixed pseudo-random postures inside the limits, a few LM iterations each, and
    keeps per frame the start with the lowest cost, so the arm's branch (shoulder flipped or not)
    is chosen by the targets instead of by the nearest local minimum of one start.

    Args:
        chain: the arm chain; wrist, elbow: ``(T, 3)``; hand_R: ``(T, 3, 3)``; arm_valid,
            palm_valid: ``(T,)``.

    Returns:
        ``(T, n)`` [rad] inside the limits.
    """

    T, n = wrist.shape[0], chain.n
    lo, hi = chain.lower, chain.upper
    rng = np.random.default_rng(seed)
    q_starts = np.concatenate([np.clip(np.zeros((1, n)), lo, hi), rng.uniform(lo, hi, (starts - 1, n))])
    stack = ChainStack([chain], repeat=T * starts)
    task = PointTask.empty(stack, rows=2, ori_point=HAND)
    rows = np.arange(T * starts).reshape(T, starts)
    rep = lambda a: np.repeat(a, starts, axis=0)[:, None]  # noqa: E731 - (T, ...) -> (T * starts, 1, ...)
    fill_arm_task(
        task,
        rows.reshape(-1, 1),
        rep(wrist),
        rep(elbow),
        rep(hand_R),
        rep(arm_valid),
        rep(palm_valid),
        weights,
    )
    q0 = np.tile(q_starts, (T, 1))
    res = task.solve(q0, stack.lower, stack.upper, q_reg=q0, lam=0.0, iterations=iterations)
    best = np.argmin(res.cost.reshape(T, starts), axis=1)
    return res.q.reshape(T, starts, n)[np.arange(T), best]
