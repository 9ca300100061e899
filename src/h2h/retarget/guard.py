"""Stage 5a: the guard. Hard position limits, velocity and acceleration bounds.

Per joint, with step ``dt``, per-step velocity bound ``V = v_max dt`` and per-step acceleration
bound ``A = a_max dt^2``, the guard maps a desired ``q_t`` to

    u_t = clip(q_t - q_{t-1},  u_{t-1} - A,  u_{t-1} + A)         (acceleration)
    u_t = clip(u_t, v_t - B(-e_t), v_t + B(e_t))  then the acceleration clip again  (no overshoot)
    u_t = clip(u_t, -V, V)                                          (velocity)
    u_t = clip(u_t, -B(q_{t-1} - lower), B(upper - q_{t-1}))        (braking envelope)
    q_t = clip(q_{t-1} + u_t, lower, upper)                         (hard limits, a guarantee)

where ``B(D)`` is the largest step after which the joint can still stop within distance ``D``
decelerating by ``A`` per step: the steps ``u, u - A, ..., u - kA`` (``k = floor(u / A)``) cover
``S(u) = (k + 1) u - A k (k + 1) / 2``, and solving ``S(u) = D`` gives
``B(D) = (D + A k (k + 1) / 2) / (k + 1)`` with ``k = floor((sqrt(1 + 8 D / A) - 1) / 2)``.
Since ``S(u - A) = S(u) - u``, braking stays feasible at every later step. The envelope makes
the final position clip a no-op in exact arithmetic,
so the acceleration bound is not broken by hitting a limit. When the velocity/envelope bound
and the acceleration bound conflict (braking from a fast approach), the velocity/envelope
bound wins and the step is flagged in ``acceleration_clamped``.

The no-overshoot line stops the guard ringing after a clamp. Write ``x_t`` for the desired
(input) and ``y_t`` for the guarded output: with the desired step ``v_t = x_t - x_{t-1}`` and
the error left from the previous step ``e_t = x_{t-1} - y_{t-1}``, the step relative to the
moving target, ``u_t - v_t``, stays within the braking bound ``B(|e_t|)`` of the error still to
close (upper bound when ``e_t >= 0``, lower when ``e_t <= 0``). On target, ``e_t = 0`` gives
``u_t = v_t``: a feasible trajectory passes unchanged. It never overrides the acceleration
bound. The guard is causal: the same
code runs per frame in streaming and over a clip offline (it is the last step in both).
The first step of a sequence is only velocity-bounded (a clip may start in motion); the
acceleration bound holds from the second step on.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from h2h.retarget import fast


class GuardState:
    """Per-sequence guard state: previous position and per-step velocity. ``reset()`` clears it."""

    def __init__(self) -> None:
        self.bounds_key: tuple | None = None  # the per-step bounds of the compiled step, cached
        self.bounds: tuple[np.ndarray, ...] = ()
        self.bounds_of: tuple = ()
        self.reset()

    def reset(self) -> None:
        self.q_prev: np.ndarray | None = None
        self.u_prev: np.ndarray | None = None
        self.x_prev: np.ndarray | None = None  # previous desired (clipped to the limits)


class GuardResult(NamedTuple):
    """``q (J,)`` guarded; masks ``limit_active``, ``velocity_clamped``, ``acceleration_clamped`` (J,)."""

    q: np.ndarray
    limit_active: np.ndarray
    velocity_clamped: np.ndarray
    acceleration_clamped: np.ndarray


def braking_bound(distance: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Largest per-step motion towards a limit ``distance`` away that can still stop in time.

    ``A`` must be finite and positive (an unbounded acceleration is passed as a huge number, which
    gives ``B(D) = D``: just do not cross the limit).
    """
    D = np.maximum(distance, 0.0)
    k = np.floor((np.sqrt(1.0 + 8.0 * D / A) - 1.0) / 2.0)  # A k(k+1)/2 <= D < A (k+1)(k+2)/2
    return (D + A * k * (k + 1) / 2.0) / (k + 1.0) * (1.0 - 1e-12)


_HUGE = 1e12
_FLAG_TOL = 1e-9  # [rad] a clamp smaller than this is rounding, not a bound that binds


def guard_step(
    q: np.ndarray,
    state: GuardState,
    lower: np.ndarray,
    upper: np.ndarray,
    v_max: np.ndarray,
    a_max: np.ndarray,
    dt: float,
) -> GuardResult:
    """Guard one frame ``q (J,)`` (or a batch row) given the state; updates ``state``.

    After the first frame this runs the compiled :func:`h2h.retarget.fast.guard_step_kernel`
    (the same rule) when available.
    """

    if fast.enabled() and state.q_prev is not None and np.ndim(q) == 1:
        J = q.shape[0]
        key = (id(lower), id(upper), id(v_max), id(a_max), float(dt), J)
        if state.bounds_key != key:  # the bounds are the same every step of a sequence
            f8 = lambda a: np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), (J,)))  # noqa: E731
            state.bounds = (
                f8(lower), f8(upper), f8(np.asarray(v_max, float) * dt),
                f8(np.minimum(np.asarray(a_max, float) * dt * dt, _HUGE)),
            )  # fmt: skip
            state.bounds_key, state.bounds_of = key, (lower, upper, v_max, a_max)  # held: ids stay unique
        have_u = state.u_prev is not None
        x = np.ascontiguousarray(q, dtype=float)
        q_new, u, lim, vel, acc = fast.guard_step_kernel(
            x,
            state.x_prev,
            state.q_prev,
            state.u_prev if have_u else state.q_prev,
            have_u,
            *state.bounds,
            _FLAG_TOL,
        )
        state.q_prev, state.u_prev = q_new, u
        state.x_prev = np.clip(x, lower, upper)
        return GuardResult(q_new, lim, vel, acc)
    q = np.clip(q, lower, upper)
    J = q.shape[-1]
    none = np.zeros(J, bool)
    if state.q_prev is None:
        state.q_prev, state.u_prev, state.x_prev = q.copy(), None, q.copy()
        lim = (q <= lower + 1e-6) | (q >= upper - 1e-6)
        return GuardResult(q, lim, none, none)
    V, A = v_max * dt, np.minimum(a_max * dt * dt, _HUGE)
    u_des = q - state.q_prev
    if state.u_prev is None:  # second frame: the clip may start in motion, only V bounds it
        state.u_prev = np.clip(u_des, -V, V)
    u = np.clip(u_des, state.u_prev - A, state.u_prev + A)
    # no overshoot: relative to the desired step v, stay within the braking bound of the error e
    e = state.x_prev - state.q_prev
    v = q - state.x_prev
    u = np.where(e >= 0, np.minimum(u, v + braking_bound(e, A)), u)
    u = np.where(e <= 0, np.maximum(u, v - braking_bound(-e, A)), u)
    u = np.clip(u, state.u_prev - A, state.u_prev + A)
    state.x_prev = q.copy()
    acc = np.abs(u - u_des) > _FLAG_TOL
    u_v = np.clip(u, -V, V)
    vel = np.abs(u_v - u) > _FLAG_TOL
    lo = -braking_bound(state.q_prev - lower, A)
    hi = braking_bound(upper - state.q_prev, A)
    u_b = np.clip(u_v, lo, hi)
    vel |= np.abs(u_b - u_v) > _FLAG_TOL
    # a bound that binds against the acceleration bound counts as an acceleration clamp too
    acc |= np.abs(u_b - state.u_prev) > A * (1 + 1e-9)
    q_new = np.clip(state.q_prev + u_b, lower, upper)
    state.u_prev = q_new - state.q_prev
    state.q_prev = q_new
    lim = (q_new <= lower + 1e-6) | (q_new >= upper - 1e-6)
    return GuardResult(q_new, lim, vel, acc)


def guard_clip(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Guard a whole trajectory ``q (T, J)``; returns ``q`` and the three ``(T, J)`` masks.

    Runs the compiled :func:`h2h.retarget.fast.guard_trajectory` (the same per-step rule) when
    available; :func:`guard_clip_numpy` is the reference.
    """

    if fast.enabled() and q.ndim == 2:
        J = q.shape[-1]
        f8 = lambda a: np.ascontiguousarray(np.broadcast_to(np.asarray(a, float), (J,)))  # noqa: E731
        V, A = f8(np.asarray(v_max, float) * dt), f8(np.minimum(np.asarray(a_max, float) * dt * dt, _HUGE))
        return fast.guard_trajectory(
            np.ascontiguousarray(q, dtype=float), f8(lower), f8(upper), V, A, _FLAG_TOL
        )
    return guard_clip_numpy(q, lower, upper, v_max, a_max, dt)


def guard_clip_numpy(
    q: np.ndarray, lower: np.ndarray, upper: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`guard_clip` as a loop of :func:`guard_step` (the pure-numpy reference)."""
    state = GuardState()
    out = np.empty_like(q)
    masks = np.zeros((3,) + q.shape, bool)
    for t in range(q.shape[0]):
        r = guard_step(q[t], state, lower, upper, v_max, a_max, dt)
        out[t], masks[0, t], masks[1, t], masks[2, t] = (
            r.q,
            r.limit_active,
            r.velocity_clamped,
            r.acceleration_clamped,
        )
    return out, masks[0], masks[1], masks[2]
