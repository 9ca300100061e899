"""SYNTHETIC robot-domain trajectories: scripted reach / grasp / pour motions made on the robot.

No real robot logs exist here, so this generates stand-ins for teleoperated robot episodes,
directly in the 60-DoF joint space (action order), never from human motion:

1. palm position targets ``p*(t)`` [m, robot base frame] are scripted per motion (min-jerk
   segments from the home palm positions to sampled reach points in front of the robot, a lift,
   and for ``pour`` a wrist roll about the forearm);
2. each frame takes a few damped-least-squares IK steps on the arm joints (all but the
   scripted wrist roll) toward ``p*(t)``
   with the analytic palm position Jacobians of ``emb.fk()``::
       dq = J^T (J J^T + lambda^2 I)^-1 (p* - p(q))        J: (3, 6) linear rows of one palm

3. fingers close by a scripted fraction ``g(t)`` of the way from home toward 80% of the upper
   flexion limit (abduction joints, whose limits are symmetric, stay put);
4. every frame is clamped to the position limits and to ``velocity_fraction`` of the
   velocity limits (the guard a robot controller applies).

Neck and waist stay at home except a small scripted neck pitch; robot teleoperation does not
bend the waist. The result differs in distribution from human-derived labels (no waist/neck
motion, IK-shaped arm postures, synchronous finger closures). Everything here is labelled
synthetic: names, instructions (``"synthetic robot: ..."``) and the dataset's ``robot_type``.
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from h2h.dataset.lerobot_v3 import EpisodeData, write_lerobot_v3
from h2h.embodiment import load_primeu
from h2h.errors import UnknownNameError

ROBOT_MOTIONS: tuple[str, ...] = ("reach", "grasp", "pour")
INSTRUCTIONS = {
    "reach": "synthetic robot: reach forward",
    "grasp": "synthetic robot: grasp the object",
    "pour": "synthetic robot: pour from the bottle",
}
SIDES = ("left", "right")


class SyntheticRobotEpisode(NamedTuple):
    """One SYNTHETIC robot-domain episode.

    Attributes:
        q: (T, 60) joint positions [rad], action order, within position/velocity limits.
        motion: script name (:data:`ROBOT_MOTIONS`).
        instruction: task text (starts with ``"synthetic robot:"``).
        fps: frame rate [Hz].
        palm_target_m: (T, 2, 3) scripted left/right palm targets [m] (robot base frame).
    """

    q: np.ndarray
    motion: str
    instruction: str
    fps: float
    palm_target_m: np.ndarray


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def _ramp(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    return _min_jerk((t - t0) / max(t1 - t0, 1e-9))


def _palm_jacobian(fk, q: np.ndarray, site: int, joints: np.ndarray):
    """(3, n) world position Jacobian of palm ``site`` w.r.t. ``joints``, and the palm position [m]."""
    pos, _ = fk.site_poses(q)  # (S, 3)
    J = fk.site_jacobians(q)[site, :3][:, joints]  # (3, n)
    return J, pos[site].copy()


def make_synthetic_robot_episode(
    motion: str = "reach", seconds: float = 4.0, fps: float = 30.0, seed: int = 0, emb=None,
    ik_steps: int = 3, damping: float = 0.05, velocity_fraction: float = 0.8,
) -> SyntheticRobotEpisode:
    """Generate one SYNTHETIC robot-side episode (see the module docstring).

    Args:
        motion: one of :data:`ROBOT_MOTIONS`.
        seconds: duration [s].
        fps: frame rate [Hz].
        seed: seed of the sampled targets and timing.
        emb: embodiment (default :func:`h2h.embodiment.load_primeu`).
        ik_steps: damped-least-squares steps per frame.
        damping: DLS damping lambda [m].
        velocity_fraction: fraction of the velocity limits allowed per frame.

    Returns:
        :class:`SyntheticRobotEpisode`.
    """
    if motion not in ROBOT_MOTIONS:
        raise UnknownNameError("synthetic robot motion", motion, ROBOT_MOTIONS)
    if emb is None:
        emb = load_primeu()
    rng = np.random.default_rng(seed)
    T = max(int(round(seconds * fps)), 2)
    t = np.arange(T) / fps
    lower, upper = np.asarray(emb.lower), np.asarray(emb.upper)
    dq_max = velocity_fraction * np.asarray(emb.velocity_limit) / fps
    q_home = np.clip(np.asarray(emb.keyframes["home"], np.float64), lower, upper)
    fk = emb.fk(sites=tuple(f"{s}_palm" for s in SIDES))
    p_home, _ = fk.site_poses(q_home)  # (2, 3)
    arm = {s: emb.group_indices(f"{s}_arm") for s in SIDES}
    hand = {s: emb.group_indices(f"{s}_hand") for s in SIDES}

    # which arm(s) act: reach/grasp use one or both arms, pour uses one
    options = [(0,), (1,)] if motion == "pour" else [(0,), (1,), (0, 1)]
    active = options[int(rng.integers(len(options)))]
    t_reach = rng.uniform(0.3, 0.45) * seconds
    t0 = rng.uniform(0.05, 0.15) * seconds
    target = np.repeat(p_home[None], T, axis=0)  # (T, 2, 3)
    grip = np.zeros((T, 2))
    roll = np.zeros((T, 2))
    for a in active:
        y_sign = 1.0 if SIDES[a] == "left" else -1.0
        goal = np.array([rng.uniform(0.05, 0.15), y_sign * rng.uniform(-0.12, 0.0), rng.uniform(0.0, 0.12)])
        s_reach = _ramp(t, t0, t0 + t_reach)[:, None]
        target[:, a] = p_home[a] + s_reach * goal
        if motion in ("grasp", "pour"):
            t_close = t0 + t_reach
            grip[:, a] = rng.uniform(0.5, 0.9) * _ramp(t, t_close, t_close + 0.15 * seconds)
            lift = np.array([0.0, 0.0, rng.uniform(0.04, 0.1)])
            t_lift = t_close + 0.15 * seconds
            target[:, a] += _ramp(t, t_lift, t_lift + 0.2 * seconds)[:, None] * lift
        if motion == "pour":
            t_pour = t0 + t_reach + 0.35 * seconds
            amp = rng.uniform(0.8, 1.3) * -y_sign
            roll[:, a] = amp * (_ramp(t, t_pour, t_pour + 0.15 * seconds)
                                - _ramp(t, t_pour + 0.25 * seconds, t_pour + 0.4 * seconds))

    # by role within the robot's groups: the neck's pitch joint (none without a neck), the arm's
    # wrist roll (its first joint after the elbow)
    neck = [n for n in emb.groups.get("neck", ()) if "pitch" in n]
    neck_pitch = emb.joint_index(neck[0]) if neck else None
    look = rng.uniform(0.1, 0.3) * _ramp(t, 0.0, 0.3 * seconds)
    roll_joint = {s: int(arm[s][[i for i, n in enumerate(emb.groups[f"{s}_arm"]) if "elbow" in n][0] + 1])
                  for s in SIDES}  # fmt: skip
    ik = {s: arm[s][arm[s] != roll_joint[s]] for s in SIDES}  # the roll is scripted, not solved
    close_to = {}
    for s in SIDES:
        lo, hi = lower[hand[s]], upper[hand[s]]
        flex = np.abs(lo + hi) > 1e-6  # abduction joints have symmetric limits: keep them
        close_to[s] = np.where(flex, 0.8 * hi, q_home[hand[s]])

    q = np.empty((T, emb.dof))
    q_prev = q_home.copy()
    for k in range(T):
        q_des = q_prev.copy()
        for a, s in enumerate(SIDES):
            for _ in range(ik_steps):
                J, p = _palm_jacobian(fk, q_des, a, ik[s])
                err = target[k, a] - p
                q_des[ik[s]] += J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(3), err)
                q_des = np.clip(q_des, lower, upper)
            q_des[roll_joint[s]] = q_home[roll_joint[s]] + roll[k, a]
            q_des[hand[s]] = q_home[hand[s]] + grip[k, a] * (close_to[s] - q_home[hand[s]])
        if neck_pitch is not None:
            q_des[neck_pitch] = q_home[neck_pitch] + look[k]
        q_des = np.clip(q_prev + np.clip(q_des - q_prev, -dq_max, dq_max), lower, upper)
        q[k] = q_prev = q_des
    return SyntheticRobotEpisode(q=q, motion=motion, instruction=INSTRUCTIONS[motion], fps=float(fps),
                                 palm_target_m=target)


def make_synthetic_robot_episodes(num_episodes: int = 12, seconds: float = 4.0, fps: float = 30.0,
                                  seed: int = 0, emb=None) -> list[SyntheticRobotEpisode]:
    """``num_episodes`` SYNTHETIC robot episodes cycling through :data:`ROBOT_MOTIONS`."""
    return [make_synthetic_robot_episode(ROBOT_MOTIONS[i % len(ROBOT_MOTIONS)], seconds, fps,
                                         seed=seed * 100003 + i, emb=emb) for i in range(num_episodes)]


def write_synthetic_robot_dataset(root: str | os.PathLike, num_episodes: int = 12, seconds: float = 4.0,
                                  fps: int = 30, seed: int = 0, emb=None):
    """Write SYNTHETIC robot episodes as a LeRobot v3 dataset (no video); returns its ExportResult."""

    if emb is None:
        emb = load_primeu()
    eps = make_synthetic_robot_episodes(num_episodes, seconds, fps, seed, emb)
    data = [EpisodeData(q=e.q, task=e.instruction, status=np.full(len(e.q), "ok")) for e in eps]
    return write_lerobot_v3(root, data, emb.action_order, fps, robot_type=f"{emb.name}_synthetic_robot")
