"""The most-frames rate-bounded joint path (:mod:`h2h.retarget.finger_paths`): brute force on a tiny
grid, the bounds, the frames it must give up, and the least-squares answer where all are met."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from h2h.errors import RetargetError
from h2h.retarget.finger_paths import joint_grid, most_frames_path


def _brute(met: np.ndarray, cost: np.ndarray, v: int, a: int | None) -> tuple[int, float]:
    """Best (frames met, -cost) over every grid path under the bounds (tiny grids only)."""
    T, K = met.shape
    best = (-1, -np.inf)
    for path in itertools.product(range(K), repeat=T):
        p = np.array(path)
        if np.any(np.abs(np.diff(p)) > v):
            continue
        if a is not None and T > 2 and np.any(np.abs(np.diff(p, 2)) > a):
            continue
        score = (int(met[np.arange(T), p].sum()), -float(cost[np.arange(T), p].sum()))
        best = max(best, score)
    return best


@pytest.mark.parametrize("a", [None, 1])
def test_the_programme_matches_brute_force_on_a_tiny_grid(a: int | None) -> None:
    rng = np.random.default_rng(3)
    for _ in range(12):
        T, K = 6, 5
        met = rng.random((T, K)) < 0.3
        cost = rng.random((T, K))
        res = most_frames_path(met, cost, 1, a)
        want = _brute(met, cost, 1, a)
        assert res.count == want[0]
        c = cost[np.arange(T), res.index].sum()
        assert c == pytest.approx(-want[1], abs=1e-9)  # and the cheapest among those
        assert np.all(np.abs(np.diff(res.index)) <= 1)
        if a is not None:
            assert np.all(np.abs(np.diff(res.index, 2)) <= a)


def _jump_targets(T: int, jump_at: int, hi: float) -> np.ndarray:
    return np.where(np.arange(T) < jump_at, 0.0, hi)


@pytest.mark.parametrize("accel", [None, 0.04])
def test_a_target_jumping_faster_than_the_bound_gives_up_only_the_frames_it_must(accel: float | None) -> None:
    """A 1-DoF finger whose target jumps 1 rad in one frame, bound 0.1 rad/frame, met within
    0.05 rad: it starts moving early, so the frames lost are exactly those no path can meet."""
    T, step, tol = 40, 0.1, 0.05
    target = _jump_targets(T, 15, 1.0)
    values, v, a = joint_grid(0.0, 1.0, step, accel)
    met = np.abs(values[None] - target[:, None]) <= tol + 1e-12
    cost = (values[None] - target[:, None]) ** 2
    res = most_frames_path(met, cost, v, a)
    q = values[res.index]
    assert np.all(np.abs(np.diff(q)) <= step + 1e-12)  # never beyond the bound
    if accel is not None:
        assert np.all(np.abs(np.diff(q, 2)) <= accel + 1e-12)
    # velocity only: from 0.05 to 0.95 takes ceil(0.9 / 0.1) = 9 steps, i.e. 8 frames in between
    lost = T - res.count
    if accel is None:
        assert lost == 8
    else:
        assert lost > 8  # accelerating costs more frames
    # every frame it meets is one some path can meet, and none beyond: the count is the optimum
    # (the least-squares path over every frame loses frames before AND after the jump)
    ls = np.clip(np.convolve(target, np.ones(11) / 11, mode="same"), 0, 1)
    assert res.count >= np.sum(np.abs(ls - target) <= tol)


def test_where_every_frame_is_reachable_it_is_the_least_squares_path() -> None:
    """A slow target (well inside the bounds): every frame met, the path the grid point nearest
    the target on every frame (the least-squares answer, to the grid's resolution)."""
    T = 60
    target = 0.5 + 0.3 * np.sin(np.linspace(0, 2 * np.pi, T))
    values, v, a = joint_grid(0.0, 1.0, 0.1, 0.05)
    met = np.abs(values[None] - target[:, None]) <= 0.05
    cost = (values[None] - target[:, None]) ** 2
    for acc in (None, a):
        res = most_frames_path(met, cost, v, acc)
        assert res.count == T
        nearest = np.abs(values[None] - target[:, None]).argmin(1)
        np.testing.assert_array_equal(res.index, nearest)


def test_joint_grid_steps_keep_the_bounds() -> None:
    values, v, a = joint_grid(0.0, 1.4661, 0.0726, 0.0242)
    h = values[1] - values[0]
    assert v * h <= 0.0726 + 1e-12 and a * h <= 0.0242 + 1e-12
    assert v >= 1 and a >= 1
    assert values[0] == 0.0 and values[-1] == 1.4661


def test_joint_grid_rejects_a_bound_that_is_not_positive() -> None:
    """A joint whose velocity or acceleration limit is 0 (it may not move) is a clear error, not a
    division by zero."""
    for step, accel in ((0.0, 0.1), (0.1, 0.0)):
        with pytest.raises(RetargetError, match="positive per-frame bounds"):
            joint_grid(0.0, 1.0, step, accel)
