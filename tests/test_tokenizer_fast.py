"""FAST-style and binning tokenizers: exact transforms, error bounds, save/load, malformed input."""

from __future__ import annotations

import numpy as np
import pytest

from h2h.errors import TokenizerError
from h2h.tokenizer.binning import BinningConfig, BinningTokenizer
from h2h.tokenizer.fast import FastConfig, FastTokenizer, dct_time, idct_time

H, D = 40, 60


def _smooth_chunks(n: int, seed: int = 0) -> np.ndarray:
    """SYNTHETIC smooth (n, H, D) joint chunks [rad]: random low-frequency sinusoids per joint."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, H)[None, :, None]  # (1, H, 1)
    amp = rng.uniform(0.05, 0.6, (n, 1, D))
    freq = rng.uniform(0.2, 1.5, (n, 1, D))
    phase = rng.uniform(0, 2 * np.pi, (n, 1, D))
    offset = rng.uniform(-0.5, 0.5, (1, 1, D))
    return offset + amp * np.sin(2 * np.pi * freq * t + phase)


@pytest.fixture(scope="module")
def fitted() -> tuple[FastTokenizer, np.ndarray]:
    chunks = _smooth_chunks(64)
    return FastTokenizer.fit(chunks, FastConfig(vocab_size=512)), chunks


def test_dct_round_trip_without_rounding_is_exact():
    z = np.random.default_rng(1).uniform(-1, 1, (5, H, D))
    np.testing.assert_allclose(idct_time(dct_time(z)), z, atol=1e-12, rtol=0)
    # orthonormal: energy preserved per joint (Parseval)
    np.testing.assert_allclose((dct_time(z) ** 2).sum(1), (z**2).sum(1), rtol=1e-12)


def test_unrounded_integers_invert_exactly(fitted):
    tok, chunks = fitted
    x = tok.stats.denormalize(tok.stats.normalize(chunks))  # inside the clip range
    c = dct_time(tok.stats.normalize(x)).reshape(len(x), -1) * tok.config.scale  # unrounded "integers"
    np.testing.assert_allclose(tok.from_ints(c), x, atol=1e-12, rtol=0)


def test_quantization_error_bounded_by_scale(fitted):
    tok, _ = fitted
    x = _smooth_chunks(20, seed=7)
    z = tok.stats.normalize(x)
    x_in = tok.stats.denormalize(z)  # clip out of the test: error = rounding only
    dec = tok.decode(tok.encode(x_in))
    assert not dec.malformed.any()
    z_hat = tok.stats.normalize(dec.chunks, clip=False)
    per_joint_l2 = np.sqrt(((z - z_hat) ** 2).sum(axis=1))  # (N, D)
    bound = np.sqrt(H) / (2 * tok.config.scale)
    assert per_joint_l2.max() <= bound + 1e-9
    assert per_joint_l2.max() > 0.05 * bound  # rounding did happen (the bound is not vacuous)
    # BPE itself is lossless: token ids decode to exactly the rounded integers' chunks
    np.testing.assert_array_equal(dec.chunks, tok.from_ints(tok.to_ints(x_in)))
    # a finer scale (same normalisation) shrinks the error
    fine = FastTokenizer(FastConfig(scale=40.0, vocab_size=1024), tok.stats, tok.bpe)
    err_fine = np.abs(fine.from_ints(fine.to_ints(x_in)) - x_in).mean()
    assert err_fine < 0.5 * np.abs(dec.chunks - x_in).mean()


def test_low_frequencies_come_first(fitted):
    tok, chunks = fitted
    ints = tok.to_ints(chunks).reshape(len(chunks), H, D)  # (N, H, D): row k = frequency k
    energy = np.abs(ints).mean(axis=(0, 2))  # (H,)
    assert energy[:3].mean() > 10 * energy[-10:].mean()
    assert tok.to_ints(chunks)[0, :D].tolist() == ints[0, 0].tolist()  # first D symbols = DC of every joint


def test_compresses_smooth_chunks_vs_binning(fitted):
    tok, chunks = fitted
    tpc = tok.tokens_per_chunk(chunks)
    binning = BinningTokenizer.fit(chunks)
    assert (binning.tokens_per_chunk(chunks) == H * D).all()
    assert tpc.mean() < 0.25 * H * D


def test_save_load_round_trip_exact(fitted, tmp_path):
    tok, chunks = fitted
    tok.save(tmp_path / "tok")
    back = FastTokenizer.load(tmp_path / "tok")
    assert back.config == tok.config
    np.testing.assert_array_equal(back.stats.lo, tok.stats.lo)
    np.testing.assert_array_equal(back.stats.hi, tok.stats.hi)
    ids = tok.encode(chunks)
    assert back.encode(chunks) == ids
    np.testing.assert_array_equal(back.decode(ids).chunks, tok.decode(ids).chunks)
    with pytest.raises(TokenizerError, match="cannot load"):
        FastTokenizer.load(tmp_path / "missing")


def test_malformed_tokens_decode_without_crash(fitted):
    tok, chunks = fitted
    ids = tok.encode(chunks[:4])
    bad = [ids[0][:-3], ids[1] + ids[1][:5], [-5, 10**9, "x"] + ids[2], [], ids[3]]
    dec = tok.decode(bad)
    assert dec.chunks.shape == (5, H, D) and np.isfinite(dec.chunks).all()
    assert dec.malformed.tolist() == [True, True, True, True, False]
    assert dec.malformed_rate == pytest.approx(0.8)
    np.testing.assert_array_equal(dec.chunks[4], tok.decode([ids[3]]).chunks[0])
    # a random id soup also decodes
    rng = np.random.default_rng(0)
    soup = [rng.integers(-10, 2000, size=rng.integers(0, 400)).tolist() for _ in range(20)]
    assert np.isfinite(tok.decode(soup).chunks).all()


def test_config_errors():
    with pytest.raises(TokenizerError, match="vocab_size"):
        FastTokenizer.fit(_smooth_chunks(4), FastConfig(vocab_size=50))
    with pytest.raises(TokenizerError, match="shape"):
        FastTokenizer.fit(np.zeros((4, 10, D)))
    with pytest.raises(TokenizerError, match="NaN"):
        FastTokenizer.fit(np.full((2, H, D), np.nan))


def test_binning_error_bound_and_malformed(tmp_path):
    chunks = _smooth_chunks(16, seed=3)
    tok = BinningTokenizer.fit(chunks, BinningConfig(num_bins=64))
    x_in = tok.stats.denormalize(tok.stats.normalize(chunks))
    dec = tok.decode(tok.encode(x_in))
    err = np.abs(tok.stats.normalize(dec.chunks, clip=False) - tok.stats.normalize(x_in))
    assert err.max() <= 1 / 64 + 1e-12 and not dec.malformed.any()
    ids = tok.encode(x_in[:2])
    d2 = tok.decode([ids[0][:100], [999] + ids[1][1:]])
    assert d2.malformed.all() and d2.chunks.shape == (2, H, D)
    tok.save(tmp_path / "bin")
    back = BinningTokenizer.load(tmp_path / "bin")
    np.testing.assert_array_equal(back.decode(ids).chunks, tok.decode(ids).chunks)
