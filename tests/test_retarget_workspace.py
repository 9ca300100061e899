"""Each finger's reachable set (:mod:`h2h.retarget.workspace`) and the "reach" status it backs:
a fingertip target outside what the finger can reach (joint ranges and mimic rules, the hand at
its target pose) is said to be out of reach, with the finger named, not blamed on the limits."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from h2h.artifacts import Skeleton, hand_slice
from h2h.embodiment.registry import load_robot
from h2h.retarget.calibration import Calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.model import RobotModel
from h2h.retarget.retargeter import Retargeter, retarget_skeleton
from h2h.retarget.workspace import fingertip_reach_mm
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
    lab = retarget_skeleton(skel, g1)
    bad = np.flatnonzero(lab.status != "ok")
    assert (lab.status[:18] == "ok").all() and set(bad) >= set(range(22, T))
    for t in range(22, T):
        assert "reach" in lab.reason_codes[t].split(",")
        assert "index" in lab.status_reason[t] and "beyond the finger's reach" in lab.status_reason[t]
    assert not any("joint_limits" in c for c in lab.reason_codes[22:])
    r = Retargeter(g1, Calibration.from_arrays(lab.calibration), FPS)  # streaming says so too
    codes = []
    for t in range(T):
        r.step(P[t])
        codes.append(r.last_reason_codes)
    k = r.latency_frames
    assert all("reach" in c.split(",") for c in codes[22 + k :])
