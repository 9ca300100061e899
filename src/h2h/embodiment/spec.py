"""The PrimeU-compatible 60-DoF upper body as data: links, joints, limits, geometry and sites.

PrimeU's own model is not public. This spec rebuilds a robot that matches every number the paper
gives (shoulder breadth 40.4 cm, shoulder-to-head 37.1 cm, reach 80.3 cm, hand length 19.3 cm,
7-DoF arms, 3-DoF neck and waist, two 20-DoF Wuji hands). :mod:`h2h.embodiment.generate` turns it
into ``primeu.urdf``, ``primeu.xml``, ``scene.xml`` and ``embodiment.yaml``; the measurements are
then taken from those files (:mod:`h2h.embodiment.measure`), never from the constants here.

Frames (all links at the zero configuration are axis-aligned with the base unless noted):
    base (``pelvis_link``): x forward, y left, z up. Arms hang straight down along -z at q = 0,
    palms face the body (medially), thumbs point forward, fingers straight.

Joint axes (right-hand rule, in the parent-aligned joint frame):
    waist: yaw (z) -> roll (x) -> pitch (y), serial from the pelvis; +pitch bends forward.
    neck: yaw (z) -> pitch (y) -> roll (x), serial from the torso; +pitch looks down.
    arm: shoulder pitch (y; -pitch raises the arm forward), shoulder roll (x; + moves the arm to
    +y), shoulder yaw (z, along the upper arm), elbow pitch (y; -pitch flexes), wrist roll (z,
    along the forearm), wrist pitch (x: flexion/extension because the palm faces +-y),
    wrist yaw (y: radial/ulnar deviation; + is ulnar).
    hands: the Wuji hand's own joint frames, axes and limits (tables below, from
    ``wuji-hand-description`` ``urdf/{left,right}.urdf``), mounted with the Wuji palm frame
    (z towards the fingers, x out of the palm, y towards the thumb on the right hand) rotated so
    that fingers point down and palms face the body.

Units: metres, radians, seconds, kilograms, newton-metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]

SIDES = ("left", "right")
FINGER_TIPS = ("thumb", "index", "middle", "ring", "little")  # finger1..finger5 (Wuji: finger1 = thumb)
GROUPS = ("left_arm", "left_hand", "neck", "waist", "right_arm", "right_hand")  # action order of groups
ARM_JOINTS = (
    "shoulder_pitch",
    "shoulder_roll",
    "shoulder_yaw",
    "elbow_pitch",
    "wrist_roll",
    "wrist_pitch",
    "wrist_yaw",
)
NECK_JOINTS = ("neck_yaw_joint", "neck_pitch_joint", "neck_roll_joint")
WAIST_JOINTS = ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint")


@dataclass(frozen=True)
class JointSpec:
    """One URDF joint / MJCF body frame.

    Attributes:
        name: joint name.
        parent, child: link names.
        xyz: ``(3,)`` joint origin in the parent link frame [m].
        rpy: ``(3,)`` URDF roll-pitch-yaw of the joint frame in the parent frame [rad].
        axis: ``(3,)`` unit axis in the joint frame; ``None`` for a fixed joint.
        lower, upper: position limits [rad].
        velocity: velocity limit [rad/s].
        acceleration: acceleration limit [rad/s^2] (embodiment.yaml only; URDF has no field).
        effort: effort limit [N m].
        armature: MJCF rotor inertia [kg m^2]; damping: MJCF joint damping [N m s/rad].
        kp: MJCF position-actuator stiffness [N m/rad].
        source: where the numbers come from (README table).
    """

    name: str
    parent: str
    child: str
    xyz: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 | None = None
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 0.0
    acceleration: float = 0.0
    effort: float = 0.0
    armature: float = 0.0
    damping: float = 0.0
    kp: float = 0.0
    source: str = ""

    @property
    def fixed(self) -> bool:
        return self.axis is None


@dataclass(frozen=True)
class GeomSpec:
    """A primitive visual/collision shape on a link.

    ``kind`` is ``box`` (``size`` = half extents), ``sphere`` (``size[0]`` = radius) or
    ``capsule`` (``size`` = radius, half length of the straight part; z is its axis). The URDF
    writes a capsule as a ``cylinder`` of the straight part (URDF has no capsule).
    """

    link: str
    kind: str
    pos: Vec3
    rpy: Vec3
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class SiteSpec:
    """A named fixed frame: URDF fixed child link ``name``; MJCF ``<site name>`` on ``link``."""

    name: str
    link: str
    xyz: Vec3
    rpy: Vec3 = (0.0, 0.0, 0.0)
    camera_fovy_deg: float | None = None  # also emit an MJCF <camera> with this vertical FOV


@dataclass(frozen=True)
class RobotSpec:
    """The whole robot as data (see the module docstring for frames)."""

    name: str
    root_link: str
    links: tuple[str, ...]
    joints: tuple[JointSpec, ...]
    geoms: tuple[GeomSpec, ...]
    sites: tuple[SiteSpec, ...]
    masses: dict[str, float]
    groups: dict[str, tuple[str, ...]]
    keyframes: dict[str, dict[str, float]] = field(default_factory=dict)

    @property
    def action_order(self) -> tuple[str, ...]:
        return tuple(n for g in GROUPS for n in self.groups[g])


# --- Wuji hand facts (wuji-hand-description, urdf/{left,right}.urdf, MIT) -----------------------
# Columns: side (L/R), finger (1 = thumb), joint k (or "tip": the fixed link4 -> tip_link joint, xyz only),
# origin xyz [m], origin rpy [rad], axis, lower, upper [rad], effort [N m], velocity [rad/s].
# Parent of joint1 is the palm link, of joint k the link k-1.
_WUJI_TABLE = """
R 1 1 0.0084399 0.020587 0.028893 -1.328 -0.37161 -0.7307 0 1 0 0.0475 1.6033 0.4452 8.587
R 1 2 -0.0047549 -0.0058191 0.014132 0.57428 0.23677 -1.3382 0 1 0 -0.1387 0.9324 0.4259 11.1
R 1 3 -0.000266705 0.0009915016 0.03466562 0.04904945 0.01731124 1.233052 0 1 0 -0.4642 1.5623 0.1888 12.863
R 1 4 0 0.0002 0.0295 0 0 0 0 1 0 -0.4699 1.5568 0.1468 13.578
R 1 tip -0.00105 -0.0002 0.0313
R 2 1 -0.0058701 0.029434 0.091917 -0.11071 -0.071139 -0.21822 0 1 0 -0.1585 1.5604 0.6188 8.203
R 2 2 0.0022 0 0.004000006 0 0 1.570796 0 1 0 -0.37 0.37 0.1822 8.115
R 2 3 0 0.004750282 0.04361766 0 0 -1.571065 0 1 0 -0.4777 1.5485 0.2251 12.863
R 2 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4683 1.5753 0.217 13.578
R 2 tip -0.00105 0.0002 0.0267
R 3 1 -0.01046 0.0074615 0.089544 -5.0886e-05 -0.087266 0.00058387 0 1 0 -0.1644 1.5516 0.6494 8.203
R 3 2 0.0022 0 0.004000006 0 0 1.570796 0 1 0 -0.37 0.37 0.1827 8.115
R 3 3 0 0.00475 0.04361769 0 0 -1.571065 0 1 0 -0.4739 1.5512 0.2078 12.863
R 3 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4684 1.5745 0.2018 13.578
R 3 tip -0.001049087 0.0002010395 0.0267
R 4 1 -0.0076649 -0.013712 0.084429 0.090375 -0.083436 0.047127 0 1 0 -0.1554 1.5585 0.6389 8.203
R 4 2 0.002200001 0 0.004000005 0 0 1.570796 0 1 0 -0.37 0.37 0.1832 8.115
R 4 3 0 0.004749999 0.04361769 0 0 -1.571065 0 1 0 -0.4765 1.5487 0.2249 12.863
R 4 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4777 1.5634 0.2044 13.578
R 4 tip -0.00105961 0.0001904508 0.0267
R 5 1 -0.002268651 -0.03400111 0.07428134 0.1924837 -0.09251723 0.1576728 0 1 0 -0.1626 1.5585 0.6441 8.203
R 5 2 0.002200001 0 0.004000005 0 0 1.570796 0 1 0 -0.37 0.37 0.1798 8.115
R 5 3 0 0.004749999 0.04361769 0 0 -1.571065 0 1 0 -0.4768 1.549 0.2384 12.863
R 5 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4683 1.5735 0.1866 13.578
R 5 tip -0.001044639 0.0002113095 0.0267
L 1 1 0.0084399 -0.020587 0.028893 1.328 -0.37161 0.7307 0 1 0 0.0475 1.6033 0.4452 8.587
L 1 2 -0.0047549 0.0058191 0.014132 0.57428 -0.23677 -1.8034 0 -1 0 -0.1387 0.9324 0.4259 11.1
L 1 3 0.00026671 0.0009915 0.034666 -0.049049 0.017311 1.9085 0 1 0 -0.4642 1.5623 0.1888 12.863
L 1 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4699 1.5568 0.1468 13.578
L 1 tip -0.00105 0.0002 0.0313
L 2 1 -0.0058701 -0.029434 0.091917 0.11071 -0.071139 0.21822 0 1 0 -0.1585 1.5604 0.6188 8.203
L 2 2 0.0022 0 0.004000006 0 0 1.570796 0 1 0 -0.37 0.37 0.1822 8.115
L 2 3 0 0.004749999 0.04361769 0 0 -1.570528 0 1 0 -0.4777 1.5485 0.2251 12.863
L 2 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4683 1.5753 0.217 13.578
L 2 tip -0.0010521 0.0002108692 0.0267
L 3 1 -0.01046 -0.0074615 0.089544 5.0894e-05 -0.087266 -0.00058387 0 1 0 -0.1644 1.5516 0.6494 8.203
L 3 2 0.0022 0 0.004000006 0 0 1.570796 0 1 0 -0.37 0.37 0.1827 8.115
L 3 3 0 0.004749999 0.04361769 0 0 -1.570528 0 1 0 -0.4739 1.5512 0.2078 12.863
L 3 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4684 1.5745 0.2018 13.578
L 3 tip -0.0010504 0.0002026723 0.0267
L 4 1 -0.0076649 0.013712 0.084429 -0.090375 -0.083436 -0.047127 0 1 0 -0.1554 1.5585 0.6389 8.203
L 4 2 0.0022 0 0.004000005 0 0 1.570796 0 1 0 -0.37 0.37 0.1832 8.115
L 4 3 0 0.004749999 0.04361769 0 0 -1.570528 0 1 0 -0.4765 1.5487 0.2249 12.863
L 4 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4777 1.5634 0.2044 13.578
L 4 tip -0.001049983 0.0002025572 0.0267
L 5 1 -0.002268651 0.03400111 0.07428134 -0.1924837 -0.09251723 -0.1576728 0 1 0 -0.1626 1.5585 0.6441 8.203
L 5 2 0.002200001 0 0.004000005 0 0 1.570796 0 1 0 -0.37 0.37 0.1798 8.115
L 5 3 0 0.00475 0.04361769 0 0 -1.570528 0 1 0 -0.4768 1.549 0.2384 12.863
L 5 4 0 -0.0002 0.0295 0 0 0 0 1 0 -0.4683 1.5735 0.1866 13.578
L 5 tip -0.001050407 0.0002010472 0.0267
"""


def _parse_wuji(table: str) -> dict[str, list[tuple]]:
    out: dict[str, list[tuple]] = {"left": [], "right": []}
    sides = {"L": "left", "R": "right"}
    for line in table.strip().splitlines():
        side, _finger, k, *nums = line.split()
        v = [float(x) for x in nums]
        if k == "tip":
            out[sides[side]].append((tuple(v),))
        else:  # xyz, rpy, axis, lower, upper, effort, velocity
            out[sides[side]].append((tuple(v[0:3]), tuple(v[3:6]), tuple(v[6:9]), *v[9:13]))
    return out


_WUJI = _parse_wuji(_WUJI_TABLE)
WUJI_PALM_MASS_KG = 0.16914
# Hand acceleration limit: the Wuji description gives none. We assume a finger joint reaches its
# Wuji velocity limit in 50 ms: a_max = v_max / 0.05 s (documented in the README as our assumption).
HAND_ACCEL_RISE_S = 0.05

# --- body dimensions [m] (README "Derivation", steps 1-6) -------------------------------------
WAIST_HEIGHT = 0.10  # pelvis base -> waist joint centre (yaw, roll, pitch coincide)
SHOULDER_HEIGHT = 0.42  # waist centre (torso origin) -> shoulder-pitch axis level
SHOULDER_PITCH_Y = 0.180  # torso midline -> shoulder-pitch joint
SHOULDER_ROLL_OFFSET_Y = 0.022  # shoulder-pitch -> shoulder-roll joint (outwards): 2*(0.180+0.022)=0.404
UPPER_ARM_YAW_OFFSET = 0.12  # shoulder roll -> shoulder yaw joint (down the upper arm)
UPPER_ARM = 0.33  # shoulder roll -> elbow
FOREARM_ROLL_OFFSET = 0.12  # elbow -> wrist roll joint
FOREARM = 0.2752  # elbow -> wrist centre (= hand root); chosen so the measured reach is 80.3 cm
NECK_BASE_ABOVE_SHOULDER = 0.06  # shoulder level -> neck-yaw joint
NECK_PITCH_OFFSET = 0.05  # neck yaw -> neck pitch/roll joints (coincident)
HEAD_RADIUS = 0.10
HEAD_CENTRE_Z = 0.161  # in head_link; head top = 0.06 + 0.05 + 0.161 + 0.10 = 0.371 above shoulders
EGO_CAMERA_PITCH_DOWN_DEG = 40.0  # head D435 tilt below the horizon at neck q = 0
D435_RGB_FOVY_DEG = 42.0  # Intel RealSense D435 RGB vertical field of view
PALM_CENTRE_IN_HAND = (0.0141, 0.0023, 0.047)  # Wuji palm frame; y sign flips for the right hand

# --- human-like limits (README "Limits": clinical normal ranges of motion, rounded) ----------
# name: (lower, upper, velocity, acceleration, effort, armature, damping, kp) for the LEFT side;
# the right side mirrors the joints in _MIRRORED (lower, upper) -> (-upper, -lower).
_ARM_LIMITS = {
    "shoulder_pitch": (-3.05, 1.05, 3.0, 20.0, 40.0, 0.05, 2.0, 200.0),
    "shoulder_roll": (-0.52, 3.05, 3.0, 20.0, 40.0, 0.05, 2.0, 200.0),
    "shoulder_yaw": (-1.22, 1.57, 3.5, 25.0, 20.0, 0.03, 1.0, 150.0),
    "elbow_pitch": (-2.53, 0.0, 3.5, 25.0, 20.0, 0.03, 1.0, 150.0),
    "wrist_roll": (-1.31, 1.48, 4.5, 40.0, 6.0, 0.01, 0.3, 40.0),
    "wrist_pitch": (-1.40, 1.22, 4.5, 40.0, 6.0, 0.01, 0.3, 40.0),
    "wrist_yaw": (-0.35, 0.61, 4.5, 40.0, 6.0, 0.01, 0.3, 40.0),
}
_MIRRORED = {"shoulder_roll", "shoulder_yaw", "wrist_roll", "wrist_pitch"}  # sign flips for the right arm
_ARM_AXES = {
    "shoulder_pitch": (0, 1, 0),
    "shoulder_roll": (1, 0, 0),
    "shoulder_yaw": (0, 0, 1),
    "elbow_pitch": (0, 1, 0),
    "wrist_roll": (0, 0, 1),
    "wrist_pitch": (1, 0, 0),
    "wrist_yaw": (0, 1, 0),
}
_NECK_LIMITS = {  # yaw (rotation), pitch (+ = flexion, look down), roll (lateral bend)
    "neck_yaw_joint": (-1.40, 1.40, 4.0, 20.0, 5.0, 0.01, 0.5, 40.0),
    "neck_pitch_joint": (-0.79, 0.87, 4.0, 20.0, 5.0, 0.01, 0.5, 40.0),
    "neck_roll_joint": (-0.61, 0.61, 4.0, 20.0, 5.0, 0.01, 0.5, 40.0),
}
_WAIST_LIMITS = {  # yaw (rotation), roll (lateral flexion), pitch (+ = flexion forward)
    "waist_yaw_joint": (-0.79, 0.79, 1.5, 8.0, 80.0, 0.1, 5.0, 400.0),
    "waist_roll_joint": (-0.52, 0.52, 1.5, 8.0, 80.0, 0.1, 5.0, 400.0),
    "waist_pitch_joint": (-0.44, 1.05, 1.5, 8.0, 80.0, 0.1, 5.0, 400.0),
}
_HUMAN_SRC = "human-like (clinical normal ROM tables, rounded; README Limits)"

# --- colours ----------------------------------------------------------------------------------
_SHELL = (0.86, 0.87, 0.89, 1.0)
_DARK = (0.22, 0.23, 0.26, 1.0)
_JOINT = (0.35, 0.37, 0.42, 1.0)
_HAND = (0.90, 0.92, 0.93, 1.0)
_CAM = (0.08, 0.08, 0.09, 1.0)
_ACCENT = (0.15, 0.45, 0.80, 1.0)


def rot_to_rpy(R: np.ndarray) -> Vec3:
    """Rotation matrix -> URDF rpy with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` [rad]."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-9:
        return (0.0, pitch, math.atan2(-R[0, 1], R[1, 1]))
    return (math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0]))


def _cols(x: Vec3, y: Vec3, z: Vec3) -> np.ndarray:
    return np.array([x, y, z], dtype=float).T  # (3, 3), columns = frame axes


def _segment_geom(
    link: str, a: np.ndarray, b: np.ndarray, radius: float, rgba, shorten: float = 0.0
) -> GeomSpec:
    """A capsule from point ``a`` to ``b`` (link frame), optionally ending ``shorten`` before ``b``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    z = d / length
    length = max(length - shorten, 1e-4)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    centre = a + z * length / 2
    rpy = rot_to_rpy(_cols(tuple(x), tuple(y), tuple(z)))
    return GeomSpec(link, "capsule", tuple(centre.tolist()), rpy, (radius, length / 2), rgba)


def _camera_rpy(look: np.ndarray, up_hint: np.ndarray) -> Vec3:
    """rpy of a MuJoCo-convention camera frame (looks along -z, +y up) looking along ``look``."""
    z = -np.asarray(look, float) / np.linalg.norm(look)
    y = np.asarray(up_hint, float) - np.dot(up_hint, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return rot_to_rpy(_cols(tuple(x), tuple(y), tuple(z)))


def _hand(side: str, parent: str) -> tuple[list[str], list[JointSpec], list[GeomSpec], list[SiteSpec], dict]:
    """The Wuji hand of ``side`` mounted on ``parent`` (the wrist-yaw link)."""
    s = 1.0 if side == "left" else -1.0
    palm = f"{side}_palm_link"
    # Mount: hand z (fingers) -> base -z, hand x (palm normal) -> -s*y (towards the body).
    # Left: thumb (-y_hand) forward; right: thumb (+y_hand) forward.
    R_mount = _cols((0.0, -s, 0.0), (-s, 0.0, 0.0), (0.0, 0.0, -1.0))
    links = [palm]
    joints = [JointSpec(f"{side}_hand_mount_fixed", parent, palm, (0.0, 0.0, 0.0), rot_to_rpy(R_mount))]
    geoms = [
        GeomSpec(palm, "box", (-0.002, 0.0, 0.046), (0.0, 0.0, 0.0), (0.015, 0.038, 0.046), _HAND),
        GeomSpec(palm, "capsule", (-0.002, 0.0, 0.0), (math.pi / 2, 0.0, 0.0), (0.02, 0.02), _JOINT),
    ]
    masses = {palm: WUJI_PALM_MASS_KG}
    rows = _WUJI[side]
    radii = {1: 0.0095, 2: 0.0090, 3: 0.0085, 4: 0.0080}
    for f in range(1, 6):
        chain = rows[(f - 1) * 5 : f * 5]
        prev = palm
        for k in range(1, 5):
            xyz, rpy, axis, lo, hi, eff, vel = chain[k - 1]
            link = f"{side}_finger{f}_link{k}"
            joints.append(
                JointSpec(
                    f"{side}_finger{f}_joint{k}",
                    prev,
                    link,
                    xyz,
                    rpy,
                    tuple(float(a) for a in axis),
                    lo,
                    hi,
                    vel,
                    round(vel / HAND_ACCEL_RISE_S, 6),
                    eff,
                    armature=0.0005,
                    damping=0.01,
                    kp=2.0,
                    source="Wuji hand URDF",
                )
            )
            links.append(link)
            masses[link] = 0.02 if k > 1 else 0.008
            nxt = np.array(chain[k][0], float)  # next joint (or tip) origin, this link's frame
            if np.linalg.norm(nxt) > 0.008:
                geoms.append(
                    _segment_geom(
                        link, np.zeros(3), nxt, radii[k], _HAND, shorten=radii[k] if k == 4 else 0.0
                    )
                )
            else:
                geoms.append(
                    GeomSpec(link, "sphere", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (radii[k] + 0.001,), _JOINT)
                )
            prev = link
        tip = f"{side}_finger{f}_tip_link"
        joints.append(JointSpec(f"{side}_finger{f}_tip_fixed", prev, tip, chain[4][0]))
        links.append(tip)
        masses[tip] = 0.004
    sites = [
        SiteSpec(f"{side}_wrist", palm, (0.0, 0.0, 0.0)),
        SiteSpec(
            f"{side}_palm",
            palm,
            (PALM_CENTRE_IN_HAND[0], s * PALM_CENTRE_IN_HAND[1], PALM_CENTRE_IN_HAND[2]),
            # site z = palm normal (hand +x), site x = towards the middle finger (hand +z)
            rot_to_rpy(_cols((0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0))),
        ),
        SiteSpec(
            f"{side}_wrist_camera",
            palm,
            (-0.055, 0.0, 0.0),  # on the back of the wrist, over the dorsum
            _camera_rpy(
                np.array([math.sin(math.radians(10)), 0.0, math.cos(math.radians(10))]),
                np.array([-1.0, 0.0, 0.0]),
            ),
            camera_fovy_deg=D435_RGB_FOVY_DEG,
        ),
    ]
    for f, tip_name in enumerate(FINGER_TIPS, start=1):
        sites.append(SiteSpec(f"{side}_{tip_name}_tip", f"{side}_finger{f}_tip_link", (0.0, 0.0, 0.0)))
    return links, joints, geoms, sites, masses


def _arm(side: str) -> tuple[list[str], list[JointSpec], list[GeomSpec], list[SiteSpec], dict]:
    s = 1.0 if side == "left" else -1.0
    offsets = {
        "shoulder_pitch": (0.0, s * SHOULDER_PITCH_Y, SHOULDER_HEIGHT),
        "shoulder_roll": (0.0, s * SHOULDER_ROLL_OFFSET_Y, 0.0),
        "shoulder_yaw": (0.0, 0.0, -UPPER_ARM_YAW_OFFSET),
        "elbow_pitch": (0.0, 0.0, -(UPPER_ARM - UPPER_ARM_YAW_OFFSET)),
        "wrist_roll": (0.0, 0.0, -FOREARM_ROLL_OFFSET),
        "wrist_pitch": (0.0, 0.0, -(FOREARM - FOREARM_ROLL_OFFSET)),
        "wrist_yaw": (0.0, 0.0, 0.0),
    }
    links: list[str] = []
    joints: list[JointSpec] = []
    parent = "torso_link"
    for j in ARM_JOINTS:
        lo, hi, vel, acc, eff, arm, damp, kp = _ARM_LIMITS[j]
        if side == "right" and j in _MIRRORED:
            lo, hi = -hi, -lo
        link = f"{side}_{j}_link"
        joints.append(
            JointSpec(
                f"{side}_{j}_joint",
                parent,
                link,
                offsets[j],
                (0.0, 0.0, 0.0),
                tuple(map(float, _ARM_AXES[j])),
                lo,
                hi,
                vel,
                acc,
                eff,
                arm,
                damp,
                kp,
                _HUMAN_SRC,
            )
        )
        links.append(link)
        parent = link
    p = f"{side}_"
    geoms = [
        GeomSpec(
            p + "shoulder_pitch_link",
            "capsule",
            (0.0, s * 0.008, 0.0),
            (math.pi / 2, 0.0, 0.0),
            (0.052, 0.012),
            _JOINT,
        ),
        GeomSpec(p + "shoulder_roll_link", "sphere", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.05,), _SHELL),
        GeomSpec(
            p + "shoulder_yaw_link",
            "capsule",
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            (0.044, (UPPER_ARM - UPPER_ARM_YAW_OFFSET) / 2 + 0.01),
            _SHELL,
        ),
        GeomSpec(
            p + "elbow_pitch_link",
            "capsule",
            (0.0, 0.0, 0.0),
            (math.pi / 2, 0.0, 0.0),
            (0.040, 0.018),
            _JOINT,
        ),
        _segment_geom(
            p + "elbow_pitch_link", np.zeros(3), np.array([0.0, 0.0, -FOREARM_ROLL_OFFSET]), 0.036, _SHELL
        ),
        _segment_geom(
            p + "wrist_roll_link",
            np.zeros(3),
            np.array([0.0, 0.0, -(FOREARM - FOREARM_ROLL_OFFSET) + 0.035]),
            0.032,
            _SHELL,
        ),
        GeomSpec(
            p + "wrist_pitch_link",
            "capsule",
            (0.0, 0.0, 0.0),
            (0.0, math.pi / 2, 0.0),
            (0.024, 0.012),
            _JOINT,
        ),
    ]
    # the yaw link's capsule centre sits half way between shoulder-yaw and elbow
    geoms[2] = GeomSpec(
        geoms[2].link,
        "capsule",
        (0.0, 0.0, -(UPPER_ARM - UPPER_ARM_YAW_OFFSET) / 2 + 0.03),
        (0.0, 0.0, 0.0),
        (0.044, (UPPER_ARM - UPPER_ARM_YAW_OFFSET) / 2 + 0.03),
        _SHELL,
    )
    masses = {
        p + "shoulder_pitch_link": 0.8,
        p + "shoulder_roll_link": 0.8,
        p + "shoulder_yaw_link": 1.6,
        p + "elbow_pitch_link": 0.9,
        p + "wrist_roll_link": 0.7,
        p + "wrist_pitch_link": 0.25,
        p + "wrist_yaw_link": 0.15,
    }
    sites = [
        SiteSpec(p + "shoulder", p + "shoulder_roll_link", (0.0, 0.0, 0.0)),
        SiteSpec(p + "elbow", p + "elbow_pitch_link", (0.0, 0.0, 0.0)),
    ]
    h_links, h_joints, h_geoms, h_sites, h_masses = _hand(side, p + "wrist_yaw_link")
    masses.update(h_masses)
    return links + h_links, joints + h_joints, geoms + h_geoms, sites + h_sites, masses


def primeu_spec() -> RobotSpec:
    """The PrimeU-compatible robot (see the module docstring and the robot README)."""
    links = ["pelvis_link", "waist_yaw_link", "waist_roll_link", "torso_link"]
    joints: list[JointSpec] = []
    parent = "pelvis_link"
    waist_xyz = {"waist_yaw_joint": (0.0, 0.0, WAIST_HEIGHT)}
    waist_axes = {
        "waist_yaw_joint": (0.0, 0.0, 1.0),
        "waist_roll_joint": (1.0, 0.0, 0.0),
        "waist_pitch_joint": (0.0, 1.0, 0.0),
    }
    for name, child in zip(WAIST_JOINTS, links[1:], strict=True):
        lo, hi, vel, acc, eff, arm, damp, kp = _WAIST_LIMITS[name]
        joints.append(
            JointSpec(
                name,
                parent,
                child,
                waist_xyz.get(name, (0.0, 0.0, 0.0)),
                (0.0, 0.0, 0.0),
                waist_axes[name],
                lo,
                hi,
                vel,
                acc,
                eff,
                arm,
                damp,
                kp,
                _HUMAN_SRC,
            )
        )
        parent = child
    geoms = [
        GeomSpec("pelvis_link", "box", (0.0, 0.0, -0.01), (0.0, 0.0, 0.0), (0.09, 0.14, 0.06), _DARK),
        GeomSpec(
            "waist_roll_link", "capsule", (0.0, 0.0, 0.0), (0.0, math.pi / 2, 0.0), (0.06, 0.05), _JOINT
        ),
        GeomSpec("torso_link", "capsule", (0.0, 0.0, 0.12), (0.0, 0.0, 0.0), (0.10, 0.06), _DARK),
        GeomSpec("torso_link", "box", (0.0, 0.0, 0.32), (0.0, 0.0, 0.0), (0.11, 0.155, 0.12), _SHELL),
        GeomSpec("torso_link", "box", (0.112, 0.0, 0.34), (0.0, 0.0, 0.0), (0.004, 0.09, 0.06), _ACCENT),
    ]
    masses = {"pelvis_link": 6.0, "waist_yaw_link": 1.0, "waist_roll_link": 1.0, "torso_link": 12.0}
    sites = [
        SiteSpec("pelvis", "pelvis_link", (0.0, 0.0, 0.0)),
        SiteSpec(
            "torso", "torso_link", (0.0, 0.0, SHOULDER_HEIGHT)
        ),  # sternal notch: shoulder level, midline
    ]
    groups: dict[str, tuple[str, ...]] = {"waist": WAIST_JOINTS, "neck": NECK_JOINTS}
    # left arm + hand (tree order: left arm, neck, right arm under the torso)
    for side in SIDES:
        a_links, a_joints, a_geoms, a_sites, a_masses = _arm(side)
        if side == "right":  # neck between the arms in the tree
            links, joints, geoms, sites = _neck(links, joints, geoms, sites, masses)
        links += a_links
        joints += a_joints
        geoms += a_geoms
        sites += a_sites
        masses.update(a_masses)
        groups[f"{side}_arm"] = tuple(f"{side}_{j}_joint" for j in ARM_JOINTS)
        groups[f"{side}_hand"] = tuple(f"{side}_finger{f}_joint{k}" for f in range(1, 6) for k in range(1, 5))
    groups = {g: groups[g] for g in GROUPS}
    spec = RobotSpec(
        "primeu", "pelvis_link", tuple(links), tuple(joints), tuple(geoms), tuple(sites), masses, groups
    )
    home = _home(spec)
    return RobotSpec(
        spec.name,
        spec.root_link,
        spec.links,
        spec.joints,
        spec.geoms,
        spec.sites,
        masses,
        groups,
        {"home": home},
    )


def _neck(links, joints, geoms, sites, masses):
    parent = "torso_link"
    chain = (
        (
            "neck_yaw_joint",
            "neck_yaw_link",
            (0.0, 0.0, SHOULDER_HEIGHT + NECK_BASE_ABOVE_SHOULDER),
            (0.0, 0.0, 1.0),
        ),
        ("neck_pitch_joint", "neck_pitch_link", (0.0, 0.0, NECK_PITCH_OFFSET), (0.0, 1.0, 0.0)),
        ("neck_roll_joint", "head_link", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    )
    for name, child, xyz, axis in chain:
        lo, hi, vel, acc, eff, arm, damp, kp = _NECK_LIMITS[name]
        joints = joints + [
            JointSpec(
                name,
                parent,
                child,
                xyz,
                (0.0, 0.0, 0.0),
                axis,
                lo,
                hi,
                vel,
                acc,
                eff,
                arm,
                damp,
                kp,
                _HUMAN_SRC,
            )
        ]
        links = links + [child]
        parent = child
    tilt = math.radians(EGO_CAMERA_PITCH_DOWN_DEG)
    look = np.array([math.cos(tilt), 0.0, -math.sin(tilt)])
    cam_pos = (HEAD_RADIUS + 0.012, 0.0, HEAD_CENTRE_Z - 0.02)
    geoms = geoms + [
        GeomSpec(
            "torso_link",
            "capsule",
            (0.0, 0.0, SHOULDER_HEIGHT + 0.03),
            (0.0, 0.0, 0.0),
            (0.035, 0.03),
            _JOINT,
        ),
        GeomSpec("neck_yaw_link", "capsule", (0.0, 0.0, 0.025), (0.0, 0.0, 0.0), (0.032, 0.025), _JOINT),
        GeomSpec(
            "neck_pitch_link", "capsule", (0.0, 0.0, 0.0), (math.pi / 2, 0.0, 0.0), (0.03, 0.025), _DARK
        ),
        GeomSpec("head_link", "capsule", (0.0, 0.0, 0.05), (0.0, 0.0, 0.0), (0.04, 0.04), _DARK),
        GeomSpec("head_link", "sphere", (0.0, 0.0, HEAD_CENTRE_Z), (0.0, 0.0, 0.0), (HEAD_RADIUS,), _SHELL),
        GeomSpec(
            "head_link",
            "box",
            (cam_pos[0] - 0.012, 0.0, cam_pos[2]),
            (0.0, tilt, 0.0),
            (0.0125, 0.045, 0.0125),
            _CAM,
        ),
        GeomSpec(
            "head_link",
            "box",
            (0.075, 0.0, HEAD_CENTRE_Z + 0.035),
            (0.0, 0.0, 0.0),
            (0.04, 0.07, 0.018),
            _CAM,
        ),
    ]
    masses.update({"neck_yaw_link": 0.3, "neck_pitch_link": 0.3, "head_link": 2.0})
    sites = sites + [
        SiteSpec("head", "head_link", (0.0, 0.0, HEAD_CENTRE_Z)),
        SiteSpec(
            "ego_camera",
            "head_link",
            cam_pos,
            _camera_rpy(look, np.array([0.0, 0.0, 1.0])),
            camera_fovy_deg=D435_RGB_FOVY_DEG,
        ),
    ]
    return links, joints, geoms, sites


def _home(spec: RobotSpec) -> dict[str, float]:
    """A relaxed ready posture: upper arms slightly forward, elbows bent, hands half open, head down."""
    q: dict[str, float] = {n: 0.0 for n in spec.action_order}
    for side in SIDES:
        s = 1.0 if side == "left" else -1.0
        q[f"{side}_shoulder_pitch_joint"] = -0.35
        q[f"{side}_shoulder_roll_joint"] = s * 0.12
        q[f"{side}_shoulder_yaw_joint"] = 0.0
        q[f"{side}_elbow_pitch_joint"] = -1.2
        for f in range(1, 6):
            for k in range(1, 5):
                q[f"{side}_finger{f}_joint{k}"] = 0.0 if k == 2 else 0.25
        q[f"{side}_finger1_joint1"] = 0.4
    q["neck_pitch_joint"] = 0.35
    lim = {j.name: (j.lower, j.upper) for j in spec.joints if not j.fixed}
    return {n: min(max(v, lim[n][0]), lim[n][1]) for n, v in q.items()}
