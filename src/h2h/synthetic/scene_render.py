"""Render the SYNTHETIC demonstrator: a MuJoCo scene whose capsule limbs follow ground truth.

The scene (generated MJCF, :func:`demonstrator_scene_xml`) holds a floor, a table with a cup and
a box on it (the one the script picks up moves with the hands, see
:func:`h2h.synthetic.capture.held_object_poses`), and one *mocap* body per bone of
:data:`h2h.artifacts.keypoints.DRAW_BONES` (a capsule),
plus a torso, a head and a neck. Per frame every bone body is placed between its two ground-truth
keypoints ``a, b`` (world frame, metres, Z up):

    pos = (a + b) / 2,    R = R_align(z -> (b - a) / |b - a|)

with the capsule's half-length fixed from the first frame (the synthetic demonstrator is rigid,
so bone lengths are constant).

Cameras. Each exo camera is the calibrated :class:`~h2h.capture.calibration.CameraCalibration`
exactly: the MuJoCo camera sits at ``c = -R^T t`` with orientation ``R_world_mjcam = R^T
diag(1, -1, -1)`` (MuJoCo cameras look along -z with +y up; OpenCV along +z with +y down), and
its intrinsics are set with ``sensorsize``/``focalpixel``/``principalpixel`` so that the pinhole
image equals ``K [R | t]``. Lens distortion (which MuJoCo cannot render) is applied afterwards
by resampling: output pixel ``u_d`` reads the pinhole image at ``u = undistort(u_d)``
(:func:`cv2.undistortPoints`), so a world point lands at ``cam.project(x)`` (tested to < 1 px).

The ego camera is the robot's ``ego_camera`` site at the home posture, with the robot base
placed at the demonstrator's pelvis (x forward, y left, z up, like the synthetic subject who
faces +x): ``T_world_ego = T_world_base @ T_base_ego(q_home)``. The demonstrator's head is in a
geom group hidden from the ego view. Every image carries the word SYNTHETIC.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from h2h.artifacts import DRAW_BONES, KEYPOINT_NAMES
from h2h.capture.calibration import CameraCalibration
from h2h.embodiment import load_primeu
from h2h.errors import ConfigError, EmbodimentError, UnknownNameError
from h2h.kinematics import NumpyFK, lie
from h2h.synthetic.capture import BOX_HALF_EXTENTS_M, CUP_HALF_HEIGHT_M, CUP_RADIUS_M, SyntheticCapture

EGO = "ego"
_HEAD_GROUP = 3  # geom group of the head/neck: hidden from the ego camera
_SKIN = "0.87 0.70 0.58 1"
_SHIRT = "0.20 0.35 0.62 1"
_TABLE_TOP_M = 0.76
_PANTS = "0.15 0.15 0.18 1"
_FOOT_Z_M = 0.08
#: face features drawn on the head (name, radius [m], rgba); the keypoint is the name without "face_"
_FACE = (
    ("face_nose", 0.016, _SKIN),
    ("face_left_eye", 0.011, "0.1 0.1 0.1 1"),
    ("face_right_eye", 0.011, "0.1 0.1 0.1 1"),
)


class EgoCamera(NamedTuple):
    """The synthetic ego camera: pose, pinhole intrinsics (no distortion) and image size."""

    T_world_cam_mj: np.ndarray  # (4, 4) MuJoCo convention (looks along -z, +y up)
    K: np.ndarray  # (3, 3) [px]
    image_size: tuple[int, int]  # (width, height) [px]


def _align_z(d: np.ndarray) -> np.ndarray:
    """(N, 3) directions -> (N, 4) quats wxyz rotating +z onto each unit direction."""
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)  # (N, 3)
    s = np.linalg.norm(axis, axis=-1)
    c = d @ z
    ang = np.arctan2(s, c)
    axis = np.where(s[:, None] > 1e-9, axis / np.maximum(s, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
    return np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], axis=1)


def ego_camera_from_robot(T_world_base: np.ndarray, width: int, height: int) -> EgoCamera:
    """The robot's ``ego_camera`` at its home posture, with its base at ``T_world_base`` (4x4)."""

    emb = load_primeu()
    fk = NumpyFK(emb.model, joint_order=emb.action_order, sites=("ego_camera",))
    pos, rot = fk.site_poses(np.asarray(emb.keyframes["home"], float))
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3], T_base_cam[:3, 3] = rot.reshape(3, 3), pos.reshape(3)
    fovy_deg = _ego_fovy_deg(emb.mjcf_path)
    f = (height / 2) / np.tan(np.deg2rad(fovy_deg) / 2)
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return EgoCamera(np.asarray(T_world_base, float) @ T_base_cam, K, (int(width), int(height)))


def _ego_fovy_deg(mjcf_path) -> float:
    import xml.etree.ElementTree as ET

    for cam in ET.parse(mjcf_path).getroot().iter("camera"):
        if cam.get("name") == "ego_camera":
            return float(cam.get("fovy", "45"))  # 45 deg is MuJoCo's own default fovy
    raise EmbodimentError(
        f"{mjcf_path} has no camera named 'ego_camera'; the synthetic ego view renders from it"
    )


def _camera_xml(name: str, T_world_cam_mj: np.ndarray, K: np.ndarray, image_size: tuple[int, int]) -> str:
    """A MuJoCo camera with exactly the pinhole intrinsics ``K`` (pixel units)."""
    w, h = image_size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # MuJoCo: principal point offset from the image centre, +y up; pixel centres at +0.5.
    px, py = (cx + 0.5) - w / 2, h / 2 - (cy + 0.5)
    q = lie.matrix_to_quat(T_world_cam_mj[:3, :3])
    p = T_world_cam_mj[:3, 3]
    return (
        f'<camera name="{name}" pos="{p[0]:.9g} {p[1]:.9g} {p[2]:.9g}" '
        f'quat="{q[0]:.12g} {q[1]:.12g} {q[2]:.12g} {q[3]:.12g}" resolution="{w} {h}" '
        f'sensorsize="{w} {h}" focalpixel="{fx:.9g} {fy:.9g}" principalpixel="{px:.9g} {py:.9g}"/>'
    )


def _bone_radius_m(a: str, b: str) -> float:
    if "hand_" in a and "hand_" in b:
        return 0.011 if ("mcp" in a and "mcp" in b) else 0.009
    if "hip" in a and "hip" in b:
        return 0.07
    if "shoulder" in a and "shoulder" in b:
        return 0.06
    if "elbow" in a or "elbow" in b:
        return 0.04
    if "wrist" in a and "wrist" in b:
        return 0.028
    if "mouth" in a and "mouth" in b:
        return 0.009
    if any(k in a or k in b for k in ("eye", "ear", "nose")):
        return 0.0
    return 0.06


@dataclass(frozen=True)
class _Limb:
    name: str
    a: int  # keypoint index (or -1: use a derived point, see DemonstratorRenderer)
    b: int
    radius_m: float
    rgba: str
    group: int = 0


def _limbs() -> list[_Limb]:
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    out = []
    for a, b in DRAW_BONES:
        r = _bone_radius_m(a, b)
        if r <= 0:
            continue
        if "mouth" in a:
            out.append(_Limb(f"bone_{a}__{b}", idx[a], idx[b], r, "0.55 0.15 0.15 1", _HEAD_GROUP))
            continue
        rgba = _SKIN if ("hand" in a or "elbow" in a and "wrist" in b) else _SHIRT
        out.append(_Limb(f"bone_{a}__{b}", idx[a], idx[b], r, rgba))
    return out


def demonstrator_scene_xml(
    cameras: dict[str, tuple[np.ndarray, np.ndarray, tuple[int, int]]],
    bone_half_lengths_m: np.ndarray,
    torso_half_length_m: float,
    table_x_m: float = 0.55,
    leg_half_length_m: float = 0.4,
    markers_m: np.ndarray | None = None,
    table_top_m: float = _TABLE_TOP_M,
    held: str | None = None,
) -> str:
    """MJCF of the SYNTHETIC scene.

    Args:
        cameras: ``{name: (T_world_cam_mj (4, 4), K (3, 3), (width, height))}``.
        bone_half_lengths_m: (B,) capsule half-lengths for :func:`_limbs` (in its order).
        torso_half_length_m: half-length of the torso capsule (neck base - pelvis centre).
        table_x_m: table centre in front of the subject along +x [m].
        leg_half_length_m: half-length of the leg capsules (hip to foot) [m].
        markers_m: optional (M, 3) world points drawn as 1 cm spheres ``marker_<i>`` (for tests).
        table_top_m: height of the table top [m].
        held: ``"cup"`` or ``"box"``: that object is a mocap body ``held_<name>`` (moved per
            frame with the hand, see :func:`h2h.synthetic.capture.held_object_poses`).
    """
    limbs = _limbs()
    if len(bone_half_lengths_m) != len(limbs):
        raise ConfigError(f"need {len(limbs)} bone lengths, got {len(bone_half_lengths_m)}")
    maxw = max(s[2][0] for s in cameras.values())
    maxh = max(s[2][1] for s in cameras.values())
    bodies = []
    for limb, hl in zip(limbs, bone_half_lengths_m, strict=True):
        bodies.append(
            f'<body name="{limb.name}" mocap="true"><geom type="capsule" size="{limb.radius_m:.4f} '
            f'{max(float(hl), 1e-4):.5f}" rgba="{limb.rgba}" group="{limb.group}" '
            f'contype="0" conaffinity="0"/></body>'
        )
    bodies.append(
        f'<body name="torso" mocap="true"><geom type="capsule" size="0.14 {torso_half_length_m:.4f}" '
        f'rgba="{_SHIRT}" contype="0" conaffinity="0"/></body>'
    )
    bodies.append(
        f'<body name="head" mocap="true"><geom type="ellipsoid" size="0.085 0.075 0.11" rgba="{_SKIN}" '
        f'group="{_HEAD_GROUP}" contype="0" conaffinity="0"/>'
        f'<geom type="capsule" size="0.045 0.05" pos="-0.01 0 -0.12" rgba="{_SKIN}" '
        f'group="{_HEAD_GROUP}" contype="0" conaffinity="0"/></body>'
    )
    for name, r, rgba in _FACE:
        bodies.append(
            f'<body name="{name}" mocap="true"><geom type="sphere" size="{r}" rgba="{rgba}" '
            f'group="{_HEAD_GROUP}" contype="0" conaffinity="0"/></body>'
        )
    for side in ("left", "right"):
        bodies.append(
            f'<body name="leg_{side}" mocap="true"><geom type="capsule" size="0.075 {leg_half_length_m:.4f}" '
            f'rgba="{_PANTS}" contype="0" conaffinity="0"/></body>'
        )
    for k, p in enumerate(
        np.zeros((0, 3)) if markers_m is None else np.asarray(markers_m, float).reshape(-1, 3)
    ):
        bodies.append(
            f'<body name="marker_{k}" pos="{p[0]:.9g} {p[1]:.9g} {p[2]:.9g}"><geom type="sphere" '
            f'size="0.01" rgba="1 0 0 1" contype="0" conaffinity="0"/></body>'
        )
    cams = "\n    ".join(_camera_xml(n, *spec) for n, spec in cameras.items())
    top = float(table_top_m)
    objects = {
        "cup": (f"{table_x_m - 0.1} -0.22 {top + CUP_HALF_HEIGHT_M}",
                f'type="cylinder" size="{CUP_RADIUS_M} {CUP_HALF_HEIGHT_M}" rgba="0.9 0.9 0.95 1"'),
        "box": (f"{table_x_m - 0.05} 0.15 {top + BOX_HALF_EXTENTS_M[2]}",
                'type="box" size="{} {} {}" rgba="0.85 0.55 0.15 1"'.format(*BOX_HALF_EXTENTS_M)),
    }
    if held is not None and held not in objects:
        raise UnknownNameError("scene object", held, objects)
    object_xml = "\n    ".join(
        f'<body name="held_{n}" mocap="true" pos="{pos}"><geom name="{n}" {geom} contype="0" '
        f'conaffinity="0"/></body>' if n == held else f'<geom name="{n}" pos="{pos}" {geom}/>'
        for n, (pos, geom) in objects.items()
    )
    return f"""<mujoco model="h2h synthetic demonstrator scene (SYNTHETIC)">
  <visual>
    <global offwidth="{maxw}" offheight="{maxh}"/>
    <headlight diffuse="0.5 0.5 0.5" ambient="0.35 0.35 0.35" specular="0 0 0"/>
    <quality shadowsize="0"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.42 0.42 0.44" rgb2="0.36 0.36 0.38"
      width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="8 8" texuniform="true"/>
    <texture type="skybox" builtin="gradient" rgb1="0.75 0.78 0.82" rgb2="0.45 0.47 0.5"
      width="64" height="384"/>
  </asset>
  <worldbody>
    <light pos="2 1 3.5" dir="-0.5 -0.3 -1" directional="true" diffuse="0.55 0.55 0.55" castshadow="false"/>
    <light pos="-1 -2 3" dir="0.3 0.6 -1" directional="true" diffuse="0.25 0.25 0.25"
      castshadow="false"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="floor"/>
    <geom name="table_top" type="box" pos="{table_x_m} 0 {top - 0.02}" size="0.3 0.55 0.02"
      rgba="0.55 0.38 0.22 1"/>
    <geom name="table_leg" type="box" pos="{table_x_m} 0 {(top - 0.04) / 2}"
      size="0.05 0.4 {(top - 0.04) / 2}" rgba="0.4 0.28 0.16 1"/>
    {object_xml}
    {cams}
    {"".join(bodies)}
  </worldbody>
</mujoco>
"""


class DemonstratorRenderer:
    """Render the SYNTHETIC demonstrator of a :class:`SyntheticCapture` from its exo and ego cameras.

    Args:
        capture: the synthetic capture (ground-truth keypoints, calibrated cameras).
        ego: optional :class:`EgoCamera` (see :func:`ego_camera_from_robot`).
        label: text burnt into every image.
        markers_m: optional (M, 3) world points drawn as small red spheres (bodies ``marker_<i>``).

    Example:
        >>> r = DemonstratorRenderer(cap, ego)                # doctest: +SKIP
        >>> rgb = r.render(t=0, camera="synthetic_cam0")     # (H, W, 3) uint8, matches cam.project
    """

    def __init__(
        self,
        capture: SyntheticCapture,
        ego: EgoCamera | None = None,
        label: str = "SYNTHETIC",
        markers_m: np.ndarray | None = None,
    ):
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco

        self._mj = mujoco
        self.capture = capture
        self.label = label
        self._pos = capture.positions_gt_m  # (T, K, 3)
        idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
        self._i = idx
        self._limbs = _limbs()
        p0 = self._pos[0]
        half = np.array([0.5 * np.linalg.norm(p0[lb.b] - p0[lb.a]) for lb in self._limbs])
        neck0, pelvis0 = self._torso_ends(p0)
        torso_half = max(0.5 * float(np.linalg.norm(neck0 - pelvis0)) - 0.1, 0.05)
        specs: dict[str, tuple[np.ndarray, np.ndarray, tuple[int, int]]] = {}
        self.cameras: dict[str, CameraCalibration] = {}
        flip = np.diag([1.0, -1.0, -1.0])
        for name in capture.camera_names:
            cam = capture.calibration[name]
            T = np.eye(4)
            T[:3, :3] = cam.R_cam_world.T @ flip
            T[:3, 3] = cam.position_world_m
            specs[name] = (T, np.asarray(cam.K, float), tuple(int(v) for v in cam.image_size))
            self.cameras[name] = cam
        self.ego = ego
        if ego is not None:
            specs[EGO] = (ego.T_world_cam_mj, ego.K, ego.image_size)
        self.image_sizes = {n: s[2] for n, s in specs.items()}
        hip_z = 0.5 * (p0[self._i["left_hip"]][2] + p0[self._i["right_hip"]][2])
        legs_half = max(0.5 * (hip_z - _FOOT_Z_M), 0.05)
        self.held = capture.held_object()  # the cup / box the script picks up, moved with the hand
        self.xml = demonstrator_scene_xml(
            specs, half, torso_half, leg_half_length_m=legs_half, markers_m=markers_m,
            table_top_m=self.held.support_z_m if self.held is not None else _TABLE_TOP_M,
            held=self.held.name if self.held is not None else None,
        )
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self._mocap = {}
        for lb in self._limbs:
            self._mocap[lb.name] = int(
                self.model.body_mocapid[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, lb.name)]
            )
        held_body = (f"held_{self.held.name}",) if self.held is not None else ()
        for n in ("torso", "head", "leg_left", "leg_right", *(f[0] for f in _FACE), *held_body):
            self._mocap[n] = int(
                self.model.body_mocapid[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, n)]
            )
        self._renderers: dict[tuple[int, int], object] = {}
        self._opt_all = mujoco.MjvOption()
        self._opt_all.geomgroup[_HEAD_GROUP] = 1
        self._opt_ego = mujoco.MjvOption()
        self._opt_ego.geomgroup[_HEAD_GROUP] = 0
        self._maps: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
        self._t = -1

    @property
    def num_frames(self) -> int:
        return int(self._pos.shape[0])

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(self.image_sizes)

    def _torso_ends(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = self._i
        neck = 0.5 * (p[i["left_shoulder"]] + p[i["right_shoulder"]])
        pelvis = 0.5 * (p[i["left_hip"]] + p[i["right_hip"]])
        return neck, pelvis

    def set_frame(self, t: int) -> None:
        """Place every limb at ground-truth frame ``t``."""
        if not 0 <= t < self.num_frames:
            raise ConfigError(f"frame {t} outside 0..{self.num_frames - 1}")
        if t == self._t:
            return
        p = self._pos[t]
        a = np.stack([p[lb.a] for lb in self._limbs])  # (B, 3)
        b = np.stack([p[lb.b] for lb in self._limbs])
        ids = [self._mocap[lb.name] for lb in self._limbs]
        self.data.mocap_pos[ids] = 0.5 * (a + b)
        self.data.mocap_quat[ids] = _align_z(b - a)
        neck, pelvis = self._torso_ends(p)
        up = neck - pelvis
        self.data.mocap_pos[self._mocap["torso"]] = 0.5 * (neck + pelvis)
        self.data.mocap_quat[self._mocap["torso"]] = _align_z(up[None])[0]
        i = self._i
        ears = 0.5 * (p[i["left_ear"]] + p[i["right_ear"]])
        fwd = p[i["nose"]] - ears
        left = p[i["left_ear"]] - p[i["right_ear"]]
        x = fwd - left * (fwd @ left) / max(left @ left, 1e-12)
        x /= max(np.linalg.norm(x), 1e-12)
        y = left / max(np.linalg.norm(left), 1e-12)
        R = np.stack([x, y, np.cross(x, y)], axis=1)
        self.data.mocap_pos[self._mocap["head"]] = ears + 0.02 * R[:, 2]
        self.data.mocap_quat[self._mocap["head"]] = lie.matrix_to_quat(R)
        for name, _r, _ in _FACE:  # on the head surface, pushed forward so the ellipsoid does not hide them
            kp = p[i[name[len("face_") :]]]
            self.data.mocap_pos[self._mocap[name]] = kp + 0.012 * R[:, 0]
        for side in ("left", "right"):  # vertical legs from the hips to the floor (not in the skeleton)
            hip = p[i[f"{side}_hip"]]
            foot = np.array([hip[0], hip[1], _FOOT_Z_M])
            self.data.mocap_pos[self._mocap[f"leg_{side}"]] = 0.5 * (hip + foot)
            self.data.mocap_quat[self._mocap[f"leg_{side}"]] = _align_z((hip - foot)[None])[0]
        if self.held is not None:
            T_obj = self.held.T_world_object[t]
            self.data.mocap_pos[self._mocap[f"held_{self.held.name}"]] = T_obj[:3, 3]
            self.data.mocap_quat[self._mocap[f"held_{self.held.name}"]] = lie.matrix_to_quat(T_obj[:3, :3])
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_camlight(self.model, self.data)  # camera poses (not part of mj_kinematics)
        self._t = t

    def _renderer(self, size: tuple[int, int]):
        if size not in self._renderers:
            self._renderers[size] = self._mj.Renderer(self.model, height=size[1], width=size[0])
        return self._renderers[size]

    def _distortion_map(self, camera: str) -> tuple[np.ndarray, np.ndarray] | None:
        if camera not in self._maps:
            import cv2

            cam = self.cameras.get(camera)
            if cam is None or not np.any(np.asarray(cam.dist) != 0):
                self._maps[camera] = None
            else:
                w, h = cam.image_size
                uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
                pts = np.stack([uu.ravel(), vv.ravel()], axis=1)[:, None, :]  # (H*W, 1, 2) distorted px
                und = cv2.undistortPoints(
                    pts, np.asarray(cam.K, float), np.asarray(cam.dist5, float), P=np.asarray(cam.K, float)
                ).reshape(h, w, 2)  # (H, W, 2)
                self._maps[camera] = (und[..., 0].astype(np.float32), und[..., 1].astype(np.float32))
        return self._maps[camera]

    def render(self, t: int, camera: str, label: bool = True) -> np.ndarray:
        """RGB ``(H, W, 3)`` uint8 of frame ``t`` from ``camera`` (an exo camera name or ``"ego"``)."""
        import cv2

        if camera not in self.image_sizes:
            raise UnknownNameError("camera", camera, self.camera_names)
        self.set_frame(t)
        r = self._renderer(self.image_sizes[camera])
        r.update_scene(
            self.data, camera=camera, scene_option=self._opt_ego if camera == EGO else self._opt_all
        )
        rgb = r.render().copy()
        m = self._distortion_map(camera)
        if m is not None:
            rgb = cv2.remap(rgb, m[0], m[1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if label and self.label:
            h = rgb.shape[0]
            cv2.putText(
                rgb,
                self.label,
                (8, max(16, h // 18)),
                cv2.FONT_HERSHEY_SIMPLEX,
                max(0.45, h / 900),
                (200, 30, 30),
                max(1, h // 360),
                cv2.LINE_AA,
            )
        return rgb

    def render_geom_ids(self, t: int, camera: str) -> np.ndarray:
        """``(H, W)`` int32 MuJoCo geom id seen at each pixel (-1: background), same camera model."""
        import cv2

        if camera not in self.image_sizes:
            raise UnknownNameError("camera", camera, self.camera_names)
        self.set_frame(t)
        r = self._renderer(self.image_sizes[camera])
        r.update_scene(
            self.data, camera=camera, scene_option=self._opt_ego if camera == EGO else self._opt_all
        )
        r.enable_segmentation_rendering()
        try:
            seg = r.render()[..., 0].astype(np.int32).copy()  # (H, W) object ids
        finally:
            r.disable_segmentation_rendering()
        m = self._distortion_map(camera)
        if m is not None:
            seg = cv2.remap(
                seg.astype(np.float32),
                m[0],
                m[1],
                interpolation=cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=-1,
            ).astype(np.int32)
        return seg

    def geom_id(self, body: str) -> int:
        """Geom id of the (first) geom of a limb body, e.g. ``"bone_left_elbow__left_wrist"``."""
        bid = self._mj.mj_name2id(self.model, self._mj.mjtObj.mjOBJ_BODY, body)
        if bid < 0:
            names = [
                self._mj.mj_id2name(self.model, self._mj.mjtObj.mjOBJ_BODY, i)
                for i in range(self.model.nbody)
            ]
            raise UnknownNameError("body", body, [n for n in names if n])
        return int(self.model.body_geomadr[bid])

    def frames(self, camera: str) -> Iterator[np.ndarray]:
        """Every frame of ``camera`` in order."""
        for t in range(self.num_frames):
            yield self.render(t, camera)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> DemonstratorRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["EGO", "EgoCamera", "DemonstratorRenderer", "demonstrator_scene_xml", "ego_camera_from_robot"]
