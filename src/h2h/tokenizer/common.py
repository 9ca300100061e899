"""What the tokenizers share: per-joint quantile normalisation, decoded results, chunk checks."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.errors import TokenizerError


class DecodeResult(NamedTuple):
    """Decoded chunks.

    Attributes:
        chunks: (N, H, D) joint positions [rad].
        malformed: (N,) bool, the token sequence was repaired (invalid ids or wrong length).
        malformed_rate: fraction of malformed sequences.
    """

    chunks: np.ndarray
    malformed: np.ndarray
    malformed_rate: float


class NormStats(NamedTuple):
    """Per-joint quantile normalisation: z = 2 (x - lo) / (hi - lo) - 1, clipped to [-1, 1]."""

    lo: np.ndarray  # (D,) [rad]
    hi: np.ndarray  # (D,) [rad]

    @classmethod
    def fit(cls, chunks: np.ndarray, q_low: float, q_high: float, min_half_range: float) -> NormStats:
        """Quantiles of (N, H, D) chunks over N and H, widened to ``min_half_range`` about the middle."""
        x = np.asarray(chunks, np.float64).reshape(-1, chunks.shape[-1])  # (N * H, D)
        lo, hi = np.quantile(x, [q_low, q_high], axis=0)
        mid, half = 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), min_half_range)
        return cls(lo=mid - half, hi=mid + half)

    def normalize(self, x: np.ndarray, clip: bool = True) -> np.ndarray:
        """[rad] -> normalised units ([-1, 1] inside the fit quantiles)."""
        z = 2.0 * (np.asarray(x, np.float64) - self.lo) / (self.hi - self.lo) - 1.0
        return np.clip(z, -1.0, 1.0) if clip else z

    def denormalize(self, z: np.ndarray) -> np.ndarray:
        """Normalised units -> [rad]."""
        return self.lo + 0.5 * (np.asarray(z, np.float64) + 1.0) * (self.hi - self.lo)

    def to_json(self) -> dict:
        return {"lo": [float(v) for v in self.lo], "hi": [float(v) for v in self.hi]}

    @classmethod
    def from_json(cls, d: dict) -> NormStats:
        return cls(lo=np.array(d["lo"], np.float64), hi=np.array(d["hi"], np.float64))


def check_chunks(chunks: np.ndarray, horizon: int, dof: int) -> np.ndarray:
    """``chunks`` as a finite (N, H, D) float64 array; a single (H, D) chunk gets N = 1."""
    x = np.asarray(chunks, np.float64)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3 or x.shape[1:] != (horizon, dof):
        raise TokenizerError(f"chunks must have shape (N, {horizon}, {dof}), got {np.shape(chunks)}")
    if not np.isfinite(x).all():
        raise TokenizerError("chunks contain NaN/inf; drop failed frames before tokenizing")
    return x
