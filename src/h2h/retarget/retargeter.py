"""Staged retargeting of a skeleton to the 60-DoF robot: offline batch and streaming.

Order (paper, "Near-Real-Time Human-Centric Action Generation"): hands -> arms -> wrist
refinement (guarded) -> neck and waist -> smoothing -> guard. Both modes share the stage code:

- :func:`retarget_skeleton` solves all frames at once (every stage batched over frames, so each
  LM iteration is a few numpy calls over ``T x chains``), then hold-fills parts without targets,
  smooths zero-phase and guards.
- :class:`Retargeter` ``.step(positions, valid) -> q`` is causal: warm-started from the previous
  solution with the temporal term ``lam ||q - q_prev||^2``, smoothed by a fixed-lag zero-phase
  FIR (default latency 4 frames, 133 ms at 30 fps; :class:`h2h.retarget.smooth.FixedLagSmoother`),
  projected onto the rate bounds within that lag (:class:`h2h.retarget.smooth.FixedLagProjection`,
  the fixed-lag version of the offline projection), each arm the projection moved re-solved over
  that window by the offline sequence solve (``RetargetConfig.stream_sequence``), guarded.

Offline smoothing is rate-feasible (:func:`h2h.retarget.smooth.smooth_feasible`): noisy input
makes the IK solution track jitter faster than the robot's velocity/acceleration bounds allow,
and that jitter is removed zero-phase before the causal guard rather than clamped by it. Where
the bounds still bind (the person moves faster than the robot can), each arm is re-solved over
that stretch as one joint-space problem under hard limits (:mod:`h2h.retarget.sequence`), which
starts a fast move early and spreads the lag instead of clamping it causally.

Diagnostics are FK of the final (smoothed, guarded) ``q`` against the calibrated targets; see
:data:`h2h.artifacts.labels.DIAGNOSTICS`. Status (:func:`frame_status`): ``failed`` when the
skeleton frame failed or there is no torso frame; ``degraded`` when a part's keypoints are
missing (held), a task-space error exceeds its threshold (``RetargetConfig.*_degraded_*``), the
guard moved a joint by more than ``guard_degraded_rad`` (``diag_guard_correction_rad``; joints
at a position limit excluded), or the rate bounds still bound at the smoothing floor. A bound
merely touched is recorded in the clamp masks and leaves the frame ``ok``. Positions of the arm
chain are measured in the torso link frame, where the shoulder-relative targets are defined.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, Labels
from h2h.errors import RetargetError
from h2h.kinematics.lie import so3_exp, so3_log
from h2h.retarget import fast
from h2h.retarget.calibration import Calibration, estimate_calibration, refine_arm_scale
from h2h.retarget.chain import ChainStack
from h2h.retarget.contact import TIP_KEYPOINTS, apply_contacts
from h2h.retarget.finger_paths import best_path, joint_grid
from h2h.retarget.guard import GuardState, guard_clip, guard_step
from h2h.retarget.hand_only import retarget_hand_only
from h2h.retarget.model import SIDES, RobotModel
from h2h.retarget.progress import FrameProgress, StageProgress
from h2h.retarget.sequence import SequenceWeights, solve_arm_window
from h2h.retarget.smooth import (
    CausalSmoother,
    FixedLagProjection,
    FixedLagSmoother,
    ProjectedWindow,
    project_feasible,
    smooth_feasible,
    smooth_offline,
)
from h2h.retarget.stages.arm import (
    ELBOW,
    HAND,
    WRIST,
    ArmWeights,
    FingertipTargets,
    arm_seed,
    fill_arm_task,
    hand_axes_chain,
    hand_point_coefficients,
    numeric_arm_seed,
)
from h2h.retarget.stages.hand import (
    FINGERTIP_DEGRADED_MM,
    ROBOT_FINGERS,
    HandModel,
    HandTargets,
    HandWeights,
    aperture_error,
    at_position_limit,
    fill_hand_task,
    hand_coefficients,
    hand_row_weights,
    hand_seed,
    hand_task_rows,
    keep_aperture,
)
from h2h.retarget.stages.neck_waist import NeckWaistWeights, fill_neck_waist_task
from h2h.retarget.stages.wrist import WristWeights, guarded_accept
from h2h.retarget.targets import BodyTargets, skeleton_targets
from h2h.retarget.task import PointTask
from h2h.retarget.workspace import (
    PLACE_MARGIN,
    HandOnArmTask,
    HandPlacement,
    HandPose,
    beyond_reach,
    fingertip_reach_mm,
    place_hand,
    place_hand_pose,
    thumb_gaps,
)


def wrist_joints(arm) -> np.ndarray:  # noqa: ANN001 - h2h.retarget.chain.Chain
    """The arm chain's wrist joints: those between its elbow point and its hand root (for a
    7-joint arm, wrist roll, pitch, yaw = 4, 5, 6)."""
    return np.arange(int(arm.point_link[ELBOW]), arm.n)


@dataclass(frozen=True)
class GiveWayWeights:
    """The elbow-gives-way pass (:func:`give_way`): arm weights ``wrist`` [1/m], ``elbow`` [1/m],
    ``palm`` [1/rad] and, offline, ``tip`` [1/m] per fingertip (torso frame; 0 leaves the
    fingertips out), run where the worst
    of the wrist, palm (and fingertip) errors exceeds ``trigger`` x its threshold; ``enabled``
    False skips it. Offline, ``rate_passes`` passes of :func:`_recover_rate_limited` follow the
    rate-feasible projection: block-coordinate descent on the clip-level problem, each pass
    re-solving the arm joints the bounds left free. Near a shoulder gimbal (arm raised ~70 deg,
    where the shoulder pitch needs ``1 / cos(roll)`` times the arm's angular speed) one pass
    leaves lag that later passes take up (pose2sim-single: guard-degraded frames 62 -> 0; the
    synthetic swing of ``test_rate_passes_take_up_the_lag_near_a_shoulder_gimbal``)."""

    wrist: float = 1.0
    elbow: float = 0.02
    palm: float = 0.3
    tip: float = 1.0
    trigger: float = 0.5
    enabled: bool = True
    rate_passes: int = 3


@dataclass(frozen=True)
class RetargetConfig:
    """Stage weights, iteration counts, smoothing and status thresholds.

    Attributes:
        body_iterations: LM iterations for arms/neck/waist (offline, cold start).
        stream_hand_iterations, stream_body_iterations: per-frame LM iterations (warm start).
        smooth_cutoff_hz: offline zero-phase low-pass cutoff [Hz]; 0 disables smoothing.
        rate_projection: offline, after the ``smooth_cutoff_hz`` low-pass, replace each stretch
            that breaks a velocity/acceleration bound by the nearest trajectory that keeps them
            (:func:`h2h.retarget.smooth.project_feasible`: local, no lag). ``False`` uses the
            cutoff ladder below instead (smoothing harder, i.e. lagging, wherever bounds break).
        smooth_min_cutoff_hz: (ladder only) offline, a joint whose smoothed trajectory still breaks its
            velocity/acceleration bound is smoothed harder, down to this cutoff [Hz]
            (:func:`h2h.retarget.smooth.smooth_feasible`); 0 keeps one cutoff for all joints.
        stream_smooth_cutoff_hz: causal low-pass cutoff for streaming [Hz], after the fixed-lag
            smoother. Off by default: a causal 2nd-order Butterworth delays by about
            ``sqrt(2) / (2 pi f_c)`` s (28 ms at 8 Hz, ~8 mm of wrist lag at 0.3 m/s), and that lag
            shows up as task-space error (4 Hz on the synthetic demo: 81/90 frames degraded).
        stream_lag_frames: streaming latency ``k`` [frames] of the fixed-lag zero-phase smoother
            (:class:`h2h.retarget.smooth.FixedLagSmoother`): ``step`` at frame ``t`` returns the
            smoothed, guarded ``q`` of frame ``t - k`` (``Retargeter.latency_frames``), and
            ``last_*`` describe that frame. Default 4 (133 ms at 30 fps), chosen by measurement on
            the synthetic demo (streaming degraded frames 89/90 with ``k = 0``, 35/90 with
            ``k = 4`` at 2.5 Hz, 37/90 with ``k = 3``; offline 39/90). 0 disables it (no latency).
        stream_lag_cutoff_hz: the fixed-lag smoother's cutoff [Hz] (Hann-windowed sinc over
            ``2k + 1`` taps); 0 makes it a pure ``k``-frame delay. Default 8, the offline
            ``smooth_cutoff_hz``: with the rate projection after it, jitter beyond the bounds is
            projected away as offline, and a lower cutoff only removes motion the robot can
            follow (2.5 Hz, session 6's default: synthetic manipulation stream palm error 0.40
            deg against 0.022 at 8 Hz and 0.004 offline; ok 0.89 against 0.90).
        stream_rate_projection: streaming, after the fixed-lag smoother, replace the smoothed
            window by the nearest one that keeps the velocity/acceleration bounds, joined to the
            frames already emitted (:class:`h2h.retarget.smooth.FixedLagProjection`, the
            fixed-lag version of ``rate_projection``; needs ``stream_lag_frames >= 1``). Without
            it the causal guard clamps jittery raw motion, and a clamped joint lags behind
            (pose2sim-single, current recovery: palm error 1.83 deg streamed against 1.01 offline;
            with it 1.33).
        stream_horizon_frames: the projection's window reaches this many frames past the newest
            one, predicted at constant velocity, so it plans the braking before a turn (0: the
            window ends at the newest frame and overshoots turns; session 6's pose2sim skeleton,
            2.5 Hz: palm error 3.0 deg with 0, 2.0 with 4 or 8).
        stream_sequence: streaming, the fixed-lag version of ``sequence``: where the projection
            had to move an arm joint, that arm is re-solved over the projection's window (the
            emitted past pinned, the newest end free, the targets of the ``H`` predicted frames
            extrapolated at constant velocity) by the same
            :func:`h2h.retarget.sequence.solve_arm_window`, and its first free frame is emitted
            (:meth:`Retargeter._sequence_window`). A joint-space projection trades the task for
            the bounds joint by joint; this keeps the wrist and palm on target with the joints
            the bounds leave free (pose2sim-single, seq7's skeleton: streaming palm error 1.46
            deg without it, 0.36 with it, 0.50 offline; streaming ok 0.26 -> 0.46). Fewer
            iterations than offline (a window of 11 frames, solved every frame the bounds bind:
            there about 35 CPU-ms per frame; where no bound binds it costs nothing).
        wrist_degraded_mm, fingertip_degraded_mm, orientation_degraded_deg: a frame whose final
            error exceeds these is ``degraded`` ("unreachable").
        guard_degraded_rad: a frame is ``degraded`` by the guard only when the guard moved some
            joint by more than this [rad] (``diag_guard_correction_rad``); a bound that is merely
            touched, or clamps by less, is recorded in ``velocity_clamped`` /
            ``acceleration_clamped`` but leaves the frame ``ok``.
        coarse_stride: offline, cold-solve every n-th frame first and warm-start the rest from
            the interpolation (1 disables).
        tolerance_m: a part's LM stops once its weighted residual norm is below this [m] (the
            residual rows are metres, or metre-equivalents through the weights).
        calibration: fixed human->robot calibration; ``None`` estimates it from the clip.
        place_hands: offline, where a hand's fingers cannot reach their targets with the hand at
            its target pose, place the whole hand within the wrist and palm thresholds so that
            the fingertips meet theirs, the grasp aperture kept (:func:`_place_hands`). Off by
            default: on bench_labels' G1 sets it raises real_hands ok 0.07 -> 0.23, object scenes
            0.994 -> 0.994, appliance scenes 0.981 -> 0.996 and cuts the real_hands aperture
            median 6.2 -> 3.8 mm (synthetic manipulation 0.972 -> 0.990; the default robot's
            real_hands 0.926 -> 0.951, its other sets unchanged), but the G1 aperture p95 grows
            (real_hands 16.6 -> 18.3 mm, manipulation 9.63 -> 9.68), which the label gate forbids
            (most placed frames lose their gain again in the smoothing and rate passes; session 9).
            The default places the hand inside the sequence solve instead (``sequence.hands``,
            :func:`_sequence_hands`), after the smoothing and rate passes, under the bounds.
    """

    hand: HandWeights = field(default_factory=HandWeights)
    arm: ArmWeights = field(default_factory=ArmWeights)
    wrist: WristWeights = field(default_factory=WristWeights)
    give_way: GiveWayWeights = field(default_factory=GiveWayWeights)
    sequence: SequenceWeights = field(default_factory=SequenceWeights)
    neck_waist: NeckWaistWeights = field(default_factory=NeckWaistWeights)
    body_iterations: int = 25
    stream_hand_iterations: int = 3
    stream_body_iterations: int = 4
    smooth_cutoff_hz: float = 8.0
    smooth_min_cutoff_hz: float = 1.0
    smooth_steps: int = 6
    rate_projection: bool = True
    stream_smooth_cutoff_hz: float = 0.0
    stream_lag_frames: int = 4
    stream_lag_cutoff_hz: float = 8.0
    stream_rate_projection: bool = True
    stream_horizon_frames: int = 4
    stream_sequence: SequenceWeights = field(
        default_factory=lambda: SequenceWeights(iterations=3, admm_iterations=500)
    )
    wrist_degraded_mm: float = 20.0
    fingertip_degraded_mm: float = FINGERTIP_DEGRADED_MM
    orientation_degraded_deg: float = 15.0
    guard_degraded_rad: float = 0.05
    tolerance_m: float = 5e-5
    coarse_stride: int = 4
    calibration: Calibration | None = None
    place_hands: bool = False

    def thresholds(self) -> dict[str, float]:
        """The status thresholds, as stored in ``labels.npz`` (``Labels.thresholds``)."""
        return {
            "wrist_mm": self.wrist_degraded_mm,
            "fingertip_mm": self.fingertip_degraded_mm,
            "palm_deg": self.orientation_degraded_deg,
            "guard_rad": self.guard_degraded_rad,
        }


class _Stacks:
    """Chain stacks and tasks for ``T`` frames (hands: 10 chains/frame, body: 4 chains/frame)."""

    def __init__(self, model: RobotModel, T: int, fused: bool = False):
        self.T = T
        # fused (streaming): hands and body in one stack of 14 chains padded to 7 joints, solved by
        # one LM call per frame (the problems are independent; fusing only saves call overhead)
        self.fused = fused
        nv, nb = model.hand_index.shape[1] // 5, model.body_index.shape[1]
        self.hand_points = model.hands[0].n_points  # rows of the hand task (tip + segments)
        if fused:
            self.all = ChainStack(
                [c for h in model.hands for c in h.chains] + list(model.body_chains), repeat=T
            )
            rows = np.arange(T * 14).reshape(T, 14)
            self.all_hand_rows = rows[:, :10].reshape(T, 2, 5)
            self.all_body_rows = rows[:, 10:]
            # action index of every fused stack variable (14 chains x width), -1 for padding
            idx = -np.ones((14, self.all.n), np.int64)
            idx[:10, :nv] = model.hand_index.reshape(10, nv)
            idx[10:, :nb] = model.body_index
            self.all_index, self.all_valid = np.maximum(idx, 0), idx >= 0
            self.all_lam: dict[tuple[float, float, float], np.ndarray] = {}
        self.hand = ChainStack([c for h in model.hands for c in h.chains], repeat=T)
        self.body = ChainStack(list(model.body_chains), repeat=T)
        self.arms = ChainStack(list(model.body_chains[:2]), repeat=T)
        self.hand_rows = np.arange(T * 10).reshape(T, 2, 5)
        self.body_rows = np.arange(T * 4).reshape(T, 4)
        self.arm_rows = np.arange(T * 2).reshape(T, 2)
        free = np.zeros((T * 2, self.arms.n))
        free[:, wrist_joints(model.body_chains[0])] = 1.0
        self.wrist_free = free
        self.hand_rest_R = (
            ChainStack(list(model.body_chains[:2])).fk(np.zeros((2, self.arms.n))).rot[:, HAND]
        )  # (2, 3, 3)
        self.hand_C = [hand_coefficients(h) for h in model.hands]  # (5, P, P) each, constant
        # streaming reuses one task per solve: every frame overwrites the same entries
        rows_fused = max(self.hand_points, 2)
        self.fused_task = PointTask.empty(self.all, rows=rows_fused, ori_point=HAND) if fused else None
        if fused:  # the hand rows' coefficients are constant: written once
            P = self.hand_points
            for j in range(2):
                self.fused_task.C[self.all_hand_rows[:, j], :P, :P] = self.hand_C[j][None]
        self.wrist_task: PointTask | None = None
        self.stream_constants: dict[int, tuple] = {}  # id(config) -> (config, _stream_frame_constants)


class SolveResult(NamedTuple):
    """``q (T, J)`` raw stage solution (before smoothing/guard) and ``wrist_accepted (T, 2)``;
    ``tips (T, 2, 5, 3)`` the robot fingertips at ``q``'s hand joints (hand frames) where the
    solve had them (:func:`fingertip_targets` uses them), else None."""

    q: np.ndarray
    wrist_accepted: np.ndarray
    tips: np.ndarray | None = None


def solve_stages(
    model: RobotModel,
    tg: BodyTargets,
    q_init: np.ndarray,
    config: RetargetConfig,
    stacks: _Stacks,
    hand_iterations: int,
    body_iterations: int,
    warm: bool,
    aperture: bool = True,
    refine: bool = True,
) -> SolveResult:
    """Run hands, arms + neck/waist, and the guarded wrist refinement for ``T`` frames.

    Args:
        q_init: ``(T, J)`` start point (previous solution when ``warm``; home otherwise).
        warm: use ``q_init`` as warm start and temporal target; else seed the hands analytically.
        aperture: the hands also keep their grasp aperture where their fingertips miss
            (:func:`h2h.retarget.stages.hand.keep_aperture`): on the final offline pass, not on its
            coarse seed, and not (yet) in streaming, whose per-frame budget it would double.
        refine: run the guarded wrist refinement (stage 3). Off on the offline coarse seed pass:
            the fine pass re-solves the arms (stage 2) from the seed and refines them itself, and
            a refined seed only starts the fine arm solve away from the arm-stage optimum
            (G1 bench clip: 3,225 -> 2,488 fine arm LM iterations without it).
    """
    T = stacks.T
    if stacks.fused and warm:
        q, qb, E = _solve_fused(model, tg, q_init, config, stacks, max(hand_iterations, body_iterations))
        # the refinement can only lower E by more than eps when E is above the LM tolerance
        skip = E is not None and bool(np.all(E <= config.tolerance_m**2))
        return _refine_wrists(model, tg, q, qb, config, stacks, skip=skip)
    q = q_init.copy()
    # --- 1. hands ------------------------------------------------------------------------------
    task = PointTask.empty(stacks.hand, rows=stacks.hand_points)
    nv = stacks.hand.n
    q0 = np.empty((T, 2, 5, nv))
    for j in range(2):
        h = tg.hands[j]
        fill_hand_task(task, stacks.hand_rows[:, j], model.hands[j], h, config.hand, stacks.hand_C[j])
        prev = model.hand_q(q_init, j)  # (T, 5, nv)
        if warm:
            q0[:, j] = prev
        else:
            seed = hand_seed(model.hands[j], h)
            q0[:, j] = np.where(h.valid[..., None], seed, prev)
    q0 = q0.reshape(T * 10, nv)
    res = task.solve(
        q0,
        stacks.hand.lower,
        stacks.hand.upper,
        q_reg=q0,
        lam=config.hand.lam,
        iterations=hand_iterations,
        abs_tol=config.tolerance_m**2,
        point_out=model.hands[0].tip_point if refine else None,  # the fingertips, for the give-way
    )
    qh = res.q.reshape(T, 2, 5, nv)
    tips = None if res.points is None else res.points.reshape(T, 2, 5, 3)
    if aperture and config.hand.aperture > 0:  # the grasp aperture where the fingertips miss
        w_tip = max(config.hand.tip, 1e-12)
        tip = (task.t[:, 0] + res.r[:, :3] / w_tip).reshape(T, 2, 5, 3)  # p = y + r / w on the tip row
        q0h = q0.reshape(T, 2, 5, nv)
        q_plain = qh.copy() if tips is not None else None
        for j in range(2):
            qh[:, j] = keep_aperture(
                model.hands[j], tg.hands[j], qh[:, j], tip[:, j], q0h[:, j], config.hand,
                config.fingertip_degraded_mm * 1e-3,
            )  # fmt: skip
        if tips is not None:  # the re-solved frames' fingertips: FK at their new joints
            redo = np.flatnonzero((qh != q_plain).any(axis=(1, 2, 3)))
            if len(redo):
                rows = stacks.hand_rows[redo].ravel()  # the stack elements of those frames
                pts = stacks.hand.point_positions(qh[redo].reshape(-1, nv), model.hands[0].tip_point, rows)
                tips[redo] = pts.reshape(len(redo), 2, 5, 3)
    for j in range(2):
        model.set_hand_q(q, j, qh[:, j])
    # --- 2 + 4. arms, neck and waist (independent problems, one batched solve) ----------------
    task = PointTask.empty(stacks.body, rows=2, ori_point=HAND)
    br = stacks.body_rows
    fill_arm_task(task, br[:, :2], tg.wrist, tg.elbow, tg.hand_R, tg.arm_valid, tg.palm_valid, config.arm)
    fill_neck_waist_task(
        task, br[:, 2], br[:, 3], tg.head_R, tg.torso_R, tg.head_valid, tg.torso_valid, config.neck_waist,
        model.has_neck, model.body_chains[3].n > 0,
    )  # fmt: skip
    idx = model.body_index  # (4, nb), -1 = padding
    nb = stacks.body.n
    qb0 = np.where(idx[None] >= 0, q_init[:, np.maximum(idx, 0)], 0.0)  # (T, 4, nb)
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
            if seed is None:  # the analytic layout does not apply to this arm: multi-start LM
                seed = numeric_arm_seed(
                    model.body_chains[j], tg.wrist[:, j], tg.elbow[:, j], tg.hand_R[:, j],
                    tg.arm_valid[:, j], tg.palm_valid[:, j], config.arm,
                )  # fmt: skip
            n = model.body_chains[j].n
            qb0[:, j, :n] = np.where(tg.arm_valid[:, j, None], seed, qb0[:, j, :n])
    qb0 = qb0.reshape(T * 4, nb)
    # offline (cold) the neck and waist have no seed: plain LM damping, no pull towards home
    nw = config.neck_waist.lam if warm else 0.0
    lam = np.tile([config.arm.lam, config.arm.lam, nw, nw], T)
    res = task.solve(
        qb0,
        stacks.body.lower,
        stacks.body.upper,
        q_reg=qb0,
        lam=lam,
        iterations=body_iterations,
        abs_tol=config.tolerance_m**2,
    )
    qb = res.q.reshape(T, 4, nb)
    E = _wrist_stage_residual(res.r.reshape(T, 4, -1)[:, :2], config) if refine else None
    return _refine_wrists(model, tg, q, qb, config, stacks, skip=not refine, E=E)._replace(tips=tips)


def _wrist_stage_reweights(config: RetargetConfig) -> tuple[float, float] | None:
    """``(k_wrist, k_palm)``: the wrist stage's weights over the arm task's
    (:func:`_wrist_stage_residual`); ``None`` where an arm weight is 0 (its rows cannot be
    reweighted: every arm is then refined)."""
    aw = config.arm
    if aw.wrist <= 0 or aw.palm <= 0:
        return None
    return config.wrist.wrist / aw.wrist, config.wrist.palm / aw.palm


def _wrist_stage_residual(r_arm: np.ndarray, config: RetargetConfig) -> np.ndarray | None:
    """``(T, 2)`` the wrist stage's residual ``E`` (:mod:`h2h.retarget.stages.wrist`) at the arm
    solution, from the arm task's residual rows ``r_arm (T, 2, 9)`` (wrist, elbow, orientation)
    reweighted to the wrist stage's weights (:func:`_wrist_stage_reweights`; ``None`` where they
    are None). The compiled streaming frame computes the same from the same weights."""
    k = _wrist_stage_reweights(config)
    if k is None:
        return None
    kw, ko = k
    return kw**2 * np.sum(r_arm[..., :3] ** 2, -1) + ko**2 * np.sum(r_arm[..., -3:] ** 2, -1)


def _solve_fused(
    model: RobotModel,
    tg: BodyTargets,
    q_init: np.ndarray,
    config: RetargetConfig,
    stacks: _Stacks,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Stages 1, 2 and 4 (warm) in one LM call over the fused stack. Returns ``q``, ``qb`` and the
    wrist stage residual at the arm solution (:func:`_wrist_stage_residual`: None where an arm
    weight is 0, as the staged path has it)."""
    T = stacks.T
    q = q_init.copy()
    task = stacks.fused_task
    P = stacks.hand_points
    t_all = task.t.reshape(T, 14, -1, 3)  # views: frame f's chains are stack rows 14 f .. 14 f + 13
    w_all = task.w.reshape(T, 14, -1)
    for j in range(2):  # the hand coefficients are already written (constant)
        t_all[:, 5 * j : 5 * j + 5, :P], w_all[:, 5 * j : 5 * j + 5, :P] = hand_task_rows(
            model.hands[j], tg.hands[j], config.hand
        )
    br = stacks.all_body_rows
    fill_arm_task(task, br[:, :2], tg.wrist, tg.elbow, tg.hand_R, tg.arm_valid, tg.palm_valid, config.arm)
    fill_neck_waist_task(
        task, br[:, 2], br[:, 3], tg.head_R, tg.torso_R, tg.head_valid, tg.torso_valid, config.neck_waist,
        model.has_neck, model.body_chains[3].n > 0,
    )  # fmt: skip
    W = stacks.all.n
    q0 = np.where(stacks.all_valid, q_init[:, stacks.all_index], 0.0).reshape(T * 14, W)
    key = (config.hand.lam, config.arm.lam, config.neck_waist.lam)
    if key not in stacks.all_lam:
        stacks.all_lam[key] = np.tile([key[0]] * 10 + [key[1]] * 2 + [key[2]] * 2, T).astype(float)
    lam = stacks.all_lam[key]
    res = task.solve(
        q0,
        stacks.all.lower,
        stacks.all.upper,
        q_reg=q0,
        lam=lam,
        iterations=iterations,
        abs_tol=config.tolerance_m**2,
    )
    qa = res.q.reshape(T, 14, W)
    nv = model.hand_index.shape[1] // 5
    for j in range(2):
        model.set_hand_q(q, j, qa[:, 5 * j : 5 * j + 5, :nv])
    r_arm = res.r.reshape(T, 14, -1)[:, 10:12]  # (T, 2, 15): wrist, elbow, orientation rows
    return q, qa[:, 10:, : model.body_index.shape[1]].copy(), _wrist_stage_residual(r_arm, config)


def _solve_stream_frame(
    model: RobotModel,
    tg: BodyTargets,
    q_init: np.ndarray,
    config: RetargetConfig,
    stacks: _Stacks,
    iterations: int,
) -> tuple[SolveResult, np.ndarray | None]:
    """:func:`solve_stages` of one warm streaming frame (``q_init (1, J)``) in one compiled call
    (:func:`h2h.retarget.fast.stream_frame_kernel`: the fused task, its LM and the wrist-stage
    skip test; the same operations as :func:`_solve_fused`, bit for bit). Also returns each arm's
    :func:`_arm_badness` ``(1, 2)`` where the kernel has it (the wrist refinement was skipped),
    else ``None``. Without the kernels, :func:`solve_stages` (the reference path)."""
    if not fast.enabled():
        sol = solve_stages(
            model, tg, q_init, config, stacks, iterations, iterations, warm=True, aperture=False
        )  # fmt: skip
        return sol, None
    st, task = stacks.all, stacks.fused_task
    h0, h1 = tg.hands
    consts = _stream_frame_constants(model, config, stacks)
    q, qa, skip, bad = fast.stream_frame_kernel(
        np.ascontiguousarray(q_init[0], dtype=float), stacks.all_index, stacks.all_valid, st.lower, st.upper,
        consts[0], st.chain_T0, st.chain_T1, st.chain_T2, st.chain_z, st.chain_link,
        st.chain_T_point, st.chain_var, st.chain_mult, st.chain_off, st.chain_nvar, st.chain_njoint,
        task.C, task.t, task.w, task.w_ori, task.R_target, task.free, (h0.tip, h1.tip), (h0.dirs, h1.dirs),
        (h0.valid, h1.valid), consts[1], tg.wrist, tg.elbow, tg.hand_R, tg.arm_valid, tg.palm_valid,
        tg.head_R, tg.torso_R, tg.head_valid, tg.torso_valid, *consts[2:7], model.hand_index,
        model.body_index, HAND, WRIST, ELBOW, 1e-4, int(iterations), 1e-7, *consts[7:],
    )  # fmt: skip
    if skip:
        return SolveResult(q, np.zeros((1, 2), bool)), bad[None]
    qb = qa[None, 10:, : model.body_index.shape[1]].copy()  # (1, 4, nb)
    return _refine_wrists(model, tg, q, qb, config, stacks), None


def _stream_frame_constants(model: RobotModel, config: RetargetConfig, stacks: _Stacks) -> tuple:
    """The per-sequence constant arguments of :func:`h2h.retarget.fast.stream_frame_kernel` (built
    once per config and kept in ``stacks``): per-chain ``lam (14,)``, the hand row weights
    ``(2, 5, P)``, the arm weights, the neck/waist weights and flags, and the tolerances."""
    hit = stacks.stream_constants.get(id(config))
    if hit is not None and hit[0] is config:
        return hit[1]
    hw, nw, aw = config.hand, config.neck_waist, config.arm
    lam = np.tile([hw.lam] * 10 + [aw.lam] * 2 + [nw.lam] * 2, stacks.T).astype(float)
    row_w = np.stack([hand_row_weights(h, hw) for h in model.hands])  # (2, 5, P)
    k = _wrist_stage_reweights(config)  # None: E is NaN in the kernel, so it never skips (refines)
    kw2, ko2 = (np.nan, np.nan) if k is None else (float(k[0] ** 2), float(k[1] ** 2))
    out = (
        lam, row_w, np.array([aw.wrist, aw.elbow, aw.palm], float), float(nw.head), float(nw.torso),
        bool(model.has_neck), bool(model.body_chains[3].n > 0), float(config.tolerance_m**2), 1e-3,
        kw2, ko2, float(config.wrist_degraded_mm), float(config.orientation_degraded_deg),
    )  # fmt: skip
    stacks.stream_constants[id(config)] = (config, out)  # the config is held: its id stays unique
    return out


def _refine_wrists(
    model: RobotModel,
    tg: BodyTargets,
    q: np.ndarray,
    qb: np.ndarray,
    config: RetargetConfig,
    stacks: _Stacks,
    skip: bool = False,
    E: np.ndarray | None = None,
) -> SolveResult:
    """Stage 3 (guarded wrist refinement) and writing the body chains back into ``q``.

    ``skip``: every arm's stage residual is already below the LM tolerance, so the refinement
    would stop at once and keep the baseline, or the caller does not refine (the offline coarse
    seed pass); it is then not run (decisions: not accepted).
    ``E (T, 2)``: the wrist stage residual at the arm solution (:func:`_wrist_stage_residual`)
    when known: the arms whose ``E`` is below a quarter of the LM tolerance are not refined (the
    refinement would start at its tolerance, take no step and be refused: the same result).
    """
    T = stacks.T
    idx = model.body_index
    if skip:
        for b in range(4):
            n = int((idx[b] >= 0).sum())
            q[:, idx[b, :n]] = qb[:, b, :n]
        return SolveResult(q, np.zeros((T, 2), bool))
    # --- 3. wrist refinement with guarded acceptance -------------------------------------------
    if stacks.wrist_task is None:
        stacks.wrist_task = PointTask.empty(stacks.arms, rows=1, ori_point=HAND)
        stacks.wrist_task.C[stacks.arm_rows, 0, WRIST] = 1.0
        stacks.wrist_task.free = stacks.wrist_free
    wtask = stacks.wrist_task
    ar = stacks.arm_rows
    wtask.t[ar, 0] = np.where(np.isfinite(tg.wrist), tg.wrist, 0.0)
    wtask.w[ar, 0] = config.wrist.wrist * tg.arm_valid
    wtask.w_ori[ar] = config.wrist.palm * tg.palm_valid
    wtask.R_target[ar] = tg.hand_R
    na = stacks.arms.n
    q_arm = qb[:, :2, :na].reshape(T * 2, na)
    tol = config.tolerance_m**2
    run = None if E is None else np.asarray(E).reshape(T * 2) > 0.25 * tol  # (T * 2,)
    same = all(ChainStack([a]).n == na and ChainStack([a]).M == stacks.arms.M for a in model.body_chains[:2])
    if run is None or run.all() or not same:  # (arms of unequal widths: one padded stack)
        ref = wtask.solve(
            q_arm, stacks.arms.lower, stacks.arms.upper, q_reg=q_arm, lam=config.arm.lam,
            iterations=config.wrist.iterations, abs_tol=tol,
        )  # fmt: skip
        q_arm, accepted = guarded_accept(q_arm, ref.q, ref.cost0, ref.cost, config.wrist.eps)
    else:
        q_arm, accepted = _refine_rows(model, wtask, q_arm, np.flatnonzero(run), config)
    qb[:, :2, :na] = q_arm.reshape(T, 2, na)
    for b in range(4):
        n = int((idx[b] >= 0).sum())
        q[:, idx[b, :n]] = qb[:, b, :n]
    return SolveResult(q, accepted.reshape(T, 2) & tg.palm_valid)


def _refine_rows(
    model: RobotModel, wtask: PointTask, q_arm: np.ndarray, rows: np.ndarray, config: RetargetConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The wrist refinement of :func:`_refine_wrists` on the arm problems ``rows`` of ``wtask``
    only (stack element ``b`` is arm ``b % 2``), each arm's rows one single-chain solve (each LM
    problem is solved on its own: the same result as in the full stack). Returns ``q_arm (2T, n)``
    with the accepted refinements and ``accepted (2T,)``."""
    out, accepted = q_arm.copy(), np.zeros(len(q_arm), bool)
    for j in range(2):
        b = rows[rows % 2 == j]
        if not len(b):
            continue
        stack = ChainStack([model.body_chains[j]], repeat=len(b))
        sub = PointTask(
            stack, wtask.C[b], wtask.t[b], wtask.w[b], HAND, wtask.w_ori[b], wtask.R_target[b], wtask.free[b]
        )
        ref = sub.solve(
            q_arm[b], stack.lower, stack.upper, q_reg=q_arm[b], lam=config.arm.lam,
            iterations=config.wrist.iterations, abs_tol=config.tolerance_m**2,
        )  # fmt: skip
        out[b], accepted[b] = guarded_accept(q_arm[b], ref.q, ref.cost0, ref.cost, config.wrist.eps)
    return out, accepted


def give_way(
    model: RobotModel,
    tg: BodyTargets,
    q: np.ndarray,
    config: RetargetConfig,
    frames: np.ndarray,
    side: int,
    free: np.ndarray | None = None,
    q_start: np.ndarray | None = None,
    badness: np.ndarray | None = None,
    out_badness: np.ndarray | None = None,
    stack: ChainStack | None = None,
    tips: FingertipTargets | None = None,
    badness_parts: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The elbow gives way to the wrist and palm: re-solve arm ``side`` on ``frames (F,)`` with
    the elbow as a weak term (``config.give_way.elbow``) and the palm weighted as in the wrist
    stage, from the current solution; keep a new arm only where it lowers the worse of the wrist
    and palm errors relative to their thresholds (guarded, like the wrist stage).

    ``tips``: the fingertips join the task (one row each, weight ``config.give_way.tip``, on the
    points they are at in the hand frame, :func:`h2h.retarget.stages.arm.hand_axes_chain`) and
    the badness: where the palm cannot turn as far as the human's (a joint limit), the wrist then
    gives way to the fingertips within its own threshold instead of the fingertips missing theirs.
    A new arm is then also refused where it takes the wrist and palm, or the fingertips, from
    within their thresholds to beyond them (no chasing a fingertip the hand cannot reach).

    ``free (F, n)``: 1.0 for the arm's joints that may move (default all). ``q_start (F, n)``:
    start the solve there instead of the current solution (which it still has to beat).
    ``badness (F,)``: :func:`_arm_badness` of the current solution when already known;
    ``out_badness (F,)`` receives the badness after the give-way. ``stack``: a prebuilt
    ``ChainStack([arm], repeat=F)``. ``badness_parts``: with ``tips``, the wrist/palm and the
    fingertip badness ``(F,)`` of the current solution when already known (their maximum is
    ``badness``).

    Returns ``accepted (F,)``; ``q (T, J)`` is updated in place.
    """
    t = np.asarray(frames, np.int64)
    if len(t) == 0:
        return np.zeros(0, bool)
    joints, j = model.body_joints(side), side
    q0 = q[t][:, joints]  # (F, n)
    task = give_way_task(model, tg, t, side, config.give_way, tips, stack)
    stack = task.stack
    if free is not None:
        task.free = np.asarray(free, float)
    qs = q0 if q_start is None else np.clip(q_start, stack.lower, stack.upper)
    res = task.solve(
        qs, stack.lower, stack.upper, q_reg=qs, lam=config.arm.lam, iterations=config.body_iterations,
        abs_tol=config.tolerance_m**2,
    )  # fmt: skip
    if tips is None:
        bad_new = _arm_badness(stack, res.q, tg, t, j, config)
        bad_old = _arm_badness(stack, q0, tg, t, j, config) if badness is None else badness
        accepted = bad_new < bad_old - 1e-3
    else:  # and no error within its threshold goes beyond it (the wrist chasing an unreachable tip)
        old = badness_parts or _badness_parts(stack, q0, tg, t, j, config, tips)
        new = _badness_parts(stack, res.q, tg, t, j, config, tips)
        bad_old, bad_new = np.maximum(*old), np.maximum(*new)
        broken = ((old[0] <= 1.0) & (new[0] > 1.0)) | ((old[1] <= 1.0) & (new[1] > 1.0))
        accepted = (bad_new < bad_old - 1e-3) & ~broken
    rows = t[accepted]
    q[rows[:, None], joints[None]] = res.q[accepted]
    if out_badness is not None:
        out_badness[:] = np.where(accepted, bad_new, bad_old)
    return accepted


def give_way_task(
    model: RobotModel,
    tg: BodyTargets,
    t: np.ndarray,
    side: int,
    w: GiveWayWeights,
    tips: FingertipTargets | None = None,
    stack: ChainStack | None = None,
) -> PointTask:
    """The give-way task of arm ``side`` on frames ``t (F,)``: wrist (``w.wrist``), elbow as a
    weak term (``w.elbow``), palm orientation (``w.palm``) and, with ``tips``, the fingertips
    fixed in the hand frame (``w.tip``; on :func:`h2h.retarget.stages.arm.hand_axes_chain`).
    Frames without arm, palm or fingertip targets get zero weight on those rows. ``stack``: a
    prebuilt ``ChainStack([arm], repeat=F)`` (without ``tips`` only)."""
    arm, j = model.body_chains[side], side
    if tips is not None:
        stack = ChainStack([hand_axes_chain(arm)], repeat=len(t))
    stack = stack or ChainStack([arm], repeat=len(t))
    task = PointTask.empty(stack, rows=2 if tips is None else 7, ori_point=HAND)
    arm_ok = (tg.arm_valid[t, j] & tg.torso_valid[t]).astype(float)
    task.C[:, 0, WRIST] = 1.0
    task.C[:, 1, ELBOW] = 1.0
    task.t[:, 0] = np.where(np.isfinite(tg.wrist[t, j]), tg.wrist[t, j], 0.0)
    task.t[:, 1] = np.where(np.isfinite(tg.elbow[t, j]), tg.elbow[t, j], 0.0)
    task.w[:, 0] = w.wrist * arm_ok
    task.w[:, 1] = w.elbow * arm_ok
    if tips is not None:  # rows 2..6: the fingertips, fixed in the hand frame
        task.C[:, 2:7] = hand_point_coefficients(tips.tip_hand[t, j], len(arm.point_names))
        task.t[:, 2:7] = np.where(tips.valid[t, j, :, None], tips.target[t, j], 0.0)
        task.w[:, 2:7] = w.tip * tips.valid[t, j] * arm_ok[:, None]
    task.w_ori[:] = w.palm * tg.palm_valid[t, j] * arm_ok
    task.R_target[:] = tg.hand_R[t, j]
    return task


def _arm_badness(
    stack: ChainStack, qa: np.ndarray, tg: BodyTargets, t: np.ndarray, j: int, config: RetargetConfig,
    tips: FingertipTargets | None = None,
) -> np.ndarray:
    """The worse of wrist and palm error of arm ``j`` at ``qa (F, n)``, relative to the thresholds
    (compiled :func:`h2h.retarget.fast.arm_badness` when available); with ``tips``, the worst of
    those and the fingertip errors (torso frame, :func:`_tip_badness`)."""
    if tips is not None:
        return np.maximum(*_badness_parts(stack, qa, tg, t, j, config, tips))
    if fast.enabled() and stack.C == 1:
        return fast.arm_badness(
            np.ascontiguousarray(qa, dtype=float), stack.chain_T0, stack.chain_T1, stack.chain_T2,
            stack.chain_link, stack.chain_T_point, stack.chain_var, stack.chain_mult, stack.chain_off,
            np.ascontiguousarray(tg.wrist[t, j]), np.ascontiguousarray(tg.hand_R[t, j]),
            np.ascontiguousarray(tg.palm_valid[t, j]), WRIST, HAND,
            float(config.wrist_degraded_mm), float(config.orientation_degraded_deg),
        )  # fmt: skip
    return _arm_badness_numpy(stack, qa, tg, t, j, config)


def _badness_parts(
    stack: ChainStack, qa: np.ndarray, tg: BodyTargets, t: np.ndarray, j: int, config: RetargetConfig,
    tips: FingertipTargets,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_arm_badness` (wrist and palm) and :func:`_tip_badness` of arm ``j`` at ``qa (F, n)``,
    ``(F,)`` each, from one FK per frame where the kernels run
    (:func:`h2h.retarget.fast.arm_tip_badness`, bit for bit the same values)."""
    if fast.enabled() and stack.C == 1:
        c = np.ascontiguousarray
        return fast.arm_tip_badness(
            c(qa, dtype=float), stack.chain_T0, stack.chain_T1, stack.chain_T2, stack.chain_link,
            stack.chain_T_point, stack.chain_var, stack.chain_mult, stack.chain_off,
            c(tg.wrist[t, j]), c(tg.hand_R[t, j]), c(tg.palm_valid[t, j]), WRIST, HAND,
            float(config.wrist_degraded_mm), float(config.orientation_degraded_deg),
            c(tips.tip_hand[t, j]), c(tips.target[t, j]), c(tips.valid[t, j]),
            float(config.fingertip_degraded_mm),
        )  # fmt: skip
    return _arm_badness(stack, qa, tg, t, j, config), _tip_badness(stack, qa, t, j, config, tips)


def _tip_badness(
    stack: ChainStack, qa: np.ndarray, t: np.ndarray, j: int, config: RetargetConfig, tips: FingertipTargets
) -> np.ndarray:
    """``(F,)`` the worst fingertip error of arm ``j`` at ``qa (F, n)`` (torso frame: the hand
    pose carries the fingertips ``tips.tip_hand``), relative to ``config.fingertip_degraded_mm``
    (numpy; :func:`_badness_parts` computes it with the wrist and palm part in one kernel)."""
    fk = stack.fk(qa)
    got = fk.pos[:, HAND, None] + np.einsum("fab,fkb->fka", fk.rot[:, HAND], tips.tip_hand[t, j])
    err = np.linalg.norm(got - tips.target[t, j], axis=-1) * 1e3 / config.fingertip_degraded_mm
    return np.where(tips.valid[t, j], err, 0.0).max(axis=1)


def fingertip_targets(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, stacks: _Stacks, tips: np.ndarray | None = None
) -> FingertipTargets:
    """The robot's fingertips at ``q``'s hand joints, in their hand frames, and their torso-frame
    targets (the hand-frame targets carried by the wrist and palm targets, as the status measures
    them in :func:`compute_diagnostics`). ``tips (T, 2, 5, 3)``: the fingertips at ``q`` when the
    solve already has them (:attr:`SolveResult.tips`, the same values), else FK."""
    if tips is None:
        tips = _fingertips_hand(model, q, stacks.hand)
    want, valid = fingertip_targets_torso(model, tg)
    return FingertipTargets(tips, np.where(valid[..., None], want, 0.0), valid)


def _fingertips_hand(model: RobotModel, q: np.ndarray, hand: ChainStack) -> np.ndarray:
    """``(T, 2, 5, 3)`` the robot's fingertips at ``q``'s hand joints in their hand root frames
    (``hand``: the ten finger chains, left then right, repeated ``T`` times: ``_Stacks.hand``)."""
    T = q.shape[0]
    qh = np.stack([model.hand_q(q, j) for j in range(2)], axis=1).reshape(T * 10, -1)
    return hand.point_positions(qh, model.hands[0].tip_point).reshape(T, 2, 5, 3)


def fingertip_targets_torso(model: RobotModel, tg: BodyTargets) -> tuple[np.ndarray, np.ndarray]:
    """``(T, 2, 5, 3)`` the fingertip targets in the torso frame (the hand-frame targets carried
    by the wrist and palm targets) and ``(T, 2, 5)`` where they are defined."""
    w_r = np.stack([hm.wrist_pos for hm in model.hands])  # (2, 3)
    tip_t = np.stack([h.tip for h in tg.hands], axis=1)  # (T, 2, 5, 3) hand root frame
    x = tip_t - w_r[None, :, None]  # (T, 2, 5, 3) from the robot wrist point
    if fast.enabled():  # = the einsum below, bit for bit
        want = fast.carry_points(np.ascontiguousarray(tg.wrist), np.ascontiguousarray(tg.hand_R), x)
    else:
        want = tg.wrist[:, :, None] + np.einsum("tjab,tjfb->tjfa", tg.hand_R, x)
    valid = np.stack([h.valid for h in tg.hands], axis=1) & (tg.arm_valid & tg.palm_valid)[:, :, None]
    return want, valid


def _arm_badness_numpy(
    stack: ChainStack, qa: np.ndarray, tg: BodyTargets, t: np.ndarray, j: int, config: RetargetConfig
) -> np.ndarray:
    """:func:`_arm_badness` on the numpy reference path."""
    fk = stack.fk_numpy(qa)
    we = np.linalg.norm(fk.pos[:, WRIST] - tg.wrist[t, j], axis=-1) * 1e3 / config.wrist_degraded_mm
    pe = _rot_err_deg(fk.rot[:, HAND], tg.hand_R[t, j]) / config.orientation_degraded_deg
    return np.maximum(we, np.where(tg.palm_valid[t, j], pe, 0.0))


def _give_way(
    model: RobotModel,
    tg: BodyTargets,
    q: np.ndarray,
    config: RetargetConfig,
    stacks: list[ChainStack] | None = None,
    tips: FingertipTargets | None = None,
    badness: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`give_way` on the frames whose arm misses the wrist or palm (or, with ``tips``, a
    fingertip) by over ``config.give_way.trigger`` of its threshold. ``stacks``: per arm, a
    prebuilt ``ChainStack([arm], repeat=T)`` (streaming reuses them). ``badness (T, 2)``: the
    arms' :func:`_arm_badness` at ``q`` when already known (without ``tips``).

    Returns ``badness (T, 2)``: :func:`_arm_badness` of each arm after the give-way."""
    T = q.shape[0]
    if badness is not None and not (badness > config.give_way.trigger).any():
        return badness.copy()  # no arm triggers the give-way
    every = np.arange(T)
    out = np.empty((T, 2))
    for j in range(2):
        stack = stacks[j] if stacks is not None else ChainStack([model.body_chains[j]], repeat=T)
        qa = q[:, model.body_joints(j)]
        parts = None
        if badness is not None:
            bad = badness[:, j].copy()
        elif tips is None:
            bad = _arm_badness(stack, qa, tg, every, j, config)
        else:  # = _arm_badness(..., tips), its two parts kept for the give-way's refusal rule
            parts = _badness_parts(stack, qa, tg, every, j, config, tips)
            bad = np.maximum(*parts)
        frames = np.flatnonzero((bad > config.give_way.trigger) & tg.arm_valid[:, j] & tg.torso_valid)
        if len(frames):
            sub = bad[frames]
            fstack = stack if stacks is not None and len(frames) == T else None
            sub_parts = None if parts is None else (parts[0][frames], parts[1][frames])
            give_way(
                model, tg, q, config, frames, j, badness=sub, out_badness=sub, stack=fstack, tips=tips,
                badness_parts=sub_parts,
            )  # fmt: skip
            bad[frames] = sub
        out[:, j] = bad
    return out


# --- diagnostics -----------------------------------------------------------------------------
def _rot_err_deg(R: np.ndarray, R_t: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(so3_log(np.swapaxes(R, -1, -2) @ R_t), axis=-1))


def compute_diagnostics(
    model: RobotModel, q: np.ndarray, tg: BodyTargets, stacks: _Stacks
) -> dict[str, np.ndarray]:
    """FK of final ``q (T, J)`` against the calibrated targets (NaN where a target is missing).

    Runs the compiled :func:`h2h.retarget.fast.diagnostics_kernel` when available;
    :func:`compute_diagnostics_numpy` is the reference.
    """

    if not model.has_neck:  # the head is not followed: no head residual to report
        tg = tg._replace(head_valid=np.zeros_like(tg.head_valid))
    if not fast.enabled():
        return compute_diagnostics_numpy(model, q, tg, stacks)
    h, b = stacks.hand, stacks.body
    tip, tip_hand, wrist, elbow, palm, head, torso = fast.diagnostics_kernel(
        np.ascontiguousarray(q, dtype=float), model.hand_index, model.body_index,
        h.chain_T0, h.chain_T1, h.chain_T2, h.chain_link, h.chain_T_point,
        h.chain_var, h.chain_mult, h.chain_off,
        b.chain_T0, b.chain_T1, b.chain_T2, b.chain_link, b.chain_T_point,
        b.chain_var, b.chain_mult, b.chain_off,
        np.stack([x.tip for x in tg.hands], axis=1), np.stack([x.valid for x in tg.hands], axis=1),
        tg.wrist, tg.elbow, tg.hand_R, tg.head_R, tg.torso_R,
        tg.arm_valid, tg.palm_valid, tg.head_valid, tg.torso_valid,
        model.hands[0].tip_point, WRIST, ELBOW, HAND, model.hand_kernel_arrays[2],
    )  # fmt: skip
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return {
        "fingertip_error_mm": f32(tip),
        "fingertip_hand_error_mm": f32(tip_hand),
        "wrist_error_mm": f32(wrist),
        "palm_orientation_error_deg": f32(palm),
        "elbow_error_mm": f32(elbow),
        "head_orientation_error_deg": f32(head),
        "torso_orientation_error_deg": f32(torso),
    }


def _stream_diagnostics(
    model: RobotModel,
    g,  # noqa: ANN001 - h2h.retarget.guard.GuardResult of the emitted frame
    q_smooth: np.ndarray,
    tg: BodyTargets,
    accepted: np.ndarray,
    stacks: _Stacks,
    config: RetargetConfig,
    skeleton_status: str,
) -> tuple[dict[str, np.ndarray], bool]:
    """The streamed frame's diagnostics (:func:`compute_diagnostics` of the guarded ``g.q`` plus
    the guard's masks and correction) in one compiled call
    (:func:`h2h.retarget.fast.stream_diagnostics_kernel`), and whether :func:`frame_status` has
    certainly nothing to mark (every part has its keypoints, the skeleton frame is ok and every
    error is clear of its threshold); ``False`` means "run :func:`frame_status`"."""
    h, b = stacks.hand, stacks.body
    h0, h1 = tg.hands
    flags_ok = bool(
        skeleton_status == "ok" and tg.torso_valid[0] and tg.arm_valid[0].all() and tg.root_from_hips[0]
        and h0.valid.all() and h1.valid.all() and (tg.head_valid[0] or not model.has_neck)
    )  # fmt: skip
    head_valid = tg.head_valid if model.has_neck else np.zeros_like(tg.head_valid)
    tip, tip_hand, wrist, palm, elbow, head, torso, corr, clean = fast.stream_diagnostics_kernel(
        g.q[None], q_smooth, model.hand_index, model.body_index,
        h.chain_T0, h.chain_T1, h.chain_T2, h.chain_link, h.chain_T_point, h.chain_var, h.chain_mult,
        h.chain_off, b.chain_T0, b.chain_T1, b.chain_T2, b.chain_link, b.chain_T_point, b.chain_var,
        b.chain_mult, b.chain_off, (h0.tip, h1.tip), (h0.valid, h1.valid), tg.wrist, tg.elbow, tg.hand_R,
        tg.head_R, tg.torso_R, tg.arm_valid, tg.palm_valid, head_valid, tg.torso_valid,
        model.hands[0].tip_point, WRIST, ELBOW, HAND, model.hand_kernel_arrays[2], flags_ok,
        float(config.wrist_degraded_mm), float(config.fingertip_degraded_mm),
        float(config.orientation_degraded_deg), float(config.guard_degraded_rad),
    )  # fmt: skip
    diag = {
        "fingertip_error_mm": tip,
        "fingertip_hand_error_mm": tip_hand,
        "wrist_error_mm": wrist,
        "palm_orientation_error_deg": palm,
        "elbow_error_mm": elbow,
        "head_orientation_error_deg": head,
        "torso_orientation_error_deg": torso,
        "limit_active": g.limit_active[None],
        "velocity_clamped": g.velocity_clamped[None],
        "acceleration_clamped": g.acceleration_clamped[None],
        "wrist_refine_accepted": accepted,
        "guard_correction_rad": corr,
    }
    return diag, bool(clean)


def _stream_diagnostics_numpy(
    model: RobotModel,
    g,  # noqa: ANN001 - h2h.retarget.guard.GuardResult of the emitted frame
    q_smooth: np.ndarray,
    tg: BodyTargets,
    accepted: np.ndarray,
    stacks: _Stacks,
) -> dict[str, np.ndarray]:
    """The diagnostics of :func:`_stream_diagnostics`, from :func:`compute_diagnostics`."""
    diag = compute_diagnostics(model, g.q[None], tg, stacks)
    diag.update(
        limit_active=g.limit_active[None],
        velocity_clamped=g.velocity_clamped[None],
        acceleration_clamped=g.acceleration_clamped[None],
        wrist_refine_accepted=accepted,
        guard_correction_rad=np.abs(g.q - q_smooth)[None].astype(np.float32),
    )
    return diag


def compute_diagnostics_numpy(
    model: RobotModel, q: np.ndarray, tg: BodyTargets, stacks: _Stacks
) -> dict[str, np.ndarray]:
    """:func:`compute_diagnostics` on the pure-numpy reference path."""
    T = q.shape[0]
    ft = fingertip_targets(model, tg, q, stacks)
    tip_t = np.stack([h.tip for h in tg.hands], axis=1)
    tip_v = np.stack([h.valid for h in tg.hands], axis=1)
    tip_hand = np.where(tip_v, np.linalg.norm(ft.tip_hand - tip_t, axis=-1) * 1e3, np.nan)
    idx = model.body_index
    qb = np.where(idx[None] >= 0, q[:, np.maximum(idx, 0)], 0.0).reshape(T * 4, idx.shape[1])
    fk = stacks.body.fk(qb)
    pos = fk.pos.reshape(T, 4, -1, 3)
    rot = fk.rot.reshape(T, 4, -1, 3, 3)
    # fingertips in the torso frame: the hand-frame target carried by the wrist and palm targets
    got = pos[:, :2, None, HAND] + np.einsum("tjab,tjfb->tjfa", rot[:, :2, HAND], ft.tip_hand)
    tip_err = np.where(ft.valid, np.linalg.norm(got - ft.target, axis=-1) * 1e3, np.nan)
    wrist = np.where(tg.arm_valid, np.linalg.norm(pos[:, :2, WRIST] - tg.wrist, axis=-1) * 1e3, np.nan)
    elbow = np.where(tg.arm_valid, np.linalg.norm(pos[:, :2, ELBOW] - tg.elbow, axis=-1) * 1e3, np.nan)
    palm = np.where(tg.palm_valid, _rot_err_deg(rot[:, :2, HAND], tg.hand_R), np.nan)
    head = np.where(tg.head_valid, _rot_err_deg(rot[:, 2, 0], tg.head_R), np.nan)
    torso = np.where(tg.torso_valid, _rot_err_deg(rot[:, 3, 0], tg.torso_R), np.nan)
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return {
        "fingertip_error_mm": f32(tip_err),
        "fingertip_hand_error_mm": f32(tip_hand),
        "wrist_error_mm": f32(wrist),
        "palm_orientation_error_deg": f32(palm),
        "elbow_error_mm": f32(elbow),
        "head_orientation_error_deg": f32(head),
        "torso_orientation_error_deg": f32(torso),
    }


#: Human limb and finger motion lies below this band [Hz] (voluntary movement; physiological
#: tremor, 8-12 Hz, moves a fingertip by about a millimetre). A target farther than a status
#: threshold from its own zero-phase low-pass at this cutoff departs from every human trajectory
#: through it by more than the threshold: recovery noise, which no label can meet without
#: tracking the noise (:func:`target_jitter_mm`; "target_jitter").
HUMAN_MOTION_BAND_HZ: float = 10.0

#: Why a frame is not ok: reason code -> what it means. ``Labels.reason_codes`` holds the codes of
#: each frame (comma-separated), and the clip verdict counts frames per code.
REASONS: dict[str, str] = {
    "skeleton_failed": "the skeleton frame failed (no usable keypoints)",
    "no_torso": "shoulders missing: no torso frame",
    "keypoints_missing": "a part's keypoints are missing (its joints hold the previous solution)",
    "skeleton_partial": "the skeleton frame is partial, or the hips are missing (chest used as root)",
    "target_jitter": "the target itself jumps faster than human motion (recovery noise): it lies farther "
    f"than the threshold from its own {HUMAN_MOTION_BAND_HZ:g} Hz zero-phase low-pass",
    "reach": "a target lies beyond the robot's reach and the per-frame IK misses it too (a fingertip "
    "target: farther than the fingertip threshold from everything its finger can reach with the hand "
    "at its target pose, given the finger's joint ranges and mimic rules)",
    "joint_limits": "off target with the IK solution at a joint limit",
    "solver": "off target on a reachable target, no joint at a limit (IK local minimum)",
    "rate_limits": "the IK solution is on target but moves faster than the robot's velocity/acceleration "
    "bounds; smoothing and the guard moved it off",
    "guard": "the guard moved a joint by more than guard_degraded_rad",
}

_CAUSE_TEXT = {
    "target_jitter": f"target jitters beyond human motion (recovery noise, > {HUMAN_MOTION_BAND_HZ:g} Hz)",
    "reach": "target unreachable (beyond the robot's reach)",
    "joint_limits": "off target at a joint limit",
    "solver": "off target on a reachable target (IK local minimum)",
    "rate_limits": "off target by the rate bounds (IK on target; smoothing/guard lag)",
}


class _Causes(NamedTuple):
    """Inputs for attributing a task-space error to its cause (``(T, 2)`` per arm, bools)."""

    raw: dict[str, np.ndarray]  # diagnostics of the raw IK solution (before smoothing and guard)
    at_limit: np.ndarray  # some arm joint of the raw solution is at a position limit
    wrist_out_of_reach: np.ndarray
    tip_out_of_reach: np.ndarray  # (T, 2, 5) the target is beyond the finger's reachable set
    wrist_jitter: np.ndarray | None = None  # (T, 2) the target jitters beyond human motion
    tip_jitter: np.ndarray | None = None  # (T, 2) some fingertip target does
    tip_reach_mm: np.ndarray | None = None  # (T, 2, 5) its distance from that set (NaN: not asked)


def target_jitter_mm(
    x: np.ndarray, valid: np.ndarray, fps: float, cutoff_hz: float = HUMAN_MOTION_BAND_HZ
) -> np.ndarray:
    """``(T, ...)`` distance [mm] of each target point ``x (T, ..., 3)`` [m] from its own
    zero-phase low-pass at ``cutoff_hz``: a Gaussian, -3 dB at ``cutoff_hz``, so without overshoot
    (a step is flagged at its edges only, a steady target never). Invalid frames are bridged
    linearly for the filter and read 0; all zeros where ``cutoff_hz`` is at or above Nyquist (no
    evidence either way)."""
    T = len(x)
    flat = np.asarray(x, float).reshape(T, -1, 3)  # (T, P, 3)
    ok = np.asarray(valid, bool).reshape(T, -1) & np.isfinite(flat).all(-1)  # (T, P)
    if cutoff_hz >= 0.5 * fps or T < 3:
        return np.zeros(np.shape(valid))
    t = np.arange(T)
    filled = np.zeros_like(flat)
    for p in np.flatnonzero(ok.sum(0) >= 2):
        for k in range(3):
            filled[:, p, k] = np.interp(t, t[ok[:, p]], flat[ok[:, p], p, k])
    kernel = _gaussian_kernel(cutoff_hz / fps)
    r = len(kernel) // 2
    n = min(r, T - 1)  # odd reflection about the end frames (a moving target stays on its line)
    head = 2 * filled[:1] - filled[n:0:-1]
    tail = 2 * filled[-1:] - filled[-2 : -n - 2 : -1]
    head = np.concatenate([np.repeat(head[:1], r - n, 0), head])
    tail = np.concatenate([tail, np.repeat(tail[-1:], r - n, 0)])
    padded = np.concatenate([head, filled, tail])
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * r + 1, axis=0)  # (T, P, 3, 2r + 1)
    low = np.einsum("tpkw,w->tpk", windows, kernel)
    out = np.where(ok, np.linalg.norm(filled - low, axis=-1) * 1e3, 0.0)
    return out.reshape(np.shape(valid))


def _gaussian_kernel(f_cycles: float) -> np.ndarray:
    """The sampled, normalized Gaussian kernel whose (discrete) gain is ``1 / sqrt(2)`` at
    ``f_cycles`` [cycles per frame, < 0.5] (its width found by bisection)."""

    def kernel(sigma: float) -> np.ndarray:
        r = max(int(np.ceil(4.0 * sigma)), 1)
        k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
        return k / k.sum()

    def gain(k: np.ndarray) -> float:
        n = np.arange(len(k)) - len(k) // 2
        return float(np.sum(k * np.cos(2.0 * np.pi * f_cycles * n)))

    lo, hi = 0.05, 50.0  # [frames]: the gain falls as sigma grows
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gain(kernel(mid)) > 1.0 / np.sqrt(2.0) else (lo, mid)
    return kernel(0.5 * (lo + hi))


def _jitter(
    model: RobotModel, tg: BodyTargets, fps: float, config: RetargetConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``(T, 2)`` wrist and ``(T, 2)`` fingertip targets (torso frame, as the status measures
    them) that lie farther than their thresholds from their own human-band low-pass."""
    wrist = target_jitter_mm(tg.wrist, tg.arm_valid & tg.torso_valid[:, None], fps)
    tip_target, tip_valid = fingertip_targets_torso(model, tg)
    tips = target_jitter_mm(tip_target, tip_valid, fps)
    return wrist > config.wrist_degraded_mm, (tips > config.fingertip_degraded_mm).any(-1)


def _cause_inputs(
    model: RobotModel, q_raw: np.ndarray, tg: BodyTargets, stacks: _Stacks, frames: np.ndarray | None = None,
    fps: float | None = None, config: RetargetConfig | None = None, tips_off: np.ndarray | None = None,
) -> _Causes:
    """The raw solution's diagnostics, its joint limits and the targets' reach. ``frames``: the
    only frames whose causes are read (the off-target ones); the raw diagnostics of the others are
    NaN (not computed: they are FK of the whole clip again). With ``fps`` and ``config`` (offline:
    the whole clip is known), also the targets that jitter beyond human motion (:func:`_jitter`).

    A fingertip target is out of reach where it lies farther than the fingertip threshold
    (``config``'s, else :data:`FINGERTIP_DEGRADED_MM`) from everything its finger can reach with
    the hand where the wrist and palm targets put it (:func:`h2h.retarget.workspace.fingertip_reach_mm`:
    the finger's joint ranges and mimic rules), asked only of the fingertips ``tips_off (T, 2, 5)``
    (those whose final error is over the threshold; all of ``frames`` when None)."""
    if frames is None:
        raw = compute_diagnostics(model, q_raw, tg, stacks)
    else:
        sub = BodyTargets(*(_take(a, frames) for a in tg))
        sub_stacks = stacks if fast.enabled() else _Stacks(model, len(frames))  # numpy path: sized stacks
        raw_sub = compute_diagnostics(model, q_raw[frames], sub, sub_stacks)
        raw = {}
        for k, v in raw_sub.items():
            raw[k] = np.full((len(q_raw),) + v.shape[1:], np.nan, v.dtype)
            raw[k][frames] = v
    lim = at_position_limit(q_raw, model.lower, model.upper)  # (T, J)
    at_limit = np.stack(
        [lim[:, model.body_joints(j)].any(1) | lim[:, model.hand_joints(j)].any(1) for j in range(2)], 1
    )
    with np.errstate(invalid="ignore"):
        d = np.linalg.norm(tg.wrist - model.shoulder_pos, axis=-1)  # (T, 2)
        wrist_far = d > model.arm_length_m
    reach = _tip_reach_mm(model, tg, frames, tips_off)
    thr = config.fingertip_degraded_mm if config is not None else FINGERTIP_DEGRADED_MM
    with np.errstate(invalid="ignore"):  # NaN (not asked) compares False
        tip_far = reach > thr
    jitter = _jitter(model, tg, fps, config) if fps is not None and config is not None else (None, None)
    return _Causes(raw, at_limit, wrist_far, tip_far, *jitter, reach)


def _tip_reach_mm(
    model: RobotModel, tg: BodyTargets, frames: np.ndarray | None, tips_off: np.ndarray | None
) -> np.ndarray:
    """``(T, 2, 5)`` :func:`h2h.retarget.workspace.fingertip_reach_mm` of the fingertip targets of
    ``frames`` (all when None) where ``tips_off`` (all where None) and the finger has a target;
    NaN elsewhere."""
    T = len(tg.wrist)
    out = np.full((T, 2, 5), np.nan)
    rows = np.arange(T) if frames is None else np.asarray(frames)
    for j, hm in enumerate(model.hands):
        ask = tg.hands[j].valid[rows]  # (F, 5)
        if tips_off is not None:
            ask = ask & tips_off[rows, j]
        r = rows[ask.any(1)]
        if r.size:
            tip = np.where(ask[ask.any(1), :, None], tg.hands[j].tip[r], np.nan)  # (R, 5, 3) hand root frame
            out[r, j] = fingertip_reach_mm(hm, tip)
    return out


def _off_target(diag: dict[str, np.ndarray], config: RetargetConfig) -> np.ndarray:
    """``(T,)`` some wrist, fingertip or palm error is over its threshold."""
    with np.errstate(invalid="ignore"):  # NaN (no target) compares False
        return (
            (diag["wrist_error_mm"] > config.wrist_degraded_mm).any(1)
            | (diag["fingertip_error_mm"] > config.fingertip_degraded_mm).any((1, 2))
            | (diag["palm_orientation_error_deg"] > config.orientation_degraded_deg).any(1)
        )


def _tips_off(diag: dict[str, np.ndarray], config: RetargetConfig) -> np.ndarray:
    """``(T, 2, 5)`` the fingertips whose final error is over the threshold."""
    with np.errstate(invalid="ignore"):  # NaN (no target) compares False
        return diag["fingertip_error_mm"] > config.fingertip_degraded_mm


def _cause(bad: np.ndarray, raw_bad: np.ndarray, at_limit: np.ndarray, far: np.ndarray) -> np.ndarray:
    """Cause code per frame where ``bad`` (the final error is over its threshold), from the
    evidence of that frame: ``far`` alone is not "reach" (a fingertip target a few percent beyond
    the robot's finger can still be met within its threshold); it is where the per-frame IK also
    misses (``raw_bad``). Where the per-frame IK is on target, the target was reachable and the
    rate bounds (smoothing, projection, guard) moved the frame off: "rate_limits". A target that
    jitters beyond human motion gets "target_jitter" besides (:func:`frame_status`)."""
    return np.select(
        [far & raw_bad, raw_bad & at_limit, raw_bad], ["reach", "joint_limits", "solver"], "rate_limits"
    )


def _all_clean(
    diag: dict[str, np.ndarray], tg: BodyTargets, skel_status: np.ndarray, config: RetargetConfig,
    has_neck: bool, off_target: np.ndarray | None = None,
) -> bool:
    """No frame meets any condition :func:`frame_status` marks (a superset of them: ``False``
    only means "run the full attribution"). ``off_target``: :func:`_off_target` when known."""
    if not (np.all(skel_status == "ok") and tg.torso_valid.all() and tg.arm_valid.all()):
        return False
    if not (tg.root_from_hips.all() and all(h.valid.all() for h in tg.hands)):
        return False
    if has_neck and not tg.head_valid.all():
        return False
    if (_off_target(diag, config) if off_target is None else off_target).any():
        return False
    corr = diag.get("guard_correction_rad")
    if corr is not None and (corr > config.guard_degraded_rad).any():
        return False
    vel, acc = diag.get("velocity_clamped"), diag.get("acceleration_clamped")
    if corr is None and vel is not None and acc is not None and (vel.any() or acc.any()):
        return False
    level = diag.get("smoothing_level")
    return not (level is not None and config.smooth_min_cutoff_hz > 0 and level.size
                and (level >= config.smooth_steps - 1 - 1e-6).any())  # fmt: skip


def frame_status(
    diag: dict[str, np.ndarray],
    tg: BodyTargets,
    skel_status: np.ndarray,
    config: RetargetConfig,
    causes: _Causes | None = None,
    has_neck: bool = True,
    off_target: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``ok | degraded | failed``, the reason and the reason codes (:data:`REASONS`) per frame.
    ``off_target (T,)``: :func:`_off_target` of ``diag`` when the caller has it already.

    A wrist, fingertip or palm error over its threshold is attributed to its cause from
    ``causes`` (the raw IK solution's errors, its joint limits and the targets' reach): the
    target is out of reach, the raw solution is off target at a joint limit, off target on a
    reachable target (solver), or on target and moved off by smoothing and the guard (rate
    limits). Where, besides, the target itself lies farther than the threshold from its own
    human-band low-pass (``causes.wrist_jitter`` / ``tip_jitter``, offline only), the frame also
    gets "target_jitter": the target is recovery noise, which no label meets without tracking
    the noise. Without ``causes`` such frames are attributed to the solver. A robot without a
    neck (``has_neck`` False) does not follow the head.

    The guard degrades a frame only where ``guard_correction_rad > config.guard_degraded_rad``
    on a joint not at a position limit: with a velocity clamp on that frame ("velocity bound
    active"), an acceleration clamp ("acceleration bound active"), or neither (the guard is still
    catching up after an earlier clamp).
    """
    T = len(skel_status)
    if _all_clean(diag, tg, skel_status, config, has_neck, off_target):  # nothing to mark (streaming, mostly)
        return np.full(T, "ok"), np.full(T, "", dtype=str), np.full(T, "", dtype=str)
    return _frame_status_marked(diag, tg, skel_status, config, causes, has_neck)


def _jitter_of(causes: _Causes | None, j: int, T: int) -> tuple[np.ndarray, np.ndarray]:
    """Arm ``j``'s ``(T,)`` wrist and fingertip target-jitter masks (all False where not known)."""
    if causes is None or causes.wrist_jitter is None:
        return np.zeros(T, bool), np.zeros(T, bool)
    return causes.wrist_jitter[:, j], causes.tip_jitter[:, j]


def _frame_status_marked(
    diag: dict[str, np.ndarray],
    tg: BodyTargets,
    skel_status: np.ndarray,
    config: RetargetConfig,
    causes: _Causes | None,
    has_neck: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`frame_status`: every condition marked, frame by frame."""
    T = len(skel_status)
    status = np.full(T, "ok", dtype=object)
    reasons: list[list[str]] = [[] for _ in range(T)]
    codes: list[list[str]] = [[] for _ in range(T)]

    def mark(mask: np.ndarray, why, code, level: str = "degraded") -> None:  # noqa: ANN001
        """``why``/``code``: a string, or ``(T,)`` arrays of them (per frame)."""
        if not mask.any():
            return
        for t in np.flatnonzero(mask):
            reasons[t].append(why if isinstance(why, str) else str(why[t]))
            c = code if isinstance(code, str) else str(code[t])
            if c not in codes[t]:
                codes[t].append(c)
            if level == "failed" or status[t] == "ok":
                status[t] = level

    def task(
        mask: np.ndarray, what: str, raw_bad: np.ndarray, j: int, far: np.ndarray, jitter: np.ndarray,
        detail: np.ndarray,
    ) -> None:
        """``detail (T,)``: what is out of reach, said where the cause is reach."""
        if not mask.any():
            return
        if causes is None:
            code = np.full(T, "solver", dtype=object)
        else:
            code = _cause(mask, raw_bad, causes.at_limit[:, j], far)
        why = np.array([f"{what}: {_CAUSE_TEXT[c]}" for c in code], dtype=object)
        named = (code == "reach") & (detail != "")
        why[named] = f"{what}: target unreachable (" + detail[named] + ")"
        mark(mask, why, code)  # and where the target itself is recovery noise, say so too
        mark(mask & jitter, f"{what}: {_CAUSE_TEXT['target_jitter']}", "target_jitter")

    failed = (skel_status == "failed") | ~tg.torso_valid
    mark(skel_status == "failed", "skeleton frame failed", "skeleton_failed", "failed")
    no_torso = ~tg.torso_valid & (skel_status != "failed")
    mark(no_torso, "shoulders missing: no torso frame", "no_torso", "failed")
    ok = ~failed
    none = np.zeros(T, bool)
    raw = causes.raw if causes is not None else {}
    for j, s in enumerate(SIDES):
        mark(ok & ~tg.arm_valid[:, j], f"{s} arm keypoints missing (holding previous)", "keypoints_missing")
        mark(
            ok & ~tg.hands[j].valid.all(axis=1),
            f"{s} hand keypoints missing (holding previous)",
            "keypoints_missing",
        )
        jit = _jitter_of(causes, j, T)
        w = diag["wrist_error_mm"][:, j]  # NaN (no target) compares False
        thr = config.wrist_degraded_mm
        wr = raw.get("wrist_error_mm")
        w_far = causes.wrist_out_of_reach[:, j] if causes is not None else none
        task(
            ok & (w > thr),
            f"{s} wrist target off by > {thr:g} mm",
            (wr[:, j] > thr) if wr is not None else np.ones(T, bool),
            j,
            w_far,
            jit[0],
            np.full(T, "", dtype=object),
        )
        thr = config.fingertip_degraded_mm
        ft = np.fmax.reduce(diag["fingertip_error_mm"][:, j], axis=1)  # NaN-ignoring max
        fr = raw.get("fingertip_error_mm")
        tip_far = w_far | (causes.tip_out_of_reach[:, j].any(1) if causes is not None else none)
        task(
            ok & (ft > thr),
            f"{s} fingertip target off by > {thr:g} mm (torso frame)",
            (np.fmax.reduce(fr[:, j], axis=1) > thr) if fr is not None else np.ones(T, bool),
            j,
            tip_far,
            jit[1],
            _reach_detail(causes, j, ok & (ft > thr)),
        )
        thr = config.orientation_degraded_deg
        po = diag["palm_orientation_error_deg"][:, j]
        pr = raw.get("palm_orientation_error_deg")
        task(
            ok & (po > thr),
            f"{s} palm orientation off by > {thr:g} deg",
            (pr[:, j] > thr) if pr is not None else np.ones(T, bool),
            j,
            none,
            none,
            np.full(T, "", dtype=object),
        )
    if has_neck:  # a robot without a neck does not follow the head (RobotModel.notes)
        mark(ok & ~tg.head_valid, "head keypoints missing (holding previous)", "keypoints_missing")
    mark(ok & ~tg.root_from_hips, "hips missing: chest used as root", "skeleton_partial")
    mark(ok & (skel_status == "partial"), "skeleton frame partial", "skeleton_partial")
    vel, acc = diag.get("velocity_clamped"), diag.get("acceleration_clamped")
    corr = diag.get("guard_correction_rad")
    if vel is not None and acc is not None:
        # degraded only where the guard materially changed the solution (see RetargetConfig):
        # a rate clamp whose accumulated correction exceeds the tolerance, on the clamped frame
        # or the frames after it while the guard catches up (position-limit clips excluded)
        if corr is None:
            big = np.ones(vel.shape, bool)
        else:
            big = (corr > config.guard_degraded_rad) & ~diag.get("limit_active", np.zeros_like(vel))
        tol = f"{np.degrees(config.guard_degraded_rad):.3g} deg"
        v_hit, a_hit = (big & vel).any(axis=1), (big & acc & ~vel).any(axis=1)
        mark(ok & v_hit, f"velocity bound active (moved a joint by > {tol})", "guard")
        mark(ok & a_hit, f"acceleration bound active (moved a joint by > {tol})", "guard")
        if corr is not None:
            lag = big.any(axis=1) & ~v_hit & ~a_hit
            mark(ok & lag, f"guard catching up after a rate clamp (joint off by > {tol})", "guard")
    level = diag.get("smoothing_level")
    if level is not None and config.smooth_min_cutoff_hz > 0:
        at_floor = (level >= config.smooth_steps - 1 - 1e-6).any(axis=1)
        mark(
            ok & at_floor,
            f"velocity/acceleration bound active (smoothed down to {config.smooth_min_cutoff_hz:g} Hz)",
            "rate_limits",
        )
    return (
        status.astype(str),
        np.array(["; ".join(r) for r in reasons], dtype=str),
        np.array([",".join(c) for c in codes], dtype=str),
    )


def _reach_detail(causes: _Causes | None, j: int, mask: np.ndarray) -> np.ndarray:
    """``(T,)`` per frame of ``mask``, the fingers of hand ``j`` whose targets lie beyond their
    reach and by how much (``"index 23 mm, little 18 mm beyond the finger's reach"``), or ''."""
    out = np.full(len(mask), "", dtype=object)
    if causes is None or causes.tip_reach_mm is None:
        return out
    far = causes.tip_out_of_reach[:, j]  # (T, 5)
    for t in np.flatnonzero(mask & far.any(1)):
        parts = [f"{ROBOT_FINGERS[f]} {causes.tip_reach_mm[t, j, f]:.0f} mm" for f in np.flatnonzero(far[t])]
        out[t] = f"{', '.join(parts)} beyond the finger's reach"
    return out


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


def _interpolate_valid(
    model: RobotModel, idx: np.ndarray, q_c: np.ndarray, tg_c: BodyTargets, T: int
) -> np.ndarray:
    """``(T, J)`` warm starts from the coarse solutions ``q_c`` at frames ``idx``, each part
    interpolated over the coarse frames where that part had targets (a frame without them holds
    home or a guess, which must not pull its neighbours' warm starts)."""
    parts = [(model.hand_joints(j), tg_c.hands[j].valid.all(axis=1)) for j in range(2)]
    parts += [(model.body_joints(j), tg_c.arm_valid[:, j]) for j in range(2)]
    parts += [(model.body_joints(2), tg_c.head_valid), (model.body_joints(3), tg_c.torso_valid)]
    out = np.tile(model.home, (T, 1))
    t = np.arange(T)
    for cols, ok in parts:
        ok = ok & tg_c.torso_valid
        if not ok.any():
            continue
        for c in cols:
            out[:, c] = np.interp(t, idx[ok], q_c[ok, c])
    return out


def _take(a, idx: np.ndarray):  # noqa: ANN001, ANN202 - frames `idx` of a target field
    if isinstance(a, tuple):  # the per-side HandTargets
        return tuple(h.take(idx) for h in a)
    return a[idx]


def _model_of(emb) -> RobotModel:  # noqa: ANN001
    return emb if isinstance(emb, RobotModel) else RobotModel.from_embodiment(emb)


#: Solve -> re-measure passes of the arm scale of a robot whose keypoint bones depend on the posture
#: (:func:`_posture_arm_scale`).
ARM_SCALE_PASSES = 2
#: Frames (evenly spaced over the clip) those solves measure the arms at.
ARM_SCALE_FRAMES = 64


def _posture_arm_scale(
    model: RobotModel, positions: np.ndarray, valid: np.ndarray, calib: Calibration, config: RetargetConfig
) -> Calibration:
    """The estimated ``calib`` with the arm scale measured at the clip's postures.

    A fixed-point iteration ``s <- F(s)``: a cold solve of :data:`ARM_SCALE_FRAMES` frames spread
    over the clip with the scale ``s``, then :func:`h2h.retarget.calibration.refine_arm_scale`
    (the robot's bones at those postures against the human's over the same frames). A scale too
    long makes the solve straighten the wrist to reach, which lengthens the measured forearm, so
    ``F`` contracts only by ~0.4 per pass; after :data:`ARM_SCALE_PASSES` passes the three
    iterates are extrapolated (Aitken's delta-squared) where they converge monotonically (ratio of
    steps in ``(0, 0.8)``).
    G1 round trip, 70%-range motions, 300 frames, seeds 0-2, true left scale 1.06: 1.092/1.119/1.111
    (rest length) -> 1.0601/1.0603/1.0611 (right: 1.030/0.999/0.991 -> 0.9410/0.9400/0.9403, true
    0.94); the arm solve does not depend on the fingers, so the hands get one LM iteration.
    """
    T = len(positions)
    idx = np.unique(np.linspace(0, T - 1, min(T, ARM_SCALE_FRAMES)).round().astype(np.int64))
    P, V = positions[idx], valid[idx]
    hist = [np.asarray(calib.arm_scale, float)]
    for _ in range(ARM_SCALE_PASSES):
        tg = skeleton_targets(P, V, model, calib)
        if not tg.torso_valid.any():  # no body: nothing to measure the arms at
            return calib
        # the arm solve does not depend on the fingers: one hand iteration
        sol = solve_stages(
            model, tg, np.tile(model.home, (len(idx), 1)), config, _Stacks(model, len(idx)),
            1, config.body_iterations, warm=False, aperture=False,
        )  # fmt: skip
        # a frame without an arm target stays at home in the solve: not a posture of the clip
        calib = refine_arm_scale(P, V, model, calib, sol.q, tg.arm_valid & tg.torso_valid[:, None])
        hist.append(np.asarray(calib.arm_scale, float))
    if len(hist) < 3:
        return calib
    d1, d2 = hist[-2] - hist[-3], hist[-1] - hist[-2]
    r = np.divide(d2, d1, out=np.zeros_like(d2), where=d1 != 0)  # (2,) ratio of successive steps
    ok = (r > 0) & (r < 0.8)
    arm = np.where(ok, hist[-1] + np.where(ok, r / (1 - r), 0.0) * d2, hist[-1])
    arm = np.where((arm >= 0.2) & (arm <= 5.0), arm, hist[-1])  # refine_arm_scale's plausible range
    return replace(calib, arm_scale=arm)


def estimate_clip_calibration(
    positions_m: np.ndarray, valid: np.ndarray, model: RobotModel, config: RetargetConfig | None = None
) -> Calibration:
    """The calibration :func:`retarget_skeleton` estimates for a clip (``positions_m (T, K, 3)``,
    ``valid (T, K)``): :func:`h2h.retarget.calibration.estimate_calibration`, and for a robot whose
    keypoint bones depend on the posture (:attr:`RobotModel.arm_bones_rigid` False) the arm scale
    measured at the clip's postures (:func:`_posture_arm_scale`)."""
    calib = estimate_calibration(positions_m, valid, model)
    if model.arm_bones_rigid:
        return calib
    return _posture_arm_scale(model, positions_m, valid, calib, config or RetargetConfig())


def retarget_skeleton(
    skel, emb, config: RetargetConfig | None = None, objects=None, progress: FrameProgress | None = None,  # noqa: ANN001
) -> Labels:
    """Offline batch retargeting of a :class:`h2h.artifacts.Skeleton` to :class:`Labels`.

    Args:
        skel: the skeleton (validated on construction/load).
        emb: an :class:`h2h.embodiment.Embodiment` or a prebuilt :class:`RobotModel`.
        config: :class:`RetargetConfig`.
        objects: optional :class:`h2h.artifacts.objects.ObjectTrack` values in the skeleton's
            world frame: contact fingertips are moved onto their surfaces before the hand
            targets are built (:mod:`h2h.retarget.contact`; diagnostic ``contact_shift_mm
            (T, 2, 5)``). ``None`` changes nothing.
        progress: called with the frames done so far (monotone, ending at ``T``) as the stages
            finish (:mod:`h2h.retarget.progress`); it changes nothing in the result.

    Raises:
        RetargetError: no frame has a torso (shoulders) or a complete hand, or the calibration
            is implausible. A skeleton with hands and no torso in any frame is retargeted hand by
            hand (:func:`h2h.retarget.hand_only.retarget_hand_only`: the body holds home).
    """
    config = config or RetargetConfig()
    model = _model_of(emb)
    T = skel.num_frames
    if T == 0:
        raise RetargetError("skeleton has no frames (empty clip)")
    if tuple(skel.keypoint_names) != tuple(_keypoint_names()):
        raise RetargetError(
            "skeleton keypoint_names differ from h2h.artifacts.keypoints.KEYPOINT_NAMES; re-run `h2h recover`"
        )
    valid = skel.valid & (skel.frame_status != "failed")[:, None]
    calib = config.calibration or estimate_clip_calibration(skel.positions_m, valid, model, config)
    positions, shift = apply_contacts(skel.positions_m, skel.keypoint_names, objects)
    tg = skeleton_targets(positions, valid, model, calib)
    if not tg.torso_valid.any():  # no body at all: a hand-only source (DexYCB, MANO) or nothing
        return retarget_hand_only(skel, model, config, progress=progress)
    report = StageProgress(progress, T)
    report.stage("targets")
    stacks = _Stacks(model, T)
    stride = config.coarse_stride
    if stride > 1 and T >= 4 * stride:
        # coarse-to-fine: cold-solve every `stride`-th frame, interpolate, then warm-solve all frames
        # from the interpolated seeds (a few LM iterations instead of a full cold solve per frame)
        idx = np.arange(0, T, stride)
        if idx[-1] != T - 1:
            idx = np.append(idx, T - 1)
        tg_c = BodyTargets(*(_take(a, idx) for a in tg))
        sol_c = solve_stages(
            model,
            tg_c,
            np.tile(model.home, (len(idx), 1)),
            config,
            _Stacks(model, len(idx)),
            config.hand.iterations,
            config.body_iterations,
            warm=False,
            aperture=False,
            refine=False,
        )
        q_init = _interpolate_valid(model, idx, sol_c.q, tg_c, T)
        report.stage("seed")
        sol = solve_stages(
            model, tg, q_init, config, stacks, config.hand.iterations, config.body_iterations, warm=True
        )
    else:
        q_init = np.tile(model.home, (T, 1))
        sol = solve_stages(
            model, tg, q_init, config, stacks, config.hand.iterations, config.body_iterations, warm=False
        )
    report.stage("solve")
    q, tg_s, tips = _give_way_and_place(model, tg, sol.q, config, stacks, sol.tips)  # tg_s: later solves
    q_raw = np.clip(q, model.lower, model.upper)  # before hold-fill, smoothing and the guard
    ok = tg.torso_valid & (skel.frame_status != "failed")
    for j in range(2):
        _hold_fill(q, model.hand_joints(j), ok & tg.hands[j].valid.all(axis=1), model.home)
        _hold_fill(q, model.body_joints(j), ok & tg.arm_valid[:, j], model.home)
        # without a palm frame the wrist joints have no target: they hold too (not the seed's guess)
        wj = model.body_joints(j)[wrist_joints(model.body_chains[j])]
        _hold_fill(q, wj, ok & tg.palm_valid[:, j], model.home)
    _hold_fill(q, model.body_joints(2), ok & tg.head_valid, model.home)
    _hold_fill(q, model.body_joints(3), ok & tg.torso_valid, model.home)
    dt = float(np.median(np.diff(skel.timestamps_s))) if T > 1 else 1.0 / skel.fps
    q_smooth, extra = _make_feasible(q, 1.0 / dt, model, config)
    if config.rate_projection and config.give_way.enabled:
        for _ in range(config.give_way.rate_passes):
            q_smooth = _recover_rate_limited(model, tg_s, q_smooth, 1.0 / dt, config, extra, tips)
        if config.sequence.enabled:
            q_smooth = _sequence_passes(model, tg, tg_s, q_smooth, q, 1.0 / dt, config, extra, stacks, tips)
    q, lim, vel, acc = guard_clip(
        q_smooth, model.lower, model.upper, model.velocity_limit, model.acceleration_limit, dt
    )
    if "smoothing_level" in extra:  # the ladder: the rate bounds bound where its floor was needed
        floor = extra["smoothing_level"] >= config.smooth_steps - 1 - 1e-6
        vel |= floor
        acc |= floor
    report.stage("smooth")
    diag = compute_diagnostics(model, q, tg, stacks)
    diag.update(
        limit_active=lim,
        velocity_clamped=vel,
        acceleration_clamped=acc,
        wrist_refine_accepted=sol.wrist_accepted,
        guard_correction_rad=np.abs(q - q_smooth).astype(np.float32),
        **extra,
    )
    if objects:
        diag["contact_shift_mm"] = (shift[:, _TIP_INDEX] * 1e3).reshape(T, 2, 5).astype(np.float32)
    off_mask = _off_target(diag, config)
    off = np.flatnonzero(off_mask)
    causes = None
    if off.size:
        causes = _cause_inputs(model, q_raw, tg, stacks, off, 1.0 / dt, config, _tips_off(diag, config))
    status, reason, codes = frame_status(
        diag, tg, skel.frame_status, config, causes, model.has_neck, off_mask
    )
    labels = Labels(
        joint_names=model.action_order,
        timestamps_s=skel.timestamps_s,
        q=q,
        status=status,
        fps=skel.fps,
        robot=model.name,
        status_reason=reason,
        reason_codes=codes,
        thresholds=config.thresholds(),
        ego_frame_index=skel.ego_frame_index,
        diagnostics=diag,
        calibration=calib.to_arrays(),
        session_sha256=skel.session_sha256,  # labels stay bound to the session of their skeleton
    )
    report.stage("status")
    return labels


def _sequence_passes(
    model: RobotModel, tg: BodyTargets, tg_s: BodyTargets, q: np.ndarray, q_frame: np.ndarray, fps: float,
    config: RetargetConfig, extra: dict, stacks: _Stacks, tips: FingertipTargets | None,
) -> np.ndarray:
    """The sequence-level passes after the rate-feasible projection (``config.sequence``): the
    arms, the fingers, the hands placed inside the sequence solve, the hand poses placed with the
    fingers as they are. ``tg_s``: the targets the arm and finger passes aim at; ``q_frame``: the
    per-frame solution."""
    sw = config.sequence
    q = _sequence_arms(model, tg_s, q, q_frame, fps, config, extra, tips)
    if sw.fingers:
        q = _sequence_fingers(model, tg_s, q, q_frame, fps, config, extra)
    reach = _ReachTests(model, tg, tips, config)  # both placement passes ask about the same targets
    if sw.hands:
        q = _sequence_hands(model, tg, q, q_frame, fps, config, extra, stacks, reach)
    if sw.finger_frames:  # the hand poses are placed inside, for both candidates
        q = _finger_frames(model, tg, q, fps, config, extra, stacks, reach)
    elif sw.hand_poses:
        q = _place_hand_poses(model, tg, q, fps, config, extra, stacks, reach)
    return q


#: :func:`_place_hands` also places this many frames either side of a frame that needs it.
PLACE_DILATE: int = 3
#: :func:`_place_hands`' second pass stays this near the first pass smoothed over time [m^2/rad^2].
PLACE_SMOOTH_LAM: float = 1e-5


def _smooth_placement(pl, t: np.ndarray, sigma: float = 1.5):  # noqa: ANN001, ANN202 - a HandPlacement
    """``pl`` (frames ``t``, sorted) smoothed over time by a Gaussian of ``sigma`` frames, each
    run of consecutive frames on its own (a gap is not bridged)."""
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    runs = np.split(np.arange(len(t)), np.flatnonzero(np.diff(t) > 1) + 1)
    out = []
    for a in (pl.q, pl.rotvec, pl.wrist_shift_m):
        flat = a.reshape(len(t), -1).copy()
        for run in runs:
            x = flat[run]
            num = np.stack([np.convolve(c, k)[r : r + len(run)] for c in x.T], 1)
            den = np.convolve(np.ones(len(run)), k)[r : r + len(run), None]
            flat[run] = num / den
        out.append(flat.reshape(a.shape))
    return pl._replace(q=out[0], rotvec=out[1], wrist_shift_m=out[2])


def _give_way_and_place(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, config: RetargetConfig, stacks: _Stacks,
    hand_tips: np.ndarray | None = None,
) -> tuple[np.ndarray, BodyTargets, FingertipTargets | None]:
    """The elbow gives way to the wrist, the palm and the fingertips (:func:`_give_way`, ``q``
    in place), then, with ``config.place_hands``, :func:`_place_hands`. Returns ``q``, the targets
    the later solves aim at, and their fingertip targets (None without fingertips in the give-way).
    ``hand_tips``: the fingertips at ``q`` when the solve has them (:func:`fingertip_targets`)."""
    tips = None
    if config.give_way.enabled:
        tips = fingertip_targets(model, tg, q, stacks, hand_tips) if config.give_way.tip > 0 else None
        _give_way(model, tg, q, config, tips=tips)
    tg_s = tg
    if config.place_hands:  # where the fingers cannot reach and the frame is still off target
        q, tg_s = _place_hands(model, tg, q, config, stacks)
        if tips is not None and tg_s is not tg:
            tips = fingertip_targets(model, tg_s, q, stacks)
    return q, tg_s, tips


def _place_hands(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, config: RetargetConfig, stacks: _Stacks
) -> tuple[np.ndarray, BodyTargets]:
    """Where a hand's fingers miss their targets (hand frame) by more than
    :data:`h2h.retarget.workspace.PLACE_MARGIN` of the fingertip threshold and some finger's target
    is beyond its reach by more than the threshold itself (:func:`h2h.retarget.workspace.beyond_reach`,
    the status's "reach" test, not :func:`_out_of_reach`'s aim: see ``PLACE_MARGIN``), the hand itself may
    still put every fingertip within it by moving within the wrist and palm thresholds
    (:func:`h2h.retarget.workspace.place_hand`, the grasp aperture kept: an under-actuated hand
    whose fingers cannot straighten or spread as the human's). There (and :data:`PLACE_DILATE`
    frames either side, placed in two passes, the second near the first smoothed over time) the
    fingers take the placed postures and the arm gives way to the placed hand pose; each side
    keeps that only where it lowers the worst of its wrist, palm and fingertip errors relative to
    their thresholds (the status's own measures, on the original targets ``tg``).

    Returns ``q (T, J)`` and the targets the later solves (give-way, rate passes, sequence) aim
    at: ``tg`` with the placed hand's wrist, palm and fingertips where the placement was kept."""
    tips = fingertip_targets(model, tg, q, stacks)
    seen = tips.valid.all(-1)  # (T, 2) every finger seen, arm and palm too
    want = np.stack([h.tip for h in tg.hands], axis=1)  # (T, 2, 5, 3) hand root frames
    cand = _may_be_out_of_reach(model, tg, tips, config) & seen
    for j, hm in enumerate(model.hands):  # ... and some finger cannot reach its target at all
        r = np.flatnonzero(cand[:, j])
        if r.size:
            cand[r, j] = beyond_reach(hm, want[r, j], config.fingertip_degraded_mm)
    if not cand.any():
        return q, tg
    grow = np.ones(2 * PLACE_DILATE + 1)  # neighbours too, so the placement fades in and out
    cand = np.stack([np.convolve(cand[:, j], grow, "same") > 0 for j in range(2)], 1) & seen
    tg_placed = _own_hand_pose(tg)
    q_try, placed = q.copy(), cand.copy()
    for j, hm in enumerate(model.hands):
        r = np.flatnonzero(cand[:, j])
        if r.size == 0:
            continue
        pl = _placement(hm, tg.hands[j].take(r), r, config)
        placed[r[~pl.feasible], j] = False
        r = r[pl.feasible]
        rows = q_try[r]
        model.set_hand_q(rows, j, pl.q[pl.feasible])  # the fingers at their placed postures
        q_try[r] = rows
        rotvec, shift = pl.rotvec[pl.feasible], pl.wrist_shift_m[pl.feasible]
        _give_way_to_moved_hand(model, tg_placed, q_try, config, r, j, rotvec, shift)
    tips_new = fingertip_targets(model, tg, q_try, stacks)
    q, tg_s = q.copy(), _own_hand_pose(tg)
    tip_s = [h.tip.copy() for h in tg.hands]
    for j in range(2):
        r = np.flatnonzero(placed[:, j])
        if r.size == 0:
            continue
        arm, cols = ChainStack([model.body_chains[j]], repeat=r.size), model.body_joints(j)
        old_b = _worst(arm, q[r][:, cols], tg, r, j, config, tips)
        new_b = _worst(arm, q_try[r][:, cols], tg, r, j, config, tips_new)
        want_ap = tg.hands[j].aperture_tip[r]  # (R, 5, 3); placed frames see every finger
        ap = [aperture_error(x.tip_hand[r, j], want_ap, True).max(axis=1) for x in (tips, tips_new)]
        gain = _lowers_worst(new_b, old_b) & (old_b > 1.0) & (ap[1] <= ap[0] + 1e-3)  # the grasp no worse
        take = r[gain]
        both = np.concatenate([cols, model.hand_joints(j)])
        q[take[:, None], both[None]] = q_try[take[:, None], both[None]]
        tg_s.wrist[take, j], tg_s.hand_R[take, j] = tg_placed.wrist[take, j], tg_placed.hand_R[take, j]
        tip_s[j][take] = tips_new.tip_hand[take, j]
    return q, tg_s._replace(hands=tuple(h._replace(tip=t) for h, t in zip(tg.hands, tip_s, strict=True)))


def _placement(hm, h, frames: np.ndarray, config: RetargetConfig):  # noqa: ANN001, ANN202
    """:func:`h2h.retarget.workspace.place_hand` of hand ``hm``'s targets ``h`` (frames
    ``frames``, sorted) under the status thresholds, the aperture kept: a first pass, then a second
    one started from the first smoothed over time and kept near it (neighbours placed alike)."""
    bounds = _status_bounds_si(config)
    first = place_hand(hm, h.tip, *bounds, aperture_tip=h.aperture_tip)
    start = _smooth_placement(first, frames)
    return place_hand(hm, h.tip, *bounds, aperture_tip=h.aperture_tip, start=start, lam=PLACE_SMOOTH_LAM)


def _status_bounds_si(config: RetargetConfig) -> tuple[float, float, float]:
    """The status's fingertip and wrist thresholds [m] and its palm threshold [rad]: the bounds
    of the hand placements (:func:`_placement`, :func:`_place_hand_poses`)."""
    return (
        config.fingertip_degraded_mm * 1e-3, config.wrist_degraded_mm * 1e-3,
        np.radians(config.orientation_degraded_deg),
    )  # fmt: skip


def _own_hand_pose(tg: BodyTargets) -> BodyTargets:
    """``tg`` with its own copies of the hand pose targets (``wrist``, ``hand_R``), to move."""
    return tg._replace(wrist=tg.wrist.copy(), hand_R=tg.hand_R.copy())


def _give_way_to_moved_hand(
    model: RobotModel, moved: BodyTargets, q: np.ndarray, config: RetargetConfig, r: np.ndarray, j: int,
    rotvec: np.ndarray, shift: np.ndarray,
) -> None:
    """Hand ``j``'s pose targets at frames ``r`` moved rigidly in place (``moved``, from
    :func:`_own_hand_pose`): the wrist by ``R shift``, the hand frame to ``R exp(rotvec)``, ``R``
    its target there (:class:`h2h.retarget.workspace.HandPose`'s move); then the arm gives way to
    them (:func:`give_way`, ``q`` in place)."""
    R = moved.hand_R[r, j]
    moved.wrist[r, j] += np.einsum("rab,rb->ra", R, shift)
    moved.hand_R[r, j] = R @ so3_exp(rotvec)
    give_way(model, moved, q, config, r, j)  # the arm to the moved hand


def _worst(
    arm: ChainStack, qa: np.ndarray, tg: BodyTargets, r: np.ndarray, j: int, config: RetargetConfig,
    tips: FingertipTargets,
) -> np.ndarray:
    """``(R,)`` the worst of arm ``j``'s wrist, palm and fingertip errors relative to their
    thresholds (:func:`_badness_parts`) at ``qa (R, n)``, frames ``r``."""
    return np.maximum(*_badness_parts(arm, qa, tg, r, j, config, tips))


def _lowers_worst(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """Where a placement lowers :func:`_worst` enough to keep it (by more than 1e-3)."""
    return new < old - 1e-3


def _make_feasible(
    q: np.ndarray, fps: float, model: RobotModel, config: RetargetConfig
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Smoothing, then the rate-feasible trajectory nearest it (or the cutoff ladder), before the
    guard. Returns ``q`` and the diagnostics that describe what was done."""
    if config.rate_projection:
        base = smooth_offline(q, fps, config.smooth_cutoff_hz)
        out = project_feasible(
            base, fps, model.velocity_limit, model.acceleration_limit, model.lower, model.upper
        )
        return out, {"feasibility_correction_rad": np.abs(out - base).astype(np.float32)}
    fs = smooth_feasible(
        q,
        fps,
        config.smooth_cutoff_hz,
        config.smooth_min_cutoff_hz,
        model.velocity_limit,
        model.acceleration_limit,
        steps=config.smooth_steps,
    )
    return fs.q, {"smoothing_level": fs.level.astype(np.float32)}


def _recover_rate_limited(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, fps: float, config: RetargetConfig, extra: dict,
    tips: FingertipTargets | None = None,
) -> np.ndarray:
    """Where the rate-feasible projection moved an arm joint, the arm's other joints take up the
    task: fix the moved joints at their feasible values, re-solve the rest (elbow weak), project
    again. One pass of block-coordinate descent on the clip-level problem (task tracking under
    the rate bounds); the guard after it is still the guarantee. ``tips``: the fingertips join
    the task and the acceptance as in the first give-way (:func:`give_way`); without them the
    arm trades the fingertips for the wrist and palm (pose2sim-single: 0.40 -> 0.55 ok)."""
    moved = extra["feasibility_correction_rad"] > 1e-3  # (T, J)
    out = q.copy()
    touched = False
    for j in range(2):
        arm_moved = moved[:, model.body_joints(j)]  # (T, n)
        frames = np.flatnonzero(arm_moved.any(1) & tg.arm_valid[:, j] & tg.torso_valid)
        free = ~arm_moved[frames]
        keep = free.any(1)
        if keep.any():
            give_way(model, tg, out, config, frames[keep], j, free=free[keep].astype(float), tips=tips)
            touched = True
    return _reproject(model, out, fps, extra) if touched else q


def _reproject(model: RobotModel, q: np.ndarray, fps: float, extra: dict) -> np.ndarray:
    """``q (T, J)`` projected onto the rate-feasible set again after a re-solve; the projection's
    move joins ``extra["feasibility_correction_rad"]`` (the largest per frame and joint)."""
    out = project_feasible(q, fps, model.velocity_limit, model.acceleration_limit, model.lower, model.upper)
    extra["feasibility_correction_rad"] = np.maximum(
        extra["feasibility_correction_rad"], np.abs(out - q).astype(np.float32)
    )
    return out


def rate_windows(moved: np.ndarray, pad: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: the frames where ``moved (T,)``, each stretch padded by ``pad``
    frames either side, overlapping stretches merged."""
    T = len(moved)
    hit = np.flatnonzero(moved)
    out: list[tuple[int, int]] = []
    for f in hit:
        s, e = max(int(f) - pad, 0), min(int(f) + pad + 1, T)
        if out and s <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], e))
        else:
            out.append((s, e))
    return out


def _window_pad(sw: SequenceWeights, fps: float) -> int:
    """Frames a sequence pass's window reaches either side of the frames it is for
    (``sw.pad_s``, at least 3)."""
    return max(int(round(sw.pad_s * fps)), 3)


def _no_more_beyond(ok: np.ndarray, new: np.ndarray, old: np.ndarray) -> bool:
    """A window's new solution leaves no more of its frames with targets (``ok``) beyond a
    threshold (a badness ``> 1``) than the old one: the sequence passes' keep test."""
    return bool(np.sum(ok & (new > 1.0)) <= np.sum(ok & (old > 1.0)))


def _arm_hold(
    tg: BodyTargets, t: np.ndarray, j: int, ok: np.ndarray, n: int, wrist: np.ndarray
) -> np.ndarray:
    """``(len(t), n)`` the arm ``j`` joints a window solve holds at frames ``t``: every joint where
    the frame has no arm target (``ok`` False), the wrist joints ``wrist`` where it has no palm
    target (parts without targets hold, as per frame)."""
    hold = np.zeros((len(t), n), bool)
    hold[~ok] = True
    hold[np.ix_(~tg.palm_valid[t, j], wrist)] = True
    return hold


def _threshold_residual(config: RetargetConfig, tips: bool) -> float:
    """Norm of the give-way task residual (:func:`give_way_task`) of a frame whose wrist, palm
    and (with ``tips``) every fingertip sit at their status thresholds [residual units]."""
    gw = config.give_way
    sq = (gw.wrist * config.wrist_degraded_mm * 1e-3) ** 2
    sq += (gw.palm * np.radians(config.orientation_degraded_deg)) ** 2
    if tips:
        sq += 5 * (gw.tip * config.fingertip_degraded_mm * 1e-3) ** 2
    return float(np.sqrt(sq))


def _window_bounds(
    model: RobotModel, cols: np.ndarray, sw: SequenceWeights, fps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sequence solve's hard bounds of the action columns ``cols``: per-frame step ``V`` and
    second difference ``A`` (the velocity and acceleration limits times ``sw.margin``), and the
    position limits ``lower``, ``upper``."""
    dt = 1.0 / fps
    V = sw.margin * model.velocity_limit[cols] * dt
    A = sw.margin * model.acceleration_limit[cols] * dt * dt
    return V, A, model.lower[cols], model.upper[cols]


def _sequence_arms(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, q_frame: np.ndarray, fps: float,
    config: RetargetConfig, extra: dict, tips: FingertipTargets | None = None,
) -> np.ndarray:
    """The sequence-level arm solve (:func:`h2h.retarget.sequence.solve_arm_window`) on the
    windows where the rate-feasible projection moved an arm joint (``extra``'s
    ``feasibility_correction_rad``), padded by ``config.sequence.pad_s``; the task is the
    give-way's (:func:`give_way_task`), the hand joints stay as they are, ``q_frame (T, J)`` is
    the per-frame solution. A window runs only where some frame misses by more than
    ``config.give_way.trigger`` of a threshold (wrist, palm or fingertip, :func:`_arm_badness`),
    and its solution is kept only where it leaves no more of its frames beyond a threshold than
    before;
    the rate-feasible projection then runs again (the guard after it is still the guarantee)."""
    sw = config.sequence
    moved = extra["feasibility_correction_rad"] > 1e-3  # (T, J)
    robust = sw.robust * _threshold_residual(config, tips is not None)
    pad = _window_pad(sw, fps)
    out = q.copy()
    touched = False
    T = len(q)
    for j in range(2):
        joints = model.body_joints(j)
        V, A, lo, hi = _window_bounds(model, joints, sw, fps)
        wrist = wrist_joints(model.body_chains[j])
        for s, e in rate_windows(moved[:, joints].any(1) & tg.arm_valid[:, j] & tg.torso_valid, pad):
            t = np.arange(s, e)
            task = give_way_task(model, tg, t, j, config.give_way, tips)
            ok = tg.arm_valid[t, j] & tg.torso_valid[t]
            old = _arm_badness(task.stack, out[s:e][:, joints], tg, t, j, config, tips)
            if not (ok & (old > config.give_way.trigger)).any():
                continue  # every frame well within its thresholds already (the give-way trigger)
            hold = _arm_hold(tg, t, j, ok, len(joints), wrist)
            res = solve_arm_window(
                task, out[s:e][:, joints], q_frame[s:e][:, joints], V, A, lo, hi,
                pin_start=2 if s > 0 else 0, pin_end=2 if e < T else 0, weights=sw, hold=hold,
                robust=robust,
            )  # fmt: skip
            new = _arm_badness(task.stack, res.q, tg, t, j, config, tips)
            if _no_more_beyond(ok, new, old) and res.cost < res.cost0:
                out[s:e, joints] = res.q
                touched = True
    return _reproject(model, out, fps, extra) if touched else q


def _finger_columns(model: RobotModel, j: int, f: int) -> np.ndarray | None:
    """Action columns of finger ``f`` of hand ``j`` in its chain's variable order, or ``None``
    when the chain's variables are not all actuated columns (nothing to solve there)."""
    n = model.hands[j].chains[f].n
    idx = model.hand_index[j].reshape(5, -1)[f, :n]
    return idx if n and (idx >= 0).all() else None


def _fingers_moved(model: RobotModel, moved: np.ndarray) -> bool:
    """Whether ``moved (T, J)`` marks some frame of some finger's action columns
    (:func:`_finger_columns`): where none is, :func:`_sequence_fingers` has no window."""
    for j, hm in enumerate(model.hands):
        for f in range(len(hm.chains)):
            cols = _finger_columns(model, j, f)
            if cols is not None and moved[:, cols].any():
                return True
    return False


def _hand_frame_tips(model: RobotModel, q: np.ndarray, want_torso: np.ndarray, j: int) -> np.ndarray:
    """``(T, 5, 3)`` hand ``j``'s torso-frame fingertip targets ``want_torso (T, 2, 5, 3)``
    (:func:`fingertip_targets_torso`) in the hand frame of the arm as it is at ``q (T, J)``:
    ``R^T (target - p)``."""
    arm = ChainStack([model.body_chains[j]], repeat=len(q)).fk(q[:, model.body_joints(j)])
    return np.einsum("tba,tfb->tfa", arm.rot[:, HAND], want_torso[:, j] - arm.pos[:, HAND, None])


def _sequence_fingers(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, q_frame: np.ndarray, fps: float,
    config: RetargetConfig, extra: dict,
) -> np.ndarray:
    """The sequence-level solve (:func:`h2h.retarget.sequence.solve_arm_window`) per finger, on
    the windows where the rate-feasible projection moved that finger's joints, under the finger's
    position, velocity and acceleration bounds. The task is the hand stage's (segment directions,
    :func:`hand_task_rows`) with the tip row aimed where the status wants the fingertip: the
    torso-frame target carried into the hand frame by the arm as it now is (an arm that already
    makes up for a finger's error keeps that; a lagging arm is made up for by the finger within
    its bounds). The joint-space projection keeps the nearest feasible joint trajectory, which
    can leave the tip far off (a finger closing faster than its bounds); this keeps the feasible
    trajectory nearest the task instead. A window runs only where some frame's tip misses by
    more than ``config.give_way.trigger`` of the fingertip threshold, and is kept only where it
    leaves no more of its frames beyond the threshold (torso frame, as the status measures); the
    projection runs again after (the guard stays the guarantee)."""
    sw = config.sequence
    moved = extra["feasibility_correction_rad"] > 1e-3  # (T, J)
    if not _fingers_moved(model, moved):
        return q  # the projection moved no finger joint: no window, nothing to set up
    pad = _window_pad(sw, fps)
    thr_m = config.fingertip_degraded_mm * 1e-3
    robust = sw.robust * config.hand.tip * thr_m
    out = q.copy()
    touched = False
    T = len(q)
    want_torso, want_valid = fingertip_targets_torso(model, tg)  # (T, 2, 5, 3), (T, 2, 5)
    for j, hm in enumerate(model.hands):
        rows_t, rows_w = hand_task_rows(hm, tg.hands[j], config.hand)  # (T, 5, P, 3), (T, 5, P)
        C = hand_coefficients(hm)
        want = _hand_frame_tips(model, q, want_torso, j)
        for f, chain in enumerate(hm.chains):
            cols = _finger_columns(model, j, f)
            valid = tg.hands[j].valid[:, f] & tg.torso_valid & want_valid[:, j, f]
            if cols is None or not (moved[:, cols].any(1) & valid).any():
                continue
            V, A, lo, hi = _window_bounds(model, cols, sw, fps)
            for s, e in rate_windows(moved[:, cols].any(1) & valid, pad):
                task = PointTask.empty(ChainStack([chain], repeat=e - s), rows=hm.n_points)
                task.C[:] = C[f]
                task.t[:], task.w[:] = rows_t[s:e, f], rows_w[s:e, f]
                ok = valid[s:e]
                task.t[ok, 0] = want[s:e, f][ok]  # the tip row (hand_coefficients: row 0)
                old = _tip_miss_chain(chain, out[s:e][:, cols], hm.tip_point, want[s:e, f]) / thr_m
                if not (ok & (old > config.give_way.trigger)).any():
                    continue
                res = solve_arm_window(
                    task, out[s:e][:, cols], q_frame[s:e][:, cols], V, A, lo, hi,
                    pin_start=2 if s > 0 else 0, pin_end=2 if e < T else 0, weights=sw,
                    hold=np.broadcast_to(~ok[:, None], (e - s, len(cols))), robust=robust,
                )  # fmt: skip
                new = _tip_miss_chain(chain, res.q, hm.tip_point, want[s:e, f]) / thr_m
                if _no_more_beyond(ok, new, old) and res.cost < res.cost0:
                    out[s:e, cols] = res.q
                    touched = True
    return _reproject(model, out, fps, extra) if touched else q


#: :func:`_finger_frames` aims each fingertip this fraction inside its threshold (the projection
#: and the guard after it may still move the finger a little).
FRAMES_INSIDE: float = 0.95
#: :func:`_finger_frames`' coordinate passes over a finger's variables (one for a 1-variable finger).
FRAMES_SWEEPS: int = 2
#: :func:`_side_finger_paths`' rounds (candidate hand frames placed again for the new fingers).
FRAMES_ROUNDS: int = 3
#: :func:`_finger_path`: what a frame met by the finger alone counts, the others not (they do: 1 more).
FRAMES_ALONE: float = 0.25


def _finger_tips_on_grid(
    chain,
    q_f: np.ndarray,
    i: int,
    values: np.ndarray,
    tip_point: int,  # noqa: ANN001 - a Chain
) -> np.ndarray:
    """``(T, K, 3)`` (or ``(1, K, 3)`` for a 1-variable finger) the tip of ``chain`` in its hand
    frame with variable ``i`` at each grid value ``values (K,)`` and the others at ``q_f (T, n)``."""
    n, K = q_f.shape[1], len(values)
    Q = np.repeat((q_f[:1] if n == 1 else q_f)[:, None], K, axis=1)  # (T' , K, n)
    Q[:, :, i] = values
    pos = ChainStack([chain], repeat=Q.shape[0] * K).fk(Q.reshape(-1, n)).pos[:, tip_point]
    return pos.reshape(Q.shape[0], K, 3)


def _finger_path(
    chain,
    q_f: np.ndarray,
    wants: np.ndarray,
    others: np.ndarray,
    ok: np.ndarray,
    bounds: tuple,  # noqa: ANN001
    tip_point: int,
    thr_m: float,
    partners: np.ndarray,
    gaps: np.ndarray,
) -> np.ndarray:
    """Finger ``chain``'s trajectory ``q_f (T, n)`` replaced, variable by variable
    (:data:`FRAMES_SWEEPS` coordinate passes), by the rate-bounded path
    (:func:`h2h.retarget.finger_paths.best_path`; ``bounds``: per-step ``V``, ``A``, ``lower``,
    ``upper`` of its variables) whose tip meets, within :data:`FRAMES_INSIDE` of ``thr_m``, one of
    the candidate hand frames' targets ``wants (C, T, 3)`` on the most frames where the other
    fingers meet theirs in that frame too (``others (C, T)`` bool; a frame where they do not still
    counts :data:`FRAMES_ALONE`), ``ok (T,)`` where the finger has a target; a frame counts 0
    where its tip's distance from one of the ``partners (T, P, 3)`` (the thumb's from every
    finger, a finger's from the thumb) is off the human's ``gaps (T, P)`` by more than ``thr_m``
    (NaN: not tested, as ``bench_labels``' aperture error). That only zeroes such cells' gain: it
    does not bound the grasp on the frames given up (:func:`_grasp_kept` is the test). Ties:
    nearest the trajectory as it was; frames within one cell of it keep it where that keeps the
    bounds (:func:`_snap_back`), so the result meets ``V`` and ``A`` exactly."""
    V, A, lo, hi = bounds
    out = q_f.copy()
    value = others + FRAMES_ALONE  # (C, T)
    for _ in range(FRAMES_SWEEPS if q_f.shape[1] > 1 else 1):
        for i in range(q_f.shape[1]):
            values, v, a = joint_grid(lo[i], hi[i], V[i], A[i])
            tip = _finger_tips_on_grid(chain, out, i, values, tip_point)  # (T or 1, K, 3)
            gain = np.zeros((len(q_f), len(values)))
            for w, val in zip(wants, value, strict=True):
                with np.errstate(invalid="ignore"):  # NaN: no such target (False)
                    met = np.linalg.norm(tip - w[:, None], axis=-1) <= FRAMES_INSIDE * thr_m
                gain = np.maximum(gain, met * val[:, None])
            with np.errstate(invalid="ignore"):  # NaN: not kept (False)
                gap_err = np.abs(np.linalg.norm(tip[:, :, None] - partners[:, None], axis=-1) - gaps[:, None])
            gain[~ok[:, None] | (gap_err > thr_m).any(-1)] = 0.0
            cost = (values[None] - out[:, i : i + 1]) ** 2
            path = values[best_path(gain, cost, v, a)]
            h = values[1] - values[0] if len(values) > 1 else 0.0
            out[:, i] = _snap_back(out[:, i], path, h, V[i], A[i])
    return out


def _snap_back(old: np.ndarray, path: np.ndarray, h: float, V: float, A: float) -> np.ndarray:
    """``(T,)`` the grid ``path`` with the frames within one cell ``h`` of the trajectory ``old``
    back at ``old`` (no grid jitter), except where that mix would step more than ``V`` or change
    its step by more than ``A`` (an off-grid value beside a grid one: up to ``V + h``): those
    frames stay on ``path``, which keeps both bounds exactly (whole cells)."""
    near = np.abs(path - old) <= h
    tol = 1e-9 * max(V, A, 1e-12)  # the grid's own rounding (linspace steps)
    while True:
        x = np.where(near, old, path)
        bad = np.zeros(len(x), bool)
        step_bad = np.abs(np.diff(x)) > V + tol  # (T-1,)
        bad[:-1] |= step_bad
        bad[1:] |= step_bad
        acc_bad = np.abs(np.diff(x, 2)) > A + tol  # (T-2,)
        for k in range(3):
            bad[k : len(x) - 2 + k] |= acc_bad
        drop = bad & near
        if not drop.any():
            return x
        near &= ~drop


def _grasp_partners(tips: np.ndarray, human_gap: np.ndarray, f: int) -> tuple[np.ndarray, np.ndarray]:
    """The fingertips ``(T, P, 3)`` whose distance from finger ``f``'s tip keeps the grasp, and the
    human's distances ``(T, P)`` (NaN: not kept): the other fingers for the thumb (``f`` 0), the
    thumb for a finger; ``tips (T, 5, 3)``, ``human_gap (T, 4)`` thumb -> finger."""
    if f == 0:
        return tips[:, 1:], human_gap
    return tips[:, :1], human_gap[:, f - 1 : f]


def _carried(hm: HandModel, tip: np.ndarray, rotvec: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``(T, 5, 3)`` targets ``tip`` (the hand's target root frame) in the frame of the hand moved
    by ``x -> w + R(rotvec) (x - w) + shift`` (:class:`h2h.retarget.workspace.HandPose`): the
    inverse move, ``w + R^T (x - w - shift)``."""
    return hm.wrist_pos + np.einsum("tba,tfb->tfa", so3_exp(rotvec), tip - hm.wrist_pos - shift[:, None])


def _hand_tips(hm: HandModel, qh: np.ndarray) -> np.ndarray:
    """``(T, 5, 3)`` hand ``hm``'s fingertips (its root frame) at ``qh (T, 5, nv)``."""
    T = len(qh)
    return (
        ChainStack(list(hm.chains), repeat=T)
        .point_positions(qh.reshape(T * 5, -1), hm.tip_point)
        .reshape(T, 5, 3)
    )


def _side_finger_paths(
    model: RobotModel,
    tg: BodyTargets,
    q: np.ndarray,
    j: int,
    fps: float,
    config: RetargetConfig,
    want_arm: np.ndarray,
    valid: np.ndarray,
) -> np.ndarray:
    """``q (T, J)`` with hand ``j``'s fingers on :func:`_finger_path`'s paths, in
    :data:`FRAMES_ROUNDS` rounds of per-finger coordinate ascent on the frames where every fingertip
    meets its target in one of three candidate hand frames: the arm as it is (``want_arm (T, 5, 3)``,
    hand frame), the hand pose placed for the fingers as they are
    (:func:`h2h.retarget.workspace.place_hand_pose`) and the hand pose placed with the fingers free
    near them (:func:`_placed_targets`). ``valid (T, 5)``: a fingertip target."""
    hm, h, sw = model.hands[j], tg.hands[j], config.sequence
    thr_m = config.fingertip_degraded_mm * 1e-3
    bounds_si = _status_bounds_si(config)
    target = np.where(valid[..., None], h.tip, np.nan)  # (T, 5, 3) target root frame
    gap, on = thumb_gaps(h.aperture_tip, valid)  # (T, 4) the human's thumb-finger distances, scaled
    human_gap = np.where(on, gap, np.nan)
    out = q.copy()
    for _ in range(FRAMES_ROUNDS):
        qh = model.hand_q(out, j)
        tips = _hand_tips(hm, qh)
        pose = place_hand_pose(hm.wrist_pos, tips, target, *bounds_si)
        wants = np.stack(
            [
                want_arm,
                _carried(hm, h.tip, pose.rotvec, pose.wrist_shift_m),
                _placed_targets(hm, h, valid.all(1), config, qh),
            ]
        )  # fmt: skip  (C, T, 5, 3)
        met = (np.linalg.norm(tips[None] - wants, axis=-1) <= thr_m) | ~valid[None]  # (C, T, 5)
        for f, chain in enumerate(hm.chains):
            cols = _finger_columns(model, j, f)
            if cols is None or not valid[:, f].any():
                continue
            others = np.delete(met, f, axis=2).all(-1)  # (C, T)
            bounds = _window_bounds(model, cols, sw, fps)
            tips = _hand_tips(hm, model.hand_q(out, j))
            partners, gaps = _grasp_partners(tips, human_gap, f)
            out[:, cols] = _finger_path(
                chain,
                out[:, cols],
                wants[:, :, f],
                others,
                valid[:, f],
                bounds,
                hm.tip_point,
                thr_m,
                partners,
                gaps,
            )
            tip_f = ChainStack([chain], repeat=len(out)).fk(out[:, cols]).pos[:, hm.tip_point]
            met[:, :, f] = (np.linalg.norm(tip_f[None] - wants[:, :, f], axis=-1) <= thr_m) | ~valid[
                None, :, f
            ]
    return out


def _placed_targets(
    hm: HandModel, h: HandTargets, frames: np.ndarray, config: RetargetConfig, q_hand: np.ndarray
) -> np.ndarray:
    """``(T, 5, 3)`` hand ``hm``'s fingertip targets (its target root frame) at ``frames (T,)``
    carried into the hand frame that :func:`h2h.retarget.workspace.place_hand` moves the hand to
    (within the wrist and palm tolerances, every fingertip within its threshold, the grasp kept),
    started from and kept near the fingers ``q_hand (T, 5, nv)`` with the hand unmoved (so that
    neighbouring frames are placed alike): where the fingers meet these, a hand moved there meets
    the targets; NaN elsewhere."""
    out = np.full(h.tip.shape, np.nan)
    r = np.flatnonzero(frames)
    if r.size == 0:
        return out
    want = np.where(h.valid[r, :, None], h.tip[r], np.nan)
    zero = np.zeros((r.size, 3))
    start = HandPlacement(np.ones(r.size, bool), q_hand[r], zero, zero, np.zeros((r.size, 5)))
    pl = place_hand(
        hm,
        want,
        *_status_bounds_si(config),
        aperture_tip=h.aperture_tip[r],
        start=start,
        lam=PLACE_SMOOTH_LAM,
    )
    out[r] = _carried(hm, want, pl.rotvec, pl.wrist_shift_m)  # the inverse of the placed move
    return out


def _finger_frames(
    model: RobotModel,
    tg: BodyTargets,
    q: np.ndarray,
    fps: float,
    config: RetargetConfig,
    extra: dict,
    stacks: _Stacks,
    reach: _ReachTests,
) -> np.ndarray:
    """Finger trajectories that choose which frames to give up (``config.sequence.finger_frames``),
    then the hand poses placed for them (:func:`_place_hand_poses`, when ``sequence.hand_poses``).
    Per hand with a fingertip that misses its target somewhere (the hand-frame target carried by the
    arm as it is, as :func:`_sequence_fingers`), each finger's rate-bounded joint trajectory
    (velocity and acceleration bounds times ``sequence.margin``, exactly) that meets its target on
    the most frames where the other fingers meet theirs too (:func:`_side_finger_paths`), where the
    least-squares trajectories of the stages before let a finger closing faster than its bounds
    drag the neighbouring frames off too. The new fingers are kept only where, after the
    rate-feasible projection and the hand-pose placement (also on the frames whose fingers
    changed: :class:`_OrChanged`), the clip has fewer frames off than with the old fingers placed
    (:func:`_frames_off`, on the guard's output as the labels) and the grasp aperture is kept on
    both sides (:func:`_grasp_kept`). Offline only, as the other placement passes."""
    sw = config.sequence
    T = len(q)

    def finish(q_in: np.ndarray, ex: dict) -> np.ndarray:
        return _place_hand_poses(model, tg, q_in, fps, config, ex, stacks, reach) if sw.hand_poses else q_in

    base_extra = dict(extra)
    base = finish(q, base_extra)
    thr_m = config.fingertip_degraded_mm * 1e-3
    want_torso, want_valid = fingertip_targets_torso(model, tg)  # (T, 2, 5, 3), (T, 2, 5)
    cand, moved = q.copy(), False
    for j, hm in enumerate(model.hands):
        if not hm.curve_fingers.any():
            continue  # fingers of 3+ variables reach a volume: measured on coupled hands only
        want = _hand_frame_tips(model, q, want_torso, j)
        valid = tg.hands[j].valid & tg.torso_valid[:, None] & want_valid[:, j]  # (T, 5)
        miss = np.zeros((T, 5))
        for f, chain in enumerate(hm.chains):
            cols = _finger_columns(model, j, f)
            if cols is not None:
                err = _tip_miss_chain(chain, q[:, cols], hm.tip_point, want[:, f])
                miss[:, f] = np.where(valid[:, f], err, 0.0)
        if not (miss > thr_m).any():
            continue
        cand = _side_finger_paths(model, tg, cand, j, fps, config, want, valid)
        moved |= not np.array_equal(cand[:, model.hand_joints(j)], q[:, model.hand_joints(j)])
    if not moved:
        return _adopt(extra, base_extra, base)
    cand_extra = dict(extra)
    cand = _reproject(model, cand, fps, cand_extra)
    changed = np.stack([(np.abs(cand - q)[:, model.hand_joints(j)] > 1e-3).any(1) for j in range(2)], 1)
    if sw.hand_poses:  # the hand placed for the new fingers where they changed, too
        cand = _place_hand_poses(model, tg, cand, fps, config, cand_extra, stacks, _OrChanged(reach, changed))
    old_tips, new_tips = (fingertip_targets(model, tg, x, stacks) for x in (base, cand))
    old_off = _frames_off(model, tg, base, fps, config, old_tips)
    fewer = _frames_off(model, tg, cand, fps, config, new_tips) < old_off
    grasp = all(_grasp_kept(old_tips.tip_hand[:, j], new_tips.tip_hand[:, j], tg, j, thr_m) for j in range(2))
    if fewer and grasp:
        return _adopt(extra, cand_extra, cand)
    return _adopt(extra, base_extra, base)


def _grasp_kept(tip_old: np.ndarray, tip_new: np.ndarray, tg: BodyTargets, j: int, thr_m: float) -> bool:
    """:func:`_finger_frames`' grasp test of hand ``j``'s fingertips ``tip_new (T, 5, 3)`` against
    ``tip_old``: for every thumb-finger pair and every level at or above the fingertip threshold
    ``thr_m``, no more frames whose distance error exceeds it (:func:`_aperture_tail_kept`), and
    every pair's median error (the pinch, thumb-index, is the labels' aperture measure; the label
    gate reads all four) no worse (:func:`_aperture_kept`).

    The aperture target is a 95th percentile under a threshold (G1 real_hands: p95 <= 15 mm, the
    fingertip threshold): it holds exactly while at most 5% of the frames exceed it. No clip side
    gaining a frame over the threshold, per pair, never lets the set's p95 (or any pair's) cross
    it; no side gaining a frame over any higher level never lets a set quantile that is already
    above it grow (G1's thumb-little p95 is 21 mm: with the count at 15 mm alone it grew 21.10 ->
    21.26 mm on 10 clips while the pinch p95 fell 15.31 -> 15.10). A test of the clip side's own
    p95, as the former one (pinch median and all-pairs p95 no worse, per side), rejects a change
    that moves a few frames' error up BELOW the threshold (the 15 worst of 300 frames, 6 -> 9 mm)
    while others fall from above it to below."""
    ok, every = tg.arm_valid[:, j] & tg.torso_valid, np.arange(len(tip_old))
    hj = tg.hands[j]
    if not _aperture_tail_kept(tip_old, tip_new, hj, every, ok, thr_m):
        return False
    pairs = (np.arange(5) == f for f in range(1, 5))  # one finger's distance at a time
    return all(_aperture_kept(tip_old, tip_new, hj, every, ok, p, p95=False) for p in pairs)


class _OrChanged:
    """:class:`_ReachTests` ``reach`` widened to the frames and sides ``changed (T, 2)``: the
    frames where :func:`_finger_frames` changed the fingers are placed for too (the new fingers
    may meet their targets only with the hand moved)."""

    def __init__(self, reach: _ReachTests, changed: np.ndarray) -> None:
        self.reach, self.changed = reach, changed
        self.may = reach.may | changed

    def out_of_reach(self, j: int, frames: np.ndarray) -> np.ndarray:
        return self.reach.out_of_reach(j, frames) | (frames & self.changed[:, j])


def _adopt(extra: dict, chosen: dict, q: np.ndarray) -> np.ndarray:
    """``extra`` updated in place from the diagnostics ``chosen`` of the trajectory ``q`` taken."""
    extra.update(chosen)
    return q


def _tip_miss_chain(chain, q_f: np.ndarray, tip_point: int, want: np.ndarray) -> np.ndarray:  # noqa: ANN001
    """``(T,)`` distance [m] of ``chain``'s tip at ``q_f (T, n)`` from ``want (T, 3)`` (hand frame)."""
    return np.linalg.norm(ChainStack([chain], repeat=len(q_f)).fk(q_f).pos[:, tip_point] - want, axis=-1)


def _hand_hold(model: RobotModel, tg: BodyTargets, t: np.ndarray, j: int) -> np.ndarray:
    """``(L, na + dof)`` the variables of arm ``j`` and its hand that hold on frames ``t``
    (:func:`_sequence_hands`): all without an arm or torso target, the wrist joints without a
    palm frame, a finger without its target."""
    hm, na = model.hands[j], len(model.body_joints(j))
    hold = np.zeros((len(t), na + hm.dof), bool)
    hold[~(tg.arm_valid[t, j] & tg.torso_valid[t])] = True
    hold[np.ix_(~tg.palm_valid[t, j], wrist_joints(model.body_chains[j]))] = True
    for f in range(5):
        v = hm.finger_var[f]
        hold[np.ix_(~tg.hands[j].valid[t, f], na + v[v >= 0])] = True
    return hold


def _sequence_hands(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, q_frame: np.ndarray, fps: float,
    config: RetargetConfig, extra: dict, stacks: _Stacks, reach: _ReachTests,
) -> np.ndarray:
    """The hand placed inside the sequence solve: per side, on the windows (padded by
    ``config.sequence.pad_s``) around the frames still beyond a threshold (wrist, palm or a
    fingertip, torso frame, as the status measures) where some finger's target is out of its
    reach (:func:`_out_of_reach`), the arm and the hand's fingers are solved together
    (:class:`h2h.retarget.workspace.HandOnArmTask` by :func:`h2h.retarget.sequence.solve_arm_window`,
    under every position, velocity and acceleration bound): the hand gives way within the wrist
    and palm tolerances, the fingers follow and the grasp aperture is kept. Targets the fingers
    reach are left to the stages before (a round trip's solution is not traded for miscalibrated
    targets: G1's round trip frames beyond the truth thresholds grew 4668 -> 4846 without that
    condition). A window's solution is kept only where it leaves no more of its frames beyond a
    threshold than before and keeps the aperture (:func:`_aperture_kept`); the rate-feasible
    projection then runs again (the guard after it stays the guarantee).

    ``reach``: the clip's reach tests (:class:`_ReachTests`). A target is out of reach only where
    the per-frame solution's finger misses it (hand frame) by more than the reach margin (the
    finger's tip is in its reachable set): where none does, nothing is set up."""
    sw = config.sequence
    T = len(q)
    if not reach.may.any():
        return q
    tips = fingertip_targets(model, tg, q, stacks)
    want = tips.target  # (T, 2, 5, 3) torso frame, 0 where undefined (weight 0 there)
    pad = _window_pad(sw, fps)
    wrist_m, palm_rad = config.wrist_degraded_mm * 1e-3, np.radians(config.orientation_degraded_deg)
    out, touched, every = q.copy(), False, np.arange(T)
    for j, hm in enumerate(model.hands):
        bj = model.body_joints(j)
        cols = np.concatenate([bj, model.hand_joints(j)])
        ok = tg.arm_valid[:, j] & tg.torso_valid
        arm = ChainStack([model.body_chains[j]], repeat=T)
        bad = np.maximum(*_badness_parts(arm, q[:, bj], tg, every, j, config, tips))
        need = reach.out_of_reach(j, ok & (bad > 1.0))
        if not need.any():
            continue
        V, A, lo, hi = _window_bounds(model, cols, sw, fps)
        rows_t, rows_w = hand_task_rows(hm, tg.hands[j], config.hand)  # (T, 5, P, 3), (T, 5, P)
        for s, e in rate_windows(need, pad):
            t = np.arange(s, e)
            task = HandOnArmTask(
                give_way_task(model, tg, t, j, config.give_way), hm, want[s:e, j],
                config.give_way.tip * tips.valid[s:e, j] * ok[s:e, None], rows_t[s:e, :, 1:],
                rows_w[s:e, :, 1:], stacks.hand_C[j], tg.hands[j].aperture_tip[s:e], config.hand.aperture,
                wrist_m, palm_rad, config.fingertip_degraded_mm * 1e-3, HAND,
            )  # fmt: skip
            task.keep_start(out[s:e][:, cols])
            res = solve_arm_window(
                task, out[s:e][:, cols], q_frame[s:e][:, cols], V, A, lo, hi,
                pin_start=2 if s > 0 else 0, pin_end=2 if e < T else 0,
                weights=replace(sw, iterations=sw.hand_iterations), hold=_hand_hold(model, tg, t, j),
            )  # fmt: skip
            new_tips = tips._replace(tip_hand=tips.tip_hand.copy())
            new_tips.tip_hand[s:e, j] = task.tips(res.q)
            na = len(bj)
            new = np.maximum(*_badness_parts(task.stack, res.q[:, :na], tg, t, j, config, new_tips))
            fewer = _no_more_beyond(ok[s:e], new, bad[s:e])
            grasp = _aperture_kept(tips.tip_hand[s:e, j], new_tips.tip_hand[s:e, j], tg.hands[j], t, ok[s:e])
            if fewer and grasp and res.cost < res.cost0:
                out[s:e, cols] = res.q
                touched = True
    return _reproject(model, out, fps, extra) if touched else q


def _place_hand_poses(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, fps: float, config: RetargetConfig, extra: dict,
    stacks: _Stacks, reach: _ReachTests,
) -> np.ndarray:
    """The hand pose placed with the fingers as they are: per side, on the frames still beyond a
    threshold (wrist, palm or a fingertip, torso frame, as the status measures) where some finger's
    target is out of its reach (:func:`_out_of_reach`; targets the fingers reach are left to the
    stages before, as in :func:`_sequence_hands`: on the round trip, moving the hand onto them
    traded the truth for the targets, G1 frames beyond the truth thresholds 5 -> 9), the hand's rigid
    move within the wrist and palm tolerances that puts every fingertip within its threshold
    (:func:`h2h.retarget.workspace.place_hand_pose`), the arm giving way to the moved hand
    (:func:`give_way`); a frame keeps the new arm only where such a move exists and the new arm
    lowers the worst of the wrist, palm and fingertip errors relative to their thresholds (on the
    original targets). Two rate-feasible arms are then tried: those per-frame arms projected again,
    and the arm following the moved hand poses over the stretch in the task under its bounds
    (:func:`_follow_moved_hand`, from the first; bench_labels' G1 real_hands ok 0.431 -> 0.473:
    the projection had put about half of the frames whose moved pose the per-frame arm met off
    target again); a side keeps the one that leaves the clip with the fewest frames off, and only
    where that is fewer than without the placement (:func:`_frames_off`: beyond a threshold, or
    changed by the guard; pose2sim-single on G1 without this test: ok 0.86 -> 0.80, the
    projection spreading the moved frames' arm onto their neighbours). The sides are placed in
    turn, :data:`HAND_POSE_ROUNDS` rounds. The guard after it stays the guarantee.

    The fingers are not touched: their trajectories already keep every finger bound, and an
    under-actuated finger (one variable: its tip moves on a curve) often misses its target by
    little more than the threshold where a hand moved by a few millimetres and degrees would
    carry the curve onto it (``benchmarks/ablate_g1_hand_ceiling.py``, ``labels_fingers``: the
    labels' own fingers with the hand pose re-solved per frame meet far more frames than the
    labels do; bench_labels' G1 real_hands clips 0, 4, 8: ok 0.304 -> 0.414, the aperture
    unchanged)."""
    if not reach.may.any():  # no finger of the per-frame solution misses by the reach margin: no
        return q  # target is out of reach (as in _sequence_hands)
    T = len(q)
    tips = fingertip_targets(model, tg, q, stacks)  # the fingers do not change: neither do these
    bounds = _status_bounds_si(config)
    cur, cur_off = q, None  # counted once a placement is tried
    for j in list(range(len(model.hands))) * HAND_POSE_ROUNDS:
        hm, bj = model.hands[j], model.body_joints(j)
        seen = tg.arm_valid[:, j] & tg.torso_valid & tg.palm_valid[:, j] & tips.valid[:, j].any(-1)
        arm = ChainStack([model.body_chains[j]], repeat=T)
        bad = _worst(arm, cur[:, bj], tg, np.arange(T), j, config, tips)
        r = np.flatnonzero(reach.out_of_reach(j, seen & (bad > 1.0)))
        if r.size == 0:
            continue
        want = np.where(tg.hands[j].valid[r, :, None], tg.hands[j].tip[r], np.nan)
        pose = _hand_pose_moves(hm.wrist_pos, tips.tip_hand[r, j], want, bounds)
        q_try = cur.copy()
        moved = _own_hand_pose(tg)
        _give_way_to_moved_hand(model, moved, q_try, config, r, j, pose.rotvec, pose.wrist_shift_m)
        new = _worst(arm, q_try[r][:, bj], tg, r, j, config, tips)
        take = r[pose.within & _lowers_worst(new, bad[r])]
        if take.size == 0:
            continue
        if cur_off is None:
            cur_off = _frames_off(model, tg, q, fps, config, tips)
        corr = extra["feasibility_correction_rad"].copy()  # each candidate's own projection joins it
        cand = cur.copy()
        cand[take[:, None], bj[None]] = q_try[take[:, None], bj[None]]
        near = cand  # the arm the follows stay near: the accepted per-frame arms, the rest as it is
        cand = _reproject(model, cand, fps, extra)  # the per-frame arms, projected
        cand_corr = extra["feasibility_correction_rad"].copy()
        best = (cur_off, cur, corr)
        best = _fewer_off(best, cand, model, tg, fps, config, extra, tips)
        for w in FOLLOW_PLACED_WEIGHTS:  # the arm following the moved hand over the stretch, under its bounds
            follow = _follow_moved_hand(model, tg, moved, cand, near, cur, take, j, fps, config, tips, w)
            if follow is not None:
                # the frames the window solve replaced carry no projection yet; elsewhere the follow
                # is ``cand``, whose projection's move stands (not the other follows')
                solved = (follow != cand).any(axis=1)
                extra["feasibility_correction_rad"] = np.where(solved[:, None], corr, cand_corr)
                follow = _reproject(model, follow, fps, extra)
                best = _fewer_off(best, follow, model, tg, fps, config, extra, tips)
        cur_off, cur, extra["feasibility_correction_rad"] = best
    return cur


#: :func:`_place_hand_poses` places each side this many times in turn, each round from the arm
#: the last one left: a frame whose placement the previous round's arm (or its neighbours') kept
#: off is tried again from where the arm now is (bench_labels' G1 real_hands, session 12: ok on
#: clips 0, 3, 6, 9 at 1 / 2 / 3 rounds 0.505 / 0.524 / 0.525; the other six at 1 / 2: 0.493 / 0.521).
HAND_POSE_ROUNDS: int = 2
#: :func:`_hand_pose_moves`' second solve puts its hinges this fraction inside each threshold.
HAND_POSE_INSIDE: float = 1.0 - 1e-3


def _hand_pose_moves(
    wrist_pos: np.ndarray, tip_hand: np.ndarray, want: np.ndarray, bounds: tuple[float, float, float]
) -> HandPose:
    """:func:`h2h.retarget.workspace.place_hand_pose` under the status ``bounds``
    (:func:`_status_bounds_si`), its hinges at :data:`h2h.retarget.workspace.PLACE_MARGIN` of them
    (room for the arm's error); where that finds no move within them, once more with the hinges at
    the thresholds themselves (:data:`HAND_POSE_INSIDE`): a fingertip that can be met only within
    the last tenth of its threshold is met there, and whether the arm then realises it is the
    caller's test (the worst error must drop; bench_labels' G1 real_hands clips 0, 3, 6, 9: 46 of
    609 such frames and sides found, ok 0.477 -> 0.489)."""
    pose = place_hand_pose(wrist_pos, tip_hand, want, *bounds)
    miss = np.flatnonzero(~pose.within)
    if miss.size == 0:
        return pose
    again = place_hand_pose(wrist_pos, tip_hand[miss], want[miss], *bounds, margin=HAND_POSE_INSIDE)
    rotvec, shift, within = pose.rotvec.copy(), pose.wrist_shift_m.copy(), pose.within.copy()
    rotvec[miss], shift[miss], within[miss] = again.rotvec, again.wrist_shift_m, again.within
    return HandPose(rotvec, shift, within)


def _fewer_off(
    best: tuple[int, np.ndarray, np.ndarray], cand: np.ndarray, model: RobotModel, tg: BodyTargets,
    fps: float, config: RetargetConfig, extra: dict, tips: FingertipTargets,
) -> tuple[int, np.ndarray, np.ndarray]:
    """``(frames off, q, feasibility correction)``: ``best`` or, where it leaves the clip with
    fewer frames off (:func:`_frames_off`), the rate-feasible ``cand`` with ``extra``'s correction."""
    off = _frames_off(model, tg, cand, fps, config, tips)
    return (off, cand, extra["feasibility_correction_rad"].copy()) if off < best[0] else best


#: :func:`_place_hand_poses` tries :func:`_follow_moved_hand` with the placed frames' wrist and
#: palm rows weighing each of these times the other frames' (which only hold the pose they had).
#: bench_labels' G1 real_hands, session 12, ok on clips 0, 3, 6, 9 with one weight of 1 / 3 / 10 /
#: 30: 0.489 / 0.498 / 0.492 / 0.461, on the other six clips 1 / 3: 0.479 / 0.493; 3 alone lost a
#: pose2sim-single frame on G1 (0.88 -> 0.87) that 1 kept.
FOLLOW_PLACED_WEIGHTS: tuple[float, ...] = (1.0, 3.0)


def _follow_moved_hand(
    model: RobotModel, tg: BodyTargets, moved: BodyTargets, q: np.ndarray, q_frame: np.ndarray,
    q_hold: np.ndarray, take: np.ndarray, j: int, fps: float, config: RetargetConfig,
    tips: FingertipTargets, weight: float = 1.0,
) -> np.ndarray | None:
    """Arm ``j`` following hand poses moved at frames ``take`` over the stretches around them
    (padded by ``config.sequence.pad_s``) under its position, velocity and acceleration bounds
    (:func:`h2h.retarget.sequence.solve_arm_window` on the give-way's wrist, elbow and palm task,
    :func:`give_way_task`), instead of each frame's arm given way alone and then projected: the
    projection moves each frame nearest in joint space, not in the task, and spreads a moved
    frame onto its neighbours (bench_labels' G1 real_hands, session 12: most frames whose moved
    hand pose the per-frame arm met were off again after the projection). The hand aims at
    ``moved``'s wrist and palm at ``take`` and elsewhere at the hand pose it has at ``q_hold``
    (the arm before the placement): the neighbours keep their fingertips where they were rather
    than chasing the original wrist and palm targets; the placed frames' rows weigh ``weight``
    times theirs (:data:`FOLLOW_PLACED_WEIGHTS`).
    ``q (T, J)``: rate-feasible, the start; ``q_frame``: the arm the solve stays near (the accepted
    per-frame arms at ``take``, the arm as it was elsewhere: not the refused per-frame arms).
    A stretch is kept where it leaves no more of its frames beyond a threshold (wrist, palm or a
    fingertip on ``tg``, as the status measures) than ``q``. Returns the new ``q``, or ``None``
    where no stretch is kept."""
    sw, T = config.sequence, len(q)
    joints = model.body_joints(j)
    fk = ChainStack([model.body_chains[j]], repeat=T).fk(np.ascontiguousarray(q_hold[:, joints]))
    aim = _own_hand_pose(tg)
    aim.wrist[:, j], aim.hand_R[:, j] = fk.pos[:, WRIST], fk.rot[:, HAND]
    aim.wrist[take, j], aim.hand_R[take, j] = moved.wrist[take, j], moved.hand_R[take, j]
    V, A, lo, hi = _window_bounds(model, joints, sw, fps)
    wrist = wrist_joints(model.body_chains[j])
    robust = sw.robust * _threshold_residual(config, False)
    mask = np.zeros(T, bool)
    mask[take] = True
    out, kept = q.copy(), False
    for s, e in rate_windows(mask, _window_pad(sw, fps)):
        t = np.arange(s, e)
        ok = tg.arm_valid[t, j] & tg.torso_valid[t]
        hold = _arm_hold(tg, t, j, ok, len(joints), wrist)
        task = give_way_task(model, aim, t, j, config.give_way)
        task.w[mask[t], 0] *= weight  # the placed frames' wrist and palm
        task.w_ori[mask[t]] *= weight
        res = solve_arm_window(
            task, q[s:e][:, joints], q_frame[s:e][:, joints], V, A, lo, hi,
            pin_start=2 if s > 0 else 0, pin_end=2 if e < T else 0, weights=sw, hold=hold, robust=robust,
        )  # fmt: skip
        old = _arm_badness(task.stack, q[s:e][:, joints], tg, t, j, config, tips)
        new = _arm_badness(task.stack, res.q, tg, t, j, config, tips)
        if _no_more_beyond(ok, new, old):
            out[s:e, joints] = res.q
            kept = True
    return out if kept else None


def _frames_off(
    model: RobotModel, tg: BodyTargets, q: np.ndarray, fps: float, config: RetargetConfig,
    tips: FingertipTargets,
) -> int:
    """How many frames of ``q`` would be changed by the guard by more than
    ``config.guard_degraded_rad`` (the status's own rate test, position-limit clips aside) or are,
    after the guard (as the labels are), beyond a threshold on either side (wrist, palm or a
    fingertip, torso frame, as the status measures). ``tips``: the fingertips at ``q``; where the
    guard moves a finger joint, its fingertips are taken at the guard's output instead."""
    T, every = len(q), np.arange(len(q))
    lo, hi, v, a = model.lower, model.upper, model.velocity_limit, model.acceleration_limit
    qg, lim, _, _ = guard_clip(q, lo, hi, v, a, 1.0 / fps)  # the labels are the guard's output
    off = ((np.abs(qg - q) > config.guard_degraded_rad) & ~lim).any(axis=1)
    fingers = np.concatenate([model.hand_joints(j) for j in range(2)])
    if not np.array_equal(qg[:, fingers], q[:, fingers]):  # the status measures the guard's fingers
        hand = ChainStack([c for hm in model.hands for c in hm.chains], repeat=T)
        tips = tips._replace(tip_hand=_fingertips_hand(model, qg, hand))
    for j in range(2):
        bj = model.body_joints(j)
        seen = tg.arm_valid[:, j] & tg.torso_valid
        arm = ChainStack([model.body_chains[j]], repeat=T)
        off |= seen & (np.maximum(*_badness_parts(arm, qg[:, bj], tg, every, j, config, tips)) > 1.0)
    return int(off.sum())


def _may_be_out_of_reach(
    model: RobotModel, tg: BodyTargets, frame_tips: FingertipTargets | None, config: RetargetConfig
) -> np.ndarray:
    """``(T, 2)`` frames and sides where some finger of the per-frame solution ``frame_tips``
    misses its target (hand frame) by more than :data:`h2h.retarget.workspace.PLACE_MARGIN` of the
    fingertip threshold: only there can the target lie that far from the finger's reachable set
    (the tip is in it). All True without ``frame_tips``."""
    T = len(tg.wrist)
    if frame_tips is None:
        return np.ones((T, 2), bool)
    want = np.stack([h.tip for h in tg.hands], axis=1)  # (T, 2, 5, 3) hand root frames
    valid = np.stack([h.valid for h in tg.hands], axis=1)
    miss = np.linalg.norm(np.where(valid[..., None], frame_tips.tip_hand - want, 0.0), axis=-1)
    return (miss > PLACE_MARGIN * config.fingertip_degraded_mm * 1e-3).any(-1)


class _ReachTests:
    """The frames a hand placement is for, for the sequence passes of one clip
    (:func:`_sequence_hands`, :func:`_place_hand_poses`): :func:`_out_of_reach` within
    :func:`_may_be_out_of_reach` of the per-frame solution's fingertips ``frame_tips``. Both passes
    ask about the same targets ``tg`` and whether a target lies beyond its finger's reach depends on
    the target alone, so each frame and side is tested once."""

    def __init__(
        self, model: RobotModel, tg: BodyTargets, frame_tips: FingertipTargets | None, config: RetargetConfig
    ) -> None:
        self.model, self.tg, self.config = model, tg, config
        self.may = _may_be_out_of_reach(model, tg, frame_tips, config)  # (T, 2)
        self._tested = np.zeros_like(self.may)
        self._out = np.zeros_like(self.may)

    def out_of_reach(self, j: int, frames: np.ndarray) -> np.ndarray:
        """``(T,)`` of the ``frames (T,)`` mask, those of side ``j`` where :attr:`may` holds and
        some finger's target is out of its reach (:func:`_out_of_reach`)."""
        frames = frames & self.may[:, j]
        new = frames & ~self._tested[:, j]
        if new.any():
            self._out[:, j] |= _out_of_reach(self.model.hands[j], self.tg.hands[j], new, self.config)
            self._tested[:, j] |= new
        return frames & self._out[:, j]


def _out_of_reach(hm: HandModel, h: HandTargets, frames: np.ndarray, config: RetargetConfig) -> np.ndarray:
    """``(T,)`` of the ``frames (T,)`` mask, those where some finger's target (hand frame) lies
    beyond :data:`h2h.retarget.workspace.PLACE_MARGIN` of the fingertip threshold from everything
    that finger reaches (:func:`h2h.retarget.workspace.fingertip_reach_mm`; a finger that only just
    reaches leaves nothing for the arm's error): the frames a placement of the hand is for."""
    out = np.zeros_like(frames)
    r = np.flatnonzero(frames)
    if r.size:
        tip = np.where(h.valid[r, :, None], h.tip[r], np.nan)
        out[r] = beyond_reach(hm, tip, PLACE_MARGIN * config.fingertip_degraded_mm)
    return out


def _aperture_kept(
    tip_old: np.ndarray, tip_new: np.ndarray, h: HandTargets, t: np.ndarray, ok: np.ndarray,
    fingers: np.ndarray | None = None, median: bool = True, p95: bool = True,
) -> bool:  # fmt: skip
    """Whether the fingertips ``tip_new (L, 5, 3)`` keep the grasp aperture (every thumb-finger
    distance against :attr:`HandTargets.aperture_tip`; ``fingers (5,)`` bool: only those fingers'
    distances) no worse than ``tip_old`` over the frames ``t`` with targets (``ok (L,)``): neither
    the median (unless ``median`` is False) nor the 95th percentile (unless ``p95`` is False) grows."""
    pair = _aperture_pairs(h, t, ok)
    if fingers is not None:
        pair &= fingers[None]
    if not pair.any():
        return True
    old, new = (aperture_error(x, h.aperture_tip[t], pair)[pair] for x in (tip_old, tip_new))
    tail = not p95 or np.percentile(new, 95) <= np.percentile(old, 95)
    return bool(tail and (not median or np.median(new) <= np.median(old)))


def _aperture_pairs(h: HandTargets, t: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """``(L, 5)`` bool: the thumb-finger pairs with targets on the frames ``t`` (``ok (L,)``:
    those frames' arm targets); the thumb column is False (unpaired)."""
    pair = h.valid[t][:, 1:] & h.valid[t][:, :1] & ok[:, None]
    return np.concatenate([np.zeros((len(t), 1), bool), pair], axis=1)


def _aperture_tail_kept(
    tip_old: np.ndarray, tip_new: np.ndarray, h: HandTargets, t: np.ndarray, ok: np.ndarray, thr_m: float
) -> bool:
    """Whether, for every thumb-finger pair (frames ``t`` with targets: :func:`_aperture_pairs`)
    and every level ``L >= thr_m``, the fingertips ``tip_new (L, 5, 3)`` have no more frames whose
    distance error exceeds ``L`` than ``tip_old``: the errors over ``thr_m``, sorted, are each no
    larger than ``tip_old``'s of the same rank (and no more of them)."""
    pair = _aperture_pairs(h, t, ok)
    old, new = (aperture_error(x, h.aperture_tip[t], pair) for x in (tip_old, tip_new))  # (L, 5)
    for f in range(1, 5):
        o, n = (-np.sort(-e[pair[:, f], f]) for e in (old, new))  # descending
        o, n = o[o > thr_m], n[n > thr_m]
        if len(n) > len(o) or (n > o[: len(n)]).any():
            return False
    return True


def extrapolate_targets(prev: BodyTargets, last: BodyTargets, steps: int) -> BodyTargets:
    """One-frame targets ``steps`` frames after ``last``, at the constant velocity from
    ``prev`` (one frame earlier) to ``last``: wrist and elbow positions linearly, the palm
    rotation by ``exp(steps log(R_last R_prev^T)) R_last``; validity is ``last``'s and, where
    ``prev`` has no target, the target holds ``last``'s."""
    both = prev.arm_valid & last.arm_valid  # (1, 2)
    wrist = np.where(both[..., None], last.wrist + steps * (last.wrist - prev.wrist), last.wrist)
    elbow = np.where(both[..., None], last.elbow + steps * (last.elbow - prev.elbow), last.elbow)
    turn = both & prev.palm_valid & last.palm_valid
    R_l = np.where(turn[..., None, None], last.hand_R, np.eye(3))
    R_p = np.where(turn[..., None, None], prev.hand_R, np.eye(3))
    hand_R = so3_exp(steps * so3_log(R_l @ np.swapaxes(R_p, -1, -2))) @ R_l  # (1, 2, 3, 3)
    hand_R = np.where(turn[..., None, None], hand_R, last.hand_R)
    return last._replace(wrist=wrist, elbow=elbow, hand_R=hand_R)


def concat_targets(rows: list[BodyTargets]) -> BodyTargets:
    """The :class:`BodyTargets` of the frames ``rows`` (each of any length), in order."""
    cat = lambda parts: [  # noqa: E731 - per field; an optional field absent (None) stays None
        None if a[0] is None else np.concatenate(a) for a in zip(*parts, strict=True)
    ]
    hands = tuple(HandTargets.concat([r.hands[j] for r in rows]) for j in range(2))
    return BodyTargets(*cat([r[:-1] for r in rows]), hands=hands)


_TIP_INDEX = np.array(
    [KEYPOINT_NAMES.index(f"{s}_hand_{n}") for s in SIDES for n in TIP_KEYPOINTS], np.int64
)  # (10,) fingertip keypoints, left then right


def _keypoint_names() -> tuple[str, ...]:
    return KEYPOINT_NAMES


class Retargeter:
    """Streaming, causal retargeter: ``step(positions_m (K, 3), valid (K,)) -> q (J,)``.

    Per-sequence state (previous solutions, smoother, guard) lives here; ``reset()`` clears it.
    Each frame is warm-started from the constant-velocity prediction ``2 q_{t-1} - q_{t-2}``;
    parts without targets hold ``q_{t-1}``. The raw IK solutions then pass a fixed-lag zero-phase
    smoother, the fixed-lag rate-feasible projection (``RetargetConfig.stream_rate_projection``)
    and, for an arm the projection moved, the fixed-lag sequence solve (``stream_sequence``),
    so ``step`` at frame ``t`` returns frame ``t - latency_frames`` (the first
    ``latency_frames`` calls return estimates of frame 0; the past is padded with frame 0, i.e. a
    start at rest), and ``last_status`` / ``last_reason`` / ``last_diagnostics`` describe that
    frame. :meth:`flush_step` emits the frames still buffered at the end of a stream. Every
    returned ``q`` (start-up and flush included) went through the guard: position, velocity and
    acceleration bounds hold over the whole returned sequence.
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
        self._stacks = _Stacks(self.model, 1, fused=True)
        self._arm_stacks = [ChainStack([arm]) for arm in self.model.body_chains[:2]]
        self._smoother = CausalSmoother(self.fps, self.config.stream_smooth_cutoff_hz)
        self._lag = FixedLagSmoother(
            self.config.stream_lag_frames, self.fps, self.config.stream_lag_cutoff_hz
        )
        self.latency_frames = self._lag.lag
        m = self.model
        self._project = (
            FixedLagProjection(
                self.fps, m.velocity_limit, m.acceleration_limit, m.lower, m.upper,
                self.config.stream_horizon_frames,
            )
            if self.config.stream_rate_projection and self._lag.lag > 0
            else None
        )  # fmt: skip
        self._guard = GuardState()
        self._window_stacks: dict[tuple[int, int], ChainStack] = {}  # (frames, arm) -> stack
        self._arm_joints = [m.body_joints(j) for j in range(2)]
        self.reset()

    def reset(self) -> None:
        """Forget the sequence (warm start, smoother and guard state)."""
        self._q_prev: np.ndarray | None = None
        self._q_prev2: np.ndarray | None = None
        self._smoother.reset()
        self._lag.reset()
        self._guard.reset()
        self._meta: dict[int, tuple] = {}  # frame -> (targets, wrist decisions, skeleton status)
        self._pushed = 0  # frames pushed into the fixed-lag buffer (virtual ones in flush too)
        self._emitted = -1  # last frame whose output was returned
        self._last_raw: np.ndarray | None = None
        self._past = np.zeros((2, self.model.dof))  # the last two outputs, oldest first
        self._n_past = 0  # how many of them there are yet
        self._last = None
        self._last_diag = None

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
        q_hold = self._q_prev[None] if warm else m.home[None]
        q_init = q_hold
        if warm and self._q_prev2 is not None:  # constant-velocity prediction as the warm start
            q_init = np.clip(2.0 * self._q_prev - self._q_prev2, m.lower, m.upper)[None]
        if tg.torso_valid[0]:
            bad = None
            if warm:
                iterations = max(cfg.stream_hand_iterations, cfg.stream_body_iterations)
                sol, bad = _solve_stream_frame(m, tg, q_init, cfg, self._stacks, iterations)
            else:
                sol = solve_stages(
                    m, tg, q_init, cfg, self._stacks, cfg.hand.iterations, cfg.body_iterations, warm=False,
                    aperture=False,
                )  # fmt: skip
            q, acc = sol.q, sol.wrist_accepted
            if cfg.give_way.enabled:
                bad = _give_way(m, tg, q, cfg, self._arm_stacks, badness=bad)
                if warm:
                    self._reseed_arms(tg, q, bad[0])
            # parts without targets hold the previous solution
            for j in range(2):
                if not tg.hands[j].valid.all():
                    q[0, m.hand_joints(j)] = q_hold[0, m.hand_joints(j)]
                if not tg.arm_valid[0, j]:
                    q[0, m.body_joints(j)] = q_hold[0, m.body_joints(j)]
                elif not tg.palm_valid[0, j]:
                    wj = m.body_joints(j)[wrist_joints(m.body_chains[j])]
                    q[0, wj] = q_hold[0, wj]
            if not tg.head_valid[0]:
                q[0, m.body_joints(2)] = q_hold[0, m.body_joints(2)]
            self._q_prev2 = self._q_prev
            self._q_prev = q[0].copy()
        else:
            q, acc = q_hold.copy(), np.zeros((1, 2), bool)
            self._q_prev2 = None  # no velocity estimate across a failed frame
        self._meta[self._pushed] = (tg, acc, skeleton_status, q[0].copy())
        self._last_raw = q[0].copy()
        return self._emit(q[0])

    def _reseed_arms(self, tg: BodyTargets, q: np.ndarray, badness: np.ndarray) -> None:
        """A warm-started arm still off target (it can stay in the wrong branch: streaming cannot
        choose the branch over the clip) is re-solved from this frame's analytic seed and kept
        only if that is better (guarded, :func:`give_way`). ``badness (2,)``: each arm's
        :func:`_arm_badness` at ``q`` (from :func:`_give_way`)."""
        m, cfg = self.model, self.config
        for j in range(2):
            if not (tg.arm_valid[0, j] and tg.torso_valid[0]) or badness[j] <= 1.0:
                continue
            seed = arm_seed(
                m.body_chains[j], self._stacks.hand_rest_R[j], m.shoulder_pos[j],
                tg.elbow[:, j], tg.wrist[:, j], tg.hand_R[:, j],
            )  # fmt: skip
            if seed is not None:
                give_way(
                    m, tg, q, cfg, np.zeros(1, np.int64), j, q_start=seed, badness=badness[j : j + 1],
                    stack=self._arm_stacks[j],
                )  # fmt: skip

    def _emit(self, q_raw: np.ndarray) -> np.ndarray:
        """Fixed-lag smoothing, causal smoothing and the guard for the frame ``k`` steps back."""
        m = self.model
        qd = self._lag.push(q_raw)
        self._pushed += 1
        frame = max(self._pushed - 1 - self._lag.lag, 0)  # the frame qd belongs to
        self._emitted = frame
        tg, acc, skeleton_status, q_raw = self._meta[frame]
        for f in [f for f in self._meta if f < frame]:
            del self._meta[f]
        feas = None
        if self._project is not None:  # the smoothed window, rate-feasible and joined to the past
            pw = self._project.project_window(self._lag, qd, self._past[2 - self._n_past :])
            qp = pw.q
            on = self.config.stream_sequence.enabled and pw.moved.any()
            if on and self._pushed - 1 - self._lag.lag >= 0:
                qp = self._sequence_window(pw, frame)
            feas, qd = (qp, qd), qp
        qs = self._smoother.step(qd)
        g = guard_step(
            qs, self._guard, m.lower, m.upper, m.velocity_limit, m.acceleration_limit, 1.0 / self.fps
        )
        self._past[0] = self._past[1]
        self._past[1] = g.q
        self._n_past = min(self._n_past + 1, 2)
        self._last = (g, qs, tg, acc, skeleton_status, q_raw, feas)
        self._last_diag = None
        return g.q

    def _sequence_window(self, pw: ProjectedWindow, frame: int) -> np.ndarray:
        """The fixed-lag sequence solve (``RetargetConfig.stream_sequence``): each arm the
        projection moved is re-solved over its window ``pw`` by
        :func:`h2h.retarget.sequence.solve_arm_window` (the give-way task of
        :func:`give_way_task`; the ``pw.n_past`` emitted frames pinned, the newest end free;
        real frames whose arm or palm has no target hold, as offline); a solution is kept when it
        lowers the window's objective. Returns the frame to emit, ``frame``, as ``(J,)``."""
        m, sw = self.model, self.config.stream_sequence
        q = pw.q.copy()
        arms = [j for j in range(2) if pw.moved[self._arm_joints[j]].any()]
        if not arms:
            return q
        L, P = pw.window.shape[0], pw.n_past
        tg, q_ref, real = self._window_targets(frame, P, pw.window)
        for j in arms:
            joints = self._arm_joints[j]
            stack = self._window_stacks.get((L, j))
            if stack is None:
                stack = self._window_stacks[(L, j)] = ChainStack([m.body_chains[j]], repeat=L)
            task = give_way_task(m, tg, np.arange(L), j, self.config.give_way, stack=stack)
            hold = np.zeros((L, len(joints)), bool)  # real frames without targets hold (as offline)
            hold[real & ~(tg.arm_valid[:, j] & tg.torso_valid)] = True
            hold[np.ix_(real & ~tg.palm_valid[:, j], wrist_joints(m.body_chains[j]))] = True
            V, A, lo, hi = _window_bounds(m, joints, sw, self.fps)
            res = solve_arm_window(
                task, pw.window[:, joints], q_ref[:, joints], V, A, lo, hi,
                pin_start=P, pin_end=0, weights=sw, hold=hold,
            )  # fmt: skip
            if res.cost < res.cost0:
                q[joints] = res.q[P]
        return q

    def _window_targets(
        self, frame: int, n_past: int, window: np.ndarray
    ) -> tuple[BodyTargets, np.ndarray, np.ndarray]:
        """Targets ``(L frames)``, the per-frame solutions ``q_ref (L, J)`` and the mask of real
        frames ``(L,)`` of the projection's ``window (L, J)``, whose row ``n_past`` is ``frame``:
        the past rows get no targets (they are pinned); the buffered frames their own targets
        and raw IK; the rows past the newest buffered frame (predicted, or padding in
        :meth:`flush_step`) the targets extrapolated at constant velocity from the last two
        (:func:`extrapolate_targets`) and the window as their reference."""
        L = window.shape[0]
        q_ref = window.copy()
        real = np.zeros(L, bool)
        rows: list[BodyTargets | None] = [None] * L
        for i in range(n_past, L):
            meta = self._meta.get(frame + i - n_past)
            if meta is None:
                break
            rows[i], q_ref[i], real[i] = meta[0], meta[3], True
        have = np.flatnonzero(real)  # frame is buffered: at least row n_past
        first, last = rows[have[0]], rows[have[-1]]
        prev = rows[have[-2]] if len(have) > 1 else last
        none = first._replace(
            arm_valid=np.zeros_like(first.arm_valid), palm_valid=np.zeros_like(first.palm_valid),
            torso_valid=np.zeros_like(first.torso_valid),
        )  # fmt: skip
        for i in range(L):
            if rows[i] is None:
                rows[i] = none if i < n_past else extrapolate_targets(prev, last, i - have[-1])
        return concat_targets(rows), q_ref, real

    def flush_step(self) -> np.ndarray | None:
        """Emit the next frame still held by the fixed-lag buffer (``None`` when none is left).

        The future is padded with the last input (as if the stream stopped there); ``last_*``
        then describe the emitted frame. Call it until ``None`` at the end of a stream to get the
        last ``latency_frames`` frames, then ``reset()`` before the next sequence.
        """
        last_frame = max(self._meta, default=-1)
        if self._last_raw is None or self._emitted >= last_frame:
            return None
        while True:
            frame = self._pushed - self._lag.lag  # the frame the next push emits
            if frame > self._emitted or frame >= last_frame:
                break
            self._lag.push(self._last_raw)  # a start-up duplicate of frame 0: skip it
            self._pushed += 1
        return self._emit(self._last_raw)

    def _diagnose(self) -> None:
        if self._last_diag is not None or self._last is None:
            return
        g, qs, tg, acc, skeleton_status, q_raw, feas = self._last
        if fast.enabled():
            diag, clean = _stream_diagnostics(
                self.model, g, qs, tg, acc, self._stacks, self.config, skeleton_status
            )  # fmt: skip
        else:
            diag, clean = _stream_diagnostics_numpy(self.model, g, qs, tg, acc, self._stacks), False
        if feas is not None:  # |q_feasible - q_smoothed|, as offline
            diag["feasibility_correction_rad"] = np.abs(feas[0] - feas[1])[None].astype(np.float32)
        if clean:  # frame_status would mark nothing (_all_clean)
            self._last_diag = (diag, "ok", "", "")
            return
        causes = None
        off = _off_target(diag, self.config)
        if off.any():
            q_raw = np.clip(q_raw, self.model.lower, self.model.upper)[None]
            causes = _cause_inputs(
                self.model, q_raw, tg, self._stacks, config=self.config, tips_off=_tips_off(diag, self.config)
            )
        st, why, codes = frame_status(
            diag, tg, np.array([skeleton_status]), self.config, causes, self.model.has_neck, off
        )
        self._last_diag = (diag, str(st[0]), str(why[0]), str(codes[0]))

    @property
    def last_diagnostics(self) -> dict[str, np.ndarray]:
        """Diagnostics ``(1, ...)`` of the last frame (computed on first access: FK of the output)."""
        self._diagnose()
        return self._last_diag[0] if self._last_diag else {}

    @property
    def last_status(self) -> str:
        """``ok | degraded | failed`` of the last frame."""
        self._diagnose()
        return self._last_diag[1] if self._last_diag else "ok"

    @property
    def last_reason(self) -> str:
        """Why the last frame is not ok ('' when ok)."""
        self._diagnose()
        return self._last_diag[2] if self._last_diag else ""

    @property
    def last_reason_codes(self) -> str:
        """The last frame's reason codes (comma-separated :data:`REASONS` keys; '' when ok)."""
        self._diagnose()
        return self._last_diag[3] if self._last_diag else ""
