"""Stage 5b: smoothing. Zero-phase offline, causal for streaming.

Offline: a 2nd-order Butterworth low-pass with cutoff ``f_c`` applied forward and backward
(what ``scipy.signal.filtfilt`` does with odd padding; written out here because importing
``scipy.signal`` costs every process seconds of CPU), i.e. zero phase and a squared magnitude
response.
Streaming (default): :class:`FixedLagSmoother`, a symmetric (zero-phase) FIR over the last
``2k + 1`` frames that reports frame ``t - k``: a fixed latency of ``k`` frames instead of the
frequency-dependent phase lag of a causal filter, which the task-space errors would see. Optional
on top: the Butterworth run causally as a per-joint biquad (direct form II transposed) with state
in :class:`CausalSmoother`, initialised at the first sample (no start transient).
Smoothing runs before the guard so the limits still hold afterwards.

Rate-feasible projection (offline :func:`project_feasible`, streaming
:class:`FixedLagProjection`): the trajectory nearest the smoothed one that keeps the velocity and
acceleration bounds, one window solve (:func:`_project_window`) for both; streaming solves it on
the fixed-lag window joined to the frames already emitted.

The older alternative, :func:`smooth_feasible`, picks the cutoff per joint and time: the highest cutoff of a
ladder ``f_max = f_0 > f_1 > ... > f_min`` whose zero-phase output satisfies the robot's rate
bounds with a margin ``m`` near that frame,

    |q_{t+1} - q_t| <= m v_max dt   and   |q_{t+1} - 2 q_t + q_{t-1}| <= m a_max dt^2,

(the lowest cutoff when none does), blended smoothly between rungs. Input jitter above what the
robot can follow is thus removed without phase lag before the causal guard, which then only
acts on what is left (a teleport, say) instead of clamping, and overshooting after, every
noisy frame.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from h2h.numeric.filters import butter2, filtfilt_biquad
from h2h.numeric.jit import njit


def smooth_offline(q: np.ndarray, fps: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase low-pass of ``q (T, J)`` along time; returns ``q`` unchanged for short clips
    or when ``cutoff_hz`` is at/above Nyquist or not positive."""
    if cutoff_hz <= 0 or cutoff_hz >= 0.5 * fps or q.shape[0] < 10:
        return q.copy()
    b, a = butter2(cutoff_hz, fps)
    return filtfilt_biquad(b, a, q, padlen=min(3 * max(len(a), len(b)), q.shape[0] - 1))


def _edge_windows(x: np.ndarray, w: int) -> np.ndarray:
    """``(T, J, 2w + 1)`` windows of ``x (T, J)`` centred on each frame, edges repeated."""
    padded = np.concatenate([np.repeat(x[:1], w, axis=0), x, np.repeat(x[-1:], w, axis=0)])
    return np.lib.stride_tricks.sliding_window_view(padded, 2 * w + 1, axis=0)


def _window_max(x: np.ndarray, w: int) -> np.ndarray:
    """Max of ``x (T, J)`` over frames ``t - w .. t + w`` (edges repeated:
    ``scipy.ndimage.maximum_filter1d(x, 2w + 1, axis=0, mode="nearest")``)."""
    return _edge_windows(x, w).max(axis=-1)


def _window_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Mean of ``x (T, J)`` over frames ``t - w .. t + w`` (edges repeated:
    ``scipy.ndimage.uniform_filter1d(x, 2w + 1, axis=0, mode="nearest")``)."""
    return _edge_windows(x, w).sum(axis=-1) / (2 * w + 1)


class FeasibleSmooth(NamedTuple):
    """``q (T, J)`` smoothed; ``base (T, J)`` the plain :func:`smooth_offline` output at the
    ladder's top cutoff; ``level (T, J)`` the (fractional) ladder rung used, 0 = top cutoff."""

    q: np.ndarray
    base: np.ndarray
    level: np.ndarray


def smooth_feasible(
    q: np.ndarray,
    fps: float,
    max_cutoff_hz: float,
    min_cutoff_hz: float,
    v_max: np.ndarray,
    a_max: np.ndarray,
    margin: float = 0.9,
    steps: int = 6,
) -> FeasibleSmooth:
    """Zero-phase low-pass of ``q (T, J)``, smoothed harder only where the rate bounds need it.

    The ladder ``S_k = smooth_offline(q, f_k)``, ``f_k`` geometric from ``max_cutoff_hz`` to
    ``min_cutoff_hz``. Per frame and joint the rung needed is the first ``k`` whose ``S_k`` meets
    ``|dq| <= m v_max dt`` and ``|ddq| <= m a_max dt^2`` within ``w = ceil(fps / (4 f_min))``
    frames (the last rung when none does); that rung map is dilated and box-averaged over the
    same window into a fractional level ``L``, and the output interpolates ``S_floor(L)`` and
    ``S_ceil(L)``. Where the top rung already meets the bounds the output is exactly ``S_0``.

    Args:
        q: ``(T, J)`` joint trajectory [rad] at ``fps`` [Hz].
        max_cutoff_hz, min_cutoff_hz: the ladder's ends [Hz]; ``max_cutoff_hz <= 0`` disables
            smoothing.
        v_max, a_max: ``(J,)`` velocity [rad/s] and acceleration [rad/s^2] bounds.
        margin: fraction ``m`` of the bounds the smoothed trajectory should stay within.
    """
    T, J = q.shape
    base = smooth_offline(q, fps, max_cutoff_hz)
    zero = np.zeros((T, J))
    if max_cutoff_hz <= 0 or T < 10 or min_cutoff_hz <= 0 or min_cutoff_hz >= max_cutoff_hz:
        return FeasibleSmooth(base, base, zero)
    dt = 1.0 / fps
    V = margin * np.asarray(v_max, float) * dt
    A = margin * np.asarray(a_max, float) * dt * dt
    ladder = np.geomspace(max_cutoff_hz, min_cutoff_hz, steps)
    w = int(np.ceil(fps / (4.0 * min_cutoff_hz)))
    S = [base]
    need = np.full((T, J), steps - 1)
    for k in range(steps):
        if k:
            S.append(smooth_offline(q, fps, float(ladder[k])))
        bad = np.zeros((T, J), bool)
        v = np.abs(np.diff(S[k], axis=0)) > V  # (T-1, J)
        a = np.abs(np.diff(S[k], 2, axis=0)) > A  # (T-2, J)
        bad[:-1] |= v
        bad[1:] |= v
        bad[1:-1] |= a
        bad = _window_max(bad, w)
        fine = ~bad & (need == steps - 1)
        need[fine] = k
        if k == 0 and not bad.any():
            return FeasibleSmooth(base, base, zero)
        if (need < steps - 1).all():
            S.extend([S[-1]] * (steps - 1 - k))  # unused rungs
            break
    level = _window_mean(_window_max(need, w).astype(float), w)  # (T, J) in [0, steps-1]
    S = np.stack(S)  # (steps, T, J)
    lo = np.floor(level).astype(np.int64)
    hi = np.minimum(lo + 1, steps - 1)
    f = level - lo
    t_idx, j_idx = np.indices((T, J))
    out = (1.0 - f) * S[lo, t_idx, j_idx] + f * S[hi, t_idx, j_idx]
    return FeasibleSmooth(out, base, level)


class CausalSmoother:
    """Causal per-joint Butterworth biquad. ``step(q (J,)) -> q_smooth``; ``reset()`` clears state."""

    def __init__(self, fps: float, cutoff_hz: float):
        self.enabled = 0 < cutoff_hz < 0.5 * fps
        if self.enabled:
            self.b, self.a = butter2(cutoff_hz, fps)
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


def fixed_lag_weights(lag_frames: int, fps: float, cutoff_hz: float) -> np.ndarray:
    """Symmetric FIR low-pass ``w (2k + 1,)`` (``k = lag_frames``) for :class:`FixedLagSmoother`.

    A Hann-windowed sinc, ``w_n ∝ 2 f_c / f_s sinc(2 f_c n / f_s) (1 + cos(pi n / (k + 1))) / 2``
    for ``n = -k..k``, normalised to unit DC gain (a constant passes unchanged). Symmetric weights
    have zero phase about the centre tap, so the output for frame ``t - k`` has no lag relative to
    that frame; the price is the fixed latency of ``k`` frames. ``cutoff_hz <= 0`` or at/above
    Nyquist gives the identity (a single unit tap at the centre).
    """
    k = int(lag_frames)
    n = np.arange(-k, k + 1, dtype=float)
    if cutoff_hz <= 0 or cutoff_hz >= 0.5 * fps:
        return (n == 0).astype(float)
    fc = cutoff_hz / fps  # cycles per frame
    w = 2.0 * fc * np.sinc(2.0 * fc * n) * 0.5 * (1.0 + np.cos(np.pi * n / (k + 1)))
    return w / w.sum()


class FixedLagSmoother:
    """Fixed-lag zero-phase smoother for streaming: ``push(x_t (J,)) -> y_{t-k} (J,)``.

    Keeps the last ``2k + 1`` inputs and returns ``y_{t-k} = sum_n w_n x_{t-k+n}``
    (:func:`fixed_lag_weights`): the smoothed value of the frame ``k`` steps ago, i.e. a latency
    of exactly ``k`` frames (``k / fps`` s) and no phase lag relative to the frame it belongs to.
    Before the first input the buffer is the first input repeated (a clip that starts at rest), so
    the first ``k`` outputs are estimates of frame 0. :meth:`flush` pads the future with the last
    input to emit the ``k`` frames still buffered at the end of a stream.
    """

    def __init__(self, lag_frames: int, fps: float, cutoff_hz: float):
        self.lag = max(int(lag_frames), 0)
        self.w = fixed_lag_weights(self.lag, fps, cutoff_hz)
        self.reset()

    def reset(self) -> None:
        self.buf: np.ndarray | None = None  # (2k + 1, J), oldest first

    def push(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        if self.lag == 0:
            return x
        if self.buf is None:
            self.buf = np.tile(x, (2 * self.lag + 1, 1))  # (2k + 1, J)
        else:
            self.buf[:-1] = self.buf[1:]
            self.buf[-1] = x
        return self.w @ self.buf

    def flush(self) -> np.ndarray:
        """The ``k`` buffered frames ``(k, J)``, future padded with the last input; then reset."""
        if self.buf is None or self.lag == 0:
            self.reset()
            return np.zeros((0, 0 if self.buf is None else self.buf.shape[1]))
        last = self.buf[-1].copy()
        out = np.stack([self.push(last) for _ in range(self.lag)])
        self.reset()
        return out


# --- rate-feasible projection ------------------------------------------------------------------
@njit(cache=True)
def _penta_factor(d0, d1, d2):  # noqa: ANN001, ANN202
    """In-place banded Cholesky ``L L^T`` of the SPD pentadiagonal matrix with diagonal ``d0 (L,)``
    and off-diagonals ``d1 (L-1,)``, ``d2 (L-2,)``; returns the factor bands ``(l0, l1, l2)``."""
    n = d0.shape[0]
    l0, l1, l2 = np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(n):
        a2 = d2[i - 2] / l0[i - 2] if i >= 2 else 0.0
        s1 = d1[i - 1] - (a2 * l1[i - 1] if i >= 2 else 0.0)
        a1 = s1 / l0[i - 1] if i >= 1 else 0.0
        l2[i], l1[i] = a2, a1
        l0[i] = math.sqrt(d0[i] - a1 * a1 - a2 * a2)
    return l0, l1, l2


@njit(cache=True)
def _penta_solve(l0, l1, l2, b, out):  # noqa: ANN001, ANN202
    """``out = (L L^T)^{-1} b`` with the bands of :func:`_penta_factor` (``l1[i] = L[i, i-1]``,
    ``l2[i] = L[i, i-2]``)."""
    n = b.shape[0]
    for i in range(n):
        s = b[i]
        if i >= 1:
            s -= l1[i] * out[i - 1]
        if i >= 2:
            s -= l2[i] * out[i - 2]
        out[i] = s / l0[i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        if i + 1 < n:
            s -= l1[i + 1] * out[i + 1]
        if i + 2 < n:
            s -= l2[i + 2] * out[i + 2]
        out[i] = s / l0[i]


@njit(cache=True)
def _project_window(x, w, V, A, lo, hi, rho, iterations, tol):  # noqa: ANN001, ANN202
    """ADMM for ``min sum w_i (y_i - x_i)^2`` s.t. ``|y_{i+1} - y_i| <= V``,
    ``|y_{i+1} - 2 y_i + y_{i-1}| <= A``, ``lo <= y <= hi`` over one window ``x (L,)``.
    ``rho = (rho_position, rho_velocity, rho_acceleration)``: the penalty of each constraint block
    (:func:`admm_penalties`)."""
    rho0, rho1, rho2 = rho
    n = x.shape[0]
    m1, m2 = n - 1, n - 2
    # H = W + rho0 I + rho1 D1^T D1 + rho2 D2^T D2: pentadiagonal
    d0 = np.empty(n)
    d1 = np.zeros(max(n - 1, 0))
    d2 = np.zeros(max(n - 2, 0))
    for i in range(n):
        d0[i] = w[i] + rho0
    for i in range(m1):  # D1 row i: -y_i + y_{i+1}
        d0[i] += rho1
        d0[i + 1] += rho1
        d1[i] -= rho1
    for i in range(m2):  # D2 row i: y_i - 2 y_{i+1} + y_{i+2}
        d0[i] += rho2
        d0[i + 1] += 4 * rho2
        d0[i + 2] += rho2
        d1[i] -= 2 * rho2
        d1[i + 1] -= 2 * rho2
        d2[i] += rho2
    l0, l1, l2 = _penta_factor(d0, d1, d2)
    y = x.copy()
    z1, u1 = np.empty(m1), np.zeros(m1)
    z2, u2 = np.empty(m2), np.zeros(m2)
    z0, u0 = np.empty(n), np.zeros(n)
    for i in range(m1):
        z1[i] = min(max(y[i + 1] - y[i], -V), V)
    for i in range(m2):
        z2[i] = min(max(y[i] - 2 * y[i + 1] + y[i + 2], -A), A)
    for i in range(n):
        z0[i] = min(max(y[i], lo), hi)
    b = np.empty(n)
    for _ in range(iterations):
        # y-update: H y = W x + sum_k rho_k M_k^T (z_k - u_k)
        for i in range(n):
            b[i] = w[i] * x[i] + rho0 * (z0[i] - u0[i])
        for i in range(m1):
            c = rho1 * (z1[i] - u1[i])
            b[i] -= c
            b[i + 1] += c
        for i in range(m2):
            c = rho2 * (z2[i] - u2[i])
            b[i] += c
            b[i + 1] -= 2 * c
            b[i + 2] += c
        _penta_solve(l0, l1, l2, b, y)
        worst = 0.0  # primal: the bounds' relative violation by y
        moved = 0.0  # dual: how far z moved, relative to the bounds
        for i in range(m1):
            v = y[i + 1] - y[i]
            zn = min(max(v + u1[i], -V), V)
            moved = max(moved, abs(zn - z1[i]) / V)
            z1[i] = zn
            u1[i] += v - zn
            worst = max(worst, (abs(v) - V) / V)
        for i in range(m2):
            a = y[i] - 2 * y[i + 1] + y[i + 2]
            zn = min(max(a + u2[i], -A), A)
            moved = max(moved, abs(zn - z2[i]) / A)
            z2[i] = zn
            u2[i] += a - zn
            worst = max(worst, (abs(a) - A) / A)
        for i in range(n):
            z0[i] = min(max(y[i] + u0[i], lo), hi)
            u0[i] += y[i] - z0[i]
        if worst <= tol and moved <= tol:
            break
    return y


@njit(cache=True)
def _project_trajectory(q, V, A, lo, hi, margin, pad, rho, iterations, tol):  # noqa: ANN001, ANN202
    """Per joint, project the windows of ``q (T, J)`` around rate-bound violations (see
    :func:`project_feasible`); elsewhere the output is ``q``."""
    T, J = q.shape
    out = q.copy()
    for j in range(J):
        Vj, Aj = margin * V[j], margin * A[j]
        bad = np.zeros(T, np.bool_)
        for t in range(T - 1):
            if abs(q[t + 1, j] - q[t, j]) > Vj:
                bad[t] = True
                bad[t + 1] = True
        for t in range(1, T - 1):
            if abs(q[t + 1, j] - 2 * q[t, j] + q[t - 1, j]) > Aj:
                bad[t - 1] = True
                bad[t] = True
                bad[t + 1] = True
        t = 0
        while t < T:
            if not bad[t]:
                t += 1
                continue
            a = t
            while t < T and (bad[t] or (t + 1 < T and np.any(bad[t + 1 : min(T, t + 1 + 2 * pad)]))):
                t += 1
            s, e = max(a - pad, 0), min(t + pad, T)
            x = q[s:e, j].copy()
            w = np.ones(e - s)
            # the window joins the untouched trajectory: its first/last two frames are pinned
            # (except at the clip's ends, which are free)
            if s > 0:
                w[: min(2, e - s)] = _PIN
            if e < T:
                w[max(e - s - 2, 0) :] = _PIN
            out[s:e, j] = _project_window(x, w, Vj, Aj, lo[j], hi[j], rho, iterations, tol)
    return out


RATE_MARGIN = 0.97  # the rate-feasible projections keep this fraction of the velocity/acceleration bounds
_PIN = 1e6  # weight that pins a window frame to its value (the trajectory the window joins)
_ADMM_REFERENCE_FPS = 30.0  # the rate the projections' ADMM penalty (1.0 per block) was tuned at


def admm_penalties(fps: float, rho: float = 1.0) -> tuple[float, float, float]:
    """ADMM penalties ``(position, velocity, acceleration)`` of the rate-feasible projections at
    ``fps``: ``rho``, ``rho r^2``, ``rho r^4`` with ``r = fps / 30``.

    The velocity and acceleration rows are frame differences, ``dt`` and ``dt^2`` times the
    derivatives whose bounds they carry. With one penalty for all blocks the iterations are those
    of a different problem at every rate: tuned at 30 fps, 600 iterations left the acceleration
    bound broken by 14 % at 75 fps and 26 % at 150 fps (the guard then clamped and lagged up to
    0.56 rad on a 1.25x-too-fast neck motion, 37 % of the frames ``guard``-degraded, none at
    37.5 fps). Scaling each block's penalty as its row's ``dt`` power is the same penalty on the
    derivatives at any rate (bit for bit the tuned one at 30 fps). ``r`` is rounded to 1e-9: a rate
    measured from timestamps (1 / median interval) carries rounding noise."""
    r = round(float(fps) / _ADMM_REFERENCE_FPS, 9)
    return rho, rho * r * r, rho * r * r * r * r


def project_feasible(
    q: np.ndarray,
    fps: float,
    v_max: np.ndarray,
    a_max: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    margin: float = RATE_MARGIN,
    pad_s: float = 1.0,
    iterations: int = 600,
) -> np.ndarray:
    """The rate-feasible trajectory nearest ``q (T, J)``, per joint, where ``q`` breaks a bound.

    Per joint, around every stretch where ``|dq| > m v_max dt`` or ``|ddq| > m a_max dt^2``
    (padded by ``pad_s`` seconds), solves

        min_y  sum_t (y_t - q_t)^2   s.t.  |y_{t+1} - y_t| <= m v_max dt,
               |y_{t+1} - 2 y_t + y_{t-1}| <= m a_max dt^2,  lower <= y <= upper

    by ADMM (a pentadiagonal solve per iteration) with the window's first and last two frames
    pinned to ``q``; elsewhere ``y = q`` exactly. Unlike a lower low-pass cutoff, the change is
    local and has no lag: a joint only leaves the input where the bounds force it, and only as far
    as they force it. The causal guard afterwards is still the guarantee (this is numerically
    feasible to about ``1e-3`` of the bounds, inside the margin).
    """
    q = np.ascontiguousarray(q, dtype=float)
    if q.shape[0] < 3:
        return q.copy()
    dt = 1.0 / fps
    V = np.asarray(v_max, float) * dt
    A = np.asarray(a_max, float) * dt * dt
    pad = max(int(round(pad_s * fps)), 3)
    rho = admm_penalties(fps)
    return _project_trajectory(
        q, V, A, np.asarray(lower, float), np.asarray(upper, float), margin, pad, rho, iterations, 1e-3
    )


# --- fixed-lag (streaming) rate-feasible projection --------------------------------------------
@njit(cache=True)
def _fixed_lag_project(buf, taps, smoothed, past, V, A, lo, hi, margin, horizon, rho, iterations, tol):  # noqa: ANN001, ANN202
    """``(y (J,), window (P + k + 1 + H, J), moved (J,))``: the frame ``t - k`` of the
    rate-feasible window nearest the fixed-lag smoothed one (see :class:`FixedLagProjection`),
    the whole window (the ``P`` past frames first) and the joints it had to move;
    ``smoothed (J,)`` is that frame's smoothed value. Loops run over joints innermost
    (contiguous rows, vectorised)."""
    nb, J = buf.shape  # nb = 2k + 1 raw frames t - 2k .. t
    n_past = past.shape[0]
    n_fut = (nb - 1) // 2 + horizon  # predicted raw frames t + 1 .. t + k + horizon
    nw = (nb - 1) // 2 + 1 + horizon  # smoothed frames t - k .. t + horizon
    L = n_past + nw
    ext = np.empty((nb + n_fut, J))
    ext[:nb] = buf
    for i in range(n_fut):  # constant velocity (the IK warm start's prediction), within the limits
        for j in range(J):
            x_ij = buf[nb - 1, j] + (i + 1) * (buf[nb - 1, j] - buf[nb - 2, j])
            ext[nb + i, j] = min(max(x_ij, lo[j]), hi[j])
    x = np.zeros((L, J))  # (past, smoothed window) per joint
    x[:n_past] = past
    x[n_past] = smoothed  # the smoother's own output (bit for bit)
    for i in range(1, nw):
        for n in range(nb):
            c = taps[n]
            for j in range(J):
                x[n_past + i, j] += c * ext[i + n, j]
    bad = np.zeros(J, np.bool_)
    for i in range(L - 1):
        for j in range(J):
            bad[j] |= abs(x[i + 1, j] - x[i, j]) > margin * V[j]
    for i in range(L - 2):
        for j in range(J):
            bad[j] |= abs(x[i + 2, j] - 2 * x[i + 1, j] + x[i, j]) > margin * A[j]
    out = smoothed.copy()
    w = np.ones(L)
    w[:n_past] = _PIN
    for j in range(J):
        if bad[j]:
            xj = np.ascontiguousarray(x[:, j])
            yj = _project_window(xj, w, margin * V[j], margin * A[j], lo[j], hi[j], rho, iterations, tol)
            out[j] = yj[n_past]
            x[n_past:, j] = yj[n_past:]  # the past rows stay the past exactly (pinned by weight)
    return out, x, bad


class FixedLagProjection:
    """The streaming (fixed-lag window) version of :func:`project_feasible`, after
    :class:`FixedLagSmoother`: ``project(smoother, smoothed_{t-k}, past) -> y_{t-k} (J,)``.

    At frame ``t`` the smoother holds the raw frames ``t - 2k .. t``. The raw future
    ``t + 1 .. t + k + H`` is predicted at constant velocity (clipped to the limits), the window
    ``t - k .. t + H`` is smoothed with the same FIR taps, and per joint, where the window joined
    to the ``past`` outputs (the last one or two frames already emitted, pinned) breaks
    ``|dq| <= m v_max dt`` or ``|ddq| <= m a_max dt^2``, it is replaced by the nearest window
    that keeps them and the position limits (:func:`_project_window`, the offline projection's
    solve on this window); only its first frame ``t - k`` is emitted. Elsewhere the output is
    the smoothed value exactly. The window sees ``k`` frames past the emitted one, so a joint
    starts turning before the raw motion does, as offline; the ``H`` predicted frames let it
    plan the braking that a window ending at the newest frame would not see (it would overshoot
    a turn and clamp on the way back). The causal guard afterwards is still the guarantee.

    Args:
        fps: frame rate [Hz].
        v_max, a_max, lower, upper: ``(J,)`` bounds [rad/s], [rad/s^2], limits [rad].
        horizon_frames: ``H``, predicted frames past the newest one.
    """

    def __init__(
        self, fps: float, v_max: np.ndarray, a_max: np.ndarray, lower: np.ndarray, upper: np.ndarray,
        horizon_frames: int, margin: float = RATE_MARGIN, iterations: int = 600,
    ):  # fmt: skip
        dt = 1.0 / fps
        f8 = lambda a: np.ascontiguousarray(np.asarray(a, float))  # noqa: E731
        self.V, self.A = f8(np.asarray(v_max, float) * dt), f8(np.asarray(a_max, float) * dt * dt)
        self.lower, self.upper = f8(lower), f8(upper)
        self.horizon = max(int(horizon_frames), 0)
        self.margin, self.iterations = float(margin), int(iterations)
        self.rho = admm_penalties(fps)

    def project(self, smoother: FixedLagSmoother, smoothed: np.ndarray, past: np.ndarray) -> np.ndarray:
        """``smoother`` after its latest :meth:`FixedLagSmoother.push`, which returned
        ``smoothed (J,)``; ``past (P, J)``, ``P <= 2``: the last outputs, oldest first."""
        return self.project_window(smoother, smoothed, past).q

    def project_window(
        self, smoother: FixedLagSmoother, smoothed: np.ndarray, past: np.ndarray
    ) -> ProjectedWindow:
        """:meth:`project` with the whole window it solved (:class:`ProjectedWindow`)."""
        y, window, moved = _fixed_lag_project(
            smoother.buf, smoother.w, smoothed, np.ascontiguousarray(past, dtype=float), self.V, self.A,
            self.lower, self.upper, self.margin, self.horizon, self.rho, self.iterations, 1e-3,
        )  # fmt: skip
        return ProjectedWindow(y, window, moved, len(past))


class ProjectedWindow(NamedTuple):
    """One step of :class:`FixedLagProjection`: ``q (J,)`` the emitted frame ``t - k``;
    ``window (P + k + 1 + H, J)`` the rate-feasible window it is the first free frame of (the
    ``P = n_past`` pinned past outputs, the frames ``t - k .. t``, then ``H`` predicted ones);
    ``moved (J,)`` the joints the bounds moved (elsewhere the window is the smoothed one)."""

    q: np.ndarray
    window: np.ndarray
    moved: np.ndarray
    n_past: int
