"""Shared fixtures for the retargeting tests (robot model, synthetic round-trip clips)."""

from __future__ import annotations

import functools

import numpy as np

from h2h.retarget.model import RobotModel


@functools.lru_cache(maxsize=1)
def primeu_model() -> RobotModel:
    from h2h.embodiment import load_primeu

    return RobotModel.from_embodiment(load_primeu())


def finite_difference(f, q: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Central differences of ``f: (B, n) -> (B, m)`` -> ``(B, m, n)``."""
    cols = []
    for i in range(q.shape[1]):
        d = np.zeros_like(q)
        d[:, i] = eps
        cols.append((f(q + d) - f(q - d)) / (2 * eps))
    return np.stack(cols, axis=-1)
