"""Calibrated per-part targets from a skeleton clip (convention frames + calibration).

For frame ``t`` with human root ``R_root``, torso keypoint frame ``R_tk`` and the robot's torso
keypoint offset ``R_c`` (:attr:`RobotModel.R_torso_kp`), the robot torso link orientation the
human implies (world) is ``R_T* = R_tk R_c^T``. Then (robot frames in brackets):

- waist  [pelvis]: ``R_torso* = R_root^T R_T*``
- neck   [torso]:  ``R_head*  = R_T*^T R_head_sem H^T`` (``H`` = :func:`head_frame_offset`)
- arm    [torso]:  ``y_elbow = a_sh + s_arm R_T*^T (x_elbow - x_sh)``, same for the wrist;
  ``R_hand* = R_T*^T R_palm R_off^T`` (hand root link orientation)
- hands  [hand root]: :func:`h2h.retarget.stages.hand.hand_targets` (fingertips scaled about the
  wrist by ``calib.fingers``: the hand similarity, or a curve finger's own length ratio; with
  ``reach`` (opt-in) a target its finger cannot reach moved towards the robot finger bent as the
  human's, :func:`h2h.retarget.stages.hand.reachable_tips`).

Missing keypoints give NaN targets with ``*_valid`` False; stages then drop those rows.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, hand_slice
from h2h.retarget import convention as cv
from h2h.retarget import fast
from h2h.retarget.calibration import Calibration
from h2h.retarget.model import SIDES, RobotModel
from h2h.retarget.stages.hand import (
    PALM_INDEX,
    HandTargets,
    fingertip_definition,
    hand_palm_frame,
    hand_targets,
)


class BodyTargets(NamedTuple):
    """Targets for ``T`` frames. Positions [m] in the torso link frame, rotations as noted.

    ``wrist (T, 2, 3)``, ``elbow (T, 2, 3)``, ``hand_R (T, 2, 3, 3)`` [torso],
    ``head_R (T, 3, 3)`` [torso], ``torso_R (T, 3, 3)`` [pelvis]; validity masks
    ``arm_valid (T, 2)``, ``palm_valid (T, 2)``, ``head_valid (T,)``, ``torso_valid (T,)``,
    ``root_from_hips (T,)``; ``hands`` one :class:`HandTargets` per side.
    """

    wrist: np.ndarray
    elbow: np.ndarray
    hand_R: np.ndarray
    head_R: np.ndarray
    torso_R: np.ndarray
    arm_valid: np.ndarray
    palm_valid: np.ndarray
    head_valid: np.ndarray
    torso_valid: np.ndarray
    root_from_hips: np.ndarray
    hands: tuple[HandTargets, HandTargets]


def skeleton_targets(
    positions_m: np.ndarray, valid: np.ndarray, model: RobotModel, calib: Calibration, reach: bool = False
) -> BodyTargets:
    """All calibrated targets for a clip; ``positions_m (T, K, 3)`` in KEYPOINT_NAMES order.

    Runs the compiled :func:`h2h.retarget.fast.skeleton_targets_kernel` (the same formulas, frame
    by frame) when available; :func:`skeleton_targets_numpy` is the reference. ``reach`` (opt-in):
    the fingertip targets their fingers cannot reach move (:func:`h2h.retarget.stages.hand.reachable_tips`).
    """

    if not fast.enabled():
        return skeleton_targets_numpy(positions_m, valid, model, calib, reach)
    kp_index, R_off, wrist_pos = model.hand_kernel_arrays
    out = fast.skeleton_targets_kernel(
        np.ascontiguousarray(positions_m, dtype=float),
        np.ascontiguousarray(valid, dtype=bool),
        _KP_INDEX,
        _HAND0,
        kp_index,
        PALM_INDEX,
        np.ascontiguousarray(model.R_torso_kp, dtype=float),
        _head_offset(),
        np.ascontiguousarray(model.shoulder_pos, dtype=float),
        np.ascontiguousarray(calib.arm_scale, dtype=float),
        np.ascontiguousarray(calib.hand_scale, dtype=float),
        R_off,
        wrist_pos,
    )
    wrist, elbow, hand_R, head_R, torso_R, arm_valid, palm_valid, head_valid, torso_valid, hips = out[:10]
    tip, dirs, fvalid, hpalm = out[10:]
    fingers = calib.fingers
    return BodyTargets(
        wrist=wrist,
        elbow=elbow,
        hand_R=hand_R,
        head_R=head_R,
        torso_R=torso_R,
        arm_valid=arm_valid,
        palm_valid=palm_valid,
        head_valid=head_valid,
        torso_valid=torso_valid,
        root_from_hips=hips,
        hands=tuple(
            fingertip_definition(
                HandTargets(tip[j], dirs[j], fvalid[j], hpalm[j]), model.hands[j], scale, fingers[j], reach
            )
            for j, scale in enumerate(calib.hand_scale)
        ),
    )


_KP_INDEX = np.array(
    [
        KEYPOINT_NAMES.index(n)
        for n in (
            "left_hip", "right_hip", "left_shoulder", "right_shoulder", "nose", "left_eye", "right_eye",
            "left_ear", "right_ear", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
        )
    ],
    np.int64,
)  # fmt: skip
_HAND0 = np.array([hand_slice(s).start for s in SIDES], np.int64)


@functools.lru_cache(maxsize=1)
def _head_offset() -> np.ndarray:
    out = np.ascontiguousarray(cv.head_frame_offset(), dtype=float)
    out.flags.writeable = False
    return out


def skeleton_targets_numpy(
    positions_m: np.ndarray, valid: np.ndarray, model: RobotModel, calib: Calibration, reach: bool = False
) -> BodyTargets:
    """:func:`skeleton_targets` on the pure-numpy reference path (batched over frames)."""
    P = np.where(valid[..., None], positions_m, np.nan)
    k = {n: P[:, i] for i, n in enumerate(KEYPOINT_NAMES)}
    root = cv.root_frame(k["left_hip"], k["right_hip"], k["left_shoulder"], k["right_shoulder"])
    torso = cv.torso_frame(k["left_shoulder"], k["right_shoulder"], k["left_hip"], k["right_hip"])
    R_T = torso.R @ model.R_torso_kp.T  # (T, 3, 3) world <- implied robot torso link
    R_Tt = np.swapaxes(R_T, 1, 2)
    torso_R = np.swapaxes(root.R, 1, 2) @ R_T
    head = cv.head_frame(k["nose"], k["left_eye"], k["right_eye"], k["left_ear"], k["right_ear"])
    head_R = R_Tt @ head.R @ cv.head_frame_offset().T
    T = P.shape[0]
    wrist, elbow = np.full((T, 2, 3), np.nan), np.full((T, 2, 3), np.nan)
    hand_R = np.tile(np.eye(3), (T, 2, 1, 1))
    arm_valid, palm_valid = np.zeros((T, 2), bool), np.zeros((T, 2), bool)
    hands = []
    for j, s in enumerate(SIDES):
        sh = k[f"{s}_shoulder"]
        wr = np.where(np.isfinite(k[f"{s}_wrist"]), k[f"{s}_wrist"], k[f"{s}_hand_wrist"])
        a, sa = model.shoulder_pos[j], calib.arm_scale[j]
        elbow[:, j] = a + sa * np.einsum("tij,tj->ti", R_Tt, k[f"{s}_elbow"] - sh)
        wrist[:, j] = a + sa * np.einsum("tij,tj->ti", R_Tt, wr - sh)
        arm_valid[:, j] = np.isfinite(elbow[:, j]).all(-1) & np.isfinite(wrist[:, j]).all(-1) & torso.valid
        hk = P[:, hand_slice(s)]  # (T, 21, 3)
        hm = model.hands[j]
        pf = hand_palm_frame(hk, s)
        palm_valid[:, j] = pf.valid & torso.valid
        hand_R[:, j] = np.where(palm_valid[:, j, None, None], R_Tt @ pf.R @ hm.R_off.T, np.eye(3))
        hands.append(
            hand_targets(hk, hm, calib.hand_scale[j], palm=pf, finger_scale=calib.fingers[j], reach=reach)
        )
    hips = np.isfinite(k["left_hip"]).all(-1) & np.isfinite(k["right_hip"]).all(-1)
    torso_valid = torso.valid & root.valid
    return BodyTargets(
        wrist=wrist,
        elbow=elbow,
        hand_R=hand_R,
        head_R=np.where((head.valid & torso.valid)[:, None, None], head_R, np.eye(3)),
        torso_R=np.where(torso_valid[:, None, None], torso_R, np.eye(3)),
        arm_valid=arm_valid,
        palm_valid=palm_valid,
        head_valid=head.valid & torso.valid,
        torso_valid=torso_valid,
        root_from_hips=hips,
        hands=(hands[0], hands[1]),
    )
