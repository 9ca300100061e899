"""Staged retargeting of a skeleton to the 60-DoF robot: offline batch and streaming.

Order (paper, "Near-Real-Time Human-Centric Action Generation"): hands -> arms -> wrist
refinement (guarded) -> neck and waist -> smoothing -> guard. Both modes share the stage code:

- :func:`retarget_skeleton` solves all frames at once (every stage batched over frames, so each
  LM iteration is a few numpy calls over ``T x chains``), then hold-fills parts without targets,
  smooths zero-phase and guards.
- :class:`Retargeter` ``.step(positions, valid) -> q`` is causal: warm-started from the previous
  solution with the temporal term ``lam ||q - q_prev||^2``, smoothed causally, guarded.

Diagnostics are FK of the final (smoothed, guarded) ``q`` against the calibrated targets; see
:data:`h2h.retarget.labels.DIAGNOSTICS`. Positions of the arm chain are measured in the torso
link frame, where the shoulder-relative targets are defined.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from h2h.errors import RetargetError
from h2h.retarget.calibration import Calibration, estimate_calibration
from h2h.retarget.chain import ChainStack
from h2h.retarget.guard import GuardState, guard_clip, guard_step
from h2h.retarget.labels import Labels
from h2h.retarget.lm import so3_log, solve_lm
from h2h.retarget.model import SIDES, RobotModel
from h2h.retarget.smooth import CausalSmoother, smooth_offline
from h2h.retarget.stages.arm import ELBOW, HAND, WRIST, ArmWeights, arm_seed, fill_arm_task
from h2h.retarget.stages.hand import HandWeights, fill_hand_task, hand_seed
from h2h.retarget.stages.neck_waist import NeckWaistWeights, fill_neck_waist_task
from h2h.retarget.stages.wrist import WristWeights, guarded_accept
from h2h.retarget.targets import BodyTargets, skeleton_targets
from h2h.retarget.task import PointTask

WRIST_JOINTS = (4, 5, 6)  # wrist roll, pitch, yaw in the arm chain


@dataclass(frozen=True)
class RetargetConfig:
    """Stage weights, iteration counts, smoothing and status thresholds.

    Attributes:
        body_iterations: LM iterations for arms/neck/waist (offline, cold start).
        stream_hand_iterations, stream_body_iterations: per-frame LM iterations (warm start).
        smooth_cutoff_hz: offline zero-phase low-pass cutoff [Hz]; 0 disables smoothing.
        stream_smooth_cutoff_hz: causal low-pass cutoff for streaming [Hz]. Off by default: a
            causal 2nd-order Butterworth delays by about ``sqrt(2) / (2 pi f_c)`` s (28 ms at 8 Hz,
            ~8 mm of wrist lag at 0.3 m/s); enable it for noisy input.
        wrist_degraded_mm, fingertip_degraded_mm, orientation_degraded_deg: a frame whose final
            error exceeds these is ``degraded`` ("unreachable").
        calibration: fixed human->robot calibration; ``None`` estimates it from the clip.
    """

    hand: HandWeights = field(default_factory=HandWeights)
    arm: ArmWeights = field(default_factory=ArmWeights)
    wrist: WristWeights = field(default_factory=WristWeights)
    neck_waist: NeckWaistWeights = field(default_factory=NeckWaistWeights)
    body_iterations: int = 25
    stream_hand_iterations: int = 4
    stream_body_iterations: int = 5
    smooth_cutoff_hz: float = 8.0
    stream_smooth_cutoff_hz: float = 0.0
    wrist_degraded_mm: float = 20.0
    fingertip_degraded_mm: float = 15.0
    orientation_degraded_deg: float = 15.0
    calibration: Calibration | None = None


class _Stacks:
    """Chain stacks and tasks for ``T`` frames (hands: 10 chains/frame, body: 4 chains/frame)."""

    def __init__(self, model: RobotModel, T: int):
        self.T = T
        self.hand = ChainStack([c for h in model.hands for c in h.chains], repeat=T)
        self.body = ChainStack(list(model.body_chains), repeat=T)
        self.arms = ChainStack(list(model.body_chains[:2]), repeat=T)
        self.hand_rows = np.arange(T * 10).reshape(T, 2, 5)
        self.body_rows = np.arange(T * 4).reshape(T, 4)
        self.arm_rows = np.arange(T * 2).reshape(T, 2)
        free = np.zeros((T * 2, self.arms.n))
        free[:, list(WRIST_JOINTS)] = 1.0
        self.wrist_free = free
        self.hand_rest_R = (
            ChainStack(list(model.body_chains[:2])).fk(np.zeros((2, 7))).rot[:, HAND]
        )  # (2, 3, 3)


class SolveResult(NamedTuple):
    """``q (T, J)`` raw stage solution (before smoothing/guard) and ``wrist_accepted (T, 2)``."""

    q: np.ndarray
    wrist_accepted: np.ndarray


def solve_stages(
    model: RobotModel,
    tg: BodyTargets,
    q_init: np.ndarray,
    config: RetargetConfig,
    stacks: _Stacks,
    hand_iterations: int,
    body_iterations: int,
    warm: bool,
) -> SolveResult:
    """Run hands, arms + neck/waist, and the guarded wrist refinement for ``T`` frames.

    Args:
        q_init: ``(T, J)`` start point (previous solution when ``warm``; home otherwise).
        warm: use ``q_init`` as warm start and temporal target; else seed the hands analytically.
    """
    T = stacks.T
    q = q_init.copy()
    # --- 1. hands ------------------------------------------------------------------------------
    task = PointTask.empty(stacks.hand, rows=4)
    q0 = np.empty((T, 2, 5, 4))
    for j in range(2):
        h = tg.hands[j]
        fill_hand_task(task, stacks.hand_rows[:, j], model.hands[j], h, config.hand)
        prev = q_init[:, model.hand_index[j]].reshape(T, 5, 4)
        if warm:
            q0[:, j] = prev
        else:
            seed = hand_seed(model.hands[j], h)
            q0[:, j] = np.where(h.valid[..., None], seed, prev)
    q0 = q0.reshape(T * 10, 4)
    res = solve_lm(
        task.residual,
        q0,
        stacks.hand.lower,
        stacks.hand.upper,
        q_reg=q0,
        lam=config.hand.lam,
        iterations=hand_iterations,
    )
    qh = res.q.reshape(T, 2, 20)
    for j in range(2):
        q[:, model.hand_index[j]] = qh[:, j]
    # --- 2 + 4. arms, neck and waist (independent problems, one batched solve) ----------------
    task = PointTask.empty(stacks.body, rows=2, ori_point=HAND)
    br = stacks.body_rows
    fill_arm_task(task, br[:, :2], tg.wrist, tg.elbow, tg.hand_R, tg.arm_valid, tg.palm_valid, config.arm)
    fill_neck_waist_task(
        task, br[:, 2], br[:, 3], tg.head_R, tg.torso_R, tg.head_valid, tg.torso_valid, config.neck_waist
    )
    idx = model.body_index  # (4, 7), -1 = padding
    qb0 = np.where(idx[None] >= 0, q_init[:, np.maximum(idx, 0)], 0.0)  # (T, 4, 7)
    if not warm:
        for j in range(2):
            seed = arm_seed(
                model.body_chains[j],
                stacks.hand_rest_R[j],
                model.shoulder_pos[j],
                tg.elbow[:, j],
                tg.wrist[:, j],
                tg.hand_R[:, j],
            )
            if seed is not None:
                qb0[:, j] = np.where(tg.arm_valid[:, j, None], seed, qb0[:, j])
    qb0 = qb0.reshape(T * 4, 7)
    # offline (cold) the neck and waist have no seed: plain LM damping, no pull towards home
    nw = config.neck_waist.lam if warm else 0.0
    lam = np.tile([config.arm.lam, config.arm.lam, nw, nw], T)
    res = solve_lm(
        task.residual,
        qb0,
        stacks.body.lower,
        stacks.body.upper,
        q_reg=qb0,
        lam=lam,
        iterations=body_iterations,
    )
    qb = res.q.reshape(T, 4, 7)
    # --- 3. wrist refinement with guarded acceptance -------------------------------------------
    wtask = PointTask.empty(stacks.arms, rows=1, ori_point=HAND)
    ar = stacks.arm_rows
    wtask.C[ar, 0, WRIST] = 1.0
    wtask.t[ar, 0] = np.nan_to_num(tg.wrist)
    wtask.w[ar, 0] = config.wrist.wrist * tg.arm_valid
    wtask.w_ori[ar] = config.wrist.palm * tg.palm_valid
    wtask.R_target[ar] = tg.hand_R
    wtask.free = stacks.wrist_free
    q_arm = qb[:, :2].reshape(T * 2, 7)
    ref = solve_lm(
        wtask.residual,
        q_arm,
        stacks.arms.lower,
        stacks.arms.upper,
        q_reg=q_arm,
        lam=config.arm.lam,
        iterations=config.wrist.iterations,
    )
    q_arm, accepted = guarded_accept(q_arm, ref.q, ref.cost0, ref.cost, config.wrist.eps)
    qb[:, :2] = q_arm.reshape(T, 2, 7)
    for b in range(4):
        n = int((idx[b] >= 0).sum())
        q[:, idx[b, :n]] = qb[:, b, :n]
    return SolveResult(q, accepted.reshape(T, 2) & tg.palm_valid)


# --- diagnostics -----------------------------------------------------------------------------
def _rot_err_deg(R: np.ndarray, R_t: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(so3_log(np.swapaxes(R, -1, -2) @ R_t), axis=-1))


def compute_diagnostics(
    model: RobotModel, q: np.ndarray, tg: BodyTargets, stacks: _Stacks
) -> dict[str, np.ndarray]:
    """FK of final ``q (T, J)`` against the calibrated targets (NaN where a target is missing)."""
    T = q.shape[0]
    qh = np.stack([q[:, model.hand_index[j]] for j in range(2)], axis=1).reshape(T * 10, 4)
    tips = stacks.hand.fk(qh).pos[:, 3].reshape(T, 2, 5, 3)
    tip_t = np.stack([h.tip for h in tg.hands], axis=1)
    tip_v = np.stack([h.valid for h in tg.hands], axis=1)
    tip_err = np.where(tip_v, np.linalg.norm(tips - tip_t, axis=-1) * 1e3, np.nan)
    idx = model.body_index
    qb = np.where(idx[None] >= 0, q[:, np.maximum(idx, 0)], 0.0).reshape(T * 4, 7)
    fk = stacks.body.fk(qb)
    pos = fk.pos.reshape(T, 4, -1, 3)
    rot = fk.rot.reshape(T, 4, -1, 3, 3)
    wrist = np.where(tg.arm_valid, np.linalg.norm(pos[:, :2, WRIST] - tg.wrist, axis=-1) * 1e3, np.nan)
    elbow = np.where(tg.arm_valid, np.linalg.norm(pos[:, :2, ELBOW] - tg.elbow, axis=-1) * 1e3, np.nan)
    palm = np.where(tg.palm_valid, _rot_err_deg(rot[:, :2, HAND], tg.hand_R), np.nan)
    head = np.where(tg.head_valid, _rot_err_deg(rot[:, 2, 0], tg.head_R), np.nan)
    torso = np.where(tg.torso_valid, _rot_err_deg(rot[:, 3, 0], tg.torso_R), np.nan)
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return {
        "fingertip_error_mm": f32(tip_err),
        "wrist_error_mm": f32(wrist),
        "palm_orientation_error_deg": f32(palm),
        "elbow_error_mm": f32(elbow),
        "head_orientation_error_deg": f32(head),
        "torso_orientation_error_deg": f32(torso),
    }


def frame_status(
    diag: dict[str, np.ndarray], tg: BodyTargets, skel_status: np.ndarray, config: RetargetConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``ok | degraded | failed`` and the reason per frame (see module docstring)."""
    T = len(skel_status)
    status = np.full(T, "ok", dtype=object)
    reasons: list[list[str]] = [[] for _ in range(T)]

    def mark(mask: np.ndarray, why: str, level: str = "degraded") -> None:
        for t in np.flatnonzero(mask):
            reasons[t].append(why)
            if level == "failed" or status[t] == "ok":
                status[t] = level

    failed = (skel_status == "failed") | ~tg.torso_valid
    mark(skel_status == "failed", "skeleton frame failed", "failed")
    mark(~tg.torso_valid & (skel_status != "failed"), "shoulders missing: no torso frame", "failed")
    ok = ~failed
    for j, s in enumerate(SIDES):
        mark(ok & ~tg.arm_valid[:, j], f"{s} arm keypoints missing (holding previous)")
        mark(ok & ~tg.hands[j].valid.all(axis=1), f"{s} hand keypoints missing (holding previous)")
        w = np.nan_to_num(diag["wrist_error_mm"][:, j], nan=0.0)
        mark(
            ok & (w > config.wrist_degraded_mm),
            f"{s} wrist target unreachable (error > {config.wrist_degraded_mm:g} mm)",
        )
        ft = np.nan_to_num(diag["fingertip_error_mm"][:, j], nan=0.0).max(axis=1)
        mark(
            ok & (ft > config.fingertip_degraded_mm),
            f"{s} fingertip target unreachable (error > {config.fingertip_degraded_mm:g} mm)",
        )
        po = np.nan_to_num(diag["palm_orientation_error_deg"][:, j], nan=0.0)
        mark(
            ok & (po > config.orientation_degraded_deg),
            f"{s} palm orientation off by > {config.orientation_degraded_deg:g} deg",
        )
    mark(ok & ~tg.head_valid, "head keypoints missing (holding previous)")
    mark(ok & ~tg.root_from_hips, "hips missing: chest used as root")
    mark(ok & (skel_status == "partial"), "skeleton frame partial")
    vel = diag.get("velocity_clamped")
    if vel is not None:
        mark(ok & vel.any(axis=1), "velocity bound active")
        mark(ok & diag["acceleration_clamped"].any(axis=1), "acceleration bound active")
    return status.astype(str), np.array(["; ".join(r) for r in reasons], dtype=str)


def _hold_fill(q: np.ndarray, cols: np.ndarray, valid: np.ndarray, fallback: np.ndarray) -> None:
    """Frames where ``valid`` is False take the last valid value of ``q[:, cols]`` (first valid one
    for leading frames; ``fallback`` when none)."""
    if valid.all():
        return
    if not valid.any():
        q[:, cols] = fallback[cols]
        return
    idx = np.where(valid, np.arange(len(valid)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = np.flatnonzero(valid)[0]
    q[:, cols] = q[idx][:, cols]


def _model_of(emb) -> RobotModel:  # noqa: ANN001
    return emb if isinstance(emb, RobotModel) else RobotModel.from_embodiment(emb)


def retarget_skeleton(skel, emb, config: RetargetConfig | None = None) -> Labels:  # noqa: ANN001
    """Offline batch retargeting of a :class:`h2h.recovery.skeleton.Skeleton` to :class:`Labels`.

    Args:
        skel: the skeleton (validated on construction/load).
        emb: an :class:`h2h.embodiment.Embodiment` or a prebuilt :class:`RobotModel`.
        config: :class:`RetargetConfig`.

    Raises:
        RetargetError: no frame has a torso (shoulders), or the calibration is implausible.
    """
    config = config or RetargetConfig()
    model = _model_of(emb)
    T = skel.num_frames
    if T == 0:
        raise RetargetError("skeleton has no frames (empty clip)")
    if tuple(skel.keypoint_names) != tuple(_keypoint_names()):
        raise RetargetError(
            "skeleton keypoint_names differ from h2h.recovery.skeleton.KEYPOINT_NAMES; re-run `h2h recover`"
        )
    valid = skel.valid & (skel.frame_status != "failed")[:, None]
    calib = config.calibration or estimate_calibration(skel.positions_m, valid, model)
    tg = skeleton_targets(skel.positions_m, valid, model, calib)
    if not tg.torso_valid.any():
        raise RetargetError("no frame has both shoulders visible; cannot build a torso frame to retarget")
    stacks = _Stacks(model, T)
    q_init = np.tile(model.home, (T, 1))
    sol = solve_stages(
        model, tg, q_init, config, stacks, config.hand.iterations, config.body_iterations, warm=False
    )
    q = sol.q
    ok = tg.torso_valid & (skel.frame_status != "failed")
    for j in range(2):
        _hold_fill(q, model.hand_index[j], ok & tg.hands[j].valid.all(axis=1), model.home)
        _hold_fill(q, model.body_index[j], ok & tg.arm_valid[:, j], model.home)
    _hold_fill(q, model.body_index[2, :3], ok & tg.head_valid, model.home)
    _hold_fill(q, model.body_index[3, :3], ok & tg.torso_valid, model.home)
    dt = float(np.median(np.diff(skel.timestamps_s))) if T > 1 else 1.0 / skel.fps
    q = smooth_offline(q, 1.0 / dt, config.smooth_cutoff_hz)
    q, lim, vel, acc = guard_clip(
        q, model.lower, model.upper, model.velocity_limit, model.acceleration_limit, dt
    )
    diag = compute_diagnostics(model, q, tg, stacks)
    diag.update(
        limit_active=lim,
        velocity_clamped=vel,
        acceleration_clamped=acc,
        wrist_refine_accepted=sol.wrist_accepted,
    )
    status, reason = frame_status(diag, tg, skel.frame_status, config)
    return Labels(
        joint_names=model.action_order,
        timestamps_s=skel.timestamps_s,
        q=q,
        status=status,
        fps=skel.fps,
        robot=model.name,
        status_reason=reason,
        ego_frame_index=skel.ego_frame_index,
        diagnostics=diag,
        calibration=calib.to_arrays(),
    )


def _keypoint_names() -> tuple[str, ...]:
    from h2h.recovery.skeleton import KEYPOINT_NAMES

    return KEYPOINT_NAMES


class Retargeter:
    """Streaming, causal retargeter: ``step(positions_m (K, 3), valid (K,)) -> q (J,)``.

    Per-sequence state (previous solution, smoother, guard) lives here; ``reset()`` clears it.
    The calibration must be given (it cannot be estimated causally before the clip is seen).

    Args:
        emb: an :class:`h2h.embodiment.Embodiment` or a :class:`RobotModel`.
        calibration: human -> robot scales.
        fps: frame rate [Hz] (the guard's time step and the smoother's cutoff).
        config: :class:`RetargetConfig`.
    """

    def __init__(
        self,
        emb,
        calibration: Calibration,
        fps: float,  # noqa: ANN001
        config: RetargetConfig | None = None,
    ):
        self.model = _model_of(emb)
        self.config = config or RetargetConfig()
        self.calibration = calibration
        self.fps = float(fps)
        self._stacks = _Stacks(self.model, 1)
        self._smoother = CausalSmoother(self.fps, self.config.stream_smooth_cutoff_hz)
        self._guard = GuardState()
        self.reset()

    def reset(self) -> None:
        """Forget the sequence (warm start, smoother and guard state)."""
        self._q_prev: np.ndarray | None = None
        self._smoother.reset()
        self._guard.reset()
        self.last_status = "ok"
        self.last_reason = ""
        self.last_diagnostics: dict[str, np.ndarray] = {}

    def step(
        self, positions_m: np.ndarray, valid: np.ndarray | None = None, skeleton_status: str = "ok"
    ) -> np.ndarray:
        """Retarget one frame (``positions_m (K, 3)``, NaN = missing). Returns ``q (J,)``."""
        m, cfg = self.model, self.config
        P = np.asarray(positions_m, float)[None]
        v = (
            np.isfinite(P).all(-1)
            if valid is None
            else (np.asarray(valid, bool)[None] & np.isfinite(P).all(-1))
        )
        if skeleton_status == "failed":
            v[:] = False
        tg = skeleton_targets(P, v, m, self.calibration)
        warm = self._q_prev is not None
        q_init = self._q_prev[None] if warm else m.home[None]
        if tg.torso_valid[0]:
            sol = solve_stages(
                m,
                tg,
                q_init,
                cfg,
                self._stacks,
                cfg.stream_hand_iterations if warm else cfg.hand.iterations,
                cfg.stream_body_iterations if warm else cfg.body_iterations,
                warm=warm,
            )
            q, acc = sol.q, sol.wrist_accepted
            # parts without targets hold the previous solution
            for j in range(2):
                if not tg.hands[j].valid.all():
                    q[0, m.hand_index[j]] = q_init[0, m.hand_index[j]]
                if not tg.arm_valid[0, j]:
                    q[0, m.body_index[j]] = q_init[0, m.body_index[j]]
            if not tg.head_valid[0]:
                q[0, m.body_index[2, :3]] = q_init[0, m.body_index[2, :3]]
            self._q_prev = q[0].copy()
        else:
            q, acc = q_init.copy(), np.zeros((1, 2), bool)
        qs = self._smoother.step(q[0])
        g = guard_step(
            qs, self._guard, m.lower, m.upper, m.velocity_limit, m.acceleration_limit, 1.0 / self.fps
        )
        diag = compute_diagnostics(m, g.q[None], tg, self._stacks)
        diag.update(
            limit_active=g.limit_active[None],
            velocity_clamped=g.velocity_clamped[None],
            acceleration_clamped=g.acceleration_clamped[None],
            wrist_refine_accepted=acc,
        )
        st, why = frame_status(diag, tg, np.array([skeleton_status]), cfg)
        self.last_status, self.last_reason, self.last_diagnostics = str(st[0]), str(why[0]), diag
        return g.q
