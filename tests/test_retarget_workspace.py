"""Each finger's reachable set (:mod:`h2h.retarget.workspace`) and the "reach" status it backs:
a fingertip target outside what the finger can reach (joint ranges and mimic rules, the hand at
its target pose) is said to be out of reach, with the finger named, not blamed on the limits."""

from __future__ import annotations

import gc
from dataclasses import replace

import numpy as np
import pytest

from h2h.artifacts import Skeleton, hand_slice
from h2h.embodiment.registry import load_robot
from h2h.kinematics.lie import so3_exp, so3_log
from h2h.retarget import workspace
from h2h.retarget.calibration import Calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.model import RobotModel
from h2h.retarget.retargeter import RetargetConfig, Retargeter, retarget_skeleton
from h2h.retarget.sequence import SequenceWeights, solve_arm_window
from h2h.retarget.stages.arm import ELBOW, HAND, WRIST
from h2h.retarget.stages.hand import hand_coefficients
from h2h.retarget.task import PointTask
from h2h.retarget.workspace import HandOnArmTask, finger_samples, fingertip_reach_mm, place_hand
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

FPS = 30.0


@pytest.fixture(scope="module")
def g1(g1_robot):
    return RobotModel.from_embodiment(load_robot(g1_robot))


def _tips(hm, q: np.ndarray, chains=None) -> np.ndarray:  # noqa: ANN001
    """``(N, 5, 3)`` fingertips (hand root frame) of the finger variables ``q (N * 5, n)``."""
    stack = ChainStack(list(chains or hm.chains), repeat=len(q) // 5)
    return stack.point_positions(q, hm.tip_point).reshape(-1, 5, 3)


@pytest.mark.parametrize("robot", ["g1", "primeu"])
def test_the_fingers_own_tips_are_in_reach_and_offsets_measure_the_distance(robot, request):
    """Tips the fingers make are at distance 0; tips moved off are at the distance of the nearest
    reachable point, as dense random sampling of the joint ranges finds it (never farther)."""
    m = request.getfixturevalue("g1") if robot == "g1" else primeu_model()
    hm = m.hands[1]
    rng = np.random.default_rng(3)
    stack = ChainStack(list(hm.chains), repeat=60)
    tips = _tips(hm, rng.uniform(stack.lower, stack.upper))
    assert np.nanmax(fingertip_reach_mm(hm, tips)) < 1e-3
    off = tips[:12] + rng.normal(size=(12, 5, 3)) * 0.02
    d = fingertip_reach_mm(hm, off)
    dense = ChainStack(list(hm.chains), repeat=20000)
    cloud = _tips(hm, rng.uniform(dense.lower, dense.upper))  # (20000, 5, 3)
    for f in range(5):
        brute = np.linalg.norm(cloud[None, :, f] - off[:, None, f], axis=-1).min(1) * 1e3  # (12,)
        assert np.all(d[:, f] <= brute + 0.05)  # never farther than a reachable point found
        if hm.chains[f].n == 1:  # a curve: the dense samples lie on it, nearly exact
            assert np.allclose(d[:, f], brute, atol=0.3)
    nan = off[:2].copy()
    nan[0, 2] = np.nan
    d = fingertip_reach_mm(hm, nan)
    assert np.isnan(d[0, 2]) and np.isfinite(d[0, [0, 1, 3, 4]]).all()


def test_the_mimic_rule_bounds_what_a_coupled_finger_reaches(g1):
    """A BrainCo finger's distal joint follows its proximal one: tips of the same finger with the
    distal joint held straight (not a posture the hand has) lie off its reachable curve, although
    within the sum of its segment lengths (the old sphere test called them reachable)."""
    hm = g1.hands[1]
    f = 1  # index: one variable, a mimic distal joint
    c = hm.chains[f]
    assert c.n == 1 and c.nj == 2
    mult = c.joint_mult.copy()
    mult[1:] = 0.0  # the distal (mimic) joint held at its offset
    straight = replace(c, joint_mult=mult)
    q = np.linspace(c.lower, c.upper, 7)[1:]  # (6, 1) proximal flexion
    qs = np.zeros((6 * 5, max(ch.n for ch in hm.chains)))
    qs[f::5, :1] = q
    chains = list(hm.chains)
    chains[f] = straight
    off = _tips(hm, qs, chains)
    d = fingertip_reach_mm(hm, off)[:, f]
    base = hm.rest_keypoints[hm.kp_index[f, 0]]
    assert np.all(np.linalg.norm(off[:, f] - base, axis=-1) < (hm.seg_len[f] * hm.seg_valid[f]).sum())
    assert d[-1] > 10.0 and np.all(np.diff(d) > 0)  # farther off the more the distal joint lags


def test_finger_samples_are_cached_for_the_hands_alive_only(g1):
    """The samples are built once per hand and kept only while the hand lives: a process that
    builds many robot models (a batch, a test session) does not keep every hand it has seen."""
    own = finger_samples(g1.hands[0])
    hm = replace(g1.hands[0])  # a new hand object, the same fingers
    key = id(hm)
    first = finger_samples(hm)
    assert finger_samples(hm) is first and key in workspace._SAMPLES
    for a, b in zip(first, own, strict=True):  # the same fingers, the same samples
        np.testing.assert_array_equal(a.tip, b.tip)
    del hm, first, a, b
    gc.collect()
    assert key not in workspace._SAMPLES  # (other entries may go too: hands other tests dropped)


def test_a_fingertip_beyond_the_fingers_reach_is_reported_as_reach(g1):
    """G1 robot motion as a human skeleton, with the right index finger bent 90 deg sideways at its
    knuckle from frame 20 on (BrainCo fingers flex in one plane only). Those frames are degraded
    with reason code reach, and the reason names the finger and its distance from its reachable
    set; the frames before are ok, and the status is what the status rules say either way."""
    T = 60
    q = synthetic_robot_trajectory(g1, T, FPS, seed=5)
    skel = synthetic_skeleton_from_robot(g1, q, FPS)
    P = skel.positions_m.copy()
    h = hand_slice("right").start
    mcp, idx = P[:, h + 5], P[:, h + 5 : h + 9]
    middle = P[:, h + 9] - P[:, h + 0]
    side = P[:, h + 5] - P[:, h + 9]
    for t in range(20, T):  # rotate the index 90 deg about the palm's flexion-free axis
        a = np.cross(side[t], middle[t])
        a /= np.linalg.norm(a)
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        R = np.eye(3) + K + K @ K  # 90 deg about a
        idx[t] = mcp[t] + (idx[t] - mcp[t]) @ R.T
    P[:, h + 5 : h + 9] = idx
    skel = Skeleton(
        timestamps_s=skel.timestamps_s, positions_m=P, valid=skel.valid, confidence=skel.confidence,
        frame_status=skel.frame_status, fps=skel.fps, source="synthetic",
    )  # fmt: skip
    # the attribution with the hand where its target pose puts it (SequenceWeights.hand_poses
    # may instead move the hand within its tolerances onto some of these frames' targets)
    lab = retarget_skeleton(skel, g1, RetargetConfig(sequence=SequenceWeights(hand_poses=False)))
    bad = np.flatnonzero(lab.status != "ok")
    assert (lab.status[:18] == "ok").all() and set(bad) >= set(range(22, T))
    for t in range(22, T):
        assert "reach" in lab.reason_codes[t].split(",")
        assert "index" in lab.status_reason[t] and "beyond the finger's reach" in lab.status_reason[t]
    assert not any("joint_limits" in c for c in lab.reason_codes[22:])
    placed = retarget_skeleton(skel, g1)  # with it: more frames ok, each within every threshold
    d = placed.diagnostics
    assert (placed.status == "ok").sum() >= (lab.status == "ok").sum()
    for t in np.flatnonzero(placed.status[22:] == "ok") + 22:
        assert np.nanmax(d["fingertip_error_mm"][t]) <= 15.0 and np.nanmax(d["wrist_error_mm"][t]) <= 20.0
    r = Retargeter(g1, Calibration.from_arrays(lab.calibration), FPS)  # streaming says so too
    codes = []
    for t in range(T):
        r.step(P[t])
        codes.append(r.last_reason_codes)
    k = r.latency_frames
    assert all("reach" in c.split(",") for c in codes[22 + k :])


def _robot_postures(hm, T: int, seed: int) -> np.ndarray:  # noqa: ANN001
    stack = ChainStack(list(hm.chains), repeat=T)
    return _tips(hm, np.random.default_rng(seed).uniform(stack.lower, stack.upper))


def test_a_hand_moved_within_the_tolerances_is_placed_back_and_beyond_them_is_not(g1):
    """Fingertips of postures the BrainCo hand has, moved rigidly about the wrist point by up to
    15 mm and 12 deg: the fingers alone miss them (some by > 15 mm), the placement puts every tip
    within 15 mm with the hand moved within 20 mm and 15 deg, keeping the thumb-finger distances.
    Moved 150 mm, no placement within the wrist tolerance exists: infeasible."""
    hm = g1.hands[1]
    T = 40
    y = _robot_postures(hm, T, 0)
    rng = np.random.default_rng(1)
    R = so3_exp(rng.uniform(-1, 1, (T, 3)) * np.radians(7.0))
    t = rng.uniform(-1, 1, (T, 3)) * 0.0085
    x = hm.wrist_pos + np.einsum("nij,nfj->nfi", R, y - hm.wrist_pos) + t[:, None]
    assert (fingertip_reach_mm(hm, x) > 15.0).any()
    pl = place_hand(hm, x, 0.015, 0.020, np.radians(15.0), aperture_tip=y)
    assert pl.feasible.all() and np.nanmax(pl.tip_error_m) <= 0.015
    assert np.linalg.norm(pl.wrist_shift_m, axis=1).max() <= 0.020
    got = _tips(hm, pl.q.reshape(T * 5, -1))
    gap = lambda p: np.linalg.norm(p[:, 1:] - p[:, :1], axis=-1)  # noqa: E731
    assert np.abs(gap(got) - gap(y)).max() < 2e-3  # the grasp kept
    far = place_hand(hm, y + [0.15, 0.0, 0.0], 0.015, 0.020, np.radians(15.0))
    assert not far.feasible.any()


def test_placing_the_hand_makes_an_unreachable_finger_spread_ok(g1):
    """G1 robot motion as a human skeleton, the right hand's fingers shifted 32 mm sideways against
    the palm (a spread the BrainCo fingers cannot make): with the hand at its target pose some
    fingertips stay beyond 15 mm, and without the placement a third of the frames are degraded.
    Placing the hand within the wrist and palm tolerances per frame (``place_hands``) makes every
    frame ok, every wrist within 20 mm. Inside the sequence solve (the default,
    ``SequenceWeights.hands``) a stretch is placed only where the grasp aperture does not grow:
    never fewer ok frames than without, the rate bounds kept, the aperture no worse."""
    T = 60
    q = synthetic_robot_trajectory(g1, T, FPS, seed=5)
    skel = synthetic_skeleton_from_robot(g1, q, FPS)
    P = skel.positions_m.copy()
    h = hand_slice("right").start
    side = P[:, h + 5] - P[:, h + 17]  # index MCP - little MCP: across the palm
    side /= np.linalg.norm(side, axis=-1, keepdims=True)
    P[:, h + 1 : h + 21] += 0.032 * side[:, None]
    skel = Skeleton(
        timestamps_s=skel.timestamps_s, positions_m=P, valid=skel.valid, confidence=skel.confidence,
        frame_status=skel.frame_status, fps=skel.fps, source="synthetic",
    )  # fmt: skip
    plain = RetargetConfig(sequence=replace(SequenceWeights(), hands=False, hand_poses=False))
    off = retarget_skeleton(skel, g1, plain)
    assert (off.status == "ok").mean() < 0.8
    per_frame = retarget_skeleton(skel, g1, replace(plain, place_hands=True))
    assert (per_frame.status == "ok").all()
    assert np.nanmax(per_frame.diagnostics["wrist_error_mm"]) <= 20.0
    seq = retarget_skeleton(skel, g1)
    assert (seq.status == "ok").sum() >= (off.status == "ok").sum()
    assert (np.abs(np.diff(seq.q, axis=0)) <= g1.velocity_limit / FPS * (1 + 1e-6)).all()
    hm = g1.hands[1]

    def thumb_index(qq: np.ndarray) -> np.ndarray:  # (T,) the right hand's thumb-index distance [m]
        tips = _tips(hm, hm_q(qq))
        return np.linalg.norm(tips[:, 1] - tips[:, 0], axis=-1)

    hm_q = lambda qq: g1.hand_q(qq, 1).reshape(-1, hm.nv)  # noqa: E731 - (T * 5, nv)
    gap = lambda lab: np.abs(thumb_index(lab.q) - thumb_index(q))  # noqa: E731 - against the robot's own
    assert np.percentile(gap(seq), 95) <= np.percentile(gap(off), 95) + 1e-9


def _arm_hand_task(m, j: int, Y_target: np.ndarray, wrist_shift=None, R_turn=None):  # noqa: ANN001, ANN202
    """A :class:`HandOnArmTask` of arm ``j`` and its hand whose targets are the robot's own at
    ``Y_target (L, na + dof)`` (wrist, elbow, palm, fingertips in the torso frame, segment
    directions, thumb-finger distances), the wrist and palm targets optionally moved by
    ``wrist_shift (L, 3)`` and turned by ``R_turn (L, 3, 3)`` (the fingertip targets stay)."""
    hm, arm = m.hands[j], m.body_chains[j]
    L, na = len(Y_target), arm.n
    stack = ChainStack([arm], repeat=L)
    fa = stack.fk(Y_target[:, :na])
    pos = ChainStack(list(hm.chains), repeat=L).fk(hm.unflat(Y_target[:, na:]).reshape(L * 5, -1)).pos
    pos = pos.reshape(L, 5, -1, 3)
    tip_hand = pos[:, :, hm.tip_point]
    tip_torso = fa.pos[:, HAND, None] + np.einsum("lab,lfb->lfa", fa.rot[:, HAND], tip_hand)
    arm_task = PointTask.empty(stack, rows=2, ori_point=HAND)
    arm_task.C[:, 0, WRIST], arm_task.C[:, 1, ELBOW] = 1.0, 1.0
    arm_task.t[:, 0], arm_task.t[:, 1] = fa.pos[:, WRIST], fa.pos[:, ELBOW]
    arm_task.w[:] = (1.0, 0.02)
    arm_task.w_ori[:] = 0.3
    arm_task.R_target[:] = fa.rot[:, HAND]
    if wrist_shift is not None:
        arm_task.t[:, 0] += wrist_shift
    if R_turn is not None:
        arm_task.R_target[:] = fa.rot[:, HAND] @ R_turn
    C = hand_coefficients(hm)
    dirs = np.einsum("fsp,lfpa->lfsa", C[:, 1:], pos)  # the robot's own segment directions
    return HandOnArmTask(
        arm_task, hm, tip_torso, np.ones((L, 5)), dirs, np.full(dirs.shape[:3], 0.002), C, tip_hand, 2.0,
        0.020, np.radians(15.0), 0.015, HAND,
    )  # fmt: skip


def _columns(m, j: int) -> np.ndarray:  # noqa: ANN001
    return np.concatenate([m.body_joints(j), m.hand_joints(j)])


@pytest.mark.parametrize("robot", ["g1", "primeu"])
def test_hand_on_arm_jacobian_matches_finite_differences(robot, request):
    """The joint arm + fingers task (every row: arm, fingertips in the torso frame, segment
    directions, thumb-finger distances, the hinges, active) against central differences."""
    m = request.getfixturevalue("g1") if robot == "g1" else primeu_model()
    cols = _columns(m, 1)
    lo, hi = m.lower[cols], m.upper[cols]
    rng = np.random.default_rng(4)
    Y = lo + (hi - lo) * rng.uniform(0.2, 0.8, (6, len(cols)))
    task = _arm_hand_task(m, 1, lo + (hi - lo) * rng.uniform(0.2, 0.8, (6, len(cols))))
    r, J = task.residual(Y)
    assert (np.abs(r[:, -21:]) > 0).any()  # hinges active
    h, Jn = 1e-6, np.zeros_like(J)
    for k in range(Y.shape[1]):
        d = np.zeros_like(Y)
        d[:, k] = h
        Jn[:, :, k] = (task.residual(Y + d)[0] - task.residual(Y - d)[0]) / (2 * h)
    assert np.abs(J - Jn).max() < 1e-6 * max(1.0, np.abs(J).max())
    assert np.allclose(task.frame_costs(Y), np.sum(r * r, axis=1))


def _rate_bounds(m, cols: np.ndarray):  # noqa: ANN001, ANN202
    return 0.96 * m.velocity_limit[cols] / FPS, 0.96 * m.acceleration_limit[cols] / FPS**2


def test_hand_on_arm_round_trip_returns_to_the_robot_motion(g1):
    """Targets the robot made itself: from the motion moved 0.02 rad on every joint, the sequence
    solve of the joint task returns to it (wrist < 1 mm, fingertips < 2 mm): where everything is
    reachable the hinges are inactive and nothing is traded away from the truth."""
    j, T = 1, 30
    cols = _columns(g1, j)
    Y_true = synthetic_robot_trajectory(g1, T, FPS, seed=2, amplitude=0.5)[:, cols]
    task = _arm_hand_task(g1, j, Y_true)
    V, A = _rate_bounds(g1, cols)
    start = np.clip(Y_true + 0.02, g1.lower[cols], g1.upper[cols])
    res = solve_arm_window(
        task, start, start, V * 10, A * 10, g1.lower[cols], g1.upper[cols], pin_start=0, pin_end=0,
        weights=SequenceWeights(iterations=SequenceWeights().hand_iterations),
    )  # fmt: skip
    na = len(g1.body_joints(j))
    wrist = ChainStack([g1.body_chains[j]], repeat=T).fk(res.q[:, :na]).pos[:, WRIST]
    assert np.linalg.norm(wrist - task.arm.t[:, 0], axis=-1).max() < 1e-3
    tips = task.tips(res.q)
    assert np.linalg.norm(tips - task.tips(Y_true), axis=-1).max() < 2e-3


def test_hand_on_arm_places_a_hand_whose_fingers_cannot_reach(g1):
    """The wrist and palm targets of a G1 motion moved by 12 mm and turned by 8 deg, the fingertip
    targets left where the robot had them: with the hand at its target pose the BrainCo fingers
    (one plane each) miss some tips by > 15 mm. The sequence solve of the joint task meets every
    tip within 15 mm with the wrist within 20 mm and the palm within 15 deg, under the rate bounds,
    the thumb-finger distances kept."""
    j, T = 1, 30
    cols = _columns(g1, j)
    Y_true = synthetic_robot_trajectory(g1, T, FPS, seed=3, amplitude=0.5)[:, cols]
    rng = np.random.default_rng(0)
    shift = np.tile(rng.normal(size=3), (T, 1))
    shift *= 0.012 / np.linalg.norm(shift, axis=-1, keepdims=True)
    R_turn = np.tile(so3_exp(np.array([0.0, 0.0, np.radians(8.0)])), (T, 1, 1))
    task = _arm_hand_task(g1, j, Y_true, shift, R_turn)
    na = len(g1.body_joints(j))
    hm = g1.hands[j]
    # the hand at its target pose: the tip targets in that hand frame, as far as the fingers reach
    fa = ChainStack([g1.body_chains[j]], repeat=T).fk(Y_true[:, :na])
    R_t = fa.rot[:, HAND] @ R_turn
    p_t = fa.pos[:, WRIST] + shift - np.einsum("lab,b->la", R_t, hm.wrist_pos)
    in_hand = np.einsum("lba,lfb->lfa", R_t, task.tip_target - p_t[:, None])
    assert (fingertip_reach_mm(hm, in_hand) > 15.0).any()
    V, A = _rate_bounds(g1, cols)
    res = solve_arm_window(
        task, Y_true, Y_true, V, A, g1.lower[cols], g1.upper[cols], pin_start=0, pin_end=0,
        weights=SequenceWeights(iterations=15),
    )  # fmt: skip
    fk = ChainStack([g1.body_chains[j]], repeat=T).fk(res.q[:, :na])
    tips = fk.pos[:, HAND, None] + np.einsum("lab,lfb->lfa", fk.rot[:, HAND], task.tips(res.q))
    assert np.linalg.norm(tips - task.tip_target, axis=-1).max() <= 0.015
    assert np.linalg.norm(fk.pos[:, WRIST] - task.arm.t[:, 0], axis=-1).max() <= 0.020
    palm = np.linalg.norm(so3_log(np.swapaxes(fk.rot[:, HAND], -1, -2) @ task.arm.R_target), axis=-1)
    assert palm.max() <= np.radians(15.0)
    assert res.feasible_gap < 0.01
    gap = lambda p: np.linalg.norm(p[:, 1:] - p[:, :1], axis=-1)  # noqa: E731
    assert np.abs(gap(task.tips(res.q)) - gap(task.tips(Y_true))).max() < 3e-3


@pytest.mark.parametrize("robot", ["g1", "primeu"])
def test_a_target_is_no_farther_from_the_reachable_set_than_any_posture_s_tip(robot, request):
    """The pre-filter of the sequence placement (``retargeter._may_be_out_of_reach``): a finger's
    tip at any posture within its ranges lies in its reachable set, so a target's distance from
    that set (:func:`fingertip_reach_mm`) is never more than its distance from that tip."""
    m = request.getfixturevalue("g1") if robot == "g1" else primeu_model()
    hm = m.hands[0]
    rng = np.random.default_rng(7)
    stack = ChainStack(list(hm.chains), repeat=40)
    tips = _tips(hm, rng.uniform(stack.lower, stack.upper))  # (40, 5, 3) postures' tips
    targets = tips + rng.normal(size=tips.shape) * 0.02
    miss_mm = np.linalg.norm(tips - targets, axis=-1) * 1e3
    assert (fingertip_reach_mm(hm, targets) <= miss_mm + 1e-6).all()
