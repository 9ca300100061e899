"""Zero-phase filters written out with numba, because importing ``scipy.signal`` costs every process
(and every batch worker) over a second of CPU: the 2nd-order Butterworth low-pass (:func:`butter2`)
and a forward-backward biquad (:func:`filtfilt_biquad`, what ``scipy.signal.filtfilt`` does with odd
padding). Recovery's and retargeting's low-passes both use these.

The biquad runs as a numba kernel or, while numba is not loaded yet and the process has filtered
few samples (:data:`NUMPY_STEP_BUDGET`), as numpy steps over all columns at once
(:func:`_biquad_columns`): the same operations in the same order, so the same bits, without loading
LLVM (~0.35 s CPU) for a few hundred samples (recovery's low-pass of a short clip)."""

from __future__ import annotations

import functools
import math

import numpy as np

from h2h.numeric.jit import kernels_loaded, njit

#: Samples (padding included, both passes counted) a process filters as numpy steps before it
#: loads the numba kernel: a step costs ~10 us, so this budget (~0.15 s) stays under the ~0.35 s CPU
#: of loading numba; a longer or later signal runs as the kernel.
NUMPY_STEP_BUDGET = 16384
_numpy_steps = 0  # numpy steps taken so far in this process


@functools.lru_cache(maxsize=64)
def butter2(cutoff_hz: float, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b (3,), a (3,))`` of the 2nd-order Butterworth low-pass at ``cutoff_hz`` for rate ``fps``:
    the bilinear transform of the analog prototype, cutoff pre-warped (``scipy.signal.butter(2, wn)``)."""
    wn = min(cutoff_hz / (0.5 * fps), 0.99)
    k = math.tan(0.5 * math.pi * wn)  # pre-warped analog cutoff (bilinear transform, fs = 2)
    kk, r2 = k * k, math.sqrt(2.0)
    norm = 1.0 / (1.0 + r2 * k + kk)
    b = np.array([kk, 2.0 * kk, kk]) * norm
    a = np.array([1.0, 2.0 * (kk - 1.0) * norm, (1.0 - r2 * k + kk) * norm])
    b.flags.writeable = a.flags.writeable = False  # cached: shared by every caller
    return b, a


def _biquad_zi(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``zi (2,)``: the direct-form-II-transposed state of a unit step in steady state
    (``scipy.signal.lfilter_zi``)."""
    g = b.sum() / a.sum()
    z1 = b[2] - a[2] * g
    return np.array([b[1] - a[1] * g + z1, z1])


@njit(cache=True)
def _biquad(b, a, x, z0, z1):  # noqa: ANN001, ANN202
    """``y (N, J)``: ``x (N, J)`` through the biquad ``(b, a)`` (direct form II transposed,
    ``a[0] = 1``) per column, from the states ``z0 (J,)``, ``z1 (J,)``."""
    N, J = x.shape
    y = np.empty((N, J))
    for j in range(J):
        s0, s1 = z0[j], z1[j]
        for n in range(N):
            xn = x[n, j]
            yn = b[0] * xn + s0
            s0 = b[1] * xn - a[1] * yn + s1
            s1 = b[2] * xn - a[2] * yn
            y[n, j] = yn
    return y


def _biquad_columns(b: np.ndarray, a: np.ndarray, x: np.ndarray, z0: np.ndarray,
                    z1: np.ndarray) -> np.ndarray:
    """:func:`_biquad` as numpy steps over all columns at once (same operations, same order, same
    bits); for short signals, where a Python loop over the samples is cheaper than loading numba."""
    b0, b1, b2, a1, a2 = float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2])
    y = np.empty(x.shape)
    s0, s1 = np.array(z0, np.float64), np.array(z1, np.float64)
    for n in range(x.shape[0]):
        xn = x[n]
        yn = b0 * xn + s0
        s0 = b1 * xn - a1 * yn + s1
        s1 = b2 * xn - a2 * yn
        y[n] = yn
    return y


def _numpy_budget(steps: int) -> bool:
    """Whether ``steps`` more numpy steps fit in :data:`NUMPY_STEP_BUDGET` (and take them if so)."""
    global _numpy_steps
    if _numpy_steps + steps > NUMPY_STEP_BUDGET:
        return False
    _numpy_steps += steps
    return True


def filtfilt_biquad(b: np.ndarray, a: np.ndarray, x: np.ndarray, padlen: int) -> np.ndarray:
    """Zero-phase ``x (N, ...)`` along axis 0 through the biquad ``(b, a)``: odd extension by
    ``padlen`` samples at both ends, forward and backward passes each started in steady state
    at its first sample (``scipy.signal.filtfilt(b, a, x, axis=0, padtype="odd", padlen=padlen)``)."""
    x2 = np.asarray(x, np.float64).reshape(len(x), -1)  # (N, J)
    n = int(padlen)
    if n > 0:
        x2 = np.concatenate([2.0 * x2[0] - x2[n:0:-1], x2, 2.0 * x2[-1] - x2[-2 : -n - 2 : -1]])
    zi = _biquad_zi(b, a)
    run = _biquad if kernels_loaded() or not _numpy_budget(2 * len(x2)) else _biquad_columns
    y = run(b, a, x2, zi[0] * x2[0], zi[1] * x2[0])
    y = run(b, a, np.ascontiguousarray(y[::-1]), zi[0] * y[-1], zi[1] * y[-1])[::-1]
    if n > 0:
        y = y[n:-n]
    return np.ascontiguousarray(y).reshape(np.shape(x))
