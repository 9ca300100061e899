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
from h2h.retarget.calibration import estimate_calibration
from h2h.retarget.model import RobotModel
from h2h.retarget.retargeter import (
    RetargetConfig,
    _aperture_pairs,
    _finger_columns,
    _finger_path,
    _grasp_kept,
    _tip_miss_chain,
    _window_bounds,
    retarget_skeleton,
)
from h2h.retarget.smooth import project_feasible
from h2h.retarget.targets import skeleton_targets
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


def _pinch_errors(g1):  # noqa: ANN001, ANN202
    """Hand 0's targets on a SYNTHETIC 60-frame clip, the frames with a thumb-index target, and
    ``moved(err_mm (T,))``: the aperture targets with the index moved ``err_mm`` away from the
    thumb (that pinch error, every other pair's 0)."""
    skel = synthetic_manipulation_clip(60, FPS, seed=1000).skeleton
    calib = estimate_calibration(skel.positions_m, skel.valid, g1)
    tg = skeleton_targets(skel.positions_m, skel.valid, g1, calib)
    h = tg.hands[0]
    ok = tg.arm_valid[:, 0] & tg.torso_valid
    with_pair = np.flatnonzero(_aperture_pairs(h, np.arange(60), ok)[:, 1])
    assert len(with_pair) >= 40
    away = h.aperture_tip[:, 1] - h.aperture_tip[:, 0]
    away /= np.linalg.norm(away, axis=-1, keepdims=True)  # (T, 3) thumb -> index

    def moved(err_mm: np.ndarray) -> np.ndarray:
        tip = h.aperture_tip.copy()
        tip[:, 1] += err_mm[:, None] * 1e-3 * away
        return tip

    return tg, with_pair, moved


def _pinch_moved(g1, base_mm: float, moved_mm: float, frames: int):  # noqa: ANN001, ANN202
    """:func:`_pinch_errors`' fingertips ``old`` (the pinch error ``base_mm`` on every frame) and
    ``new``: the error ``base_mm - 1`` except on ``frames`` of those with a target, ``moved_mm``."""
    tg, with_pair, moved = _pinch_errors(g1)
    err = np.full(60, base_mm - 1.0)
    err[with_pair[:frames]] = moved_mm
    return tg, moved(np.full(60, base_mm)), moved(err), with_pair



def test_the_grasp_test_keeps_a_tail_that_grows_below_the_threshold(g1):
    """The aperture target is a p95 under the fingertip threshold (15 mm): a change that moves 15
    frames' pinch error up from 3 to 10 mm (the side's p95 grows, of the pinch and of all pairs
    pooled: the former test rejected that) and every other frame's down to 2, with no frame over
    15 mm, keeps the grasp; one that moves 2 frames over 15 mm does not, although the median
    falls; nor does one whose median grows with nothing crossing."""
    tg, old, new, t = _pinch_moved(g1, base_mm=3.0, moved_mm=10.0, frames=15)
    err = lambda tip: np.abs(  # noqa: E731 - (L,) the pinch error on frames with targets [mm]
        np.linalg.norm(tip[t, 1] - tip[t, 0], axis=-1)
        - np.linalg.norm(tg.hands[0].aperture_tip[t, 1] - tg.hands[0].aperture_tip[t, 0], axis=-1)
    ) * 1e3
    assert np.percentile(err(new), 95) > np.percentile(err(old), 95) + 5.0  # the clip's tail grew
    assert np.median(err(new)) < np.median(err(old))
    assert _grasp_kept(old, new, tg, 0, THR_M)
    tg, old, new, _ = _pinch_moved(g1, base_mm=3.0, moved_mm=16.0, frames=2)
    assert not _grasp_kept(old, new, tg, 0, THR_M)  # 2 frames cross the threshold
    tg, old, new, _ = _pinch_moved(g1, base_mm=3.0, moved_mm=3.5, frames=50)
    assert not _grasp_kept(old, new, tg, 0, THR_M)  # the median grew (3 -> 3.5 mm), nothing crossed


def test_the_grasp_test_keeps_a_tail_already_over_the_threshold_from_growing(g1):
    """Where a pair's tail is already over the threshold (G1's thumb-little p95 is 21 mm), no
    frame over it may grow: 8 frames at 20 mm going to 25 mm (the count over 15 mm unchanged)
    are rejected, going to 18 mm kept."""
    tg, t, moved = _pinch_errors(g1)
    old = np.full(60, 3.0)
    old[t[:8]] = 20.0
    for tail_mm, kept in ((25.0, False), (18.0, True)):
        new = old.copy()
        new[t[:8]] = tail_mm
        assert _grasp_kept(moved(old), moved(new), tg, 0, THR_M) is kept
