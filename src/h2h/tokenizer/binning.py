"""Uniform-binning action tokenizer: the per-dimension baseline (RT-2 / OpenVLA style).

Each value of a (H, D) chunk is normalised with the fit set's quantiles (as in
:mod:`h2h.tokenizer.fast`), clipped to [-1, 1] and put in one of ``num_bins`` equal bins::

    b[t, d] = min(floor((z[t, d] + 1) / 2 * B), B - 1)        token = b, frame-major (t, then d)
    ẑ[t, d] = -1 + (b + 0.5) * 2 / B                            |z - ẑ| <= 1 / B inside [-1, 1]

so every chunk is exactly H * D tokens (no compression); that is the comparison point for the
FAST tokenizer's tokens per chunk. Decoding never raises: invalid ids become the middle bin and
the sequence is padded / truncated to H * D, with the chunk flagged as malformed.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from h2h.artifacts import DEFAULT_HORIZON
from h2h.atomic import atomic_dir
from h2h.errors import TokenizerError
from h2h.tokenizer.common import DecodeResult, NormStats, check_chunks

SCHEMA = "h2h.binning_tokenizer/1"


@dataclass(frozen=True)
class BinningConfig:
    """Settings of :class:`BinningTokenizer` (see :class:`h2h.tokenizer.fast.FastConfig`)."""

    horizon: int = DEFAULT_HORIZON
    dof: int = 60
    num_bins: int = 256
    q_low: float = 0.01
    q_high: float = 0.99
    min_half_range_rad: float = 1e-2


class BinningTokenizer:
    """Uniform per-dimension binning with the same interface as :class:`FastTokenizer`."""

    name = "binning"

    def __init__(self, config: BinningConfig, stats: NormStats):
        if config.num_bins < 2:
            raise TokenizerError(f"num_bins must be >= 2, got {config.num_bins}")
        self.config = config
        self.stats = stats

    @classmethod
    def fit(cls, chunks: np.ndarray, config: BinningConfig | None = None) -> BinningTokenizer:
        """Fit the per-joint quantiles on (N, H, D) chunks [rad]."""
        config = config or BinningConfig()
        x = check_chunks(chunks, config.horizon, config.dof)
        return cls(config, NormStats.fit(x, config.q_low, config.q_high, config.min_half_range_rad))

    def encode(self, chunks: np.ndarray) -> list[list[int]]:
        """(N, H, D) or (H, D) chunks -> N lists of H * D bin ids."""
        B = self.config.num_bins
        z = self.stats.normalize(check_chunks(chunks, self.config.horizon, self.config.dof))
        b = np.minimum(np.floor((z + 1.0) * 0.5 * B), B - 1).astype(np.int64)  # (N, H, D)
        return [row.tolist() for row in b.reshape(len(b), -1)]

    def decode(self, tokens: list[list[int]] | list[int]) -> DecodeResult:
        """Bin id lists -> :class:`DecodeResult` (never raises on malformed sequences)."""
        if len(tokens) and np.isscalar(tokens[0]):
            tokens = [tokens]
        cfg, B = self.config, self.config.num_bins
        L = cfg.horizon * cfg.dof
        bins = np.full((len(tokens), L), B // 2, np.int64)
        bad = np.zeros(len(tokens), bool)
        for i, seq in enumerate(tokens):
            row = []
            for t in seq[:L]:
                try:
                    t = int(t)
                except (TypeError, ValueError):
                    t = -1
                if not 0 <= t < B:
                    bad[i] = True
                    t = B // 2
                row.append(t)
            bad[i] |= len(seq) != L
            bins[i, : len(row)] = row
        z = -1.0 + (bins + 0.5) * (2.0 / B)
        chunks = self.stats.denormalize(z.reshape(-1, cfg.horizon, cfg.dof))  # (N, H, D)
        return DecodeResult(chunks, bad, float(bad.mean()) if len(bad) else 0.0)

    def tokens_per_chunk(self, chunks: np.ndarray) -> np.ndarray:
        """(N,) tokens per chunk (always H * D)."""
        x = check_chunks(chunks, self.config.horizon, self.config.dof)
        return np.full(len(x), self.config.horizon * self.config.dof, np.int64)

    def save(self, folder: str | os.PathLike) -> Path:
        """Write ``config.json`` + ``norm_stats.json`` atomically."""
        folder = Path(folder)
        with atomic_dir(folder) as tmp:
            (tmp / "config.json").write_text(json.dumps({"schema": SCHEMA, "kind": self.name,
                                                         **asdict(self.config)}, indent=2))
            (tmp / "norm_stats.json").write_text(json.dumps(self.stats.to_json()))
        return folder

    @classmethod
    def load(cls, folder: str | os.PathLike) -> BinningTokenizer:
        """Read a folder written by :meth:`save`."""
        folder = Path(folder)
        try:
            cfg = json.loads((folder / "config.json").read_text())
            stats = NormStats.from_json(json.loads((folder / "norm_stats.json").read_text()))
        except (OSError, ValueError, KeyError) as err:
            raise TokenizerError(f"cannot load a binning tokenizer from {folder}: {err}") from err
        if cfg.pop("schema", None) != SCHEMA or cfg.pop("kind", None) != cls.name:
            raise TokenizerError(f"{folder}/config.json is not a {SCHEMA} tokenizer")
        return cls(BinningConfig(**cfg), stats)
