"""Synthetic human manipulation motion: human-layout skeletons with bimanual manipulation poses.

Everything here is synthetic (``Skeleton.source == "synthetic-manipulation"``). It exists to
recreate, without other people's mocap, the conditions under which retargeting real manipulation
degrades: hands near the body midline, arms crossing, hands raised to a shelf, hands close
together (handovers, two-handed holds), reaches near full arm length, and pinches (thumb tip on a
finger tip) that must stay pinches.

The human is a kinematic model with adult proportions (:class:`HumanBody`), *not* the robot: arm
and finger bone lengths, the thumb's placement and the elbow swivel are human, so the targets are
not reachable by construction (unlike :mod:`h2h.synthetic.robot_roundtrip`). A clip is a
sequence of keyframes (a random manipulation scene every ~1 s) blended with a smoothstep:

- torso: forward lean and yaw twist about the hips; the head looks at the hands;
- per arm: the wrist position in the torso frame, the elbow swivel about the shoulder-wrist axis
  (an analytic two-bone IK places the elbow), the hand orientation (pronation roll about the
  forearm plus wrist flexion and deviation);
- per hand: finger flexions (open, power grasp, relaxed) and a pinch weight ``w``: the thumb tip
  target moves to ``w`` of the way onto the index (or index + middle: tripod) tip pad; the thumb
  is placed by IK on its own bones.

Outputs world keypoints in :data:`h2h.artifacts.keypoints.KEYPOINT_NAMES` order, metres, Z up, and
per-frame pinch ground truth (:class:`ManipulationClip`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, Skeleton, hand_slice
from h2h.artifacts.keypoints import HEAD_LAYOUT_M
from h2h.kinematics.lie import axis_rotation
from h2h.retarget.convention import palm_frame

SOURCE = "synthetic-manipulation"
SIDES = ("left", "right")
SCENES = ("midline", "crossing", "raised", "close", "reach", "pinch_midline")
#: Scenes of real bimanual object manipulation beyond :data:`SCENES` (appliance and box tasks):
#: a wide two-handed box grab (palms facing, wrists about shoulder width apart or more), a high
#: reach (a wall cabinet or the top of an appliance, wrist above the shoulder), a reach near full
#: arm extension (96-99.5% of the arm), and hands held near the torso (elbows deeply flexed).
OBJECT_SCENES = ("wide_grab", "high_reach", "full_reach", "near_torso")
#: Scenes of appliance and box tasks that :data:`OBJECT_SCENES` leaves out: a box picked up from
#: low down (the torso bent over by 0.5-0.9 rad, both palms on the box), a reach across the body
#: to the far side near full extension (the torso turning with it), a reach out to the side (a
#: door handle, a side counter), a reach above the head (a top shelf), and a box carried at the
#: chest while the torso turns by 0.25-0.5 rad.
APPLIANCE_SCENES = ("floor_grab", "cross_reach", "side_reach", "overhead", "twist_carry")
GRASPS = ("open", "relaxed", "power", "pinch", "tripod")


@dataclass(frozen=True)
class HumanBody:
    """Adult proportions [m]. Finger bones per finger (thumb: cmc->mcp, mcp->ip, ip->tip)."""

    hip_height: float = 0.95
    hip_half_width: float = 0.09
    spine: float = 0.50  # mid-hip -> mid-shoulder
    shoulder_half_width: float = 0.19
    upper_arm: float = 0.30
    forearm: float = 0.26
    # palm layout in the hand frame (x towards the fingers, y towards the index side, z palm normal)
    mcp_x: tuple[float, ...] = (0.0, 0.094, 0.092, 0.086, 0.078)
    mcp_y: tuple[float, ...] = (0.0, 0.024, 0.004, -0.014, -0.031)
    bones: tuple[tuple[float, float, float], ...] = (
        (0.040, 0.033, 0.028),
        (0.045, 0.026, 0.022),
        (0.050, 0.030, 0.023),
        (0.047, 0.028, 0.022),
        (0.036, 0.021, 0.019),
    )
    thumb_cmc: tuple[float, float, float] = (0.025, 0.022, 0.012)


def varied_body(rng: np.random.Generator, base: HumanBody | None = None) -> HumanBody:
    """A human of other proportions than ``base``: stature 0.86-1.14x (short to tall), arms
    0.93-1.08x of stature-proportional, upper arm : forearm varied +-8%, shoulders 0.9-1.12x,
    hand size 0.88-1.12x of stature-proportional with the palm : finger ratio varied +-8%, the
    thumb 0.92-1.1x of the hand."""
    b = base or HumanBody()
    h = rng.uniform(0.86, 1.14)
    arm, ratio = h * rng.uniform(0.93, 1.08), rng.uniform(0.92, 1.08)
    hand, palm = h * rng.uniform(0.88, 1.12), rng.uniform(0.92, 1.08)
    thumb = rng.uniform(0.92, 1.1)
    fingers = tuple(
        tuple(hand * palm**-0.5 * x * (thumb if f == 0 else 1.0) for x in bn) for f, bn in enumerate(b.bones)
    )
    return HumanBody(
        hip_height=b.hip_height * h,
        hip_half_width=b.hip_half_width * h,
        spine=b.spine * h,
        shoulder_half_width=b.shoulder_half_width * h * rng.uniform(0.9, 1.12),
        upper_arm=b.upper_arm * arm * ratio**0.5,
        forearm=b.forearm * arm * ratio**-0.5,
        mcp_x=tuple(hand * palm**0.5 * x for x in b.mcp_x),
        mcp_y=tuple(hand * x for x in b.mcp_y),
        bones=fingers,
        thumb_cmc=tuple(hand * x for x in b.thumb_cmc),
    )


class ManipulationClip(NamedTuple):
    """A synthetic clip: the ``skeleton``, ``pinch (T, 2)`` thumb->index pinch weight in [0, 1]
    (1 = tips in contact at the pad offset), ``scene (T,)`` name of the nearest keyframe's scene."""

    skeleton: Skeleton
    pinch: np.ndarray
    scene: np.ndarray


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _smooth_keyframes(key_t: np.ndarray, key_v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Smoothstep blend of keyframe values ``key_v (N, ...)`` at times ``key_t (N,)`` -> ``(T, ...)``."""
    i = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, len(key_t) - 2)
    u = np.clip((t - key_t[i]) / (key_t[i + 1] - key_t[i]), 0.0, 1.0)
    u = u * u * (3 - 2 * u)
    u = u.reshape((-1,) + (1,) * (key_v.ndim - 1))
    return (1 - u) * key_v[i] + u * key_v[i + 1]


def _two_bone(
    a: np.ndarray, target: np.ndarray, l1: float, l2: float, bend_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Middle joint and end point of a two-bone chain from ``a`` towards ``target`` (each ``(T, 3)``);
    the middle joint bends towards ``bend_ref`` (a direction, projected off the a->target axis).
    Targets beyond reach are pulled in to 0.999 of the reach."""
    d = target - a
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    axis = d / np.maximum(dist, 1e-12)
    dist = np.clip(dist, abs(l1 - l2) + 1e-4, 0.999 * (l1 + l2))
    end = a + axis * dist
    cos_a = (l1**2 + dist**2 - l2**2) / (2 * l1 * dist)
    sin_a = np.sqrt(np.clip(1 - cos_a**2, 0, 1))
    perp = _unit(bend_ref - np.sum(bend_ref * axis, -1, keepdims=True) * axis)
    mid = a + l1 * (cos_a * axis + sin_a * perp)
    return mid, end


def _finger_points(body: HumanBody, f: int, flex: np.ndarray, spread: np.ndarray, sgn: float) -> np.ndarray:
    """Hand-frame points ``(T, 4, 3)`` (mcp, pip, dip, tip) of finger ``f`` (1..4) at flexion
    ``flex (T, 3)`` [rad] (towards the palm normal +z) and abduction ``spread (T,)`` [rad]."""
    T = flex.shape[0]
    base = np.array([body.mcp_x[f], sgn * body.mcp_y[f], 0.0])
    R = axis_rotation(2, sgn * spread)  # abduction about the palm normal
    pts = [np.broadcast_to(base, (T, 3))]
    ang = np.zeros(T)
    for k, L in enumerate(body.bones[f]):
        ang = ang + flex[:, k]
        d = np.einsum("tij,tj->ti", R, np.stack([np.cos(ang), np.zeros(T), np.sin(ang)], -1))
        pts.append(pts[-1] + L * d)
    return np.stack(pts, 1)


def _hand_points(body: HumanBody, side: str, g: dict[str, np.ndarray]) -> np.ndarray:
    """Hand-frame keypoints ``(T, 21, 3)`` (MediaPipe order) from the blended grasp parameters."""
    sgn = 1.0 if side == "left" else -1.0  # the index side is +y for the left hand, -y for the right
    T = g["flex"].shape[0]
    out = np.zeros((T, 21, 3))
    for f in range(1, 5):
        fl = g["flex"][:, f - 1, None] * np.array([1.0, 1.1, 0.75])  # pip/dip coupled to mcp
        out[:, 1 + 4 * f : 5 + 4 * f] = _finger_points(body, f, fl, g["spread"][:, f - 1], sgn)
    cmc = np.array([body.thumb_cmc[0], sgn * body.thumb_cmc[1], body.thumb_cmc[2]])
    L1, L2, L3 = body.bones[0]
    # the free thumb: its metacarpal points out and forwards, the tip curls by `thumb_flex`
    opp = g["thumb_opp"]  # (T,) opposition: 0 = alongside the index, 1 = across the palm
    u1 = _unit(np.stack([0.75 + 0 * opp, sgn * (0.6 - 0.5 * opp), 0.25 + 0.5 * opp], -1))
    mcp = cmc + L1 * u1
    c, s = np.cos(g["thumb_flex"]), np.sin(g["thumb_flex"])
    free_dir = _unit(c[:, None] * u1 + s[:, None] * np.array([0.0, -sgn * 0.3, 1.0]))
    free_tip = mcp + (L2 + L3) * 0.97 * free_dir
    # pinch: the thumb tip goes to the pad of the index tip (tripod: between index and middle)
    idx_tip, mid_tip = out[:, 8], out[:, 12]
    contact = np.where(g["tripod"][:, None] > 0.5, 0.5 * (idx_tip + mid_tip), idx_tip)
    pad = contact + np.array([-0.006, sgn * 0.012, 0.004])  # tip keypoints sit ~13 mm apart in a pinch
    w = g["pinch"][:, None]
    tip_target = (1 - w) * free_tip + w * pad
    # metacarpal turned towards the target, then two-bone IK for mcp -> ip -> tip
    u1 = _unit(0.3 * u1 + 0.7 * _unit(tip_target - cmc))
    mcp = cmc + L1 * u1
    ip, tip = _two_bone(mcp, tip_target, L2, L3, np.broadcast_to([0.0, sgn * 0.5, -1.0], (T, 3)))
    out[:, 1], out[:, 2], out[:, 3], out[:, 4] = cmc, mcp, ip, tip
    return out


def _grasp_params(rng: np.random.Generator, grasp: str) -> dict[str, np.ndarray]:
    flex = {
        "open": rng.uniform(0.0, 0.15, 4),
        "relaxed": rng.uniform(0.25, 0.5, 4),
        "power": rng.uniform(0.75, 1.05, 4),
        "pinch": np.concatenate([rng.uniform(0.8, 1.0, 1), rng.uniform(0.3, 0.9, 3)]),
        "tripod": np.concatenate([rng.uniform(0.8, 1.0, 2), rng.uniform(0.4, 0.9, 2)]),
    }[grasp]
    spread = rng.uniform(-0.05, 0.15, 4) * np.array([1.0, 0.3, -0.6, -1.0])
    pinch = 1.0 if grasp in ("pinch", "tripod") else 0.0
    return {
        "flex": flex,
        "spread": spread,
        "thumb_opp": np.array(rng.uniform(0.2, 0.6) if grasp != "power" else rng.uniform(0.6, 0.9)),
        "thumb_flex": np.array(rng.uniform(0.1, 0.6)),
        "pinch": np.array(pinch),
        "tripod": np.array(1.0 if grasp == "tripod" else 0.0),
    }


def _scene(rng: np.random.Generator, scene: str, body: HumanBody) -> dict:
    """Wrist targets in the torso frame (x forward, y left, z up, origin mid-shoulder) and hand
    poses for one keyframe."""
    reach = body.upper_arm + body.forearm
    z0 = rng.uniform(-0.38, -0.22)  # table height below the shoulders
    if scene in ("midline", "pinch_midline"):
        yc, gap = rng.uniform(-0.06, 0.06), rng.uniform(0.10, 0.25)
        wl, wr = [rng.uniform(0.28, 0.42), yc + gap / 2, z0], [rng.uniform(0.28, 0.42), yc - gap / 2, z0]
    elif scene == "crossing":
        wl = [rng.uniform(0.30, 0.42), rng.uniform(-0.16, -0.05), z0 + rng.uniform(0.0, 0.06)]
        wr = [rng.uniform(0.22, 0.34), rng.uniform(0.05, 0.16), z0 - rng.uniform(0.0, 0.06)]
    elif scene == "raised":
        up = rng.uniform(-0.05, 0.20)
        wl = [rng.uniform(0.30, 0.42), rng.uniform(0.05, 0.25), up]
        wr = [rng.uniform(0.25, 0.40), rng.uniform(-0.20, 0.0), z0 + rng.uniform(0.0, 0.15)]
        if rng.random() < 0.5:
            wl, wr = [wr[0], -wr[1], wr[2]], [wl[0], -wl[1], wl[2]]
    elif scene == "close":
        c = [rng.uniform(0.28, 0.40), rng.uniform(-0.05, 0.05), z0 + rng.uniform(0.0, 0.15)]
        gap = rng.uniform(0.05, 0.10)
        wl, wr = [c[0], c[1] + gap / 2, c[2]], [c[0], c[1] - gap / 2, c[2]]
    elif scene in OBJECT_SCENES:
        wl, wr = _object_scene(rng, scene, body, z0)
    elif scene in APPLIANCE_SCENES:
        wl, wr, torso = _appliance_scene(rng, scene, body, z0)
    else:  # reach: one arm near full length, the other resting on the table
        d = _unit(np.array([1.0, rng.uniform(-0.3, 0.5), rng.uniform(-0.5, 0.2)]))
        far = list(np.array([0.0, body.shoulder_half_width, 0.0]) + rng.uniform(0.85, 0.95) * reach * d)
        near = [rng.uniform(0.25, 0.35), -rng.uniform(0.10, 0.25), z0]
        wl, wr = (
            (far, near) if rng.random() < 0.5 else ([near[0], -near[1], near[2]], [far[0], -far[1], far[2]])
        )
    palms_facing = scene in ("close", "wide_grab", "floor_grab", "twist_carry")
    hands = []
    for j, w in enumerate((wl, wr)):
        grasp = rng.choice(GRASPS, p=[0.15, 0.15, 0.2, 0.35, 0.15])
        if scene == "pinch_midline":
            grasp = "pinch" if rng.random() < 0.7 else "tripod"
        sgn = 1.0 if j == 0 else -1.0
        # forearm supination from palm-down (positive rolls the left palm to the right, the right
        # palm to the left): palms face each other at about pi / 2
        sup = rng.uniform(1.2, 1.6) if palms_facing else rng.uniform(-0.3, 1.3)
        roll = -sgn * sup
        hands.append(
            dict(
                wrist=np.array(w, float),
                swivel=np.array(rng.uniform(0.1, 0.9)),
                roll=np.array(roll),
                flexion=np.array(rng.uniform(-0.45, 0.35)),
                deviation=np.array(rng.uniform(-0.25, 0.25)),
                **_grasp_params(rng, str(grasp)),
            )
        )
    lean, twist = rng.uniform(0.0, 0.3), rng.uniform(-0.2, 0.2)
    if scene in APPLIANCE_SCENES:  # these scenes bend or turn the torso themselves
        lean, twist = torso
    return dict(lean=np.array(lean), twist=np.array(twist), hands=hands)


def _object_scene(rng: np.random.Generator, scene: str, body: HumanBody, z0: float) -> tuple[list, list]:
    """Left and right wrist targets (torso frame, from mid-shoulder) of an :data:`OBJECT_SCENES` scene."""
    reach, sw = body.upper_arm + body.forearm, body.shoulder_half_width
    if scene == "wide_grab":  # a box between the palms
        x, half, z = rng.uniform(0.28, 0.45), sw * rng.uniform(0.8, 1.5), rng.uniform(z0, -0.05)
        return [x, half, z], [x + rng.uniform(-0.03, 0.03), -half, z + rng.uniform(-0.03, 0.03)]
    if scene == "near_torso":  # holding something against the chest or belly
        pts = [
            [rng.uniform(0.10, 0.20), sgn * rng.uniform(0.0, 0.15), rng.uniform(-0.35, -0.12)]
            for sgn in (1, -1)
        ]
        return pts[0], pts[1]
    # high_reach / full_reach: one arm reaches, the other rests on the table or helps
    if scene == "high_reach":
        d = _unit(np.array([1.0, rng.uniform(-0.2, 0.4), rng.uniform(0.3, 1.0)]))
        frac = rng.uniform(0.75, 0.97)
    else:
        d = _unit(np.array([1.0, rng.uniform(-0.4, 0.8), rng.uniform(-0.6, 0.6)]))
        frac = rng.uniform(0.96, 0.995)
    far = list(np.array([0.0, sw, 0.0]) + frac * reach * d)
    near = [rng.uniform(0.25, 0.38), -rng.uniform(0.10, 0.25), z0]
    return (far, near) if rng.random() < 0.5 else ([near[0], -near[1], near[2]], [far[0], -far[1], far[2]])


def _appliance_scene(
    rng: np.random.Generator, scene: str, body: HumanBody, z0: float
) -> tuple[list, list, tuple[float, float]]:
    """Left and right wrist targets (torso frame, from mid-shoulder) and the torso's (lean,
    twist) [rad] of an :data:`APPLIANCE_SCENES` scene."""
    reach, sw = body.upper_arm + body.forearm, body.shoulder_half_width
    if scene in ("floor_grab", "twist_carry"):  # a box between the palms, low down or at the chest
        if scene == "floor_grab":
            x, z, torso = rng.uniform(0.25, 0.45), rng.uniform(-0.5, -0.35), (rng.uniform(0.5, 0.9), 0.0)
        else:
            x, z = rng.uniform(0.25, 0.40), rng.uniform(-0.25, -0.05)
            torso = (rng.uniform(0.0, 0.2), rng.choice([-1.0, 1.0]) * rng.uniform(0.25, 0.5))
        half = sw * rng.uniform(0.7, 1.3)
        return [x, half, z], [x + rng.uniform(-0.03, 0.03), -half, z + rng.uniform(-0.03, 0.03)], torso
    sgn = 1.0 if rng.random() < 0.5 else -1.0  # the reaching arm: left (+1) or right (-1)
    if scene == "cross_reach":  # to the far side: the torso turns towards it
        d = np.array([1.0, -sgn * rng.uniform(0.5, 1.2), rng.uniform(-0.4, 0.3)])
        torso = (rng.uniform(0.0, 0.3), -sgn * rng.uniform(0.1, 0.45))
    elif scene == "side_reach":
        d = np.array([rng.uniform(0.1, 0.7), sgn, rng.uniform(-0.3, 0.4)])
        torso = (rng.uniform(0.0, 0.2), rng.uniform(-0.2, 0.2))
    else:  # overhead: above the head, the torso upright
        d = np.array([rng.uniform(0.2, 0.8), sgn * rng.uniform(0.0, 0.4), 1.0])
        torso = (rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2))
    far = np.array([0.0, sgn * sw, 0.0]) + rng.uniform(0.85, 0.98) * reach * _unit(d)
    near = [rng.uniform(0.25, 0.38), -sgn * rng.uniform(0.10, 0.25), z0]
    wl, wr = (list(far), near) if sgn > 0 else (near, list(far))
    return wl, wr, torso


def _paced_keyframes(
    rng: np.random.Generator, scenes: tuple[str, ...], body: HumanBody, t_end: float, period_s: float,
    mean_speed_mps: float,
) -> tuple[np.ndarray, list[str], list[dict]]:
    """Keyframe times, scene names and scenes whose blends (0.65 of each interval) move the
    wrists at most ``mean_speed_mps`` on average (torso frame, straight line)."""
    names = [str(rng.choice(scenes))]
    keys, key_t = [_scene(rng, names[0], body)], [0.0]
    while key_t[-1] < t_end:
        names.append(str(rng.choice(scenes)))
        keys.append(_scene(rng, names[-1], body))
        hands = keys[-1]["hands"], keys[-2]["hands"]
        travel = max(np.linalg.norm(hands[0][j]["wrist"] - hands[1][j]["wrist"]) for j in (0, 1))
        key_t.append(key_t[-1] + max(period_s * rng.uniform(0.6, 1.4), travel / (0.65 * mean_speed_mps)))
    return np.array(key_t), names, keys


def synthetic_manipulation_clip(
    T: int = 240,
    fps: float = 30.0,
    seed: int = 0,
    body: HumanBody | None = None,
    scenes: tuple[str, ...] = SCENES,
    key_period_s: float = 1.0,
    mean_wrist_speed_mps: float | None = None,
) -> ManipulationClip:
    """A synthetic bimanual manipulation clip of ``T`` frames (see the module docstring).

    Args:
        scenes: the scene types keyframes are drawn from (uniformly).
        key_period_s: mean time between keyframes [s] (each interval drawn in [0.6, 1.4] x).
        mean_wrist_speed_mps: if given, each interval is also long enough that no wrist moves
            faster than this on average while blending (:data:`OBJECT_SCENES` travel far: a high
            reach to the torso in one second is a 2 m/s swing, faster than people handle objects).
    """
    body = body or HumanBody()
    rng = np.random.default_rng(seed)
    t = np.arange(T) / fps
    if mean_wrist_speed_mps is None:
        key_t = [0.0]
        while key_t[-1] < t[-1]:
            key_t.append(key_t[-1] + key_period_s * rng.uniform(0.6, 1.4))
        key_t = np.array(key_t)
        names = [str(rng.choice(scenes)) for _ in key_t]
        keys = [_scene(rng, n, body) for n in names]
    else:
        key_t, names, keys = _paced_keyframes(rng, scenes, body, t[-1], key_period_s, mean_wrist_speed_mps)
    # hold each keyframe for a third of its interval (manipulation dwells), then blend
    hold_t = np.sort(np.concatenate([key_t, key_t[:-1] + 0.35 * np.diff(key_t)]))
    order = np.repeat(np.arange(len(keys)), 2)[: len(hold_t)]

    def blend(get) -> np.ndarray:  # noqa: ANN001
        return _smooth_keyframes(hold_t, np.stack([np.asarray(get(keys[i]), float) for i in order]), t)

    lean, twist = blend(lambda k: k["lean"]), blend(lambda k: k["twist"])
    pelvis = np.array([0.0, 0.0, body.hip_height])
    R_torso = axis_rotation(2, twist) @ axis_rotation(1, lean)  # world <- torso (yaw, then forward lean)
    mid_sh = pelvis + body.spine * R_torso[:, :, 2]
    K = len(KEYPOINT_NAMES)
    P = np.full((T, K, 3), np.nan)
    kp = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    for s, sgn in (("left", 1.0), ("right", -1.0)):
        P[:, kp[f"{s}_hip"]] = pelvis + [0.0, sgn * body.hip_half_width, 0.0]
    pinch = np.zeros((T, 2))
    hand_centres = []
    for j, (s, sgn) in enumerate((("left", 1.0), ("right", -1.0))):
        sh = mid_sh + sgn * body.shoulder_half_width * R_torso[:, :, 1]
        wrist_t = blend(lambda k, j=j: k["hands"][j]["wrist"])  # torso frame, from mid-shoulder
        W = mid_sh + np.einsum("tij,tj->ti", R_torso, wrist_t)
        # elbow swivel: 0 = straight down (in the torso frame), 1 = out to the side
        sw = blend(lambda k, j=j: k["hands"][j]["swivel"])
        down, out = -R_torso[:, :, 2], sgn * R_torso[:, :, 1]
        ref = np.cos(sw)[:, None] * down + np.sin(sw)[:, None] * out
        E, W = _two_bone(sh, W, body.upper_arm, body.forearm, ref)
        fdir = _unit(W - E)
        # hand frame: x along the forearm, palm normal z facing down at roll 0; then roll/flex/dev
        z0 = _unit(-R_torso[:, :, 2] - np.sum(-R_torso[:, :, 2] * fdir, -1, keepdims=True) * fdir)
        R_f = np.stack([fdir, np.cross(z0, fdir), z0], -1)
        roll = blend(lambda k, j=j: k["hands"][j]["roll"])
        flexion = blend(lambda k, j=j: k["hands"][j]["flexion"])
        dev = blend(lambda k, j=j: k["hands"][j]["deviation"])
        R_h = R_f @ axis_rotation(0, roll) @ axis_rotation(1, -flexion) @ axis_rotation(2, sgn * dev)
        g = {
            key: blend(lambda k, j=j, key=key: k["hands"][j][key])
            for key in ("flex", "spread", "thumb_opp", "thumb_flex", "pinch", "tripod")
        }
        g["pinch"] = np.clip((g["pinch"] - 0.5) * 2.5 + 0.5, 0.0, 1.0)  # pinch closes late, holds
        pinch[:, j] = g["pinch"]
        local = _hand_points(body, s, g)  # (T, 21, 3) hand frame
        world = W[:, None] + np.einsum("tij,tkj->tki", R_h, local)
        P[:, hand_slice(s)] = world
        P[:, kp[f"{s}_shoulder"]], P[:, kp[f"{s}_elbow"]], P[:, kp[f"{s}_wrist"]] = sh, E, W
        hand_centres.append(world[:, 9])
    # head: above the shoulders, looking at the hands
    head_c = mid_sh + 0.22 * R_torso[:, :, 2] + 0.02 * R_torso[:, :, 0]
    look = _unit(0.5 * (hand_centres[0] + hand_centres[1]) - head_c)
    yaw = np.arctan2(look[:, 1], look[:, 0])
    pitch = np.clip(-np.arcsin(np.clip(look[:, 2], -1, 1)), -0.2, 0.8) * 0.7
    R_head = axis_rotation(2, yaw) @ axis_rotation(1, pitch)
    for name, xyz in HEAD_LAYOUT_M.items():
        P[:, kp[name]] = head_c + np.einsum("tij,j->ti", R_head, np.array(xyz))
    valid = np.isfinite(P).all(-1)
    skel = Skeleton(
        timestamps_s=t,
        positions_m=P,
        valid=valid,
        confidence=valid.astype(np.float32),
        frame_status=np.full(T, "ok"),
        fps=fps,
        source=SOURCE,
    )
    nearest = np.clip(np.searchsorted(key_t, t), 0, len(names) - 1)
    return ManipulationClip(skel, pinch, np.array(names)[nearest])


#: ``Skeleton.source`` of :func:`with_real_hands`: synthetic bodies, real hand poses.
SOURCE_REAL_HANDS = "synthetic-manipulation+real-hands"


def _palm(kp: np.ndarray, side: str):  # noqa: ANN202 - convention.Frame
    """The palm frame of hand keypoints ``(T, 21, 3)`` (MediaPipe order: wrist 0, index MCP 5,
    middle MCP 9, pinky MCP 17)."""
    return palm_frame(kp[:, 0], kp[:, 5], kp[:, 9], kp[:, 17], side)


def ping_pong(i: np.ndarray, n: int) -> np.ndarray:
    """Frame indices ``i`` of a recording of ``n`` frames played forwards, then backwards, and so
    on (``0 .. n-1, n-2 .. 0, 1 ..``): consecutive indices stay neighbours, where cycling
    (``i % n``) jumps from the last frame to the first (the dex-retargeting hand: 118 mm in one
    frame, 3.5 m/s, a teleport no hand makes; its own largest step is 85 mm)."""
    i = np.asarray(i, np.int64)
    if n <= 1:
        return np.zeros_like(i)
    k = i % (2 * (n - 1))
    return np.where(k < n, k, 2 * (n - 1) - k)


def with_real_hands(clip: ManipulationClip, right_hand_kp: np.ndarray, offset: int = 0) -> ManipulationClip:
    """``clip`` with each hand's pose replaced by a real recorded one: the frames of
    ``right_hand_kp (N, 21, 3)`` (a real right hand, MediaPipe order, metres; e.g. the
    dex-retargeting clip) from ``offset`` on (played forwards and backwards, :func:`ping_pong`:
    a clip longer than the recording turns round at its ends instead of jumping from its last
    pose to its first), in its own palm frame, scaled to the
    synthetic hand's length (wrist -> middle MCP), put at the synthetic wrist in the synthetic
    palm's orientation. The left hand is the mirror image (``y -> -y`` in the palm frame), taken
    half the recording later. Real fingers spread, flex and oppose as people's do, which the
    synthetic grasp model only approximates. The pinch ground truth is unknown (zeros)."""
    P = clip.skeleton.positions_m.copy()
    T, N = P.shape[0], right_hand_kp.shape[0]
    real = np.asarray(right_hand_kp, float)
    rf = _palm(real, "right")
    local = np.einsum("tji,tkj->tki", rf.R, real - real[:, :1])  # (N, 21, 3) real palm frame
    L_real = np.median(np.linalg.norm(local[:, 9], axis=-1))
    for side, start in (("right", offset), ("left", offset + N // 2)):
        sl = hand_slice(side)
        syn = P[:, sl]
        sf = _palm(syn, side)
        L_syn = np.median(np.linalg.norm(syn[:, 9] - syn[:, 0], axis=-1))
        loc = local[ping_pong(start + np.arange(T), N)] * (L_syn / L_real)  # (T, 21, 3)
        if side == "left":
            loc = loc * np.array([1.0, -1.0, 1.0])  # the mirror image: a left hand
        P[:, sl] = syn[:, :1] + np.einsum("tij,tkj->tki", sf.R, loc)
    valid = np.isfinite(P).all(-1)
    sk = clip.skeleton
    skel = Skeleton(
        timestamps_s=sk.timestamps_s, positions_m=P, valid=valid, confidence=valid.astype(np.float32),
        frame_status=sk.frame_status, fps=sk.fps, source=SOURCE_REAL_HANDS,
    )  # fmt: skip
    return ManipulationClip(skel, np.zeros_like(clip.pinch), clip.scene)
