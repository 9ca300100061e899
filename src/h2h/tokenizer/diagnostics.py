"""Action-interface diagnostics: fit a tokenizer on one domain, reconstruct windows of another.

A window is H consecutive frames of one episode (absolute q [rad], (H, 60), action order).
For each evaluation window ``x`` and its round trip ``x̂ = decode(encode(x))``:

* normalised MAE  = mean_{t,d} |x - x̂| / ((hi_d - lo_d) / 2)   (the tokenizer's own [-1, 1] units,
  so it depends on the fit set's spread; the paper does not rank settings by it);
* EE error [mm]    = mean_{t, s in {left_palm, right_palm}} ||FK_s(x_t) - FK_s(x̂_t)||;
* tokens per chunk = len(encode(x));
* clipped fraction = share of values outside the fit set's [lo, hi] (lost to the clip: a direct
  sign that the evaluated domain leaves the fitted range).

Each is reported as mean and p95 over the windows. Settings (the paper's table
``action_interface_compatibility``):

* ``human_only``  : fit on human windows; evaluate on robot windows (cross-domain), or, without a
  robot dataset, on human windows held out from the fit (in-domain);
* ``robot_only``  : fit on robot windows that do not overlap the evaluation windows;
* ``robot_human`` : fit on those robot windows plus all human windows.

Held-out means no fit window shares a frame with an evaluation window (whole episodes are held
out when there are several, see :func:`split_windows`).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.artifacts import DEFAULT_HORIZON
from h2h.artifacts.chunk import window_starts
from h2h.dataset.features import QUALITY_STATUS, QUALITY_STATUS_NAMES, STATE
from h2h.dataset.lerobot_v3 import read_info
from h2h.embodiment import load_robot
from h2h.errors import TokenizerError
from h2h.tokenizer.binning import BinningConfig, BinningTokenizer
from h2h.tokenizer.fast import FastConfig, FastTokenizer

SITES = ("left_palm", "right_palm")


class Windows(NamedTuple):
    """Windows cut from episodes.

    Attributes:
        chunks: (N, H, D) [rad].
        episode: (N,) episode number of each window.
        start: (N,) first frame of each window in its episode.
    """

    chunks: np.ndarray
    episode: np.ndarray
    start: np.ndarray


def load_episodes(root: str | os.PathLike, emb=None, skip_failed: bool = True) -> list[np.ndarray]:
    """Per-episode (T, 60) joint trajectories [rad] of a LeRobot v3 dataset, in ``emb``'s action order.

    Frames whose ``quality.status`` is ``failed`` split an episode (when ``skip_failed``), so no
    window spans a failed frame.

    Raises:
        TokenizerError: the dataset's state names are not the embodiment's action order.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if emb is None:
        emb = load_robot(None)
    info = read_info(root)
    names = info["features"].get(STATE, {}).get("names")
    if names is None or list(names) != list(emb.action_order):
        raise TokenizerError(f"{root}: {STATE} names are not the {emb.name} action order "
                             f"({len(names or [])} names); export the dataset in the {emb.dof}-DoF order")
    files = sorted((Path(root) / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise TokenizerError(f"{root}: no data/chunk-*/file-*.parquet files; is it a LeRobot v3 dataset?")
    has_status = QUALITY_STATUS in info["features"]
    cols = [STATE, "episode_index", "index"] + ([QUALITY_STATUS] if has_status else [])
    table = pa.concat_tables([pq.read_table(f, columns=cols) for f in files])
    order = np.argsort(table.column("index").to_numpy())
    q = np.stack(table.column(STATE).to_numpy(zero_copy_only=False))[order].astype(np.float64)  # (N, 60)
    ep = table.column("episode_index").to_numpy()[order]
    ok = np.ones(len(q), bool)
    if skip_failed and has_status:
        ok = table.column(QUALITY_STATUS).to_numpy()[order] != QUALITY_STATUS_NAMES.index("failed")
    out = []
    for e in np.unique(ep):
        idx = np.flatnonzero(ep == e)
        seg_ok = ok[idx]
        # split at failed frames: runs of consecutive ok frames
        bounds = np.flatnonzero(np.diff(np.r_[0, seg_ok.astype(np.int8), 0]))
        for a, b in zip(bounds[::2], bounds[1::2], strict=True):
            out.append(q[idx[a:b]])
    return out


def all_windows(episodes: list[np.ndarray], horizon: int, stride: int = 1) -> Windows:
    """Every window of ``horizon`` frames (step ``stride``) of every episode long enough."""
    chunks, epi, start = [], [], []
    for e, q in enumerate(episodes):
        for s in window_starts(len(q), horizon, stride):
            chunks.append(q[s: s + horizon])
            epi.append(e)
            start.append(int(s))
    if not chunks:
        longest = max((len(q) for q in episodes), default=0)
        raise TokenizerError(f"no episode has {horizon} frames (longest: {longest}); use a smaller --horizon")
    return Windows(np.stack(chunks), np.array(epi), np.array(start))


def split_windows(episodes: list[np.ndarray], horizon: int, num_eval: int, seed: int = 0,
                  fit_stride: int = 1, eval_fraction: float = 0.25) -> tuple[Windows, Windows]:
    """Random evaluation windows, and the fit windows that share no frame with any of them.

    With two or more episodes, whole episodes are held out (in random order, until they hold
    ``num_eval`` windows or ``eval_fraction`` of the episodes is reached, at least one) and the
    evaluation windows are drawn from them; the fit windows come from the other episodes. With
    one episode, its last ``max(H, eval_fraction * T)`` frames are held out (evaluation windows
    inside them) and the fit windows lie entirely before.
    """
    rng = np.random.default_rng(seed)
    long_enough = [e for e, q in enumerate(episodes) if len(q) >= horizon]
    if len(long_enough) >= 2:
        order = rng.permutation(long_enough)
        max_eval_eps = max(1, int(np.floor(eval_fraction * len(long_enough))))
        held, count = [], 0
        for e in order[:max_eval_eps]:
            held.append(int(e))
            count += len(episodes[e]) - horizon + 1
            if count >= num_eval:
                break
        cand = all_windows([episodes[e] for e in held], horizon, 1)
        n = min(num_eval, len(cand.start))
        pick = np.sort(rng.choice(len(cand.start), size=n, replace=False))
        ev = Windows(cand.chunks[pick], np.array(held)[cand.episode[pick]], cand.start[pick])
        rest = [e for e in long_enough if e not in held]
        fit = all_windows([episodes[e] for e in rest], horizon, fit_stride)
        return Windows(fit.chunks, np.array(rest)[fit.episode], fit.start), ev
    if not long_enough:
        all_windows(episodes, horizon)  # raises with the longest length
    e = long_enough[0]
    q = episodes[e]
    seg = max(horizon, int(round(eval_fraction * len(q))))
    if len(q) - seg < horizon:
        raise TokenizerError(f"one episode of {len(q)} frames cannot be split into fit and held-out "
                             f"windows of {horizon} frames; use a smaller --horizon or more data")
    cut = len(q) - seg
    cand = all_windows([q[cut:]], horizon, 1)
    n = min(num_eval, len(cand.start))
    pick = np.sort(rng.choice(len(cand.start), size=n, replace=False))
    ev = Windows(cand.chunks[pick], np.full(n, e), cand.start[pick] + cut)
    fit = all_windows([q[:cut]], horizon, fit_stride)
    return Windows(fit.chunks, np.full(len(fit.start), e), fit.start), ev


def ee_error_mm(fk, original: np.ndarray, decoded: np.ndarray) -> np.ndarray:
    """(N,) per-window mean palm position error [mm] over frames and the two hand sites.

    Args:
        fk: ``emb.fk(sites=SITES)``.
        original, decoded: (N, H, 60) [rad].
    """
    N, H, D = original.shape
    p0 = fk.site_poses(original.reshape(N * H, D))[0].copy()  # (N H, S, 3); copy: fk reuses buffers
    p1 = fk.site_poses(decoded.reshape(N * H, D))[0]
    d = np.linalg.norm(p0 - p1, axis=-1).reshape(N, H, -1)  # (N, H, S)
    return 1000.0 * d.mean(axis=(1, 2))


def evaluate(tokenizer, chunks: np.ndarray, fk) -> dict:
    """Round-trip metrics of ``tokenizer`` on (N, H, D) windows (see the module docstring)."""
    ids = tokenizer.encode(chunks)
    dec = tokenizer.decode(ids)
    half = 0.5 * (tokenizer.stats.hi - tokenizer.stats.lo)  # (D,)
    outside = np.abs(tokenizer.stats.normalize(chunks, clip=False)) > 1.0  # (N, H, D) clipped values
    nmae = (np.abs(chunks - dec.chunks) / half).mean(axis=(1, 2))  # (N,)
    ee = ee_error_mm(fk, chunks, dec.chunks)
    tpc = np.array([len(t) for t in ids], np.float64)
    return {
        "ee_error_mm": {"mean": float(ee.mean()), "p95": float(np.percentile(ee, 95))},
        "normalized_mae": {"mean": float(nmae.mean()), "p95": float(np.percentile(nmae, 95))},
        "tokens_per_chunk": {"mean": float(tpc.mean()), "p95": float(np.percentile(tpc, 95))},
        "malformed_decode_rate": dec.malformed_rate,
        "max_abs_error_rad": float(np.abs(chunks - dec.chunks).max()),
        "clipped_fraction": float(outside.mean()),
    }


def _run_setting(name: str, fit: np.ndarray, ev: np.ndarray, fk, vocab: int, with_binning: bool,
                 eval_domain: str, train_data: str, scale: float) -> dict:
    H, D = fit.shape[1:]
    t0 = time.perf_counter()
    tok = FastTokenizer.fit(fit, FastConfig(horizon=H, dof=D, vocab_size=vocab, scale=scale))
    fit_s = time.perf_counter() - t0
    row = {"setting": name, "train_data": train_data, "eval": eval_domain, "fit_windows": int(len(fit)),
           "eval_windows": int(len(ev)), "fast": evaluate(tok, ev, fk), "fit_seconds": fit_s,
           "vocab_size": int(tok.bpe.get_vocab_size())}
    if with_binning:
        row["binning"] = evaluate(BinningTokenizer.fit(fit, BinningConfig(horizon=H, dof=D)), ev, fk)
    return row


def diagnose(human: list[np.ndarray], robot: list[np.ndarray] | None = None, *, num_windows: int = 100,
             horizon: int = DEFAULT_HORIZON, vocab_size: int = 1024, seed: int = 0, fit_stride: int = 2,
             emb=None,
             with_binning: bool = True, human_label: str = "human", robot_label: str = "robot",
             scale: float = 10.0) -> dict:
    """Run the paper's settings (see the module docstring).

    Args:
        human: human-derived episodes, each (T, 60) [rad].
        robot: robot episodes, or None (then only ``human_only`` in-domain).
        num_windows: evaluation windows (at most the number available).
        horizon: H [frames].
        vocab_size: BPE vocabulary size.
        seed: window sampling seed.
        fit_stride: step between fit windows [frames].
        emb: embodiment for FK (default: the default robot).
        with_binning: also evaluate the uniform-binning baseline.
        human_label, robot_label: names of the data in the output (say ``synthetic`` when so).
        scale: FAST DCT scale (:class:`h2h.tokenizer.fast.FastConfig`).

    Returns:
        ``{"settings": [row, ...], "horizon", "sites", ...}``; each row holds ``fast`` (and
        ``binning``) metric dicts from :func:`evaluate`.
    """
    if emb is None:
        emb = load_robot(None)
    fk = emb.fk(sites=SITES)
    rows = []
    if robot is None:
        fit, ev = split_windows(human, horizon, num_windows, seed, fit_stride)
        rows.append(_run_setting("human_only", fit.chunks, ev.chunks, fk, vocab_size, with_binning,
                                 f"{human_label} (held out)", human_label, scale))
    else:
        h_all = all_windows(human, horizon, fit_stride).chunks
        r_fit, r_ev = split_windows(robot, horizon, num_windows, seed, fit_stride)
        rows.append(_run_setting("human_only", h_all, r_ev.chunks, fk, vocab_size, with_binning,
                                 robot_label, human_label, scale))
        rows.append(_run_setting("robot_only", r_fit.chunks, r_ev.chunks, fk, vocab_size, with_binning,
                                 f"{robot_label} (held out)", robot_label, scale))
        rows.append(_run_setting("robot_human", np.concatenate([r_fit.chunks, h_all]), r_ev.chunks, fk,
                                 vocab_size, with_binning, f"{robot_label} (held out)",
                                 f"{robot_label} + {human_label}", scale))
    return {"horizon": horizon, "dof": int(emb.dof), "sites": list(SITES), "vocab_size": vocab_size,
            "scale": scale, "num_windows": num_windows, "seed": seed, "settings": rows,
            "paper_human_only": {"ee_error_mm": {"mean": 5.34, "p95": 12.67},
                                 "normalized_mae": {"mean": 0.0080, "p95": 0.0097},
                                 "note": "paper table action_interface_compatibility, human only -> "
                                         "real robot"}}
