"""Fingertip targets of fingers whose tip moves along a curve (one variable, e.g. the G1's BrainCo
fingers with a mimic distal joint): each keeps the human finger's extension, scaled by its own
length ratio (:func:`h2h.retarget.stages.hand.finger_scales`), not only by the hand length.

The failure it fixes: the hand similarity (one scale, measured on the middle finger) put the
extended BrainCo index target beyond the index's reach and the little finger's 9-12 mm off its
curve (the BrainCo little finger is relatively 9% longer than a human's, the index 3% shorter):
on the synthetic manipulation set 201 of 6,000 G1 frames were degraded "reach", almost all the
little finger just over 15 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from h2h.artifacts import hand_slice
from h2h.embodiment.registry import load_robot
from h2h.retarget.calibration import Calibration, estimate_calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.model import RobotModel
from h2h.retarget.stages.hand import (
    FINGERS,
    HandTargets,
    aperture_error,
    finger_scales,
    hand_targets,
    human_finger_lengths,
    human_hand_length,
    robot_hand_keypoints,
    solve_hand,
)
from h2h.retarget.targets import skeleton_targets, skeleton_targets_numpy
from h2h.synthetic.manipulation import synthetic_manipulation_clip
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model

LITTLE, INDEX, THUMB = (FINGERS.index(f) for f in ("pinky", "index", "thumb"))


@pytest.fixture(scope="module")
def g1(g1_robot):
    return RobotModel.from_embodiment(load_robot(g1_robot))


def _robot_hand(hm, T: int = 20, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints ``(T, 21, 3)`` of the robot hand itself at random reachable postures, and its tips."""
    stack = ChainStack(list(hm.chains), repeat=T)
    rng = np.random.default_rng(seed)
    q = rng.uniform(stack.lower, stack.upper)
    pos = stack.fk(q).pos.reshape(T, 5, hm.n_points, 3)
    return robot_hand_keypoints(hm, pos), pos[:, :, -1]


def test_a_curve_finger_of_other_proportions_keeps_its_extension(g1):
    """A human whose little finger is 9% shorter (from the wrist) than the robot hand's, with
    everything else the robot's: the similarity's little-finger target lies off the finger's
    curve (the IK's best: 4 mm median, up to 10 mm extended), the finger's own scale puts it on the curve
    (the posture the robot made: < 0.5 mm)."""
    hm = g1.hands[0]
    kp, tips = _robot_hand(hm)
    idx = [17, 18, 19, 20]  # the pinky's keypoints (MediaPipe)
    kp[:, idx] = kp[:, :1] + (kp[:, idx] - kp[:, :1]) / 1.09  # about the wrist
    s = hm.length_m / human_hand_length(kp)
    assert s == pytest.approx(1.0, abs=1e-9)  # the middle finger is the robot's
    fs = finger_scales(hm, kp, s)
    assert fs[LITTLE] == pytest.approx(1.09, rel=1e-6) and np.allclose(fs[:LITTLE], 1.0)
    uniform = solve_hand(hm, hand_targets(kp, hm, s, frame="given"))
    scaled_tg = hand_targets(kp, hm, s, frame="given", finger_scale=fs)
    scaled = solve_hand(hm, scaled_tg)
    e = uniform.tip_error_m[:, LITTLE]
    assert np.median(e) > 3e-3 and e.max() > 8e-3
    assert scaled.tip_error_m[:, LITTLE].max() < 5e-4
    assert np.abs(scaled_tg.tip[:, LITTLE] - tips[:, LITTLE]).max() < 1e-9
    # the aperture is kept on the similarity's thumb-finger distances (the human's, scaled)
    sim = hand_targets(kp, hm, s, frame="given")
    assert np.array_equal(scaled_tg.aperture_tip, sim.tip)
    assert np.array_equal(scaled_tg.similarity_tip, sim.tip)


def test_fingers_with_more_variables_keep_the_hand_similarity():
    """PrimeU's 4-variable fingers reach the similarity's points: their scale is the hand scale
    and the targets are exactly the similarity's (no copy, no rescale)."""
    m = primeu_model()
    clip = synthetic_manipulation_clip(30, 30.0, seed=1000)
    calib = estimate_calibration(clip.skeleton.positions_m, clip.skeleton.valid, m)
    assert np.array_equal(calib.fingers, np.repeat(calib.hand_scale[:, None], 5, axis=1))
    tg = skeleton_targets(clip.skeleton.positions_m, clip.skeleton.valid, m, calib)
    assert all(h.similarity_tip is None for h in tg.hands)
    given = Calibration(calib.hand_scale, calib.arm_scale, "given")  # no finger_scale: the similarity
    tg0 = skeleton_targets(clip.skeleton.positions_m, clip.skeleton.valid, m, given)
    for h, h0 in zip(tg.hands, tg0.hands, strict=True):
        assert np.array_equal(h.tip, h0.tip)


def test_a_robot_proportioned_skeleton_gets_the_hand_scale_for_every_finger(g1):
    """The FK round trip (robot motion as a human-layout skeleton, hands 0.92 / 1.08 of the
    robot's): every finger has the robot's own proportions, so its scale is the hand scale."""
    q = synthetic_robot_trajectory(g1, 40, 30.0, seed=2)
    skel = synthetic_skeleton_from_robot(g1, q, 30.0, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94))
    calib = estimate_calibration(skel.positions_m, skel.valid, g1)
    assert np.allclose(calib.hand_scale, [0.92, 1.08], rtol=1e-9)
    assert np.allclose(calib.fingers, calib.hand_scale[:, None], rtol=1e-9)


def test_compiled_and_numpy_targets_agree_with_finger_scales(g1):
    clip = synthetic_manipulation_clip(20, 30.0, seed=1002)
    calib = estimate_calibration(clip.skeleton.positions_m, clip.skeleton.valid, g1)
    assert np.abs(calib.fingers / calib.hand_scale[:, None] - 1).max() > 0.05  # BrainCo: other proportions
    a = skeleton_targets(clip.skeleton.positions_m, clip.skeleton.valid, g1, calib)
    b = skeleton_targets_numpy(clip.skeleton.positions_m, clip.skeleton.valid, g1, calib)
    for ha, hb in zip(a.hands, b.hands, strict=True):
        assert np.allclose(ha.tip, hb.tip, atol=1e-12)
        assert np.allclose(ha.similarity_tip, hb.similarity_tip, atol=1e-12)


def test_calibration_arrays_carry_the_finger_scales():
    c = Calibration(np.array([0.9, 1.1]), np.array([0.8, 0.8]), "estimated", np.full((2, 5), 0.95))
    back = Calibration.from_arrays(c.to_arrays())
    assert np.array_equal(back.fingers, c.fingers) and back.source == "given"
    old = c.to_arrays()
    del old["finger_scale"]  # labels written before finger scales: the hand similarity
    assert np.array_equal(Calibration.from_arrays(old).fingers, [[0.9] * 5, [1.1] * 5])


def test_hand_targets_take_frames_with_and_without_similarity_tips():
    T = 4
    tip = np.random.default_rng(1).normal(size=(T, 5, 3))
    h = HandTargets(tip, np.zeros((T, 5, 2, 3)), np.ones((T, 5), bool), np.ones(T, bool))
    assert h.take(np.array([1, 3])).similarity_tip is None and h.aperture_tip is h.tip
    h2 = h._replace(similarity_tip=tip + 0.01)
    sub = h2.take(np.array([2]))
    assert np.array_equal(sub.aperture_tip, tip[2:3] + 0.01)
    pair = np.ones((1, 5), bool)
    assert aperture_error(sub.aperture_tip, sub.aperture_tip, pair).max() == 0.0


def test_human_finger_lengths_are_flexion_invariant():
    clip = synthetic_manipulation_clip(60, 30.0, seed=1001)
    kp = clip.skeleton.positions_m[:, hand_slice("left")]
    L = human_finger_lengths(kp)
    per_frame = np.stack([human_finger_lengths(kp[t : t + 1]) for t in range(0, 60, 10)])
    assert np.allclose(per_frame, L, atol=1e-9)  # rigid bones: every frame measures the same
    kp[:, 20] = np.nan  # a finger never seen keeps NaN
    assert np.isnan(human_finger_lengths(kp)[LITTLE]) and np.isfinite(human_finger_lengths(kp)[:LITTLE]).all()


def test_a_recording_shorter_than_the_clip_turns_round_instead_of_jumping():
    """:func:`ping_pong`: past its last frame a recording plays backwards (no jump from its last
    pose to its first), and every index is a frame of it."""
    from h2h.synthetic.manipulation import ping_pong

    i = ping_pong(np.arange(-3, 25), 5)
    assert i.min() == 0 and i.max() == 4
    assert np.all(np.abs(np.diff(i)) == 1)  # neighbours stay neighbours, turning at 0 and 4
    assert list(ping_pong(np.arange(10), 5)) == [0, 1, 2, 3, 4, 3, 2, 1, 0, 1]
    assert list(ping_pong(np.arange(3), 1)) == [0, 0, 0]


def test_real_hand_poses_go_onto_the_synthetic_arms():
    """:func:`with_real_hands`: each hand keeps the synthetic wrist and palm orientation and
    takes the recorded hand's shape (in its palm frame, scaled to the synthetic palm); the left
    hand is the right one mirrored, and the clip says it is synthetic with real hands."""
    from h2h.retarget.convention import palm_frame
    from h2h.synthetic.manipulation import SOURCE_REAL_HANDS, ping_pong, with_real_hands

    clip = synthetic_manipulation_clip(40, 30.0, seed=1003)
    rec = synthetic_manipulation_clip(80, 30.0, seed=1004).skeleton.positions_m[:, hand_slice("right")] * 1.2
    out = with_real_hands(clip, rec, offset=5)
    assert out.skeleton.source == SOURCE_REAL_HANDS and out.skeleton.valid.all()

    def frame(kp, side):  # noqa: ANN001, ANN202
        return palm_frame(kp[:, 0], kp[:, 5], kp[:, 9], kp[:, 17], side)

    r = frame(rec, "right")
    rec_local = np.einsum("tji,tkj->tki", r.R, rec - rec[:, :1])
    for side, start in (("right", 5), ("left", 5 + 40)):
        a, b = clip.skeleton.positions_m[:, hand_slice(side)], out.skeleton.positions_m[:, hand_slice(side)]
        assert np.allclose(a[:, 0], b[:, 0])  # the synthetic wrist
        assert np.allclose(frame(a, side).R, frame(b, side).R, atol=1e-9)  # the synthetic palm
        local = np.einsum("tji,tkj->tki", frame(b, side).R, b - b[:, :1])
        want = rec_local[ping_pong(start + np.arange(40), 80)] / 1.2  # recorded at 1.2x the synthetic palm
        if side == "left":
            want = want * [1.0, -1.0, 1.0]
        assert np.allclose(local, want, atol=1e-9)
