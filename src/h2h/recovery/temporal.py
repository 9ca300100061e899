"""Temporal post-processing of keypoint tracks: short-gap filling and zero-phase low-pass.

Gap filling: a run of at most ``max_gap`` invalid frames with valid frames on both sides is
filled by linear interpolation per coordinate (the filled samples are reported so the
caller can mark them ``interpolated``). Longer gaps, and gaps at the clip ends, stay invalid.

Low-pass: a Butterworth filter of order ``order`` applied forwards and backwards
(``scipy.signal.filtfilt``; zero phase, effective order ``2 * order``, magnitude response
squared so the -3 dB point of the combined filter lies slightly below the nominal cutoff). The
default order 2 runs as :func:`h2h.numeric.filters.filtfilt_biquad` (the one biquad filtfilt), so
a process that recovers motion does not import ``scipy.signal``.
Cutoffs are physical frequencies, so the digital design scales with the frame rate:
``Wn = cutoff_hz / (fps / 2)``. Defaults (:data:`DEFAULT_CUTOFF_HZ`): 6 Hz for body keypoints
(human arm motion has little power above ~5 Hz) and 8 Hz for hand keypoints (faster finger
motion). When ``cutoff_hz >= 0.9 * fps / 2`` the track is returned unfiltered (nothing to
remove). Each contiguous valid segment is filtered on its own (never across a gap); segments
too short for filtfilt's padding use a shorter pad (>= 4 samples) or are left unfiltered.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from h2h.numeric.filters import butter2, filtfilt_biquad

#: Low-pass cutoffs [Hz] per keypoint group.
DEFAULT_CUTOFF_HZ: dict[str, float] = {"body": 6.0, "hand": 8.0}

#: Longest gap [frames] that is filled by interpolation.
DEFAULT_MAX_GAP = 5


class GapFill(NamedTuple):
    """Result of :func:`fill_gaps`."""

    positions: np.ndarray  # (T, K, D) with short gaps filled
    valid: np.ndarray  # (T, K) bool after filling
    filled: np.ndarray  # (T, K) bool: the sample was filled by interpolation


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Start/stop (exclusive) of the True runs of a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def fill_gaps(positions: np.ndarray, valid: np.ndarray, max_gap: int = DEFAULT_MAX_GAP) -> GapFill:
    """Linearly interpolate interior gaps of at most ``max_gap`` frames.

    Args:
        positions: (T, K, D) tracks (any value where invalid).
        valid: (T, K) bool.
        max_gap: longest gap [frames] to fill.

    Returns:
        :class:`GapFill`; positions stay NaN where still invalid.
    """
    pos = np.array(positions, dtype=np.float64, copy=True)
    valid = np.asarray(valid, bool).copy()
    T, K = valid.shape
    filled = np.zeros((T, K), bool)
    for k in range(K):  # loop over keypoints; the gaps of one track are few
        for a, b in _runs(~valid[:, k]):
            if a == 0 or b == T or (b - a) > max_gap:
                continue
            w = (np.arange(a, b) - (a - 1)) / (b - (a - 1))  # (gap,)
            pos[a:b, k] = (1 - w)[:, None] * pos[a - 1, k] + w[:, None] * pos[b, k]
            filled[a:b, k] = True
    valid |= filled
    pos[~valid] = np.nan
    return GapFill(pos, valid, filled)


def lowpass(positions: np.ndarray, valid: np.ndarray, fps: float, cutoff_hz: float | np.ndarray,
            order: int = 2) -> np.ndarray:
    """Zero-phase Butterworth low-pass of each keypoint track, per contiguous valid segment.

    Args:
        positions: (T, K, D) tracks.
        valid: (T, K) bool.
        fps: frame rate [Hz].
        cutoff_hz: scalar or (K,) cutoff per keypoint [Hz].
        order: Butterworth order (applied twice by filtfilt).

    Returns:
        (T, K, D) filtered tracks (NaN where invalid).
    """
    pos = np.array(positions, dtype=np.float64, copy=True)
    valid = np.asarray(valid, bool)
    T, K = valid.shape
    cut = np.broadcast_to(np.asarray(cutoff_hz, float), (K,))
    nyq = 0.5 * float(fps)
    # the keypoints' runs with the same cutoff and the same frames are filtered as one (n, m, D)
    # signal: the columns are independent, so this is each run filtered alone, in fewer calls
    groups: dict[tuple[float, int, int], list[int]] = {}
    for k in range(K):
        c = float(cut[k])
        if c >= 0.9 * nyq:
            continue
        for s, e in _runs(valid[:, k]):
            if min(3 * (order + 1), e - s - 1) >= 4:  # filtfilt's default pad: 3 * len(a)
                groups.setdefault((c, int(s), int(e)), []).append(k)
    designs: dict[float, Callable[[np.ndarray, int], np.ndarray]] = {}
    for (c, s, e), ks in groups.items():
        if c not in designs:
            designs[c] = _zero_phase(order, c, float(fps))
        pos[s:e, ks] = designs[c](pos[s:e, ks], min(3 * (order + 1), e - s - 1))
    pos[~valid] = np.nan
    return pos


def _zero_phase(order: int, cutoff_hz: float, fps: float) -> Callable[[np.ndarray, int], np.ndarray]:
    """``f(x (N, ...), padlen) -> (N, ...)``: the order-``order`` Butterworth low-pass at ``cutoff_hz``
    run forwards and backwards along axis 0 with odd padding (:func:`lowpass` passes ``(n, m, 3)``:
    a run of ``n`` frames of ``m`` keypoints). Order 2 is the biquad of
    :mod:`h2h.numeric.filters`; other orders use ``scipy.signal`` (imported only for them)."""
    if order == 2:
        b, a = butter2(cutoff_hz, fps)
        return lambda x, pad: filtfilt_biquad(b, a, x, padlen=pad)
    from scipy.signal import butter, filtfilt  # only for a non-default order: ~1.4 CPU-s per process

    b, a = butter(order, cutoff_hz / (0.5 * fps))
    return lambda x, pad: filtfilt(b, a, x, axis=0, padlen=pad)


def reject_spikes(positions: np.ndarray, valid: np.ndarray, half_window: int = 3,
                  threshold_m: float = 0.05, mad_factor: float = 4.0, passes: int = 3) -> np.ndarray:
    """Two-sided Hampel test: flag samples far from what their neighbours predict.

    A low-pass spreads a single bad triangulation (a wrong detection in one view when only two
    views remain) over its neighbours; flagging it first and letting :func:`fill_gaps` bridge
    it keeps the neighbours clean. With ``m_L`` / ``m_R`` the medians of the ``w`` valid-or-NaN
    samples before / after ``t`` (the sample itself excluded), the prediction is their mean,
    which is exact for motion at constant velocity::

        d_t = ||X_t - (m_L + m_R) / 2||,   spike  <=>  d_t > max(threshold_m, mad_factor * 1.4826 * MAD_k)

    with ``MAD_k`` the median of ``d`` over the track (robust scale of its jitter and curvature).
    Both sides need >= 2 valid samples, so the first / last samples of a run are never flagged.
    A spike also enters its neighbours' medians, so each pass flags only local maxima of ``d``
    (over +-w) and the next pass re-tests without them; ``passes`` bounds the run length.

    Args:
        positions: (T, K, D) tracks [m].
        valid: (T, K) bool.
        half_window: ``w`` [frames].
        threshold_m: smallest deviation flagged [m].
        mad_factor: multiple of the robust scale that is flagged.
        passes: at most this many rounds (runs of up to ``passes`` adjacent spikes).

    Returns:
        (T, K) bool, True = spike (a subset of ``valid``).
    """
    import warnings

    valid = np.asarray(valid, bool)
    pos0 = np.asarray(positions, np.float64)
    T, w = pos0.shape[0], int(half_window)

    def deviation(keep: np.ndarray) -> np.ndarray:
        pos = np.where(keep[..., None], pos0, np.nan)
        pad = np.full((w, *pos.shape[1:]), np.nan)
        padded = np.concatenate([pad, pos, pad])  # (T + 2w, K, D)
        left = np.stack([padded[i:i + T] for i in range(w)])  # (w, T, K, D): samples t-w .. t-1
        right = np.stack([padded[w + 1 + i:w + 1 + i + T] for i in range(w)])  # samples t+1 .. t+w
        ok = (np.isfinite(left[..., 0]).sum(0) >= 2) & (np.isfinite(right[..., 0]).sum(0) >= 2) & keep
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows
            pred = 0.5 * (np.nanmedian(left, axis=0) + np.nanmedian(right, axis=0))  # (T, K, D)
        return np.where(ok, np.linalg.norm(pos - pred, axis=-1), np.nan)  # (T, K)

    spikes = np.zeros_like(valid)
    keep = valid.copy()
    thr = None
    for _ in range(passes):
        d = deviation(keep)
        if thr is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                mad = np.nanmedian(d, axis=0)  # (K,)
            thr = np.maximum(threshold_m, mad_factor * 1.4826 * np.nan_to_num(mad))
        d = np.nan_to_num(d)
        # A spike also lifts its neighbours' deviation (it enters their medians): flag only the
        # local maxima, then re-test without them (a run of n spikes needs n passes).
        dp = np.concatenate([np.zeros((w, d.shape[1])), d, np.zeros((w, d.shape[1]))])
        local_max = np.max(np.stack([dp[i:i + T] for i in range(2 * w + 1)]), axis=0)  # (T, K)
        new = (d > thr[None]) & (d >= local_max)
        if not new.any():
            break
        spikes |= new
        keep &= ~new
    return spikes
