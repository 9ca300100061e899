"""FAST-style action tokenizer for (H, D) joint chunks: quantile norm -> DCT -> round -> BPE.

For a chunk ``x`` of H frames and D joints (absolute q [rad], action order)::

    z[t, d]  = clip(2 (x[t, d] - lo[d]) / (hi[d] - lo[d]) - 1, -1, 1)   lo, hi = q01, q99 of the fit set
    c[k, d]  = DCT-II_ortho(z[:, d])[k]                                   |c| <= sqrt(2 H)
    n[k, d]  = round(scale * c[k, d])                                     in [-M, M], M = ceil(sqrt(2H) scale)
    s        = n.reshape(-1)                 # (H * D,) row-major = all joints' frequency 0, then 1, ...
    tokens   = BPE(chr(BASE + s + M))        # HF ``tokenizers`` BPE trained on the fit set

Decoding inverts each step; the only losses are the clip (values outside [lo, hi]) and the
rounding: the ortho DCT is an isometry, so per joint ``||z - ẑ||_2 <= sqrt(H) / (2 scale)``.

A malformed token sequence (an id outside the vocabulary, or a symbol count other than H * D)
never raises: invalid ids are dropped, the integer sequence is zero-padded / truncated to
H * D, and the chunk is flagged in :attr:`DecodeResult.malformed`.

Saved as one folder: ``config.json`` (:class:`FastConfig` + schema), ``tokenizer.json`` (HF
tokenizers), ``norm_stats.json`` (lo, hi; floats written with ``repr`` so load is bit-exact).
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

SCHEMA = "h2h.fast_tokenizer/1"
BASE_CODEPOINT = 0x4E00  # CJK block: 20992 contiguous printable, non-whitespace code points
MAX_SYMBOLS = 20000


@dataclass(frozen=True)
class FastConfig:
    """Settings of :class:`FastTokenizer`.

    Attributes:
        horizon: chunk length H [frames].
        dof: joints per frame D.
        scale: DCT coefficient scale before rounding (larger = finer, more tokens).
        vocab_size: BPE vocabulary size (>= the 2M + 1 base symbols).
        q_low, q_high: quantiles of the fit set mapped to -1 and +1.
        min_half_range_rad: lower bound of (hi - lo) / 2 per joint [rad], so a joint that is
            (nearly) constant in the fit set does not get an unbounded gain.
    """

    horizon: int = DEFAULT_HORIZON
    dof: int = 60
    scale: float = 10.0
    vocab_size: int = 1024
    q_low: float = 0.01
    q_high: float = 0.99
    min_half_range_rad: float = 1e-2

    @property
    def max_abs_int(self) -> int:
        """M: the largest |rounded coefficient| (the DCT bound sqrt(2H) times scale)."""
        return int(np.ceil(np.sqrt(2.0 * self.horizon) * self.scale))

    def validate(self) -> None:
        """Raise :class:`TokenizerError` on inconsistent settings."""
        if self.horizon < 1 or self.dof < 1:
            raise TokenizerError(f"horizon and dof must be >= 1, got {self.horizon}, {self.dof}")
        if not self.scale > 0:
            raise TokenizerError(f"scale must be > 0, got {self.scale}")
        if not 0.0 <= self.q_low < self.q_high <= 1.0:
            raise TokenizerError(f"need 0 <= q_low < q_high <= 1, got {self.q_low}, {self.q_high}")
        if not self.min_half_range_rad > 0:
            raise TokenizerError(f"min_half_range_rad must be > 0, got {self.min_half_range_rad}")
        n_sym = 2 * self.max_abs_int + 1
        if n_sym > MAX_SYMBOLS:
            raise TokenizerError(f"scale {self.scale} with horizon {self.horizon} needs {n_sym} base symbols "
                                 f"(max {MAX_SYMBOLS}); lower the scale")
        if self.vocab_size < n_sym:
            raise TokenizerError(f"vocab_size {self.vocab_size} is smaller than the {n_sym} base symbols of "
                                 f"scale {self.scale}; use --vocab >= {n_sym} or a smaller --scale")


def dct_time(z: np.ndarray) -> np.ndarray:
    """Orthonormal DCT-II along time: (N, H, D) -> (N, H, D) coefficients (frequency axis 1)."""
    from scipy.fft import dct

    return dct(z, type=2, norm="ortho", axis=1)


def idct_time(c: np.ndarray) -> np.ndarray:
    """Inverse of :func:`dct_time`."""
    from scipy.fft import idct

    return idct(c, type=2, norm="ortho", axis=1)


def _chunks_to_ints(chunks: np.ndarray, config: FastConfig, stats: NormStats) -> np.ndarray:
    x = check_chunks(chunks, config.horizon, config.dof)
    c = dct_time(stats.normalize(x))  # (N, H, D)
    n = np.clip(np.rint(config.scale * c), -config.max_abs_int, config.max_abs_int).astype(np.int64)
    return n.reshape(len(x), -1)  # (N, H * D): frequency-major (low frequencies first)


def _ints_to_text(row: np.ndarray, max_abs_int: int) -> str:
    return "".join(chr(BASE_CODEPOINT + int(v) + max_abs_int) for v in row)


class FastTokenizer:
    """FAST-style tokenizer (see the module docstring). Build with :meth:`fit` or :meth:`load`."""

    name = "fast"

    def __init__(self, config: FastConfig, stats: NormStats, bpe):
        config.validate()
        self.config = config
        self.stats = stats
        self.bpe = bpe
        self._id_to_str = [bpe.id_to_token(i) for i in range(bpe.get_vocab_size())]

    # --- integer <-> chunk ----------------------------------------------------------------------
    def to_ints(self, chunks: np.ndarray) -> np.ndarray:
        """(N, H, D) [rad] -> (N, H * D) rounded DCT integers, low frequencies first."""
        return _chunks_to_ints(chunks, self.config, self.stats)

    def from_ints(self, ints: np.ndarray) -> np.ndarray:
        """(N, H * D) integers -> (N, H, D) [rad]."""
        cfg = self.config
        c = np.asarray(ints, np.float64).reshape(-1, cfg.horizon, cfg.dof) / cfg.scale  # (N, H, D)
        return self.stats.denormalize(idct_time(c))

    # --- tokens ---------------------------------------------------------------------------------
    def encode(self, chunks: np.ndarray) -> list[list[int]]:
        """(N, H, D) or (H, D) chunks [rad] -> N token id lists."""
        M = self.config.max_abs_int
        texts = [_ints_to_text(r, M) for r in self.to_ints(chunks)]
        return [e.ids for e in self.bpe.encode_batch(texts)]

    def decode(self, tokens: list[list[int]] | list[int]) -> DecodeResult:
        """Token id lists -> :class:`DecodeResult` (never raises on malformed sequences)."""
        if len(tokens) and np.isscalar(tokens[0]):
            tokens = [tokens]  # one sequence
        cfg = self.config
        L, M, V = cfg.horizon * cfg.dof, cfg.max_abs_int, len(self._id_to_str)
        ints = np.zeros((len(tokens), L), np.int64)
        bad = np.zeros(len(tokens), bool)
        for i, seq in enumerate(tokens):
            vals: list[int] = []
            for t in seq:
                try:
                    t = int(t)
                except (TypeError, ValueError):
                    bad[i] = True
                    continue
                if not 0 <= t < V:
                    bad[i] = True
                    continue
                vals.extend(ord(ch) - BASE_CODEPOINT - M for ch in self._id_to_str[t])
            row = np.array(vals, np.int64)
            if len(row) != L or (len(row) and (np.abs(row) > M).any()):
                bad[i] = True
            row = np.clip(row[:L], -M, M)
            ints[i, : len(row)] = row
        return DecodeResult(self.from_ints(ints), bad, float(bad.mean()) if len(bad) else 0.0)

    def tokens_per_chunk(self, chunks: np.ndarray) -> np.ndarray:
        """(N,) number of tokens of each chunk."""
        return np.array([len(t) for t in self.encode(chunks)], np.int64)

    # --- fit / save / load ----------------------------------------------------------------------
    @classmethod
    def fit(cls, chunks: np.ndarray, config: FastConfig | None = None) -> FastTokenizer:
        """Fit the normalisation and train the BPE on (N, H, D) chunks [rad]."""
        from tokenizers import Tokenizer, models, trainers

        config = config or FastConfig()
        config.validate()
        x = check_chunks(chunks, config.horizon, config.dof)
        if len(x) < 1:
            raise TokenizerError("cannot fit a tokenizer on zero chunks")
        stats = NormStats.fit(x, config.q_low, config.q_high, config.min_half_range_rad)
        M = config.max_abs_int
        alphabet = [chr(BASE_CODEPOINT + k) for k in range(2 * M + 1)]
        bpe = Tokenizer(models.BPE())
        trainer = trainers.BpeTrainer(vocab_size=config.vocab_size, initial_alphabet=alphabet,
                                      limit_alphabet=len(alphabet), show_progress=False, special_tokens=[])
        texts = [_ints_to_text(r, M) for r in _chunks_to_ints(x, config, stats)]
        bpe.train_from_iterator(texts, trainer=trainer, length=len(texts))
        return cls(config, stats, bpe)

    def save(self, folder: str | os.PathLike) -> Path:
        """Write the tokenizer folder atomically (replaces an existing one)."""
        folder = Path(folder)
        with atomic_dir(folder) as tmp:
            (tmp / "config.json").write_text(json.dumps({"schema": SCHEMA, "kind": self.name,
                                                         **asdict(self.config)}, indent=2))
            (tmp / "tokenizer.json").write_text(self.bpe.to_str())
            (tmp / "norm_stats.json").write_text(json.dumps(self.stats.to_json()))
        return folder

    @classmethod
    def load(cls, folder: str | os.PathLike) -> FastTokenizer:
        """Read a folder written by :meth:`save`."""
        from tokenizers import Tokenizer

        folder = Path(folder)
        try:
            cfg = json.loads((folder / "config.json").read_text())
            stats = NormStats.from_json(json.loads((folder / "norm_stats.json").read_text()))
            bpe = Tokenizer.from_str((folder / "tokenizer.json").read_text())
        except Exception as err:  # noqa: BLE001 (tokenizers raises plain Exception)
            raise TokenizerError(f"cannot load a FAST tokenizer from {folder}: {err}; re-run "
                                 "`h2h tokenizer fit`") from err
        if cfg.pop("schema", None) != SCHEMA or cfg.pop("kind", None) != cls.name:
            raise TokenizerError(f"{folder}/config.json is not a {SCHEMA} tokenizer")
        return cls(FastConfig(**cfg), stats, bpe)
