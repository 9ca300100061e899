"""The biquad filtfilt's two paths (numba kernel, numpy steps over columns) give the same bits."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.numeric import filters
from h2h.numeric.jit import HAVE_NUMBA


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize(("n", "j"), [(1, 1), (7, 3), (300, 5)])
def test_numpy_steps_equal_the_kernel_bit_for_bit(n, j):
    rng = np.random.default_rng(n)
    b, a = filters.butter2(6.0, 60.0)
    x = np.cumsum(rng.normal(size=(n, j)), axis=0)
    z0, z1 = rng.normal(size=j), rng.normal(size=j)
    assert np.array_equal(filters._biquad_columns(b, a, x, z0, z1), filters._biquad(b, a, x, z0, z1))


def test_budget_then_kernel(monkeypatch):
    """Numpy steps until the process budget is spent, then the kernel; the result is the same."""
    rng = np.random.default_rng(1)
    b, a = filters.butter2(8.0, 30.0)
    x = np.cumsum(rng.normal(size=(50, 4)), axis=0)
    calls = []
    monkeypatch.setattr(filters, "kernels_loaded", lambda: False)
    monkeypatch.setattr(filters, "_numpy_steps", 0)
    monkeypatch.setattr(filters, "NUMPY_STEP_BUDGET", 2 * (50 + 2 * 9))  # one signal's two passes
    monkeypatch.setattr(filters, "_biquad_columns", _spy(filters._biquad_columns, "numpy", calls))
    monkeypatch.setattr(filters, "_biquad", _spy(filters._biquad, "kernel", calls))
    first = filters.filtfilt_biquad(b, a, x, padlen=9)
    second = filters.filtfilt_biquad(b, a, x, padlen=9)
    assert calls == ["numpy", "numpy", "kernel", "kernel"]
    assert filters._numpy_steps == 2 * (50 + 2 * 9)
    if HAVE_NUMBA:
        assert np.array_equal(first, second)


def _spy(fn, name, calls):
    def run(*args):
        calls.append(name)
        return fn(*args)

    return run
