"""Stage 5b: smoothing. Zero-phase offline, causal for streaming.

Offline: a 2nd-order Butterworth low-pass with cutoff ``f_c`` applied forward and backward
(``scipy.signal.filtfilt``, odd padding), i.e. zero phase and a squared magnitude response.
Streaming: the same Butterworth run causally as a per-joint biquad (direct form II transposed)
with state in :class:`CausalSmoother`, initialised at the first sample (no start transient).
Smoothing runs before the guard so the limits still hold afterwards.
"""

from __future__ import annotations

import numpy as np


def _butter(cutoff_hz: float, fps: float) -> tuple[np.ndarray, np.ndarray]:
    from scipy.signal import butter

    wn = min(cutoff_hz / (0.5 * fps), 0.99)
    b, a = butter(2, wn)
    return b, a


def smooth_offline(q: np.ndarray, fps: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase low-pass of ``q (T, J)`` along time; returns ``q`` unchanged for short clips
    or when ``cutoff_hz`` is at/above Nyquist or not positive."""
    from scipy.signal import filtfilt

    if cutoff_hz <= 0 or cutoff_hz >= 0.5 * fps or q.shape[0] < 10:
        return q.copy()
    b, a = _butter(cutoff_hz, fps)
    return filtfilt(b, a, q, axis=0, padtype="odd", padlen=min(3 * max(len(a), len(b)), q.shape[0] - 1))


class CausalSmoother:
    """Causal per-joint Butterworth biquad. ``step(q (J,)) -> q_smooth``; ``reset()`` clears state."""

    def __init__(self, fps: float, cutoff_hz: float):
        self.enabled = 0 < cutoff_hz < 0.5 * fps
        if self.enabled:
            self.b, self.a = _butter(cutoff_hz, fps)
        self.reset()

    def reset(self) -> None:
        self.z: np.ndarray | None = None

    def step(self, x: np.ndarray) -> np.ndarray:
        if not self.enabled:
            return x
        b, a = self.b, self.a
        if self.z is None:  # steady state for a constant input x
            # DF2T steady state: y = x; z1 = b1 x - a1 y + z2 ; z2 = b2 x - a2 y
            self.z = np.stack([(b[1] - a[1]) * x + (b[2] - a[2]) * x, (b[2] - a[2]) * x])
        y = b[0] * x + self.z[0]
        self.z = np.stack([b[1] * x - a[1] * y + self.z[1], b[2] * x - a[2] * y])
        return y
