"""Stage 1: hands. Seed retargeter + per-finger Levenberg-Marquardt on 4 joints.

Targets (palm-link frame of the robot hand, metres), from the calibrated human hand
(:func:`hand_targets`), for finger ``f`` with human keypoints ``a, b, c, tip``
(thumb: cmc, mcp, ip, tip; others: mcp, pip, dip, tip):

    y_tip = w_r + s R_off R_palm^T (x_tip - x_wrist)                  (similarity T_{h->r})
    d_1 = R_off R_palm^T unit(x_b - x_a),  d_2 = ... unit(x_c - x_b),  d_3 = ... unit(x_tip - x_c)

with ``s`` the hand-length ratio, ``R_palm`` the human palm frame, ``R_off`` the robot's palm
keypoint frame in palm-link coordinates and ``w_r`` the robot wrist point. Per finger the
residual (Eq. ``part_ik``) is

    r(q) = [ w_tip (p_tip(q) - y_tip) ;  w_dir ((p_{k+1}(q) - p_k(q)) / L_k - d_k), k = 1..3 ]

over the robot points ``p = (joint1, joint3, joint4, tip)`` with rest segment lengths ``L_k``,
plus ``lam ||q - q_prev||^2``, box-constrained to the joint limits.

The seed maps human segment angles to joint angles: joint1 = signed flexion of ``d_1`` from
the robot's rest proximal direction about joint1's axis, joint2 = 0, joint3 = angle(d_1, d_2),
joint4 = angle(d_2, d_3), each less the robot's rest bend there (:func:`rest_bends`),
clipped to the limits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from h2h.errors import RetargetError
from h2h.retarget.chain import Chain, ChainStack, URDFJoint, chain_from_urdf
from h2h.retarget.convention import Frame, palm_frame
from h2h.retarget.task import PointTask

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
#: Robot tip-site finger names (CONTRACTS: ``{side}_{thumb,index,middle,ring,little}_tip``).
ROBOT_FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
#: Human keypoints of each finger's chain points (joint1, joint3, joint4, tip).
FINGER_KEYPOINTS: dict[str, tuple[str, str, str, str]] = {
    "thumb": ("thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip"),
    "index": ("index_mcp", "index_pip", "index_dip", "index_tip"),
    "middle": ("middle_mcp", "middle_pip", "middle_dip", "middle_tip"),
    "ring": ("ring_mcp", "ring_pip", "ring_dip", "ring_tip"),
    "pinky": ("pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip"),
}
CHAIN_POINTS = ("joint1", "joint3", "joint4", "tip")


@dataclass(frozen=True)
class HandModel:
    """One robot hand as five 4-joint chains in its root (palm) link frame.

    Attributes:
        side: ``"left"`` or ``"right"``.
        root_link: the hand root link (chain base).
        chains: five :class:`Chain` (thumb..little), points ``CHAIN_POINTS``.
        joint_names: the 20 joints, finger-major (finger1 joint1..4, ..., finger5 joint4).
        wrist_pos: ``(3,)`` robot wrist point in the root frame [m].
        rest_keypoints: ``(21, 3)`` robot hand keypoints at q = 0 in MediaPipe order [m].
        R_off: ``(3, 3)`` robot palm keypoint frame in root-link coordinates.
        length_m: robot hand length: wrist->middle joint1 + middle segments [m].
        seg_len: ``(5, 3)`` rest lengths of the three segments per finger [m].
    """

    side: str
    root_link: str
    chains: tuple[Chain, ...]
    joint_names: tuple[str, ...]
    wrist_pos: np.ndarray
    rest_keypoints: np.ndarray
    R_off: np.ndarray
    length_m: float
    seg_len: np.ndarray

    @property
    def lower(self) -> np.ndarray:
        return np.concatenate([c.lower for c in self.chains])

    @property
    def upper(self) -> np.ndarray:
        return np.concatenate([c.upper for c in self.chains])

    @classmethod
    def from_urdf_joints(
        cls,
        joints: dict[str, URDFJoint],
        side: str,
        root_link: str | None = None,
        tip_T: dict[int, tuple[str, np.ndarray]] | None = None,
        wrist: tuple[str, np.ndarray] | None = None,
    ) -> HandModel:
        """Build from parsed URDF joints named ``{side}_finger{1..5}_joint{1..4}`` (Wuji naming).

        Args:
            joints: :func:`h2h.retarget.chain.read_urdf_joints` output.
            side: ``"left"`` or ``"right"``.
            root_link: chain base; default the parent link of ``{side}_finger1_joint1``.
            tip_T: finger (1..5) -> (link, T_link_tip); default the fixed child link of joint4's link.
            wrist: (link, T_link_wrist) of the wrist point; default the root link origin.
        """
        by_name = {j.name: j for j in joints.values()}
        need = [f"{side}_finger{f}_joint{k}" for f in range(1, 6) for k in range(1, 5)]
        missing = [n for n in need if n not in by_name]
        if missing:
            raise RetargetError(
                f"robot hand lacks joints {missing[:4]}...; expected Wuji naming "
                f"{side}_finger<1..5>_joint<1..4>"
            )
        root_link = root_link or by_name[f"{side}_finger1_joint1"].parent
        chains = []
        for f in range(1, 6):
            l4 = by_name[f"{side}_finger{f}_joint4"].child
            if tip_T and f in tip_T:
                tip = tip_T[f]
            else:
                kids = [j for j in joints.values() if j.parent == l4 and j.type == "fixed"]
                if not kids:
                    raise RetargetError(f"no fixed tip link under {l4!r}; pass tip_T")
                tip = (kids[0].child, np.eye(4))
            pts = {
                "joint1": (by_name[f"{side}_finger{f}_joint1"].child, np.eye(4)),
                "joint3": (by_name[f"{side}_finger{f}_joint3"].child, np.eye(4)),
                "joint4": (l4, np.eye(4)),
                "tip": tip,
            }
            chains.append(chain_from_urdf(joints, root_link, pts))
        if wrist is None:
            wrist_pos = np.zeros(3)
        else:
            wrist_pos = chain_from_urdf(joints, root_link, {"w": wrist}).T_point[0, :3, 3]
        stack = ChainStack(chains)
        rest = stack.fk(np.zeros((5, stack.n))).pos  # (5, 4, 3)
        kp = np.concatenate([wrist_pos[None], rest.reshape(20, 3)])  # (21, 3) MediaPipe order
        R_off = palm_frame(kp[None, 0], kp[None, 5], kp[None, 9], kp[None, 17], side).R[0]
        seg = np.linalg.norm(np.diff(rest, axis=1), axis=-1)  # (5, 3)
        length = float(np.linalg.norm(rest[2, 0] - wrist_pos) + seg[2].sum())
        names = tuple(n for c in chains for n in c.joint_names)
        return cls(side, root_link, tuple(chains), names, wrist_pos, kp, R_off, length, seg)


def human_hand_length(kp: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Robust (median over frames) human hand length: wrist->middle_mcp + middle finger bones [m].

    Args:
        kp: ``(T, 21, 3)`` hand keypoints, MediaPipe order [m].
        valid: ``(T, 21)`` bool; frames with any of the 5 keypoints missing are skipped.
    """
    idx = [0, 9, 10, 11, 12]
    seg = np.linalg.norm(np.diff(kp[:, idx], axis=1), axis=-1).sum(axis=1)  # (T,)
    ok = np.isfinite(seg)
    if valid is not None:
        ok &= valid[:, idx].all(axis=1)
    if not ok.any():
        return float("nan")
    return float(np.median(seg[ok]))


class HandTargets(NamedTuple):
    """Calibrated hand targets in the robot hand root frame: ``tip (T, 5, 3)`` [m],
    ``dirs (T, 5, 3, 3)`` unit segment directions, ``valid (T, 5)`` finger fully observed,
    ``palm_valid (T,)`` the palm frame is defined."""

    tip: np.ndarray
    dirs: np.ndarray
    valid: np.ndarray
    palm_valid: np.ndarray


_FINGER_IDX = np.array([[1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11, 12], [13, 14, 15, 16], [17, 18, 19, 20]])


def hand_targets(
    kp: np.ndarray, model: HandModel, scale: float, frame: str = "palm", palm: Frame | None = None
) -> HandTargets:
    """Map human hand keypoints ``(T, 21, 3)`` [m] (NaN = missing) into robot hand targets.

    Args:
        frame: ``"palm"`` aligns the human palm frame to the robot's (``R = R_off R_palm^T``);
            ``"given"`` takes the keypoints as already expressed in the robot hand root's axes
            (``R = I``, e.g. dex-retargeting's wrist frame for the Wuji hand).
        palm: the human palm frame when already computed (:func:`palm_frame` of ``kp``).
    """
    if palm is None:
        palm = palm_frame(kp[:, 0], kp[:, 5], kp[:, 9], kp[:, 17], model.side)
    if frame == "given":
        M = np.broadcast_to(np.eye(3), palm.R.shape)
    elif frame == "palm":
        M = model.R_off @ np.swapaxes(palm.R, 1, 2)  # (T, 3, 3) human world -> robot root
    else:
        raise RetargetError(f"unknown hand frame {frame!r}; use 'palm' or 'given'")
    rel = np.einsum("tij,tkj->tki", M, kp - kp[:, :1])  # (T, 21, 3)
    fk = rel[:, _FINGER_IDX]  # (T, 5, 4, 3)
    tip = model.wrist_pos + scale * fk[:, :, 3]
    seg = np.diff(fk, axis=2)  # (T, 5, 3, 3)
    dirs = seg / np.linalg.norm(seg, axis=-1, keepdims=True)
    valid = np.isfinite(fk).all(axis=(2, 3)) & palm.valid[:, None]
    return HandTargets(tip, dirs, valid, palm.valid)


def rest_bends(model: HandModel) -> np.ndarray:
    """``(5, 2)`` signed bend [rad] between consecutive segments at q = 0, at joint3 and joint4.

    Positive where the rest bend is in the direction the joint flexes (the sign of the bend
    against the derivative of the distal segment direction with respect to the joint). The Wuji
    fingers are built with 2.4-3.1 deg rest bends, so joint angle = human bend - rest bend.
    """
    out = np.zeros((len(model.chains), 2))
    for f, c in enumerate(model.chains):
        stack = ChainStack([c])

        def dirs(q: np.ndarray, stack: ChainStack = stack) -> np.ndarray:
            d = np.diff(stack.fk(q[None]).pos[0], axis=0)  # (3, 3) segments
            return d / np.linalg.norm(d, axis=-1, keepdims=True)

        d0 = dirs(np.zeros(c.n))
        for k, joint in enumerate((2, 3)):
            dq = np.zeros(c.n)
            dq[joint] = 1e-6
            flex = (dirs(dq)[k + 1] - d0[k + 1]) / 1e-6  # where the distal segment goes as q grows
            bend = np.arccos(np.clip(d0[k] @ d0[k + 1], -1, 1))
            out[f, k] = bend * np.sign(flex @ (d0[k + 1] - d0[k]))
    return out


def hand_seed(model: HandModel, targets: HandTargets) -> np.ndarray:
    """Analytic seed ``(T, 5, 4)`` [rad] from human segment angles (see module docstring), less the
    robot's rest bends (:func:`rest_bends`)."""
    T = targets.tip.shape[0]
    d = np.nan_to_num(targets.dirs)  # (T, 5, 3, 3)
    q = np.zeros((T, 5, 4))
    bends = rest_bends(model)
    for f, c in enumerate(model.chains):
        rest = model.rest_keypoints[_FINGER_IDX[f]]  # (4, 3)
        u0 = rest[1] - rest[0]
        u0 = u0 / np.linalg.norm(u0)
        a1 = c.T_fixed[0, :3, :3] @ c.axis[0]
        d1 = d[:, f, 0]
        q[:, f, 0] = np.arctan2(np.cross(u0, d1) @ a1, d1 @ u0)
        q[:, f, 2] = np.arccos(np.clip(np.sum(d[:, f, 0] * d[:, f, 1], -1), -1, 1)) - bends[f, 0]
        q[:, f, 3] = np.arccos(np.clip(np.sum(d[:, f, 1] * d[:, f, 2], -1), -1, 1)) - bends[f, 1]
        q[:, f] = np.clip(q[:, f], c.lower, c.upper)
    return q


@dataclass(frozen=True)
class HandWeights:
    """Hand stage weights: ``tip`` [1/m], ``direction`` [unitless], ``lam`` temporal [1/rad^2];
    LM ``iterations`` and stopping ``tolerance_m`` (weighted residual norm) for :func:`solve_hand`."""

    tip: float = 1.0
    direction: float = 0.002
    lam: float = 1e-6
    iterations: int = 20
    tolerance_m: float = 5e-5


def hand_coefficients(model: HandModel) -> np.ndarray:
    """``C (5, 4, 4)``: row 0 = tip, rows 1..3 = segment directions ``(p_{k+1} - p_k) / L_k``."""
    C = np.zeros((5, 4, 4))
    C[:, 0, 3] = 1.0
    for k in range(3):
        C[:, k + 1, k + 1] = 1.0 / model.seg_len[:, k]
        C[:, k + 1, k] = -1.0 / model.seg_len[:, k]
    return C


def fill_hand_task(
    task: PointTask,
    sl: np.ndarray,
    model: HandModel,
    targets: HandTargets,
    weights: HandWeights,
    coefficients: np.ndarray | None = None,
) -> None:
    """Write ``targets`` (T frames) of ``model`` into stack rows ``sl (T, 5)`` of ``task``.

    ``coefficients``: :func:`hand_coefficients` of ``model`` when already computed (they are
    constant per robot; the streaming retargeter computes them once).
    """
    task.C[sl] = (hand_coefficients(model) if coefficients is None else coefficients)[None]
    t = np.empty(targets.dirs.shape[:2] + (4, 3))  # (T, 5, 4, 3)
    t[:, :, 0] = targets.tip
    t[:, :, 1:] = targets.dirs
    task.t[sl] = np.where(np.isfinite(t), t, 0.0)
    w = np.where(targets.valid, 1.0, 0.0)[..., None]  # (T, 5, 1)
    task.w[sl] = w * np.array([weights.tip, weights.direction, weights.direction, weights.direction])


class HandSolution(NamedTuple):
    """``q (T, 5, 4)`` [rad], ``tip_error_m (T, 5)`` (NaN where the finger had no target),
    ``seed_cost (T, 5)`` and ``cost (T, 5)`` of the LM objective."""

    q: np.ndarray
    tip_error_m: np.ndarray
    seed_cost: np.ndarray
    cost: np.ndarray


def solve_hand(
    model: HandModel,
    targets: HandTargets,
    q_prev: np.ndarray | None = None,
    weights: HandWeights | None = None,
    stack: ChainStack | None = None,
) -> HandSolution:
    """Retarget one hand over ``T`` frames at once (offline) or one frame (streaming).

    Args:
        model: the robot hand.
        targets: calibrated targets for ``T`` frames.
        q_prev: ``(T, 5, 4)`` warm start and temporal-regularization target; default the seed.
        weights: stage weights.
        stack: a prebuilt ``ChainStack(model.chains, repeat=T)`` (streaming reuses one).
    """
    weights = weights or HandWeights()
    T = targets.tip.shape[0]
    stack = stack or ChainStack(list(model.chains), repeat=T)
    task = PointTask.empty(stack, rows=4)
    fill_hand_task(task, np.arange(T * 5).reshape(T, 5), model, targets, weights)
    q0 = hand_seed(model, targets) if q_prev is None else q_prev
    res = task.solve(
        q0.reshape(T * 5, 4),
        stack.lower,
        stack.upper,
        q_reg=q0.reshape(T * 5, 4),
        lam=weights.lam,
        iterations=weights.iterations,
        abs_tol=weights.tolerance_m**2,
    )
    q = res.q.reshape(T, 5, 4)
    tip = stack.fk(res.q).pos[:, 3].reshape(T, 5, 3)
    err = np.where(targets.valid, np.linalg.norm(tip - targets.tip, axis=-1), np.nan)
    return HandSolution(q, err, res.cost0.reshape(T, 5), res.cost.reshape(T, 5))
