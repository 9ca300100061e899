"""Retargeting a robot we did not write: Unitree G1 + BrainCo (6-DoF hands with mimic distal
joints, no neck, a non-spherical wrist), built from its embodiment's groups and sites only."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from h2h.artifacts import KEYPOINT_NAMES
from h2h.embodiment.registry import load_robot
from h2h.retarget import fast
from h2h.retarget.calibration import Calibration, estimate_calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.model import NO_NECK_NOTE, SIDES, RobotModel, axes_centre
from h2h.retarget.retargeter import RetargetConfig, estimate_clip_calibration, retarget_skeleton
from h2h.retarget.sequence import SequenceWeights
from h2h.retarget.stages import arm as arm_stage
from h2h.retarget.stages.arm import WRIST, ArmWeights, numeric_arm_seed
from h2h.retarget.stages.hand import HandWeights, hand_targets, robot_hand_keypoints, solve_hand
from h2h.retarget.targets import skeleton_targets
from h2h.retarget.task import PointTask
from h2h.synthetic.manipulation import synthetic_manipulation_clip
from h2h.synthetic.robot_roundtrip import (
    robot_keypoints,
    roundtrip_world_errors,
    synthetic_robot_trajectory,
    synthetic_skeleton_from_robot,
)
from retarget_helpers import finite_difference, primeu_model

FPS = 30.0


@pytest.fixture(scope="module")
def emb(g1_robot):
    return load_robot(g1_robot)


@pytest.fixture(scope="module")
def model(emb):
    return RobotModel.from_embodiment(emb)


@pytest.fixture(scope="module")
def primeu():
    return primeu_model()


def test_model_from_groups_and_sites(model, emb):
    assert model.dof == 29 and model.notes == (NO_NECK_NOTE,) and not model.has_neck
    for j, s in enumerate(("left", "right")):
        h = model.hands[j]
        assert set(h.joint_names) == set(emb.groups[f"{s}_hand"]) and h.dof == 6
        assert [c.n for c in h.chains] == [2, 1, 1, 1, 1]  # thumb 2, fingers 1 variable
        assert [c.nj for c in h.chains] == [3, 2, 2, 2, 2]  # + the mimic distal joint
        assert h.kp_index.tolist() == [[1, 3, 4], [5, 6, 8], [9, 10, 12], [13, 14, 16], [17, 18, 20]]
        assert sorted(model.hand_joints(j)) == sorted(emb.group_indices(f"{s}_hand"))
        assert list(model.body_joints(j)) == list(emb.group_indices(f"{s}_arm"))
    assert model.body_joints(2).size == 0 and list(model.body_joints(3)) == list(emb.group_indices("waist"))


def test_mimic_chains_match_full_tree_fk(model, emb):
    """Finger chain points (hand-root frame) equal the full-tree FK of the tip sites."""
    rng = np.random.default_rng(0)
    q = rng.uniform(emb.lower, emb.upper, (6, emb.dof))
    for j, s in enumerate(("left", "right")):
        h = model.hands[j]
        tips = [f"{s}_{f}_tip" for f in ("thumb", "index", "middle", "ring", "little")]
        fk = emb.fk(sites=[h.root_link, *tips]).site_poses(q)
        stack = ChainStack(list(h.chains), repeat=6)
        pos = stack.fk(model.hand_q(q, j).reshape(30, -1)).pos[:, h.tip_point].reshape(6, 5, 3)
        R, p = fk.rot[:, 0], fk.pos[:, 0]
        world = np.einsum("tij,tfj->tfi", R, pos) + p[:, None]
        assert np.abs(world - fk.pos[:, 1:]).max() <= 1e-9


def test_mimic_chain_jacobian_and_kernel_parity(model):
    h = model.hands[0]
    stack = ChainStack(list(h.chains), repeat=3)  # B = 15
    rng = np.random.default_rng(1)
    q = rng.uniform(stack.lower, stack.upper)
    fk = stack.fk_numpy(q, jacobian=True)
    num = finite_difference(lambda x: stack.fk_numpy(x).pos.reshape(len(x), -1), q)
    assert np.allclose(fk.jac[:, :, :3].reshape(15, -1, stack.n), num, atol=1e-8)
    if fast.enabled():
        pos, _ = fast.fk_points(
            q, stack.chain_T0, stack.chain_T1, stack.chain_T2, stack.chain_link, stack.chain_T_point,
            stack.chain_var, stack.chain_mult, stack.chain_off,
        )  # fmt: skip
        assert np.abs(pos - fk.pos).max() <= 1e-12
        task = PointTask.empty(stack, rows=1)
        task.C[:, 0, h.tip_point] = 1.0
        task.w[:] = 1.0
        task.t[:, 0] = stack.fk_numpy(rng.uniform(stack.lower, stack.upper)).pos[:, h.tip_point]
        a = task.solve(q, stack.lower, stack.upper, iterations=8)
        b = task.solve(q, stack.lower, stack.upper, iterations=8, numpy=True)
        assert np.abs(a.q - b.q).max() <= 1e-9


@pytest.fixture(scope="module")
def clip(model):
    q = synthetic_robot_trajectory(model, 120, FPS, seed=11)
    skel = synthetic_skeleton_from_robot(model, q, FPS, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    return q, skel


def test_round_trip_on_g1_meets_targets(model, clip):
    q, skel = clip
    cal = Calibration(np.array([0.92, 1.08]), np.array([1.06, 0.94]), "given")
    labels = retarget_skeleton(skel, model, RetargetConfig(calibration=cal))
    d = labels.diagnostics
    assert np.nanmedian(d["wrist_error_mm"]) <= 1.0
    assert np.nanmedian(d["fingertip_error_mm"]) <= 2.0
    assert np.nanmedian(d["palm_orientation_error_deg"]) <= 1.0
    assert np.all(np.isnan(d["head_orientation_error_deg"])) or model.has_neck is False
    assert (labels.status == "ok").mean() > 0.95
    assert labels.joint_names == model.action_order
    assert not any("head" in r for r in labels.status_reason)  # no neck: the head is not followed


def test_numeric_arm_seed_warm_starts_along_the_clip(model, clip, monkeypatch):
    """The G1 arm has no analytic seed: the numeric seed solves frame after frame from the frame
    before and multi-starts only where there is no frame before (clip start, after a gap). It
    lands on the robot's own branch on every frame of a robot-made clip."""
    q, skel = clip
    cal = Calibration(np.array([0.92, 1.08]), np.array([1.06, 0.94]), "given")
    tg = skeleton_targets(skel.positions_m, skel.valid, model, cal)
    multi = []
    real = arm_stage._multi_start
    monkeypatch.setattr(arm_stage, "_multi_start", lambda c, f, *a: multi.append(len(f)) or real(c, f, *a))
    for j in range(2):
        valid = tg.arm_valid[:, j].copy()
        valid[40:50] = False  # a gap in the arm's keypoints
        multi.clear()
        args = (tg.wrist[:, j], tg.elbow[:, j], tg.hand_R[:, j], valid, tg.palm_valid[:, j], ArmWeights())
        q_seed = numeric_arm_seed(model.body_chains[j], *args)
        assert multi == [2]  # the two runs' first frames, nothing else
        wrist = ChainStack([model.body_chains[j]], repeat=len(q)).fk(q_seed).pos[:, WRIST]
        assert np.linalg.norm(wrist - tg.wrist[:, j], axis=-1)[valid].max() < 1e-4
        assert np.abs(q_seed - q[:, model.body_joints(j)])[valid].max() < 0.1  # the true branch


def test_hand_stage_keeps_the_grasp_aperture_where_tips_miss(model):
    """Robot-made hand postures shifted 18 mm sideways: no 6-DoF posture reaches the fingertips
    (every frame beyond the 15 mm threshold), but the thumb-finger distances are those of a
    posture the hand has. The aperture rows keep them (error down > 2.5x) for a small price in
    fingertip error. Shifted 12 or 14.5 mm, the plain solve keeps every fingertip within the
    threshold, and the re-solve is kept only where it keeps them there too (at 12 mm, nearly
    everywhere: aperture error down > 2.5x). A posture the hand reaches is left as it is."""
    h = model.hands[1]
    T = 40
    stack = ChainStack(list(h.chains), repeat=T)
    q = np.random.default_rng(0).uniform(stack.lower, stack.upper)
    kp = robot_hand_keypoints(h, stack.fk(q).pos.reshape(T, 5, h.n_points, 3))  # (T, 21, 3)

    def solve(kp, aperture):  # noqa: ANN001, ANN202 - (aperture error, tip error, q)
        tg = hand_targets(kp, h, 1.0, frame="given")
        sol = solve_hand(h, tg, weights=replace(HandWeights(), aperture=aperture))
        tips = stack.fk(sol.q.reshape(T * 5, h.nv)).pos[:, h.tip_point].reshape(T, 5, 3)
        gap = lambda x: np.linalg.norm(x[:, 1:] - x[:, :1], axis=-1)  # noqa: E731 - thumb to fingers
        return np.abs(gap(tips) - gap(tg.tip)).mean(), np.nanmean(sol.tip_error_m), sol.q

    shifted = kp.copy()
    shifted[:, 1:] += [0.0, 0.018, 0.0]
    ap_off, tip_off, _ = solve(shifted, 0.0)
    ap_on, tip_on, _ = solve(shifted, HandWeights().aperture)
    assert ap_on < ap_off / 2.5 and tip_on < 1.2 * tip_off
    for shift_m in (0.012, 0.0145):  # the plain solve keeps every fingertip within 15 mm
        shifted = kp.copy()
        shifted[:, 1:] += [0.0, shift_m, 0.0]
        tg = hand_targets(shifted, h, 1.0, frame="given")
        sol = solve_hand(h, tg)
        assert np.nanmax(sol.tip_error_m) <= 0.015  # and the re-solve keeps them there
    shifted = kp.copy()
    shifted[:, 1:] += [0.0, 0.012, 0.0]
    assert solve(shifted, HandWeights().aperture)[0] < solve(shifted, 0.0)[0] / 2.5  # a gain there too
    _, tip_err, q_on = solve(kp, HandWeights().aperture)  # reachable: the pass does not trigger
    assert tip_err < 1e-3 and np.array_equal(q_on, solve(kp, 0.0)[2])


def test_hand_stage_reports_what_6_dof_cannot_reach(model):
    """A human hand with spread, hyper-extended fingers: BrainCo fingers only flex in one plane,
    so some fingertips stay far off, and the solve says so instead of hiding it."""
    h = model.hands[1]
    rest = h.rest_keypoints / 1.0  # robot-sized hand at rest (MediaPipe layout), root frame
    kp = np.repeat(rest[None], 4, axis=0)
    kp[:, 8] += [0.0, 0.0, 0.0]
    kp[1:, 5:9] = rest[5] + (rest[5:9] - rest[5]) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]).T
    tg = hand_targets(kp, h, 1.0, frame="given")
    sol = solve_hand(h, tg, weights=HandWeights())
    assert sol.tip_error_m[0].max() < 2e-3  # the robot's own posture is reached
    assert sol.tip_error_m[1:, 1].min() > 0.015  # index bent sideways: out of its plane


def test_finger_window_solve_keeps_the_fingertips_the_arm_made_up_for(model):
    """SYNTHETIC manipulation clip on G1: the BrainCo thumb misses its hand-frame target by ~20 mm
    and the arm's give-way places the hand so that the torso-frame fingertips are on target. The
    per-finger window solve aims each tip at the torso-frame target carried into the hand frame
    by the arm as it is, so it keeps what the arm made up for (aimed at the hand-frame target it
    took the thumb to 5 mm in the hand frame and 15-20 mm off in the torso frame: 0 -> 31 of
    these 120 frames degraded)."""
    T = 120
    clip = synthetic_manipulation_clip(T, FPS, seed=1001)
    off = retarget_skeleton(clip.skeleton, model, RetargetConfig(sequence=SequenceWeights(fingers=False)))
    lab = retarget_skeleton(clip.skeleton, model)
    assert (lab.status != "ok").sum() <= (off.status != "ok").sum()
    e_off, e = (np.nanmax(x.diagnostics["fingertip_error_mm"].reshape(T, -1), axis=1) for x in (off, lab))
    assert e.mean() <= e_off.mean() + 0.1 and e.max() <= max(e_off.max(), 15.0)


def test_waist_centre_is_the_point_nearest_the_waist_axes(model):
    """G1's waist yaw axis misses the roll/pitch intersection by 4 mm, 4.4 cm above the yaw joint's
    origin: with that origin as the robot's "mid-hip", the torso the human's shoulders and hips
    imply was 1.7 deg (median; max 3.8) off the robot's on a 70%-range round trip, 7.6 mm of wrist
    error against the ground truth with the calibration given. The range-weighted nearest point
    leaves 0.1 deg."""
    c, residual = axes_centre(model.body_chains[3])
    assert np.allclose(c, model.waist_centre_pelvis()) and 0.003 < residual < 0.005  # reported
    assert abs(c[2] - 0.044) < 1e-9 and abs(c[0]) < 1e-3  # on the yaw axis, level with roll/pitch
    q = synthetic_robot_trajectory(model, 120, FPS, seed=0, amplitude=0.7)
    skel = synthetic_skeleton_from_robot(model, q, FPS)
    tg = skeleton_targets(skel.positions_m, skel.valid, model, Calibration(np.ones(2), np.ones(2), "given"))
    R = ChainStack([model.body_chains[3]], repeat=len(q)).fk(q[:, model.body_joints(3)]).rot[:, 0]
    cos = (np.einsum("tij,tij->t", R, tg.torso_R) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.2


def test_axes_centre_of_meeting_axes_is_the_joint_origin(primeu):
    """Where the axes meet (PrimeU's waist), the point is the first joint's origin as it is."""
    c = primeu.body_chains[3]
    point, residual = axes_centre(c)
    assert residual == 0.0 and np.array_equal(point, c.T_fixed[0, :3, 3])


def test_g1_arm_bones_depend_on_the_posture(model, primeu):
    """The G1 wrist site (the hand mount) lies past three wrist joints that do not meet, and its
    shoulder axes do not meet: its keypoint bones change length with the posture; PrimeU's do not."""
    assert not model.arm_bones_rigid and primeu.arm_bones_rigid


def test_round_trip_with_the_estimated_calibration_on_g1(model):
    """The calibration users get, scored against the true robot pose. The rest-length estimate is
    3-6% too long on the left (the clip's median elbow -> hand-mount distance is shorter than the
    straight wrist's), which put the wrist 16 mm off (median) and labelled beyond-threshold frames
    ok; the arm scale measured at the clip's postures recovers the true one."""
    q = synthetic_robot_trajectory(model, 150, FPS, seed=0, amplitude=0.7)
    skel = synthetic_skeleton_from_robot(model, q, FPS, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    rest = estimate_calibration(skel.positions_m, skel.valid, model).arm_scale
    assert rest[0] > 1.07  # the failure: the rest-length estimate (1.075 on these 150 frames)
    labels = retarget_skeleton(skel, model)
    assert np.allclose(labels.calibration["arm_scale"], [1.06, 0.94], rtol=2e-3)
    e = roundtrip_world_errors(model, q, labels.q)
    assert np.median(e.wrist_mm) <= 1.0 and np.median(e.fingertip_mm) <= 2.0
    beyond = (e.fingertip_mm.max(axis=(1, 2)) > 15.0) | (e.wrist_mm.max(axis=1) > 20.0)
    assert beyond.mean() <= 0.01 and not (beyond & (labels.status == "ok")).any()


def test_arm_scale_measured_only_where_the_solve_had_an_arm_target(model):
    """A frame whose torso is undefined (a shoulder unseen) has no arm target: the calibration
    solve leaves it at home, which is no posture of the clip. Measured there too, the left arm
    came out 1.076 (true 1.06) and the right 1.066 (true 0.94) with the right shoulder unseen on
    every second frame."""
    q = synthetic_robot_trajectory(model, 150, FPS, seed=0, amplitude=0.7)
    skel = synthetic_skeleton_from_robot(model, q, FPS, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    P, V = skel.positions_m.copy(), skel.valid.copy()
    i = KEYPOINT_NAMES.index("right_shoulder")
    P[::2, i], V[::2, i] = np.nan, False
    assert np.allclose(estimate_clip_calibration(P, V, model).arm_scale, [1.06, 0.94], rtol=2e-3)


# A demonstrator who straightens an arm fully must not lose G1 frames to reach where the robot
# reaches (issue 16, the heavy-pose-model pose2sim case). G1's keypoint bones depend on the posture
# (its arm scale is measured at the clip's postures), so a straight arm is where a scale estimated at
# bent postures would map the human's reach beyond the robot's (a scale 4% too long loses 8 of these
# 150 frames to reach; at the truth and 2% over, none). SYNTHETIC robot-made clips.
#
# On pose2sim-single's heavy-model skeleton the lost G1 frames are not the arm's: its body with the
# full model's hand shapes gives ok 0.89, the full model's body with its hand shapes 0.75; the
# fingertip targets there lie 20-37 mm out of the planes of BrainCo's fingers (no abduction joint),
# the heavy recovery's left hand spread 38 deg index to little (full: 28.5).

#: Frames of the straight-arm clip.
STRAIGHT_T = 150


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
    q = synthetic_robot_trajectory(model, STRAIGHT_T, FPS, seed=0, amplitude=0.7)
    mid = np.abs(np.arange(STRAIGHT_T) - STRAIGHT_T // 2)
    w = np.clip(1.0 - mid / 40.0, 0.0, 1.0)  # (STRAIGHT_T,) 1 = straight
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
        assert reach[STRAIGHT_T // 2] > 0.99 * longest, s
    skel = synthetic_skeleton_from_robot(model, q, FPS, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    labels = retarget_skeleton(skel, model)
    assert np.allclose(labels.calibration["arm_scale"], [1.06, 0.94], rtol=2e-3)
    assert not any("reach" in c.split(",") for c in labels.reason_codes)
    assert (labels.status == "ok").mean() >= 0.99
    e = roundtrip_world_errors(model, q, labels.q)
    assert np.median(e.wrist_mm) <= 1.0 and e.wrist_mm[w > 0.9].max() <= 5.0
