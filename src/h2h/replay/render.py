"""A small reusable offscreen MuJoCo renderer for a robot scene.

One :class:`mujoco.Renderer` is created per :class:`SceneRenderer` and reused for every frame;
shadows and reflections are off. Configurations are given as vectors in the embodiment's action
order and mapped to ``qpos`` once (names resolved at construction).

Set ``MUJOCO_GL=egl`` (headless GPU/CPU EGL) or ``osmesa`` before the first MuJoCo import; when
unset we default to ``egl``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from h2h.atomic import atomic_path
from h2h.errors import EmbodimentError, UnknownNameError
from h2h.mujoco_env import import_mujoco


@dataclass(frozen=True)
class FreeCamera:
    """A free (orbit) camera: ``lookat_m``, ``distance_m``, ``azimuth_deg`` and ``elevation_deg``."""

    lookat_m: tuple[float, float, float] = (0.15, 0.0, 0.3)
    distance_m: float = 2.2
    azimuth_deg: float = 180.0
    elevation_deg: float = -12.0


class SceneRenderer:
    """Render a MuJoCo scene at given joint configurations.

    Args:
        scene_path: MJCF scene file (e.g. ``emb.scene_path``).
        joint_order: names of the columns of ``q`` (e.g. ``emb.action_order``); ``None`` means the
            model's own ``qpos`` order.
        width, height: image size [px].

    Example:
        >>> r = SceneRenderer(emb.scene_path, emb.action_order, 640, 480)   # doctest: +SKIP
        >>> rgb = r.render(emb.keyframes["home"], camera="front")            # (480, 640, 3) uint8
    """

    def __init__(
        self,
        scene_path: str | os.PathLike,
        joint_order: Sequence[str] | None = None,
        width: int = 640,
        height: int = 480,
    ):
        mujoco = import_mujoco()

        path = Path(scene_path)
        if not path.is_file():
            raise EmbodimentError(f"scene {path} does not exist; run `h2h robot build`")
        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(path))
        self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), width)
        self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), height)
        self.data = mujoco.MjData(self.model)
        self.width, self.height = width, height
        hinge = [
            j
            for j in range(self.model.njnt)
            if int(self.model.jnt_type[j])
            in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        ]
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in hinge]
        if joint_order is None:
            joint_order = names
        adr = {n: int(self.model.jnt_qposadr[j]) for n, j in zip(names, hinge, strict=True)}
        for n in joint_order:
            if n not in adr:
                raise UnknownNameError("joint", n, names)
        self.joint_order = tuple(joint_order)
        self._qpos_adr = np.array([adr[n] for n in self.joint_order], dtype=np.int64)
        # joint equalities (URDF mimic joints): q1 = c0 + c1 q2 + c2 q2^2 + ..., applied after q
        eqs = [
            e
            for e in range(self.model.neq)
            if int(self.model.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT)
            and int(self.model.eq_obj2id[e]) >= 0
        ]
        self._eq_adr = np.array(
            [
                [
                    self.model.jnt_qposadr[self.model.eq_obj1id[e]],
                    self.model.jnt_qposadr[self.model.eq_obj2id[e]],
                ]
                for e in eqs
            ],
            dtype=np.int64,
        ).reshape(-1, 2)
        self._eq_poly = np.array([self.model.eq_data[e][:5] for e in eqs], dtype=float).reshape(-1, 5)
        self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        self._free = mujoco.MjvCamera()
        self._opt = mujoco.MjvOption()
        self.camera_names = tuple(
            mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in range(self.model.ncam)
        )

    def set_q(self, q: np.ndarray) -> None:
        """Set the configuration (``(J,)`` in :attr:`joint_order`, [rad]) and run kinematics."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (len(self.joint_order),) or not np.all(np.isfinite(q)):
            raise EmbodimentError(
                f"q must be {len(self.joint_order)} finite numbers in the renderer's joint order, "
                f"got shape {q.shape}"
            )
        self.data.qpos[self._qpos_adr] = q
        if len(self._eq_adr):
            x = self.data.qpos[self._eq_adr[:, 1]]
            self.data.qpos[self._eq_adr[:, 0]] = np.polynomial.polynomial.polyval(
                x, self._eq_poly.T, tensor=False
            )
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_camlight(self.model, self.data)

    def render(self, q: np.ndarray | None = None, camera: str | FreeCamera = "front") -> np.ndarray:
        """Render one RGB image ``(height, width, 3)`` uint8 from a named or free camera.

        Args:
            q: configuration in :attr:`joint_order` (``None``: keep the current one).
            camera: a camera name of the scene (:attr:`camera_names`) or a :class:`FreeCamera`.
        """
        if q is not None:
            self.set_q(q)
        if isinstance(camera, FreeCamera):
            cam = self._free
            cam.type = self._mj.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = camera.lookat_m
            cam.distance = camera.distance_m
            cam.azimuth = camera.azimuth_deg
            cam.elevation = camera.elevation_deg
            self._renderer.update_scene(self.data, camera=cam, scene_option=self._opt)
        else:
            if camera not in self.camera_names:
                raise UnknownNameError("camera", camera, self.camera_names)
            self._renderer.update_scene(self.data, camera=camera, scene_option=self._opt)
        flags = self._renderer.scene.flags
        flags[self._mj.mjtRndFlag.mjRND_SHADOW] = False
        flags[self._mj.mjtRndFlag.mjRND_REFLECTION] = False
        return self._renderer.render().copy()

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def side_by_side(images: Sequence[np.ndarray]) -> np.ndarray:
    """Concatenate equally tall RGB images horizontally. ``[(H, W_i, 3)] -> (H, sum W_i, 3)``."""
    return np.concatenate(list(images), axis=1)


def save_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image as PNG (atomically)."""
    import cv2

    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
            raise EmbodimentError(f"could not write PNG {path}")
    return path
