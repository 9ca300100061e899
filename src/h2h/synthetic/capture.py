"""SYNTHETIC capture: a scripted parametric demonstrator seen by N virtual calibrated cameras.

Everything this module makes is synthetic and says so (``source="synthetic"``, camera names
``synthetic_cam<i>``, calibration source ``"synthetic"``). It gives ground truth for motion
recovery (MPJPE), skeletons for retargeting tests, and scenes for the demo renderer.

Demonstrator model (:class:`BodyProportions`): rounded, approximate ANSUR II (2012) 50th
percentile male dimensions (stature 1.756 m, acromial height 1.443 m, biacromial breadth
0.41 m, acromion-radiale 0.337 m, radiale-stylion 0.270 m, hand length 0.194 m, hand breadth
0.089 m). Finger segments use Buchholz et al. (1992) ratios of hand length (thumb metacarpal
0.251, proximal 0.196, distal 0.158; finger phalanx ratios per finger, scaled so that the middle
fingertip lies one hand length from the wrist). The 57 keypoints follow
:data:`h2h.artifacts.keypoints.KEYPOINT_NAMES`.

Kinematics (world frame: metres, Z up; the subject stands at the origin facing +x, its left is
+y). The upper body rotates about the pelvis by ``torso_yaw`` then ``torso_pitch`` (lean
forward). Each arm: ``R_shoulder = Ry(-flex) Rx(s abd) Rz(-s rot)`` (``s = +1`` left, ``-1``
right; ``flex`` raises the arm forward, ``abd`` sideways, ``rot`` is internal rotation), elbow
``Ry(-elbow)``, forearm pronation ``Rz(s pron)``, wrist flexion ``Rx(-s wrist)`` towards the
palm. At rest the arms hang with the palms facing the body and the thumbs forward. Fingers flex
about the hand's radial axis by ``grip`` in [0, 1] (MCP 75 deg, PIP 95 deg, DIP 65 deg at 1).

Motions (:data:`MOTIONS`): ``reach``, ``grasp``, ``pour``, ``bimanual``: keyframed joint
parameters, blended with minimum-jerk interpolation (C2-smooth), stretched over ``seconds``
(default: the natural duration of the script, :data:`NATURAL_SECONDS`, peak hand speeds
~1.5-3 m/s);
``seed`` perturbs the amplitudes by a few percent.

Cameras: ``num_cameras`` virtual pinhole cameras (small radial distortion) on an arc in front of
the subject, about 3 m away, looking at the chest. 2D keypoints are projections with Gaussian
pixel noise (``noise_px`` standard deviation per coordinate), per-keypoint confidences, random
dropouts (body keypoints and whole hands, in short bursts) and anything outside the image
dropped; they are returned as PERCEPTION's :class:`h2h.perception.ViewKeypoints`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.artifacts import (
    BODY_KEYPOINTS,
    DRAW_BONES,
    HAND_KEYPOINTS,
    KEYPOINT_NAMES,
    Skeleton,
    ViewKeypoints,
    make_session,
)
from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.capture.video import encode_mp4
from h2h.errors import ConfigError, UnknownNameError
from h2h.kinematics.lie import so3_exp

MOTIONS: tuple[str, ...] = ("reach", "grasp", "pour", "bimanual")

#: Natural duration of each script [s] (the default ``seconds``); shorter clips play it faster.
NATURAL_SECONDS: dict[str, float] = {"reach": 3.0, "grasp": 5.0, "pour": 8.0, "bimanual": 8.0}

INSTRUCTIONS: dict[str, str] = {
    "reach": "reach forward with the right hand (synthetic)",
    "grasp": "grasp the object in front of you with the right hand and lift it (synthetic)",
    "pour": "pick up the cup with the right hand and pour it (synthetic)",
    "bimanual": "pick up the box with both hands and move it to the left (synthetic)",
}


@dataclass(frozen=True)
class BodyProportions:
    """Segment dimensions of the synthetic demonstrator [m] (defaults: ANSUR II ~50th pct male)."""

    stature_m: float = 1.756
    acromial_height_m: float = 1.443
    biacromial_breadth_m: float = 0.410
    upper_arm_m: float = 0.337  # acromion - radiale
    forearm_m: float = 0.270  # radiale - stylion
    hand_length_m: float = 0.194  # wrist crease - middle fingertip
    hand_breadth_m: float = 0.089
    hip_height_m: float = 0.930  # hip joint centres
    hip_joint_separation_m: float = 0.180


# Finger bases in the hand frame (along the fingers, towards the thumb) as fractions of hand
# length / breadth, and phalanx lengths as fractions of hand length (Buchholz et al. 1992,
# phalanges rescaled so the middle fingertip is one hand length from the wrist).
_FINGERS = {  # name: (mcp_along, mcp_radial, (proximal, middle, distal))
    "index": (0.47, 0.30, (0.232, 0.137, 0.094)),
    "middle": (0.50, 0.08, (0.250, 0.153, 0.097)),
    "ring": (0.475, -0.14, (0.233, 0.148, 0.096)),
    "pinky": (0.43, -0.34, (0.185, 0.105, 0.084)),
}
_THUMB = ((0.10, 0.25), (0.251, 0.196, 0.158))  # cmc (along, radial fraction), segments
_GRIP_DEG = (75.0, 95.0, 65.0)

_ARM_PARAMS = ("flex", "abd", "rot", "elbow", "pron", "wrist", "grip")
_BODY_PARAMS = ("torso_yaw", "torso_pitch", "head_yaw", "head_pitch")

# Keyframes: (time fraction, {param: degrees (grip: 0..1)}); arm params prefixed l_/r_.
_REST = {"l_abd": 8, "r_abd": 8, "l_elbow": 15, "r_elbow": 15, "l_grip": 0.15, "r_grip": 0.15,
         "head_pitch": 10}
_GRASP = {"r_flex": 33, "r_elbow": 36, "r_rot": 20, "r_pron": 21, "torso_pitch": 25, "head_pitch": 35}
_POUR = {"r_flex": 31.5, "r_elbow": 39, "r_rot": 11.5, "r_pron": 14, "torso_pitch": 25.5, "head_pitch": 35}
_BOX = {"l_flex": 30, "l_elbow": 51, "l_rot": 26, "l_pron": 23, "r_flex": 31, "r_elbow": 51, "r_rot": 29,
        "r_pron": 25, "torso_pitch": 31, "head_pitch": 35}
_SCRIPTS: dict[str, list[tuple[float, dict[str, float]]]] = {
    "reach": [
        (0.0, {}),
        (0.45, {"r_flex": 75, "r_abd": 12, "r_elbow": 20, "r_rot": 10, "torso_pitch": 12, "r_grip": 0.05,
                "head_pitch": 25, "r_pron": 40}),
        (0.6, {"r_flex": 75, "r_abd": 12, "r_elbow": 20, "r_rot": 10, "torso_pitch": 12, "r_grip": 0.05,
               "head_pitch": 25, "r_pron": 40}),
        (1.0, {}),
    ],
    # Reach poses (_GRASP, _POUR, _BOX) put the palms on the object on the table (solved for the
    # palm centre and normal with least squares on these kinematics); the object is held while
    # the grip is closed (see held_object_poses) and put down at the same pose.
    "grasp": [
        (0.0, {}),
        (0.3, {**_GRASP, "r_grip": 0.0}),
        (0.4, {**_GRASP, "r_grip": 0.85}),
        (0.62, {"r_flex": 55, "r_elbow": 75, "r_rot": 15, "r_pron": 21, "torso_pitch": 10, "head_pitch": 25,
                "r_grip": 0.85}),
        (0.8, {**_GRASP, "r_grip": 0.85}),
        (0.88, {**_GRASP, "r_grip": 0.0}),
        (1.0, {}),
    ],
    "pour": [
        (0.0, {}),
        (0.2, {**_POUR, "r_grip": 0.0}),
        (0.3, {**_POUR, "r_grip": 0.7}),
        (0.45, {"r_flex": 65, "r_elbow": 80, "r_rot": 35, "r_pron": 20, "torso_pitch": 10, "head_pitch": 25,
                "r_grip": 0.7, "torso_yaw": 10}),
        (0.65, {"r_flex": 65, "r_elbow": 80, "r_rot": 35, "r_pron": 110, "torso_pitch": 10, "head_pitch": 25,
                "r_grip": 0.7, "torso_yaw": 10, "r_wrist": 15}),
        (0.8, {**_POUR, "r_grip": 0.7}),
        (0.9, {**_POUR, "r_grip": 0.0}),
        (1.0, {}),
    ],
    "bimanual": [
        (0.0, {}),
        (0.25, {**_BOX, "l_grip": 0.0, "r_grip": 0.0}),
        (0.35, {**_BOX, "l_grip": 0.6, "r_grip": 0.6}),
        (0.55, {**_BOX, "l_flex": 40, "r_flex": 40, "l_elbow": 68, "r_elbow": 68, "l_grip": 0.6,
                "r_grip": 0.6, "torso_pitch": 20, "head_pitch": 25}),
        (0.75, {**_BOX, "l_grip": 0.6, "r_grip": 0.6, "torso_yaw": 30, "head_yaw": 15}),
        (0.88, {**_BOX, "l_grip": 0.0, "r_grip": 0.0, "torso_yaw": 30, "head_yaw": 15}),
        (1.0, {}),
    ],
}


# ----------------------------------------------------------------------------- rotations
_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def _rot(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """Batched rotation about a principal axis: (T,) angles -> (T, 3, 3)."""
    return so3_exp(np.asarray(angle_rad, float)[..., None] * _AXES[axis])


def _axis_angle(axis: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Axes (T, 3) (any length) and angles (T,) -> (T, 3, 3)."""
    k = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    return so3_exp(k * np.asarray(angle_rad, float)[..., None])


def _mv(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(T, 3, 3) @ (T, 3) or (3,) -> (T, 3)."""
    return np.einsum("tij,tj->ti", R, np.broadcast_to(v, R.shape[:-1]))


# ----------------------------------------------------------------------------- motion script
def _min_jerk(tau: np.ndarray) -> np.ndarray:
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def motion_parameters(motion: str, t_norm: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """Joint parameters of a scripted motion at normalized times ``t_norm`` in [0, 1].

    Args:
        motion: one of :data:`MOTIONS`.
        t_norm: (T,) normalized time.
        seed: perturbs keyframe amplitudes by up to +-8 % (reproducible).

    Returns:
        ``{name: (T,)}``: angles in radians (``grip`` in [0, 1]) for ``torso_yaw``,
        ``torso_pitch``, ``head_yaw``, ``head_pitch`` and ``{l,r}_{flex,abd,rot,elbow,pron,wrist,grip}``.
    """
    if motion not in _SCRIPTS:
        raise UnknownNameError("synthetic motion", motion, MOTIONS)
    rng = np.random.default_rng(seed)
    names = list(_BODY_PARAMS) + [f"{s}_{p}" for s in "lr" for p in _ARM_PARAMS]
    keys = _SCRIPTS[motion]
    times = np.array([k[0] for k in keys])
    values = np.zeros((len(keys), len(names)))
    scales: dict[tuple, float] = {}  # keyframes that differ only in grip keep the same pose
    for i, (_, kf) in enumerate(keys):
        full = {**_REST, **kf}
        pose = tuple(sorted((k, v) for k, v in kf.items() if not k.endswith("grip")))
        if pose not in scales:
            scales[pose] = 1.0 + (rng.uniform(-0.08, 0.08) if 0 < i < len(keys) - 1 else 0.0)
        scale = scales[pose]
        for j, n in enumerate(names):
            v = full.get(n, 0.0) * (scale if not n.endswith("grip") else 1.0)
            values[i, j] = v if n.endswith("grip") else np.deg2rad(v)
    t = np.clip(np.asarray(t_norm, float), 0.0, 1.0)
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)  # (T,)
    tau = (t - times[seg]) / (times[seg + 1] - times[seg])
    s = _min_jerk(tau)[:, None]
    out = values[seg] * (1 - s) + values[seg + 1] * s  # (T, P)
    return {n: out[:, j] for j, n in enumerate(names)}


def _hand_points(origin: np.ndarray, R_hand: np.ndarray, side: int, grip: np.ndarray,
                 body: BodyProportions) -> np.ndarray:
    """21 MediaPipe-order hand keypoints (T, 21, 3) for a hand frame.

    ``R_hand`` columns: ``a`` (along the fingers), ``b`` (radial, towards the thumb) and
    ``n`` (palm normal, out of the palm) of the hand, in the world frame.
    """
    T = len(grip)
    a, b, n = R_hand[..., 0], R_hand[..., 1], R_hand[..., 2]  # (T, 3)
    L, W = body.hand_length_m, body.hand_breadth_m
    pts = np.zeros((T, 21, 3))
    pts[:, 0] = origin
    # Thumb: base direction towards the radial side and slightly in front of the palm; flexion
    # (opposition) turns it towards the palm normal and the fingers.
    (ca, cb), segs = _THUMB
    p = origin + ca * L * a + cb * W * b
    pts[:, 1] = p
    d = 0.55 * a + 0.75 * b + 0.35 * n
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    opp_axis = np.cross(d, n - 0.3 * a)
    for j, (seg, deg) in enumerate(zip(segs, (20.0, 30.0, 35.0), strict=True)):
        dj = _mv(_axis_angle(opp_axis, np.deg2rad(deg) * grip + np.deg2rad(8.0 * j)), d)
        p = p + seg * L * dj
        pts[:, 2 + j] = p
    # Fingers: MCP on the palm, phalanges flexing towards the palm normal (curl about -b ... b).
    for f, (name, (ma, mb, phal)) in enumerate(_FINGERS.items()):
        p = origin + ma * L * a + mb * W * b
        start = 5 + 4 * f
        pts[:, start] = p
        splay = np.deg2rad(6.0 * (1.5 - f)) * (1 - grip)  # fingers fan out when open
        base = np.cos(splay)[:, None] * a + np.sin(splay)[:, None] * b
        cum = np.zeros(T)
        for j, (seg, deg) in enumerate(zip(phal, _GRIP_DEG, strict=True)):
            cum = cum + np.deg2rad(deg) * grip + np.deg2rad(5.0)
            dj = np.cos(cum)[:, None] * base + np.sin(cum)[:, None] * n
            p = p + seg * L * dj
            pts[:, start + 1 + j] = p
        del name
    return pts


def synthetic_keypoints(
    motion: str, timestamps_s: np.ndarray, seed: int = 0, body: BodyProportions | None = None,
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0), heading_rad: float = 0.0,
) -> np.ndarray:
    """Ground-truth 3D keypoints of the synthetic demonstrator.

    Args:
        motion: one of :data:`MOTIONS`.
        timestamps_s: (T,) frame times [s]; the script is stretched over their span.
        seed: reproducible amplitude perturbation.
        body: proportions (default ANSUR II ~50th percentile male).
        origin_m: where the subject stands (floor point under the pelvis), world [m].
        heading_rad: the subject faces ``(cos, sin, 0)`` of this angle.

    Returns:
        (T, 57, 3) world positions [m], Z up, in :data:`KEYPOINT_NAMES` order.
    """
    body = body or BodyProportions()
    ts = np.asarray(timestamps_s, float)
    span = max(float(ts[-1] - ts[0]), 1e-9) if len(ts) > 1 else 1.0
    prm = motion_parameters(motion, (ts - ts[0]) / span, seed)
    T = len(ts)
    # Small breathing / sway so nothing is perfectly static.
    phase = np.random.default_rng(seed + 1).uniform(0, 2 * np.pi)
    sway = 0.01 * np.sin(2 * np.pi * 0.3 * (ts - ts[0]) + phase)
    pelvis = np.zeros((T, 3))
    pelvis[:, 1] = sway
    pelvis[:, 2] = body.hip_height_m
    R_torso = _rot("z", prm["torso_yaw"]) @ _rot("y", prm["torso_pitch"])  # (T, 3, 3)
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    out = np.zeros((T, len(KEYPOINT_NAMES), 3))
    h = body.hip_joint_separation_m / 2
    out[:, idx["left_hip"]] = pelvis + [0.0, h, 0.0]
    out[:, idx["right_hip"]] = pelvis + [0.0, -h, 0.0]
    up = body.acromial_height_m - body.hip_height_m
    # Head: centre at ear level, ~ stature - 0.125 m; rotates about the neck base.
    neck = pelvis + _mv(R_torso, np.array([-0.02, 0.0, up + 0.03]))
    R_head = R_torso @ _rot("z", prm["head_yaw"]) @ _rot("y", prm["head_pitch"])
    head_off = np.array([0.0, 0.0, body.stature_m - 0.125 - body.acromial_height_m - 0.03])
    face = {"nose": (0.105, 0.0, -0.02),
            "left_eye": (0.085, 0.033, 0.015), "right_eye": (0.085, -0.033, 0.015),
            "left_ear": (0.0, 0.075, 0.0), "right_ear": (0.0, -0.075, 0.0),
            "mouth_left": (0.09, 0.025, -0.055), "mouth_right": (0.09, -0.025, -0.055)}
    for name, off in face.items():
        out[:, idx[name]] = neck + _mv(R_head, head_off + np.array(off))
    for sname, s in (("left", 1.0), ("right", -1.0)):
        arm = {n: prm[f"{sname[0]}_{n}"] for n in _ARM_PARAMS}
        p = arm.__getitem__
        shoulder = pelvis + _mv(R_torso, np.array([0.0, s * body.biacromial_breadth_m / 2, up]))
        R_sh = R_torso @ _rot("y", -p("flex")) @ _rot("x", s * p("abd")) @ _rot("z", -s * p("rot"))
        elbow = shoulder + _mv(R_sh, np.array([0.0, 0.0, -body.upper_arm_m]))
        R_el = R_sh @ _rot("y", -p("elbow")) @ _rot("z", s * p("pron"))
        wrist = elbow + _mv(R_el, np.array([0.0, 0.0, -body.forearm_m]))
        R_wr = R_el @ _rot("x", -s * p("wrist"))
        # Hand frame columns: a along the fingers, b towards the thumb, n out of the palm.
        a = _mv(R_wr, np.array([0.0, 0.0, -1.0]))
        bvec = _mv(R_wr, np.array([1.0, 0.0, 0.0]))
        nvec = _mv(R_wr, np.array([0.0, -s, 0.0]))
        R_hand = np.stack([a, bvec, nvec], axis=-1)
        out[:, idx[f"{sname}_shoulder"]] = shoulder
        out[:, idx[f"{sname}_elbow"]] = elbow
        out[:, idx[f"{sname}_wrist"]] = wrist
        start = idx[f"{sname}_hand_wrist"]
        out[:, start:start + 21] = _hand_points(wrist, R_hand, int(s), p("grip"), body)
    # Place and orient the subject in the world.
    c, s_ = np.cos(heading_rad), np.sin(heading_rad)
    Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    return out @ Rz.T + np.asarray(origin_m, float)


# ----------------------------------------------------------------------------- held object
#: The scene object each script picks up, and the hands holding it (see :func:`held_object_poses`).
HELD_OBJECTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "grasp": ("cup", ("right",)),
    "pour": ("cup", ("right",)),
    "bimanual": ("box", ("left", "right")),
}
CUP_RADIUS_M, CUP_HALF_HEIGHT_M = 0.04, 0.06
BOX_HALF_EXTENTS_M = (0.08, 0.12, 0.05)
_HOLD_GRIP = 0.5  # the object is held while every holding hand's grip is at least this
_PALM_POINTS = ("hand_wrist", "hand_index_mcp", "hand_middle_mcp", "hand_pinky_mcp")


class HeldObject(NamedTuple):
    """Pose of the object a script handles, frame by frame (SYNTHETIC ground truth).

    Attributes:
        name: ``"cup"`` or ``"box"`` (the scene's geoms).
        T_world_object: (T, 4, 4) object pose (centre of the cylinder / box), world frame.
        held: (T,) True while the hand(s) hold it.
        support_z_m: height of the surface it rests on (its bottom before it is picked up).
    """

    name: str
    T_world_object: np.ndarray
    held: np.ndarray
    support_z_m: float


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _palm_frames(pos: np.ndarray, side: str, t_grip: int) -> np.ndarray:
    """(T, 4, 4) palm frames: origin the palm centre, x along the fingers, z out of the palm
    (the side the closed fingers curl to at frame ``t_grip``)."""
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    pts = {n: pos[:, idx[f"{side}_{n}"]] for n in _PALM_POINTS}
    a = _unit(pts["hand_middle_mcp"] - pts["hand_wrist"])
    n = _unit(np.cross(pts["hand_index_mcp"] - pts["hand_wrist"], pts["hand_pinky_mcp"] - pts["hand_wrist"]))
    curl = pos[t_grip, idx[f"{side}_hand_middle_tip"]] - pos[t_grip, idx[f"{side}_hand_middle_mcp"]]
    if float(curl @ n[t_grip]) < 0:
        n = -n
    n = _unit(n - np.sum(n * a, axis=-1, keepdims=True) * a)
    T = np.tile(np.eye(4), (len(pos), 1, 1))
    T[:, :3, :3] = np.stack([a, np.cross(n, a), n], axis=-1)
    T[:, :3, 3] = np.mean([pts[k] for k in _PALM_POINTS], axis=0)
    return T


def _between_hands(pos: np.ndarray) -> np.ndarray:
    """(T, 4, 4) frames midway between the palms: y from the right palm to the left one, z up."""
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    centre = {s: np.mean([pos[:, idx[f"{s}_{n}"]] for n in _PALM_POINTS], axis=0) for s in ("left", "right")}
    y = _unit(centre["left"] - centre["right"])
    z = _unit(np.array([0.0, 0.0, 1.0]) - y[:, 2:3] * y)
    T = np.tile(np.eye(4), (len(pos), 1, 1))
    T[:, :3, :3] = np.stack([np.cross(y, z), y, z], axis=-1)
    T[:, :3, 3] = 0.5 * (centre["left"] + centre["right"])
    return T


def held_object_poses(motion: str, positions_m: np.ndarray, timestamps_s: np.ndarray,
                      seed: int = 0) -> HeldObject | None:
    """Where the object of a script is, frame by frame, so the scene shows what the instruction says.

    The object rests where the palm(s) close on it (the reach poses of the scripts put the palms at
    table height), moves rigidly with the hand(s) while the grip is closed, and stays where it is
    put down. None for a script that handles no object (``reach``).

    Args:
        motion: the script; positions_m: (T, 57, 3) its ground-truth keypoints; timestamps_s: (T,);
        seed: the seed the keypoints were made with (the grip follows the same perturbed script).
    """
    if motion not in HELD_OBJECTS:
        return None
    name, hands = HELD_OBJECTS[motion]
    ts = np.asarray(timestamps_s, float)
    span = max(float(ts[-1] - ts[0]), 1e-9) if len(ts) > 1 else 1.0
    prm = motion_parameters(motion, (ts - ts[0]) / span, seed)
    grip = np.min([prm[f"{h[0]}_grip"] for h in hands], axis=0)  # (T,)
    held = grip >= _HOLD_GRIP
    if not held.any():
        return None
    t0 = int(np.argmax(held))
    T_obj = np.tile(np.eye(4), (len(ts), 1, 1))
    if len(hands) == 2:
        frames = _between_hands(positions_m)
        T_obj[t0] = frames[t0]
        half_height = BOX_HALF_EXTENTS_M[2]
    else:
        frames = _palm_frames(positions_m, hands[0], t0)
        # upright, against the palm: the cup's axis one radius (+ 12 mm) out of the palm centre
        T_obj[t0, :3, 3] = frames[t0, :3, 3] + (CUP_RADIUS_M + 0.012) * frames[t0, :3, 2]
        half_height = CUP_HALF_HEIGHT_M
    T_frame_obj = np.linalg.inv(frames[t0]) @ T_obj[t0]
    rest_z = float(T_obj[t0, 2, 3])
    for t in range(len(ts)):
        if t < t0:
            T_obj[t] = T_obj[t0]
        elif held[t]:
            T_obj[t] = frames[t] @ T_frame_obj
        else:  # put down: stays where it was let go, resting on the surface
            T_obj[t] = T_obj[t - 1]
            T_obj[t, 2, 3] = rest_z
    return HeldObject(name, T_obj, held, rest_z - half_height)


# ----------------------------------------------------------------------------- cameras
def make_synthetic_cameras(
    num_cameras: int = 4, image_size: tuple[int, int] = (1920, 1080), fov_deg: float = 60.0,
    distance_m: float = 3.0, arc_deg: float = 150.0, target_m: tuple[float, float, float] = (0.0, 0.0, 1.2),
    seed: int = 0,
) -> Calibration:
    """``num_cameras`` synthetic calibrated cameras on an arc in front of the subject (+x side).

    Args:
        num_cameras: number of cameras (>= 1).
        image_size: (width, height) [px].
        fov_deg: horizontal field of view [deg].
        distance_m: distance from ``target_m`` [m] (jittered by +-10 %).
        arc_deg: the cameras spread over this azimuth range centred on +x [deg].
        target_m: point the cameras look at (world, metres).
        seed: jitter of positions and heights.

    Returns:
        A :class:`h2h.capture.calibration.Calibration` (source ``"synthetic"``) with cameras
        named ``synthetic_cam0 ...``.
    """

    if num_cameras < 1:
        raise ConfigError(f"num_cameras must be >= 1, got {num_cameras}")
    rng = np.random.default_rng(seed + 100)
    w, hgt = image_size
    f = (w / 2) / np.tan(np.deg2rad(fov_deg) / 2)
    K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (hgt - 1) / 2], [0.0, 0.0, 1.0]])
    if num_cameras == 1:
        az = np.array([np.deg2rad(10.0)])
    else:
        az = np.deg2rad(np.linspace(-arc_deg / 2, arc_deg / 2, num_cameras))
    target = np.asarray(target_m, float)
    cams = []
    for i, a in enumerate(az):
        d = distance_m * rng.uniform(0.9, 1.1)
        pos = target + np.array([d * np.cos(a), d * np.sin(a), rng.uniform(0.3, 0.8)])
        z = target - pos
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])  # rows: camera axes in world -> world->camera rotation
        dist = np.array([rng.uniform(-0.08, -0.02), rng.uniform(0.0, 0.03), 0.0, 0.0, 0.0])
        cams.append(CameraCalibration(name=f"synthetic_cam{i}", image_size=(w, hgt), K=K, dist=dist,
                                      R_cam_world=R, t_cam_world=-R @ pos))
    return Calibration.from_cameras(cams, source="synthetic")


def project_synthetic_views(
    points_m: np.ndarray, timestamps_s: np.ndarray, calibration: Calibration, noise_px: float = 2.0,
    body_dropout: float = 0.02, hand_dropout: float = 0.05, world_noise_m: float = 0.01, seed: int = 0,
) -> dict[str, ViewKeypoints]:
    """Noisy 2D keypoints of world points in every camera (PERCEPTION's ``ViewKeypoints``).

    Args:
        points_m: (T, 57, 3) world keypoints [m].
        timestamps_s: (T,) [s].
        calibration: cameras to project into.
        noise_px: Gaussian noise standard deviation per pixel coordinate [px].
        body_dropout: probability that a body keypoint is missing in a frame of a view.
        hand_dropout: probability that a hand-dropout burst (1-4 frames) starts at a frame.
        world_noise_m: noise of the synthetic MediaPipe-style world landmarks [m].
        seed: reproducible noise.

    Returns:
        ``{camera: ViewKeypoints}`` with ``source="synthetic"``; ``world_landmarks_m`` holds the
        ground truth in camera-aligned axes, hip-centred, plus noise (as MediaPipe provides).
    """

    rng = np.random.default_rng(seed + 7)
    T, K, _ = points_m.shape
    nb = len(BODY_KEYPOINTS)
    ilh, irh = KEYPOINT_NAMES.index("left_hip"), KEYPOINT_NAMES.index("right_hip")
    out = {}
    for name, cam in calibration.items():
        uv = cam.project(points_m)  # (T, K, 2)
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
        conf = np.empty((T, K), np.float32)
        conf[:, :nb] = rng.uniform(0.6, 1.0, (T, nb))
        for h in range(2):  # one presence score per hand and frame
            conf[:, nb + 21 * h: nb + 21 * (h + 1)] = rng.uniform(0.5, 0.95, (T, 1))
        drop = rng.random((T, K)) < np.where(np.arange(K) < nb, body_dropout, 0.0)
        for h in range(2):
            starts = np.flatnonzero(rng.random(T) < hand_dropout)
            for s0 in starts:
                drop[s0:s0 + int(rng.integers(1, 5)), nb + 21 * h: nb + 21 * (h + 1)] = True
        drop |= ~cam.in_image(uv) | ~np.isfinite(uv).all(-1)
        conf[drop] = 0.0
        uv[drop] = np.nan
        hip = 0.5 * (points_m[:, ilh] + points_m[:, irh])  # (T, 3)
        wl = (points_m - hip[:, None]) @ cam.R_cam_world.T + rng.normal(0.0, world_noise_m, points_m.shape)
        wl[drop] = np.nan
        body_ok = conf[:, :nb].max(axis=1) > 0
        w, hgt = cam.image_size
        with np.errstate(invalid="ignore"):
            box = np.stack([np.nanmin(uv[..., 0], 1), np.nanmin(uv[..., 1], 1),
                            np.nanmax(uv[..., 0], 1), np.nanmax(uv[..., 1], 1)], -1) if body_ok.any() else \
                np.full((T, 4), np.nan)
        box = np.where(body_ok[:, None], box, np.nan)
        status = np.where(body_ok, "ok", "no_person")
        reason = np.where(body_ok, "", "synthetic: subject outside this view")
        out[name] = ViewKeypoints(
            camera=name, image_size=(w, hgt), frame_index=np.arange(T), timestamps_s=timestamps_s,
            uv_px=uv.astype(np.float32), confidence=conf, world_landmarks_m=wl.astype(np.float32),
            box_xyxy=box.astype(np.float32), status=status, status_reason=reason, source="synthetic",
        )
    return out


# ----------------------------------------------------------------------------- bundle
@dataclass(frozen=True)
class SyntheticCapture:
    """A synthetic capture: ground truth, cameras and noisy 2D keypoints.

    Attributes:
        skeleton_gt: ground-truth :class:`Skeleton` (``source="synthetic"``, all valid, status ok).
        calibration: the virtual cameras (``Calibration``, source ``"synthetic"``).
        keypoints_2d: ``{camera: ViewKeypoints}`` (``source="synthetic"``).
        instruction: the task text of the motion (says synthetic).
        motion: script name; fps: frame rate [Hz]; noise_px: 2D noise std [px]; seed: the seed.
    """

    skeleton_gt: Skeleton
    calibration: Calibration
    keypoints_2d: dict[str, ViewKeypoints]
    instruction: str
    motion: str
    fps: float
    noise_px: float
    seed: int
    body: BodyProportions

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(self.calibration.names)

    @property
    def positions_gt_m(self) -> np.ndarray:
        """(T, 57, 3) ground-truth keypoints [m], world frame, Z up."""
        return self.skeleton_gt.positions_m

    def held_object(self) -> HeldObject | None:
        """The object the script picks up, frame by frame (None for ``reach``)."""
        return held_object_poses(self.motion, self.positions_gt_m, self.skeleton_gt.timestamps_s, self.seed)

    def with_cameras(self, names: list[str] | tuple[str, ...]) -> SyntheticCapture:
        """The same capture seen by a subset of its cameras."""
        return replace(self, calibration=self.calibration.subset(names),
                       keypoints_2d={n: self.keypoints_2d[n] for n in names})


def make_synthetic_capture(
    motion: str = "bimanual", seconds: float | None = None, fps: float = 30.0, num_cameras: int = 4,
    noise_px: float = 2.0, seed: int = 0, image_size: tuple[int, int] = (1920, 1080),
    body_dropout: float = 0.02, hand_dropout: float = 0.05, body: BodyProportions | None = None,
) -> SyntheticCapture:
    """Make a SYNTHETIC capture of a scripted demonstrator (see the module docstring).

    Args:
        motion: one of :data:`MOTIONS` (reach, grasp, pour, bimanual).
        seconds: clip length [s]; None = the script's natural duration (:data:`NATURAL_SECONDS`),
            a shorter clip plays the same script faster.
        fps: frame rate [Hz].
        num_cameras: number of virtual exo cameras.
        noise_px: 2D Gaussian noise std per coordinate [px].
        seed: seed of motion perturbation, cameras and noise.
        image_size: (width, height) [px].
        body_dropout: per-keypoint, per-frame body dropout probability.
        hand_dropout: per-frame probability that a whole-hand dropout burst starts.
        body: demonstrator proportions (default ANSUR II ~50th percentile male).

    Returns:
        :class:`SyntheticCapture`.
    """
    if motion not in _SCRIPTS:
        raise UnknownNameError("synthetic motion", motion, MOTIONS)
    seconds = NATURAL_SECONDS[motion] if seconds is None else seconds
    if seconds <= 0 or fps <= 0:
        raise ConfigError(f"seconds and fps must be positive, got seconds={seconds}, fps={fps}")
    body = body or BodyProportions()
    T = max(int(round(seconds * fps)), 2)
    ts = np.arange(T) / fps
    pts = synthetic_keypoints(motion, ts, seed=seed, body=body)
    calib = make_synthetic_cameras(num_cameras, image_size=image_size, seed=seed)
    views = project_synthetic_views(pts, ts, calib, noise_px=noise_px, body_dropout=body_dropout,
                                    hand_dropout=hand_dropout, seed=seed)
    K = len(KEYPOINT_NAMES)
    gt = Skeleton(
        timestamps_s=ts, positions_m=pts, valid=np.ones((T, K), bool), confidence=np.ones((T, K), np.float32),
        frame_status=np.full(T, "ok"), fps=float(fps), camera_names=tuple(calib.names), source="synthetic",
        reprojection_px=np.zeros((T, K), np.float32),
        frame_status_reason=np.full(T, ""),
    )
    return SyntheticCapture(skeleton_gt=gt, calibration=calib, keypoints_2d=views,
                            instruction=INSTRUCTIONS[motion], motion=motion, fps=float(fps),
                            noise_px=float(noise_px), seed=int(seed), body=body)


def render_synthetic_view(capture: SyntheticCapture, camera: str, t: int) -> np.ndarray:
    """A SYNTHETIC stick-figure frame (H, W, 3) uint8 of the ground truth seen by ``camera``.

    Grey background, bones in white, the word SYNTHETIC in the corner. Meant for tests and
    previews (the demo renders a proper one).
    """
    import cv2

    cam = capture.calibration[camera]
    w, hgt = cam.image_size
    img = np.full((hgt, w, 3), 60, np.uint8)
    uv = cam.project(capture.positions_gt_m[t])  # (K, 2)
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    thick = max(1, int(round(min(w, hgt) / 250)))
    for a, b in DRAW_BONES:
        pa, pb = uv[idx[a]], uv[idx[b]]
        if np.isfinite(pa).all() and np.isfinite(pb).all():
            cv2.line(img, tuple(int(round(x)) for x in pa), tuple(int(round(x)) for x in pb), (235, 235, 235),
                     thick, cv2.LINE_AA)
    cv2.putText(img, "SYNTHETIC", (8, max(16, hgt // 20)), cv2.FONT_HERSHEY_SIMPLEX, max(0.4, hgt / 1200),
                (255, 80, 80), 1, cv2.LINE_AA)
    return img


def save_synthetic_session(capture: SyntheticCapture, folder: str | os.PathLike,
                           keypoints: bool = True) -> Path:
    """Write a SYNTHETIC session folder: ``calib.toml``, one stick-figure ``.mp4`` per camera,
    optionally precomputed ``<camera>_keypoints.npz`` (the noisy 2D keypoints), and
    ``session.yaml``. Returns the ``session.yaml`` path.

    With ``keypoints=True`` recovery uses the synthetic 2D keypoints instead of running a
    detector on the stick figures (which would not find a person).
    """

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    calib_path = capture.calibration.save(folder / "calib.toml")
    videos, kps = {}, {}
    for name in capture.camera_names:
        path = folder / f"{name}.mp4"
        frames = (render_synthetic_view(capture, name, t) for t in range(capture.skeleton_gt.num_frames))
        encode_mp4(path, frames, capture.fps, preset="ultrafast")
        videos[name] = path
        if keypoints:
            kps[name] = capture.keypoints_2d[name].save(folder / f"{name}_keypoints.npz")
    session = make_session(videos, calib_path, capture.instruction, keypoints=kps or None, root=folder)
    return session.save(folder / "session.yaml")


__all__ = ["MOTIONS", "NATURAL_SECONDS", "BodyProportions", "SyntheticCapture", "make_synthetic_capture",
           "make_synthetic_cameras", "synthetic_keypoints", "project_synthetic_views", "motion_parameters",
           "HAND_KEYPOINTS", "render_synthetic_view", "save_synthetic_session"]
