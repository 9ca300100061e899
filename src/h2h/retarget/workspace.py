"""Each finger's reachable set, and how far a fingertip target lies outside it.

A finger chain of ``n`` variables (mimic joints follow them, :mod:`h2h.retarget.chain`) moves its
tip over a curve (``n = 1``, e.g. a coupled under-actuated finger), a surface (``n = 2``) or a
volume (``n >= 3``) in the hand root frame. :func:`fingertip_reach_mm` is the distance from a
target to that set: the nearest of a grid of joint samples over the joint ranges (built once per
hand, :func:`finger_samples`), refined by box-constrained LM on that finger alone (a one-off IK
whose residual is the best tip error the finger can achieve with the hand where its target puts
it). The status uses it to tell "this fingertip target is out of the finger's reach" from "the
solver or the rate bounds missed a reachable target" (:func:`h2h.retarget.retargeter._cause`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.retarget.chain import ChainStack
from h2h.retarget.stages.hand import HandModel
from h2h.retarget.task import PointTask

#: Joint samples per finger (about: the grid has ``round(SAMPLES ** (1 / n))`` values per variable).
SAMPLES: int = 1024
#: LM starts per target: its ``SEEDS`` nearest samples (the finger's tip set can fold back on itself).
SEEDS: int = 3
#: LM iterations of the refinement from the nearest samples.
REFINE_ITERATIONS: int = 12


class FingerSamples(NamedTuple):
    """``q (S, n)`` joint samples of one finger chain (padded to the hand stack's width) and
    ``tip (S, 3)`` their fingertip positions in the hand root frame [m]."""

    q: np.ndarray
    tip: np.ndarray


#: :func:`finger_samples` by hand identity (the hand is held by the entry, so its id is not reused).
_SAMPLES: dict[int, tuple[HandModel, tuple[FingerSamples, ...]]] = {}


def _grid(lower: np.ndarray, upper: np.ndarray, width: int) -> np.ndarray:
    """``(S, width)`` a grid over the box ``[lower, upper] (n,)`` of about :data:`SAMPLES` points
    (a zero-width variable gets one value); columns past ``n`` are 0 (stack padding)."""
    n = len(lower)
    moving = upper > lower
    k = max(2, int(round(SAMPLES ** (1.0 / max(int(moving.sum()), 1)))))
    axes = [
        np.linspace(a, b, k) if m else np.array([a]) for a, b, m in zip(lower, upper, moving, strict=True)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)  # (S, n)
    out = np.zeros((len(grid), width))
    out[:, :n] = grid
    return out


def finger_samples(hm: HandModel) -> tuple[FingerSamples, ...]:
    """Per finger (thumb..little), a grid of joint samples over its ranges and their fingertips
    (computed once per hand)."""
    hit = _SAMPLES.get(id(hm))
    if hit is not None and hit[0] is hm:
        return hit[1]
    width = max(c.n for c in hm.chains)
    out = []
    for c in hm.chains:
        q = _grid(c.lower, c.upper, width)[:, : c.n]  # (S, n) the chain's own variables
        tip = ChainStack([c], repeat=len(q)).fk_numpy(q).pos[:, hm.tip_point]  # (S, 3)
        out.append(FingerSamples(np.pad(q, ((0, 0), (0, width - c.n))), tip))
    _SAMPLES[id(hm)] = (hm, tuple(out))
    return _SAMPLES[id(hm)][1]


def _nearest(samples: FingerSamples, x: np.ndarray, k: int) -> np.ndarray:
    """``(N, k)`` indices of the ``k`` sample tips nearest to each point ``x (N, 3)`` (brute
    force, in chunks; in no particular order)."""
    s2 = np.einsum("sk,sk->s", samples.tip, samples.tip)
    out = np.empty((len(x), k), np.int64)
    for a in range(0, len(x), 512):
        d2 = s2[None, :] - 2.0 * x[a : a + 512] @ samples.tip.T  # (n, S), + |x|^2 (constant per row)
        out[a : a + 512] = np.argpartition(d2, k - 1, axis=1)[:, :k] if k > 1 else np.argmin(d2, 1)[:, None]
    return out


def fingertip_reach_mm(hm: HandModel, tip: np.ndarray) -> np.ndarray:
    """``(N, 5)`` distance [mm] of each fingertip target ``tip (N, 5, 3)`` [m, hand root frame]
    from everything that finger can reach within its joint ranges and mimic rules: 0 where the
    finger can put its tip on the target, NaN where the target is not finite.

    The nearest :data:`SEEDS` of :func:`finger_samples`, each refined by LM on the finger alone,
    the best kept (an estimate from above of the true distance: local, but started from the
    nearest points of a dense grid)."""
    tip = np.asarray(tip, float)
    out = np.full(tip.shape[:2], np.nan)
    ok = np.isfinite(tip).all(-1)  # (N, 5)
    rows = np.flatnonzero(ok.any(1))
    if rows.size == 0:
        return out
    samples = finger_samples(hm)
    k = SEEDS
    want = np.repeat(tip[rows], k, axis=0).reshape(rows.size, k, 5, 3)  # (R, k, 5, 3)
    q0 = np.empty(want.shape[:3] + samples[0].q.shape[1:])  # (R, k, 5, n)
    for f in range(5):
        bad = ~ok[rows, f]
        want[bad, :, f] = samples[f].tip[0]  # no target: the first sample itself (residual 0)
        q0[:, :, f] = samples[f].q[_nearest(samples[f], want[:, 0, f], k)]
    stack = ChainStack(list(hm.chains), repeat=rows.size * k)  # element b: finger b % 5 of start b // 5
    task = PointTask.empty(stack, rows=1)
    task.C[:, 0, hm.tip_point] = 1.0
    task.t[:, 0] = want.reshape(-1, 3)
    task.w[:] = 1.0
    res = task.solve(q0.reshape(stack.B, -1), stack.lower, stack.upper, iterations=REFINE_ITERATIONS)
    dist = np.linalg.norm(res.r, axis=-1).reshape(rows.size, k, 5).min(1) * 1e3  # the best start
    out[rows] = np.where(ok[rows], dist, np.nan)
    return out
