"""The coupled whole-hand solve (h2h.retarget.hand_solve): finite-difference Jacobians, the kernel
against the numpy reference, and the coupled objective against the block passes it replaces."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from h2h.embodiment.registry import load_robot
from h2h.retarget import fast
from h2h.retarget.chain import ChainStack
from h2h.retarget.hand_solve import coupled_residual, coupled_residual_kernel, solve_coupled
from h2h.retarget.model import RobotModel
from h2h.retarget.stages.hand import (
    HAND_INDEX,
    THUMB,
    HandWeights,
    _aperture_solve,
    at_position_limit,
    fill_hand_task,
    hand_coefficients,
    hand_targets,
    hand_task_rows,
    robot_hand_keypoints,
    solve_hand,
)
from h2h.retarget.task import PointTask
from retarget_helpers import finite_difference, primeu_model


@pytest.fixture(scope="module", params=["primeu", "g1_brainco"])
def hand(request):  # noqa: ANN001, ANN201 - a right hand: PrimeU (4-joint fingers), G1 (mimic joints)
    if request.param == "primeu":
        return primeu_model().hands[1]
    return RobotModel.from_embodiment(load_robot(request.param)).hands[1]


def _problem(hand, T=12, seed=0, shift_m=0.018):  # noqa: ANN001, ANN202
    """Robot-made postures with the fingers shifted sideways (the tips cannot all be reached):
    targets, rows, pair rows and a perturbed start ``x (T, n)``."""
    stack = ChainStack(list(hand.chains), repeat=T)
    rng = np.random.default_rng(seed)
    q = rng.uniform(stack.lower, stack.upper)
    kp = robot_hand_keypoints(hand, stack.fk(q).pos.reshape(T, 5, hand.n_points, 3))
    kp[:, 1:] += [0.0, shift_m, 0.0]
    tg = hand_targets(kp, hand, 1.0, frame="given")
    t, w = hand_task_rows(hand, tg, HandWeights())
    v = tg.tip - tg.tip[:, THUMB : THUMB + 1]
    d = np.linalg.norm(v, axis=-1)
    u = v / np.maximum(d, 1e-6)[..., None]
    pw = np.where(np.arange(5) == THUMB, 0.0, 2.0) * np.ones((T, 1))
    pw[0, 2] = 0.0  # an unpaired finger
    cc = hand.coupled
    x = np.clip(hand.flat(q.reshape(T, 5, -1)) + rng.normal(0, 0.05, (T, cc.n)), cc.lower, cc.upper)
    return tg, (t, w, pw, d, u), x


def test_coupled_jacobian_matches_finite_differences(hand):  # noqa: ANN001
    """The numpy reference's Jacobian (chain rows and thumb-finger distance rows, mimic rules
    included) against central differences, and the kernel's residual and Jacobian against it."""
    _, rows, x = _problem(hand)
    cc = hand.coupled
    r, J = coupled_residual(cc, x, *rows)
    assert r.shape == (x.shape[0], cc.rows) and np.abs(r[:, -5:]).max() > 1e-3  # live pair rows
    J_fd = finite_difference(lambda y: coupled_residual(cc, y, *rows)[0], x)
    assert np.abs(J - J_fd).max() < 1e-8
    assert np.abs(J[:, -5:]).max() > 1e-3 and np.all(J[0, -5 + 2] == 0.0)  # the unpaired row is 0
    if fast.HAVE_NUMBA:
        s = cc.stack
        rk, Jk = coupled_residual_kernel(
            x, s.chain_T0, s.chain_T1, s.chain_T2, s.chain_z, s.chain_link, s.chain_T_point, s.chain_var,
            s.chain_mult, s.chain_off, s.chain_njoint, cc.var_index, cc.coefficients,
            *(np.ascontiguousarray(a, float) for a in rows), cc.anchor, cc.tip,
        )  # fmt: skip
        assert np.abs(rk - r).max() < 1e-12 and np.abs(Jk - J).max() < 1e-12


@pytest.mark.skipif(not fast.HAVE_NUMBA, reason="numba not installed")
def test_coupled_kernel_equals_numpy_reference(hand):  # noqa: ANN001
    """The compiled LM and the numpy path (lm.solve_lm on coupled_residual) give the same
    solution from the same start, and both lower the objective."""
    _, rows, x = _problem(hand, seed=1)
    cc = hand.coupled
    w = HandWeights()
    kw = dict(lam=w.lam, iterations=w.iterations, abs_tol=w.tolerance_m**2)
    ref = solve_coupled(cc, x, x, *rows, numpy=True, **kw)
    out = solve_coupled(cc, x, x, *rows, **kw)
    assert np.abs(out.q - ref.q).max() < 1e-9 and np.allclose(out.cost, ref.cost, rtol=1e-9, atol=1e-15)
    assert np.allclose(out.cost0, ref.cost0, rtol=1e-12) and (ref.cost < ref.cost0).all()
    assert ref.cost.sum() < 0.9 * ref.cost0.sum()
    assert (out.q >= cc.lower).all() and (out.q <= cc.upper).all()


def _coupled_objective(hand, tg, q, q_reg, w):  # noqa: ANN001, ANN202 - keep_aperture's problem, per frame
    """The problem keep_aperture solves, written independently of hand_solve: the hand task rows
    + the temporal term + the thumb-finger distance rows ``w_ap (|p_f - p_thumb| - d_human)``
    (all fingers paired here)."""
    T = q.shape[0]
    stack = ChainStack(list(hand.chains), repeat=T)
    task = PointTask.empty(stack, rows=hand.n_points)
    fill_hand_task(task, np.arange(T * 5).reshape(T, 5), hand, tg, w)
    r, _ = task.residual(q.reshape(T * 5, -1))
    p = stack.fk(q.reshape(T * 5, -1)).pos[:, hand.tip_point].reshape(T, 5, 3)
    gap = lambda x: np.linalg.norm(x[:, 1:] - x[:, :1], axis=-1)  # noqa: E731 - (T, 4)
    e_ap = w.aperture * (gap(p) - gap(tg.tip))
    reg = w.lam * np.sum((q - q_reg).reshape(T, -1) ** 2, axis=1)
    return np.sum(r.reshape(T, -1) ** 2, axis=1) + reg + np.sum(e_ap**2, axis=1)


def _block_passes(hand, tg, pair, q, p, q_reg, w, passes):  # noqa: ANN001, ANN202, PLR0913
    """The re-solve this solve replaced (session 6): block coordinate descent, per pass the thumb
    (its distance rows along the current thumb-finger directions, from the fingertips held; one
    row at their mean target, weight ``2 w_ap``), then the four fingers (from the thumb held)."""
    F, P = q.shape[0], hand.n_points
    q, p = q.copy(), p.copy()
    t_rows, w_rows = hand_task_rows(hand, tg, w)
    C = hand_coefficients(hand)
    d_h = np.linalg.norm(tg.tip - tg.tip[:, THUMB : THUMB + 1], axis=-1, keepdims=True)  # (F, 5, 1)
    fingers_of = ([THUMB], [f for f in range(5) if f != THUMB])
    for _ in range(passes):
        for fingers in fingers_of:
            k = len(fingers)
            bs = ChainStack([hand.chains[f] for f in fingers], repeat=F)
            task = PointTask.empty(bs, rows=P + 1)
            task.C[:, :P, :P] = np.tile(C[fingers], (F, 1, 1))
            task.C[:, P, hand.tip_point] = 1.0
            task.t[:, :P] = t_rows[:, fingers].reshape(F * k, P, 3)
            task.w[:, :P] = w_rows[:, fingers].reshape(F * k, P)
            v = p - p[:, THUMB : THUMB + 1]
            u = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-6)
            if fingers == [THUMB]:
                target = np.mean((p - d_h * u)[:, 1:], axis=1, keepdims=True)
                task.w[:, P] = 2.0 * w.aperture
            else:
                target = (p[:, THUMB : THUMB + 1] + d_h * u)[:, fingers]
                task.w[:, P] = w.aperture
            task.t[:, P] = target.reshape(F * k, 3)
            n = bs.n
            res = task.solve(
                q[:, fingers, :n].reshape(F * k, n), bs.lower, bs.upper,
                q_reg=q_reg[:, fingers, :n].reshape(F * k, n), lam=w.lam, iterations=w.iterations,
                abs_tol=w.tolerance_m**2,
            )  # fmt: skip
            q[:, fingers, :n] = res.q.reshape(F, k, n)
            p[:, fingers] = bs.fk(res.q).pos[:, hand.tip_point].reshape(F, k, 3)
    return q


def test_coupled_solve_beats_the_block_passes_near_a_limit():
    """A human little finger 25% longer than the robot's, its abduction 2% above the lower limit
    (where session 6's block passes flip-flopped): one coupled LM reaches a lower coupled
    objective on every frame than three thumb-then-fingers passes, and about what twenty reach
    (block descent converges linearly)."""
    hand = primeu_model().hands[1]
    T = 16
    stack = ChainStack(list(hand.chains), repeat=T)
    lo, hi = stack.lower.reshape(T, 5, -1), stack.upper.reshape(T, 5, -1)
    q = lo + np.random.default_rng(3).uniform(0.2, 0.7, lo.shape) * (hi - lo)
    little = 4
    q[:, little, 1] = lo[:, little, 1] + 0.02 * (hi[:, little, 1] - lo[:, little, 1])
    kp = robot_hand_keypoints(hand, stack.fk(q.reshape(T * 5, -1)).pos.reshape(T, 5, hand.n_points, 3))
    tip, base = HAND_INDEX["pinky_tip"], HAND_INDEX["pinky_mcp"]
    kp[:, tip] = kp[:, base] + 1.25 * (kp[:, tip] - kp[:, base])
    tg = hand_targets(kp, hand, 1.0, frame="given")
    w = HandWeights()
    plain = solve_hand(hand, tg, weights=replace(w, aperture=0.0))
    tip0 = stack.fk(plain.q.reshape(T * 5, -1)).pos[:, hand.tip_point].reshape(T, 5, 3)
    pair = np.ones((T, 5), bool)
    E0 = _coupled_objective(hand, tg, plain.q, plain.q, w)
    q3 = _block_passes(hand, tg, pair, plain.q, tip0, plain.q, w, 3)
    q20 = _block_passes(hand, tg, pair, plain.q, tip0, plain.q, w, 20)
    qc, tip_c = _aperture_solve(hand, tg, pair, plain.q, plain.q, w)
    E3, E20, Ec = (_coupled_objective(hand, tg, x, plain.q, w) for x in (q3, q20, qc))
    assert (Ec < E3).all() and Ec.sum() < 0.97 * E3.sum() and Ec.sum() < 0.7 * E0.sum()
    assert Ec.sum() < 1.002 * E20.sum()
    assert at_position_limit(qc, lo, hi).any()  # the optimum uses the limit the passes crept to
    assert np.allclose(tip_c, stack.fk(qc.reshape(T * 5, -1)).pos[:, hand.tip_point].reshape(T, 5, 3))
