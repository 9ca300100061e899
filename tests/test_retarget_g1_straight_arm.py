"""A demonstrator who straightens an arm fully must not lose G1 frames to reach where the robot
reaches (issue 16, the heavy-pose-model pose2sim case). G1's keypoint bones depend on the posture
(its arm scale is measured at the clip's postures), so a straight arm is where a scale estimated at
bent postures would map the human's reach beyond the robot's (a scale 4% too long loses 8 of these
150 frames to reach; at the truth and 2% over, none). SYNTHETIC robot-made clips.

On pose2sim-single's heavy-model skeleton the lost G1 frames are not the arm's: its body with the
full model's hand shapes gives ok 0.89, the full model's body with its hand shapes 0.75; the
fingertip targets there lie 20-37 mm out of the planes of BrainCo's fingers (no abduction joint),
the heavy recovery's left hand spread 38 deg index to little (full: 28.5)."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.embodiment.registry import load_robot
from h2h.retarget.model import SIDES, RobotModel
from h2h.retarget.retargeter import retarget_skeleton
from h2h.synthetic.robot_roundtrip import (
    robot_keypoints,
    roundtrip_world_errors,
    synthetic_robot_trajectory,
    synthetic_skeleton_from_robot,
)

FPS = 30.0
T = 150


@pytest.fixture(scope="module")
def emb(g1_robot):
    return load_robot(g1_robot)


@pytest.fixture(scope="module")
def model(emb):
    return RobotModel.from_embodiment(emb)


def _straightest(model: RobotModel, emb, side: str) -> tuple[int, float]:  # noqa: ANN001
    """The ``side`` elbow joint's column and the value in its range that puts the wrist farthest
    from the shoulder (the rest of the arm at home), found by FK."""
    col = list(emb.action_order).index(f"{side}_elbow_joint")
    q = np.tile(model.home, (201, 1))
    q[:, col] = np.linspace(model.lower[col], model.upper[col], 201)
    kp = robot_keypoints(model, q)
    d = np.linalg.norm(kp[f"{side}_wrist"] - kp[f"{side}_shoulder"], axis=1)
    return col, float(q[d.argmax(), col])


def test_a_fully_straightened_arm_is_not_lost_to_reach_on_g1(model, emb):
    """Both elbows move to full extension over the middle of the clip (a ramp 0 -> 1 -> 0 from the
    random 70%-range motion): the estimated arm scale stays at the truth (the solve's postures
    include the straight ones), no frame is marked for reach and the wrists follow the truth."""
    q = synthetic_robot_trajectory(model, T, FPS, seed=0, amplitude=0.7)
    w = np.clip(1.0 - np.abs(np.arange(T) - T // 2) / 40.0, 0.0, 1.0)  # (T,) 1 = straight
    straight = np.tile(model.home, (1, 1))  # (1, J) both arms straight, the wrists at home
    for k, s in enumerate(SIDES):
        col, value = _straightest(model, emb, s)
        arm = model.body_joints(k)
        past_elbow = arm[list(arm).index(col) :]  # the elbow and the wrist joints after it
        straight[0, col] = value
        q[:, past_elbow] = (1.0 - w[:, None]) * q[:, past_elbow] + w[:, None] * straight[:, past_elbow]
    kp, kp_straight = robot_keypoints(model, q), robot_keypoints(model, straight)
    for s in SIDES:  # the case needs the arm really straight: within 1% of its longest reach
        longest = np.linalg.norm(kp_straight[f"{s}_wrist"] - kp_straight[f"{s}_shoulder"], axis=1)[0]
        reach = np.linalg.norm(kp[f"{s}_wrist"] - kp[f"{s}_shoulder"], axis=1)
        assert reach[T // 2] > 0.99 * longest, s
    skel = synthetic_skeleton_from_robot(model, q, FPS, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    labels = retarget_skeleton(skel, model)
    assert np.allclose(labels.calibration["arm_scale"], [1.06, 0.94], rtol=2e-3)
    assert not any("reach" in c.split(",") for c in labels.reason_codes)
    assert (labels.status == "ok").mean() >= 0.99
    e = roundtrip_world_errors(model, q, labels.q)
    assert np.median(e.wrist_mm) <= 1.0 and e.wrist_mm[w > 0.9].max() <= 5.0
