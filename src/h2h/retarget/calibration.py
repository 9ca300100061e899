"""Per-subject calibration: similarity transforms human -> robot, per hand and per arm.

A similarity ``T_{h->r}(x) = a_r + s R (x - a_h)`` maps a human point ``x`` (relative to a human
anchor ``a_h``) onto the robot (relative to the robot anchor ``a_r``):

- **hand** (per side): anchor = wrist, ``R = R_off R_palm^T`` (human palm frame -> robot palm
  link, per frame), ``s_hand = L_robot / L_human`` with ``L`` = wrist->middle MCP + the three
  middle-finger bones (invariant to flexion).
- **arm** (per side): anchor = shoulder, ``R = R_T*^T`` (human world -> the robot torso link the
  human torso implies, per frame), ``s_arm`` = ratio of (shoulder->elbow + elbow->wrist) lengths.

- **fingertips** (per side and finger): the hand similarity, except for a robot finger with one
  variable (its tip moves along a curve): its target is scaled about the wrist by its own length
  ratio, robot over human (``finger_scale``; :func:`h2h.retarget.stages.hand.finger_scales`), so
  an extended human finger maps to the extended robot finger. Opt-in (``reach=True`` of
  :func:`h2h.retarget.targets.skeleton_targets`; off in the pipeline): a target its finger cannot
  reach (a robot finger of other proportions than the human's) then moves towards the robot finger
  bent as the human's, keeping its distance from the thumb's target, by the least that the
  finger reaches; fingers in a pinch and the thumb stay
  (:func:`h2h.retarget.stages.hand.reachable_tips`; not stored: a function of the keypoints and
  the robot). The grasp aperture is still kept on the similarity's thumb-finger distances.

A robot whose keypoint bones change length with the posture (:attr:`RobotModel.arm_bones_rigid`
False: G1's shoulder axes do not meet and its wrist site, the hand mount, lies past three wrist
joints that do not meet) has no one arm length: its rest length is only one posture's.
:func:`refine_arm_scale` measures the robot's bones as its keypoints measure them, at the
postures a solve of the clip gives, over the same frames as the human's medians.

The rotations come from the per-frame convention frames; the scales are estimated once per clip
with robust statistics (median over frames where the bones are visible) or taken as given. They
are stored in ``labels.npz`` as ``calib_hand_scale``, ``calib_arm_scale`` (left, right) and
``calib_finger_scale`` (left, right x thumb..little).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, hand_slice
from h2h.errors import RetargetError
from h2h.retarget.chain import ChainStack
from h2h.retarget.model import SIDES, RobotModel
from h2h.retarget.stages.arm import arm_bone_lengths_m
from h2h.retarget.stages.hand import finger_scales, human_hand_length


@dataclass(frozen=True)
class Calibration:
    """``hand_scale (2,)`` and ``arm_scale (2,)`` robot/human length ratios (left, right);
    ``source`` is ``"estimated"`` or ``"given"``; ``finger_scale (2, 5)`` each fingertip
    target's scale about the wrist (module docstring), None: ``hand_scale`` for every finger."""

    hand_scale: np.ndarray
    arm_scale: np.ndarray
    source: str = "estimated"
    finger_scale: np.ndarray | None = None

    @property
    def fingers(self) -> np.ndarray:
        """``(2, 5)`` the fingertip scales (``hand_scale`` per finger where not given)."""
        if self.finger_scale is None:
            return np.repeat(np.asarray(self.hand_scale, float)[:, None], 5, axis=1)
        return np.asarray(self.finger_scale, float)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "hand_scale": np.asarray(self.hand_scale, float),
            "arm_scale": np.asarray(self.arm_scale, float),
            "finger_scale": self.fingers,
            "source": np.array(self.source),
            "sides": np.array(SIDES),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Calibration:
        fs = arrays.get("finger_scale")
        return cls(
            np.asarray(arrays["hand_scale"], float),
            np.asarray(arrays["arm_scale"], float),
            "given",
            None if fs is None else np.asarray(fs, float),
        )


def _median_length(pos: np.ndarray, valid: np.ndarray, a: int, b: int) -> float:
    ok = valid[:, a] & valid[:, b]
    if not ok.any():
        return float("nan")
    return float(np.median(np.linalg.norm(pos[ok, a] - pos[ok, b], axis=-1)))


def estimate_calibration(positions_m: np.ndarray, valid: np.ndarray, model: RobotModel) -> Calibration:
    """Estimate the per-side scales from a clip (``positions_m (T, K, 3)``, ``valid (T, K)``).

    A side whose bones are never visible gets the other side's scale; if neither is, 1.0 (and
    the frames will be marked degraded by the missing targets anyway).
    """
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    hand, arm = np.full(2, np.nan), np.full(2, np.nan)
    kps = []
    for k, s in enumerate(SIDES):
        sl = hand_slice(s)
        kps.append(np.where(valid[:, sl, None], positions_m[:, sl], np.nan))
        L = human_hand_length(kps[-1], valid[:, sl])
        hand[k] = model.hands[k].length_m / L if np.isfinite(L) and L > 0 else np.nan
        up = _median_length(positions_m, valid, idx[f"{s}_shoulder"], idx[f"{s}_elbow"])
        fo = _median_length(positions_m, valid, idx[f"{s}_elbow"], idx[f"{s}_wrist"])
        arm[k] = model.arm_length_m[k] / (up + fo) if np.isfinite(up + fo) and up + fo > 0 else np.nan
    for v in (hand, arm):
        v[np.isnan(v)] = np.nanmean(v) if np.isfinite(v).any() else 1.0
    fingers = np.stack([finger_scales(model.hands[k], kps[k], hand[k]) for k in range(2)])  # (2, 5)
    if any(np.any(v < 0.2) or np.any(v > 5) for v in (hand, arm, fingers)):
        raise RetargetError(
            f"implausible human->robot scales (hand {hand.round(3)}, arm {arm.round(3)}, "
            f"fingers {fingers.round(3).tolist()}); the skeleton is probably not in metres or not a human"
        )
    return Calibration(hand, arm, "estimated", fingers)


def refine_arm_scale(
    positions_m: np.ndarray, valid: np.ndarray, model: RobotModel, calib: Calibration, q: np.ndarray,
    solved: np.ndarray | None = None,
) -> Calibration:
    """``calib`` with ``arm_scale`` = robot over human (shoulder->elbow + elbow->wrist), each bone
    the median over the frames where the human shows it, the robot's measured by FK at ``q (T, J)``
    (a solve of the same frames ``positions_m (T, K, 3)``, ``valid (T, K)``) instead of at rest;
    ``solved (T, 2)``: the frames whose arm the solve had a target for (default: all).

    For a robot with rigid bones this is the rest ratio; for one whose bones depend on the posture
    (module docstring) it is the ratio at the clip's postures: exact on a skeleton made from the
    robot (:func:`h2h.synthetic.robot_roundtrip.synthetic_skeleton_from_robot`) once ``q`` is.
    A side with no visible bone, or a result outside ``[0.2, 5]``, keeps its scale.
    """
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    arm = np.asarray(calib.arm_scale, float).copy()
    for k, s in enumerate(SIDES):
        c = model.body_chains[k]
        p = ChainStack([c], repeat=len(q)).fk(q[:, model.body_joints(k)]).pos  # (T, M, 3)
        sh, el, wr = idx[f"{s}_shoulder"], idx[f"{s}_elbow"], idx[f"{s}_wrist"]
        v = valid if solved is None else valid & solved[:, k, None]
        bones = arm_bone_lengths_m(p)  # (T, 2)
        human = robot = 0.0
        for i, (a, b) in enumerate(((sh, el), (el, wr))):
            ok = v[:, a] & v[:, b]
            human += _median_length(positions_m, v, a, b)  # NaN where never seen
            robot += float(np.median(bones[ok, i])) if ok.any() else float("nan")
        r = robot / human if np.isfinite(human) and human > 0 else np.nan
        if np.isfinite(r) and 0.2 <= r <= 5:
            arm[k] = r
    return Calibration(calib.hand_scale, arm, calib.source, calib.finger_scale)
