"""Anthropometric measurements of a robot model, taken from its MJCF file (MuJoCo FK at q = 0).

Definitions follow the paper's table "Action-relevant anthropometric scale alignment":

* shoulder breadth: distance between the left and right shoulder-roll joint centres;
* shoulder-to-head: head visual top (highest point of the head link's geoms) minus the
  shoulder-roll level (mean z of the two shoulder-roll joint centres);
* reach: ``|p_palm - p_shoulder_roll| + |p_middle_tip - p_palm|`` with the arm straight (q = 0,
  or the MJCF keyframe ``measure`` when the robot's arm is not straight at zero, e.g. the G1);
* hand length: ``|p_middle_tip - p_wrist|`` (wrist site = hand root on the wrist axis).

Reach and hand length are the mean of the two sides (the model is mirror symmetric; both sides
are reported too). Human reference: ANSUR II 50th-percentile male as quoted by the paper.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.errors import EmbodimentError
from h2h.mujoco_env import import_mujoco

HUMAN_ANSUR_CM = {
    "shoulder_breadth_cm": 41.5,
    "shoulder_to_head_cm": 31.5,
    "reach_cm": 78.6,
    "hand_length_cm": 19.3,
}
PAPER_PRIMEU_CM = {
    "shoulder_breadth_cm": 40.4,
    "shoulder_to_head_cm": 37.1,
    "reach_cm": 80.3,
    "hand_length_cm": 19.3,
}
LABELS = {
    "shoulder_breadth_cm": "Shoulder breadth",
    "shoulder_to_head_cm": "Shoulder-to-head height",
    "reach_cm": "Shoulder-to-middle-fingertip reach",
    "hand_length_cm": "Hand length",
}


class Measurements(NamedTuple):
    """Measured dimensions [cm] and per-side details [cm]."""

    shoulder_breadth_cm: float
    shoulder_to_head_cm: float
    reach_cm: float
    hand_length_cm: float
    per_side: dict[str, dict[str, float]]

    def as_dict(self) -> dict:
        """The JSON payload of ``h2h robot measure --json``."""
        values = {k: round(float(getattr(self, k)), 3) for k in HUMAN_ANSUR_CM}
        return {
            **values,
            "human": dict(HUMAN_ANSUR_CM),
            "ratio": {k: round(values[k] / HUMAN_ANSUR_CM[k], 3) for k in HUMAN_ANSUR_CM},
            "paper_primeu": dict(PAPER_PRIMEU_CM),
            "per_side": self.per_side,
            "method": (
                "MuJoCo FK of the MJCF at q=0, or at its keyframe 'measure' when present "
                "(see h2h.embodiment.measure)"
            ),
        }


def _geom_top_z(m, d, g: int) -> float:
    mujoco = import_mujoco()

    R = d.geom_xmat[g].reshape(3, 3)
    c = d.geom_xpos[g]
    s = m.geom_size[g]
    t = int(m.geom_type[g])
    if t == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return float(c[2] + s[0])
    if t == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
        return float(c[2] + abs(R[2, 2]) * s[1] + s[0])
    if t == int(mujoco.mjtGeom.mjGEOM_BOX):
        return float(c[2] + np.abs(R[2, :]) @ s)
    if t == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        return float(c[2] + np.sqrt(np.sum((R[2, :] * s) ** 2)))
    if t == int(mujoco.mjtGeom.mjGEOM_CYLINDER):
        return float(c[2] + abs(R[2, 2]) * s[1] + np.hypot(R[2, 0], R[2, 1]) * s[0])
    if t == int(mujoco.mjtGeom.mjGEOM_MESH):  # highest vertex (mesh vertices are in the geom frame)
        mid = int(m.geom_dataid[g])
        a, k = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
        return float(c[2] + (m.mesh_vert[a : a + k] @ R[2, :]).max())
    raise EmbodimentError(
        f"cannot measure the top of geom type {int(t)} on the head; use primitive or mesh shapes"
    )


def measure_mjcf(
    mjcf_path: str | os.PathLike,
    head_body: str = "head_link",
    sides: tuple[str, str] = ("left", "right"),
) -> Measurements:
    """Measure a humanoid MJCF that follows the PrimeU naming (joints and sites of CONTRACTS.md).

    Args:
        mjcf_path: robot or scene MJCF.
        head_body: body whose geoms define the head's visual top.
        sides: the two side prefixes.

    Returns:
        :class:`Measurements` in centimetres.
    """
    mujoco = import_mujoco()

    path = Path(mjcf_path)
    if not path.is_file():
        raise EmbodimentError(f"MJCF {path} does not exist; run `h2h robot build` to generate it")
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "measure")
    if key >= 0:  # the robot's straight-arm posture (see the module docstring)
        d.qpos[:] = m.key_qpos[key]
    mujoco.mj_kinematics(m, d)

    def jpos(name: str) -> np.ndarray:
        return d.xanchor[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)].copy()

    def spos(name: str) -> np.ndarray:
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)
        if i < 0:
            raise EmbodimentError(f"{path}: site {name!r} missing; the measurement needs it")
        return d.site_xpos[i].copy()

    try:
        shoulder = {s: jpos(f"{s}_shoulder_roll_joint") for s in sides}
    except Exception as err:  # mj_name2id returns -1 -> index error
        raise EmbodimentError(f"{path}: shoulder-roll joints missing ({err})") from err
    breadth = float(np.linalg.norm(shoulder[sides[0]] - shoulder[sides[1]]))
    head = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, head_body)
    if head < 0:
        raise EmbodimentError(f"{path}: body {head_body!r} missing")
    head_top = max(_geom_top_z(m, d, g) for g in range(m.ngeom) if m.geom_bodyid[g] == head)
    shoulder_z = float(np.mean([shoulder[s][2] for s in sides]))
    per_side: dict[str, dict[str, float]] = {}
    for s in sides:
        palm, tip, wrist = spos(f"{s}_palm"), spos(f"{s}_middle_tip"), spos(f"{s}_wrist")
        arm = float(np.linalg.norm(palm - shoulder[s]))
        finger = float(np.linalg.norm(tip - palm))
        per_side[s] = {
            "shoulder_to_palm_cm": round(100 * arm, 3),
            "palm_to_middle_tip_cm": round(100 * finger, 3),
            "reach_cm": round(100 * (arm + finger), 3),
            "hand_length_cm": round(100 * float(np.linalg.norm(tip - wrist)), 3),
            "hand_length_along_hand_axis_cm": round(100 * abs(float(tip[2] - wrist[2])), 3),
        }
    return Measurements(
        shoulder_breadth_cm=100 * breadth,
        shoulder_to_head_cm=100 * (head_top - shoulder_z),
        reach_cm=float(np.mean([per_side[s]["reach_cm"] for s in sides])),
        hand_length_cm=float(np.mean([per_side[s]["hand_length_cm"] for s in sides])),
        per_side=per_side,
    )


def format_table(meas: Measurements) -> str:
    """A plain-text table like the paper's (human, robot, ratio)."""
    rows = [f"{'Dimension (cm)':<36}{'Human':>8}{'Robot':>8}{'Ratio':>8}{'Paper':>8}"]
    for k, label in LABELS.items():
        v = float(getattr(meas, k))
        rows.append(
            f"{label:<36}{HUMAN_ANSUR_CM[k]:>8.1f}{v:>8.1f}"
            f"{v / HUMAN_ANSUR_CM[k]:>8.2f}{PAPER_PRIMEU_CM[k]:>8.1f}"
        )
    return "\n".join(rows)
