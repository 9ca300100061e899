"""The hand pose placed with the fingers as they are (:func:`h2h.retarget.workspace.place_hand_pose`,
``SequenceWeights.hand_poses``): an under-actuated finger that misses its target by a little more
than the threshold is met by moving the hand a few millimetres and degrees, within the status's
own tolerances; the fingers themselves are not touched."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import shared_path
from h2h.embodiment import load_robot
from h2h.kinematics.lie import so3_exp
from h2h.retarget.calibration import Calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.model import RobotModel
from h2h.retarget.retargeter import (
    RetargetConfig,
    _follow_moved_hand,
    _frames_off,
    _give_way_to_moved_hand,
    _hand_pose_moves,
    _own_hand_pose,
    _reproject,
    _Stacks,
    _status_bounds_si,
    _worst,
    fingertip_targets,
    guard_clip,
    retarget_skeleton,
)
from h2h.retarget.targets import skeleton_targets
from h2h.retarget.workspace import PLACE_MARGIN, place_hand_pose
from h2h.synthetic.manipulation import synthetic_manipulation_clip, with_real_hands

TIP_M, WRIST_M, PALM_RAD = 0.015, 0.020, np.radians(15.0)
WRIST = np.array([0.0, 0.0, 0.0])


def _moved_targets(n: int, rot_deg: float, shift_m: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """SYNTHETIC fingertips ``(n, 5, 3)`` about 0.1 m from the wrist point and targets that are
    the same fingertips moved rigidly about it by ``rot_deg`` and ``shift_m`` in random directions."""
    rng = np.random.default_rng(seed)
    tip = rng.normal(size=(n, 5, 3)) * 0.02 + np.array([0.0, 0.0, 0.1])
    u = rng.normal(size=(n, 2, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    R = so3_exp(np.radians(rot_deg) * u[:, 0])
    want = WRIST + np.einsum("nij,nfj->nfi", R, tip - WRIST) + shift_m * u[:, 1, None]
    return tip, want


def test_a_small_hand_move_puts_every_fingertip_within():
    tip, want = _moved_targets(8, rot_deg=12.0, shift_m=0.016)
    assert (np.linalg.norm(tip - want, axis=-1).max(1) > TIP_M).sum() >= 6  # the fingers alone miss
    pose = place_hand_pose(WRIST, tip, want, TIP_M, WRIST_M, PALM_RAD)
    assert pose.within.all()
    assert (np.linalg.norm(pose.wrist_shift_m, axis=1) <= PLACE_MARGIN * WRIST_M + 1e-9).all()
    assert (np.linalg.norm(pose.rotvec, axis=1) <= PLACE_MARGIN * PALM_RAD + 1e-9).all()


def test_a_move_beyond_the_tolerances_is_not_within():
    tip, want = _moved_targets(6, rot_deg=30.0, shift_m=0.05, seed=1)
    pose = place_hand_pose(WRIST, tip, want, TIP_M, WRIST_M, PALM_RAD)
    assert not pose.within.any()  # (the retargeter then leaves the hand where it was)


def test_missing_fingertip_targets_are_ignored():
    tip, want = _moved_targets(3, rot_deg=5.0, shift_m=0.01, seed=2)
    want[:, 4] = np.nan
    want[:, 2] += 0.5  # ... except where defined: a far target stays a miss
    pose = place_hand_pose(WRIST, tip, want, TIP_M, WRIST_M, PALM_RAD)
    assert not pose.within.any()
    want[:, 2] -= 0.5
    assert place_hand_pose(WRIST, tip, want, TIP_M, WRIST_M, PALM_RAD).within.all()


def test_a_move_found_only_within_the_last_tenth_of_the_thresholds_is_found():
    """SYNTHETIC: every target 34.5 mm beyond its fingertip, away from the wrist (about 0.1 m along
    that axis, so a turn of the hand barely helps). A shift of s mm leaves every fingertip
    34.5 - s mm off: within the 15 mm and 20 mm thresholds for 19.5 <= s <= 20, but not with the
    hinges at 0.9 of them (13.5 + 18 < 34.5): that solve ends beyond a threshold; the second solve
    of :func:`_hand_pose_moves`, its hinges at the thresholds, finds the move."""
    tip, _ = _moved_targets(6, rot_deg=0.0, shift_m=0.0, seed=4)
    d = np.array([0.0, 0.0, 0.0345])
    want = tip + d
    bounds = _status_bounds_si(RetargetConfig())
    assert bounds == pytest.approx((TIP_M, WRIST_M, PALM_RAD))
    assert not place_hand_pose(WRIST, tip, want, *bounds).within.any()
    pose = _hand_pose_moves(WRIST, tip, want, bounds)
    assert pose.within.all()
    turned = np.einsum("nij,nfj->nfi", so3_exp(pose.rotvec), tip - WRIST)
    placed = WRIST + turned + pose.wrist_shift_m[:, None]
    assert np.linalg.norm(placed - want, axis=-1).max() <= TIP_M
    assert np.linalg.norm(pose.wrist_shift_m, axis=1).max() <= WRIST_M


@pytest.fixture(scope="module")
def g1(g1_robot):
    return RobotModel.from_embodiment(load_robot(g1_robot))


def test_g1_real_hand_clip_more_frames_ok_fingers_untouched(g1):
    """bench_labels' real_hands clip 0 (the real dex-retargeting hand on a SYNTHETIC arm), 60 frames."""
    from h2h.retarget.hand_only import load_hand_keypoints

    kp = load_hand_keypoints(shared_path("dex-retargeting-hand", "human_joint_right.pkl"))
    clip = with_real_hands(synthetic_manipulation_clip(60, 30.0, seed=1000), kp, offset=0)
    cfg = RetargetConfig()
    off = dataclasses.replace(cfg, sequence=dataclasses.replace(cfg.sequence, hand_poses=False))
    on_l, off_l = retarget_skeleton(clip.skeleton, g1, cfg), retarget_skeleton(clip.skeleton, g1, off)
    hands = np.concatenate([g1.hand_joints(j) for j in range(2)])
    np.testing.assert_array_equal(on_l.q[:, hands], off_l.q[:, hands])  # the fingers are not touched
    assert (on_l.status == "ok").sum() >= (off_l.status == "ok").sum() + 5  # 15 -> 22 frames


def test_frames_off_counts_the_guards_output_as_the_labels_do():
    """:func:`_frames_off` (the clip test of ``SequenceWeights.hand_poses``) counts a frame beyond a
    threshold on the guard's output, as the labels' status does: an arm that the guard moves by
    less than ``guard_degraded_rad`` but onto a frame beyond a threshold is counted (before
    the fix it was measured on the pre-guard arm and missed)."""
    m = RobotModel.from_embodiment(load_robot("primeu"))
    sk = synthetic_manipulation_clip(40, 30.0, seed=3).skeleton
    lab = retarget_skeleton(sk, m)
    tg = skeleton_targets(sk.positions_m, sk.valid, m, Calibration.from_arrays(lab.calibration), False)
    cfg = RetargetConfig()
    tips = fingertip_targets(m, tg, lab.q, _Stacks(m, len(lab.q)))
    q = lab.q.copy()
    q[10:30:2, m.body_joints(0)[0]] += 0.02  # SYNTHETIC: a small zigzag the guard smooths away
    qg = guard_clip(q, m.lower, m.upper, m.velocity_limit, m.acceleration_limit, 1 / 30.0)[0]
    assert np.abs(qg - q).max() < cfg.guard_degraded_rad  # no frame the guard degrades
    assert _frames_off(m, tg, q, 30.0, cfg, tips) == _frames_off(m, tg, qg, 30.0, cfg, tips) >= 1


def test_the_arm_follows_a_hand_pose_moved_frame_by_frame_under_its_bounds(g1):
    """SYNTHETIC: on 16 frames of a G1 clip the hand's pose target moves by 15 mm and 8 deg in a
    new random direction each frame (as placements solved frame by frame do). Each frame's arm
    given way alone meets every moved pose, but the rate-feasible projection of those arms (nearest
    in joint space) leaves half of them beyond a threshold; the arm following the moved hand over
    the stretch in the task, under the same bounds (:func:`_follow_moved_hand`), meets nearly all."""
    sk = synthetic_manipulation_clip(60, 30.0, seed=3).skeleton
    lab = retarget_skeleton(sk, g1)
    cfg = RetargetConfig()
    tg = skeleton_targets(sk.positions_m, sk.valid, g1, Calibration.from_arrays(lab.calibration), False)
    T, j, take, bj = len(lab.q), 0, np.arange(20, 36), g1.body_joints(0)
    d = np.random.default_rng(0).normal(size=(len(take), 2, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    moved, q_frame = _own_hand_pose(tg), lab.q.copy()
    _give_way_to_moved_hand(g1, moved, q_frame, cfg, take, j, np.radians(8.0) * d[:, 0], 0.015 * d[:, 1])
    tips = fingertip_targets(g1, moved, lab.q, _Stacks(g1, T))  # the fingertips carried by the moved hand
    arm = ChainStack([g1.body_chains[j]], repeat=T)

    def off(q: np.ndarray) -> int:  # moved frames beyond a threshold of the moved targets
        return int((_worst(arm, q[take][:, bj], moved, take, j, cfg, tips) > 1.0).sum())

    per_frame = lab.q.copy()
    per_frame[take[:, None], bj[None]] = q_frame[take[:, None], bj[None]]
    extra = {"feasibility_correction_rad": np.zeros(lab.q.shape, np.float32)}
    projected = _reproject(g1, per_frame, 30.0, extra)
    followed = _follow_moved_hand(g1, moved, moved, projected, q_frame, lab.q, take, j, 30.0, cfg, tips)
    assert off(lab.q) >= 12 and off(per_frame) == 0  # 15 of 16: the labels do not meet the moved poses
    assert off(projected) >= 6  # 8 of 16
    assert followed is not None and off(followed) <= 2  # 1 of 16
    qg = guard_clip(followed, g1.lower, g1.upper, g1.velocity_limit, g1.acceleration_limit, 1 / 30.0)[0]
    assert np.abs(qg - followed).max() < 1e-9  # under every rate bound (the guard has nothing to do)
    others = np.setdiff1d(np.arange(T), np.arange(20 - 15, 36 + 15))  # beyond the padded stretch
    np.testing.assert_array_equal(followed[others], projected[others])
    counts = [_frames_off(g1, moved, q, 30.0, cfg, tips) for q in (followed, projected)]
    assert counts[0] < counts[1]
