"""The same motion sampled at two rates gives the same labels (SYNTHETIC motions).

The rate-feasible projection's ADMM had one penalty for its position, velocity and acceleration
rows, tuned at 30 fps; its velocity / acceleration rows are frame differences (``dt`` and ``dt^2``
times the derivatives), so at other rates it solved a differently scaled problem and, within its
iterations, left the bounds broken: the guard then clamped and lagged (a neck motion 1.25x too
fast: 37 % of the frames ``guard``-degraded at 75 fps, none at 37.5 fps).
"""

from __future__ import annotations

import numpy as np
import pytest

from h2h.retarget.retargeter import retarget_skeleton
from h2h.retarget.smooth import admm_penalties, project_feasible
from h2h.synthetic.robot_roundtrip import synthetic_robot_trajectory, synthetic_skeleton_from_robot
from retarget_helpers import primeu_model


def _rates(y: np.ndarray, fps: float, v: float, a: float) -> tuple[float, float]:
    return (float(np.abs(np.diff(y)).max() * fps / v), float(np.abs(np.diff(y, 2)).max() * fps**2 / a))


def _swing(fps: float) -> np.ndarray:
    t = np.arange(int(2 * fps)) / fps
    return (0.4 * np.sin(2 * np.pi * 1.5 * t))[:, None]  # 3.8 rad/s, 36 rad/s^2 peak


@pytest.mark.parametrize("fps", [30.0, 60.0, 120.0])
def test_rate_projection_keeps_the_bounds_at_any_rate(fps):
    """A swing at 1.26x the velocity bound and 1.8x the acceleration bound, sampled at ``fps``:
    within its default iterations the projection keeps both bounds (the guard then has nothing to
    clamp), and returns the same trajectory at every rate (up to sampling). With one penalty for
    all blocks its acceleration reached 1.30x the bound at 60 fps and 2.10x at 120 fps."""
    v, a, lo, hi = 3.0, 20.0, -0.5, 0.55
    bounds = np.array([v]), np.array([a]), np.array([lo]), np.array([hi])
    y = project_feasible(_swing(fps), fps, *bounds)[:, 0]
    rv, ra = _rates(y, fps, v, a)
    assert rv <= 1.0 and ra <= 1.0
    y30 = project_feasible(_swing(30.0), 30.0, *bounds)[:, 0]
    k = int(round(fps / 30.0))
    assert np.abs(y[::k] - y30).max() < 0.03  # rad, against a 0.8 rad swing


def test_admm_penalties_are_the_tuned_ones_at_30_fps():
    assert admm_penalties(30.0) == (1.0, 1.0, 1.0)
    assert admm_penalties(1.0 / np.median(np.diff(np.arange(300) / 30.0))) == (1.0, 1.0, 1.0)
    assert admm_penalties(60.0) == (1.0, 4.0, 16.0)


def test_a_motion_beyond_the_bounds_gives_the_same_labels_at_two_rates():
    """A robot motion 2.5x faster than its generator keeps (PrimeU's neck yaw at 1.1x its velocity
    bound), as a skeleton at 75 and at 37.5 fps: the same ok fraction and the same joint angles at
    the common instants (main: 0.63 ok at 75 fps, 88 frames `guard`, the neck 0.56 rad off)."""
    m = primeu_model()
    q = synthetic_robot_trajectory(m, 240, 30.0, seed=1, amplitude=0.7)  # designed at 30 fps
    fast = synthetic_skeleton_from_robot(m, q, 75.0)  # played 2.5x faster
    slow = synthetic_skeleton_from_robot(m, q[::2], 37.5)  # the same motion at half the rate
    a, b = retarget_skeleton(fast, m), retarget_skeleton(slow, m)
    assert a.verdict["ok_fraction"] == b.verdict["ok_fraction"] == 1.0
    dq = np.abs(a.q[::2] - b.q)
    assert np.median(dq) < 1e-3 and dq.max() < 0.1  # rad (measured: 0.0007 / 0.063)
