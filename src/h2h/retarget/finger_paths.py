"""Rate-bounded joint paths that meet a target on the MOST frames (a dynamic programme).

One joint variable ``q_t`` over ``T`` frames, a grid ``g_0 < .. < g_{K-1}`` of its values (step
``h``) and per frame the grid values that meet the frame's target (``met (T, K)``: e.g. a
fingertip within its threshold). Among the paths on the grid under the per-frame velocity bound
``|q_t - q_{t-1}| <= v_cells h`` (and, optionally, the acceleration bound
``|q_{t+1} - 2 q_t + q_{t-1}| <= a_cells h``), :func:`most_frames_path` returns one that meets the
most frames, ties broken by the least ``sum_t cost_t(q_t)`` (e.g. the squared distance to the
current solution): the frames a target moves faster than the bounds allow are given up, instead
of the least-squares trajectory over every frame, which drags the frames around a fast move off
too. Exact on the grid (Viterbi): velocity only, the state is the grid index (``O(T K v)``); with
the acceleration bound, the (index, velocity) pair (``O(T K v a)``).

A grid path meets the bounds exactly (steps are whole cells), so :func:`joint_grid` picks ``h``
from the bounds: ``v_cells`` cells per largest step and at least one cell of acceleration.
The lexicographic objective is a single score ``met - eps cost`` with ``cost`` scaled to
``[0, 1]`` and ``eps = 0.5 / T``: the costs of a whole path sum to less than one frame met.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from h2h.errors import RetargetError
from h2h.numeric.jit import njit

#: Grid cells per largest per-frame step (the velocity bound) in :func:`joint_grid`.
STEP_CELLS: int = 8


class JointPath(NamedTuple):
    """``index (T,)`` the grid path, ``met (T,)`` the frames it meets, ``count`` how many."""

    index: np.ndarray
    met: np.ndarray
    count: int


def joint_grid(
    lower: float, upper: float, step: float, accel: float | None, cells: int = STEP_CELLS
) -> tuple[np.ndarray, int, int | None]:
    """A grid over ``[lower, upper]`` for paths whose per-frame step is at most ``step`` and second
    difference at most ``accel`` (``None``: unbounded): ``(values (K,), v_cells, a_cells)``, with
    ``v_cells h <= step`` and ``a_cells h <= accel`` (``a_cells >= 1``). A bound that is not
    positive (a joint that may not move) raises :class:`h2h.errors.RetargetError`."""
    if not step > 0 or (accel is not None and not accel > 0):
        raise RetargetError(
            f"joint_grid needs positive per-frame bounds (step {step}, accel {accel}): "
            "check the robot's velocity and acceleration limits"
        )
    span = float(upper - lower)
    h = step / cells
    if accel is not None:
        h = min(h, accel)  # at least one cell of acceleration
    K = max(2, int(math.ceil(span / h)) + 1) if span > 0 else 1
    values = np.linspace(lower, upper, K)
    h = span / (K - 1) if K > 1 else max(step, 1e-12)
    v_cells = max(int(math.floor(step / h + 1e-9)), 0)
    a_cells = None if accel is None else max(int(math.floor(accel / h + 1e-9)), 0)
    return values, v_cells, a_cells


@njit(cache=True)
def _viterbi_velocity(gain, v):  # noqa: ANN001, ANN202
    """Best path of ``gain (T, K)`` with ``|k_t - k_{t-1}| <= v``: its indices ``(T,)``."""
    T, K = gain.shape
    score = gain[0].copy()
    back = np.zeros((T, K), np.int32)  # K < 2**31; half the memory of int64
    new = np.empty(K)
    for t in range(1, T):
        for k in range(K):
            best, arg = -np.inf, k
            for p in range(max(0, k - v), min(K, k + v + 1)):
                if score[p] > best:
                    best, arg = score[p], p
            new[k] = gain[t, k] + best
            back[t, k] = arg
        score[:] = new
    path = np.empty(T, np.int64)
    path[T - 1] = np.argmax(score)
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


@njit(cache=True)
def _viterbi_acceleration(gain, v, a):  # noqa: ANN001, ANN202
    """Best path of ``gain (T, K)`` with ``|k_t - k_{t-1}| <= v`` and
    ``|k_{t+1} - 2 k_t + k_{t-1}| <= a``: state (k, d), ``d = k_t - k_{t-1}`` (free at t = 0)."""
    T, K = gain.shape
    D = 2 * v + 1
    score = np.empty((K, D))
    for k in range(K):
        for d in range(D):
            score[k, d] = gain[0, k]
    back = np.zeros((T, K, D), np.int32)  # the previous state's d (T K D of them: int32, not int64)
    new = np.empty((K, D))
    for t in range(1, T):
        for k in range(K):
            for d in range(D):
                p = k - (d - v)  # the previous index
                best, arg = -np.inf, d
                if 0 <= p < K:
                    for e in range(max(0, d - a), min(D, d + a + 1)):
                        if score[p, e] > best:
                            best, arg = score[p, e], e
                new[k, d] = gain[t, k] + best
                back[t, k, d] = arg
        score[:, :] = new
    path = np.empty(T, np.int64)
    flat = np.argmax(score)
    k, d = flat // D, flat % D
    path[T - 1] = k
    for t in range(T - 1, 0, -1):
        e = back[t, k, d]
        k = k - (d - v)
        d = e
        path[t - 1] = k
    return path


def best_path(
    gain: np.ndarray, cost: np.ndarray | None, v_cells: int, a_cells: int | None = None
) -> np.ndarray:
    """``(T,)`` the grid path of the most total ``gain (T, K)`` (each frame's value at its grid
    index, >= 0) under ``|dk| <= v_cells`` (and ``|ddk| <= a_cells``; ``None``: velocity only),
    ties broken by the least ``cost (T, K)`` summed over the frames (``None``: any): the costs of a
    whole path weigh less than half the smallest positive gain. That tie-break is lexicographic
    (the most gain first, exactly) only where every path's total gain is a multiple of that
    smallest gain (0/1, or 0/0.25/1.25 as ``_finger_path``'s); otherwise two totals closer than
    it may be ordered by cost. Memory: ``T K`` (velocity) or ``T K (2 v_cells + 1)`` int32 back
    pointers, and ``K`` grows as the inverse of the acceleration bound per frame (``fps**2``)."""
    gain = np.asarray(gain, float)
    T, K = gain.shape
    g = gain.copy()
    if cost is not None:
        c = np.asarray(cost, float)
        span = float(c.max() - c.min()) if c.size else 0.0
        pos = gain[gain > 0]
        step = float(pos.min()) if pos.size else 1.0
        if span > 0:
            g -= (0.5 * step / T) * (c - c.min()) / span
    if a_cells is None or a_cells >= 2 * v_cells:
        return _viterbi_velocity(g, int(v_cells))
    return _viterbi_acceleration(g, int(v_cells), int(a_cells))


def most_frames_path(
    met: np.ndarray, cost: np.ndarray | None, v_cells: int, a_cells: int | None = None
) -> JointPath:
    """The grid path meeting ``met (T, K)`` on the most frames under ``|dk| <= v_cells`` (and
    ``|ddk| <= a_cells``; ``None``: velocity only), ties broken by the least ``cost (T, K)``
    summed over the frames (``None``: any; module docstring)."""
    met = np.asarray(met, bool)
    T = met.shape[0]
    path = best_path(met.astype(float), cost, v_cells, a_cells)
    hit = met[np.arange(T), path]
    return JointPath(path, hit, int(hit.sum()))
