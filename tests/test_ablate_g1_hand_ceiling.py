"""``benchmarks/ablate_g1_hand_ceiling.py``'s optimiser on SYNTHETIC robot-made G1 hand poses:
a pose the hand itself made (fingers in range, the hand moved within the status tolerances) is
reached to ~0 error; a fingertip target moved off the finger's reach is not within."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.embodiment import load_robot
from h2h.kinematics.lie import so3_exp
from h2h.retarget.chain import ChainStack
from h2h.retarget.model import RobotModel
from h2h.retarget.workspace import finger_samples
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from script_helpers import load_script


@pytest.fixture(scope="module")
def mod():
    return load_script("benchmarks/ablate_g1_hand_ceiling.py")


@pytest.fixture(scope="module")
def hand(g1_robot):
    return RobotModel.from_embodiment(load_robot(g1_robot)).hands[1]


def _robot_made(hm, n: int, th: dict, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """``n`` fingertip target sets ``(n, 5, 3)`` made by the hand at random finger postures, moved
    rigidly about its wrist point by 0.8 x the wrist and palm tolerances, and those postures."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(hm.lower, hm.upper, size=(n, hm.dof))
    y = ChainStack(list(hm.chains), repeat=n).fk_numpy(hm.unflat(q).reshape(n * 5, -1)).pos[:, hm.tip_point]
    y = y.reshape(n, 5, 3)
    u = rng.normal(size=(n, 2, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    R = so3_exp(0.8 * th["palm_rad"] * u[:, 0])
    tip = hm.wrist_pos + np.einsum("nij,nfj->nfi", R, y - hm.wrist_pos) + 0.8 * th["wrist_m"] * u[:, 1, None]
    return tip, q


def test_reachable_robot_made_pose_reaches_zero_error(mod, hand):
    th = mod.thresholds_si()
    tip, _ = _robot_made(hand, 6, th)
    # fingertip bound 0: plain least squares on the tips, the hand's move bounded by the status tolerances
    hc = mod.HandCeiling(hand, tip, None, 0.0, th["wrist_m"], th["palm_rad"], 0.0)
    best, _, _ = mod.best_of(hc, mod.starts(hc, np.zeros((6, hand.dof)), np.random.default_rng(1)))
    e = hc.errors(best)
    assert np.nanmax(e["tip"]) < 1e-4, e["tip"]  # < 0.1 mm on every fingertip
    assert (e["wrist"] <= th["wrist_m"]).all() and (e["palm"] <= th["palm_rad"]).all()


def test_within_thresholds_and_not_beyond_them(mod, hand):
    th = mod.thresholds_si()
    tip, _ = _robot_made(hand, 4, th, seed=2)
    far = tip.copy()
    # the index target put 45 mm beyond the farthest the index tip gets from the wrist point:
    # a hand moved by <= 20 mm leaves it >= 25 mm beyond, more than the 15 mm threshold
    r_max = np.linalg.norm(finger_samples(hand)[1].tip - hand.wrist_pos, axis=-1).max()
    out = far[:, 1] - hand.wrist_pos
    far[:, 1] = hand.wrist_pos + (r_max + 0.045) * out / np.linalg.norm(out, axis=-1, keepdims=True)
    both = np.concatenate([tip, far])
    hc = mod.HandCeiling(hand, both, None, th["tip_m"], th["wrist_m"], th["palm_rad"], 0.0)
    _, _, win = mod.best_of(hc, mod.starts(hc, np.zeros((8, hand.dof)), np.random.default_rng(3)))
    within = win.any(0)
    assert within[:4].all(), within
    assert not within[4:].any(), within


def test_the_cell_of_a_robot_made_finger_posture_is_feasible(mod, hand):
    """The velocity upper bound's cells (``cell_feasible``): the cell holding the posture that made
    the targets is feasible; a one-variable finger's cells far from it are not (its tip moves)."""
    th = mod.thresholds_si()
    tip, q = _robot_made(hand, 4, th, seed=5)
    hc = mod.HandCeiling(hand, tip, None, th["tip_m"], th["wrist_m"], th["palm_rad"], th["tip_m"])
    best, _, _ = mod.best_of(hc, mod.starts(hc, q, np.random.default_rng(0)))
    f = next(i for i, c in enumerate(hand.chains) if c.n == 1)
    var = int(hand.finger_var[f, 0])
    edges = np.linspace(hand.lower[var], hand.upper[var], 17)
    met = mod.cell_feasible(hc, best, var, edges, np.arange(4))
    own = np.clip(np.searchsorted(edges, q[:, var]) - 1, 0, 15)
    assert met[np.arange(4), own].all()
    assert not met.all()  # some cells cannot meet the targets


def test_skeleton_mode_on_a_robot_made_skeleton(mod, g1_robot, tmp_path):
    """``--skeleton``: a SYNTHETIC skeleton the robot made, saved and read back as ``h2h recover``'s
    are, is within the ceiling on every frame, and no ok label lies outside it."""
    model = RobotModel.from_embodiment(load_robot(g1_robot))
    q = synthetic_robot_trajectory(model, 20, 30.0, seed=0, amplitude=0.5)
    path = tmp_path / "skeleton.npz"
    synthetic_skeleton_from_robot(model, q, 30.0, hand_scale=(0.92, 1.08), arm_scale=(1.06, 0.94)).save(path)
    d = mod.skeleton_data(model, path)
    assert d["fps"] == 30.0 and d["labels"].q.shape == q.shape
    r = mod.ceiling(model, [d], d["fps"], aperture=False, rate=False)
    assert r["both_sides"]["none"] == 1.0 and r["labels_ok_where_ceiling_not"] == 0
