"""Finger trajectories that choose which frames to give up (``SequenceWeights.finger_frames``,
:func:`h2h.retarget.retargeter._finger_path`): on a real G1 finger chain whose SYNTHETIC target
closes faster than the finger's velocity bound, the path meets more frames than the nearest
rate-feasible trajectory (the joint-space projection) and never breaks a bound."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import shared_path
from h2h.embodiment import load_robot
from h2h.retarget.model import RobotModel
from h2h.retarget.retargeter import (
    RetargetConfig,
    _finger_columns,
    _finger_path,
    _tip_miss_chain,
    _window_bounds,
    retarget_skeleton,
)
from h2h.retarget.smooth import project_feasible
from h2h.synthetic.manipulation import synthetic_manipulation_clip, with_real_hands

FPS, THR_M = 30.0, 0.015


@pytest.fixture(scope="module")
def g1(g1_robot):
    return RobotModel.from_embodiment(load_robot(g1_robot))


def _closing_finger(g1, T: int = 60):  # noqa: ANN001, ANN202
    """Hand 0's first one-variable finger and a SYNTHETIC target: the tip of that finger open,
    snapping shut for 4 frames (1.2 rad in one frame, some 16 times its per-frame bound) and open
    again: no rate-feasible finger meets the snap, least squares drags the frames around it off."""
    hm = g1.hands[0]
    f = next(i for i, c in enumerate(hm.chains) if c.n == 1)
    cols = _finger_columns(g1, 0, f)
    q_true = np.where((np.arange(T) >= 28) & (np.arange(T) < 32), 1.2, 0.1)[:, None]
    chain = hm.chains[f]
    from h2h.retarget.chain import ChainStack

    want = ChainStack([chain], repeat=T).fk(q_true).pos[:, hm.tip_point]
    return hm, chain, cols, q_true, want


def test_a_finger_closing_faster_than_its_bound_gives_up_fewer_frames(g1):
    hm, chain, cols, q_true, want = _closing_finger(g1)
    T = len(q_true)
    sw = RetargetConfig().sequence
    V, A, lo, hi = bounds = _window_bounds(g1, cols, sw, FPS)
    projected = project_feasible(q_true, FPS, g1.velocity_limit[cols], g1.acceleration_limit[cols], lo, hi)
    none = np.full((T, 1), np.nan)
    path = _finger_path(
        chain, projected, want[None], np.ones((1, T), bool), np.ones(T, bool), bounds, hm.tip_point, THR_M,
        np.zeros((T, 1, 3)), none,
    )  # fmt: skip
    assert np.all(np.abs(np.diff(path[:, 0])) <= V[0] + 1e-12)  # exactly within the bounds
    assert np.all(np.abs(np.diff(path[:, 0], 2)) <= A[0] + 1e-12)
    assert np.all((path >= lo) & (path <= hi))
    met_path = _tip_miss_chain(chain, path, hm.tip_point, want) <= THR_M
    met_proj = _tip_miss_chain(chain, projected, hm.tip_point, want) <= THR_M
    print(np.flatnonzero(~met_path), np.flatnonzero(~met_proj))
    assert met_path.sum() == T - 4  # only the snap itself is given up
    assert not met_path[28:32].any()
    assert met_proj.sum() < T - 4  # least squares drags the frames around the snap off


def test_the_pass_never_leaves_a_real_hand_clip_with_more_frames_off(g1):
    """bench_labels' real_hands clip 0 (the real dex-retargeting hand on a SYNTHETIC arm), 60
    frames: with the pass on, no more frames are degraded than without (its clip-level test)."""
    from h2h.retarget.hand_only import load_hand_keypoints

    kp = load_hand_keypoints(shared_path("dex-retargeting-hand", "human_joint_right.pkl"))
    clip = with_real_hands(synthetic_manipulation_clip(60, FPS, seed=1000), kp, offset=0)
    cfg = RetargetConfig()
    on = dataclasses.replace(cfg, sequence=dataclasses.replace(cfg.sequence, finger_frames=True))
    off = dataclasses.replace(cfg, sequence=dataclasses.replace(cfg.sequence, finger_frames=False))
    lab_on, lab_off = (retarget_skeleton(clip.skeleton, g1, c) for c in (on, off))
    assert (lab_on.status == "ok").sum() >= (lab_off.status == "ok").sum()
    v = np.abs(np.diff(lab_on.q, axis=0)) * FPS
    assert (v <= g1.velocity_limit * (1 + 1e-9)).all()
