"""rerun recordings (``.rrd``) of a converted episode.

The recording holds, on one ``time`` timeline (seconds):

- ``world/skeleton``: the recovered 3D keypoints and bones (world frame, Z up, metres);
- ``world/robot``: the robot's link origins (``links``), the kinematic tree as line strips
  (``tree``, parent -> child from the URDF) and every link frame as x/y/z arrows (``frames``), from
  FK of q(t), placed in the world next to the skeleton (``T_world_robot``);
- ``world/cameras/<name>``: each exo camera's pose and pinhole frustum, with its image when frames
  are given;
- ``plots/joints/<group>/<joint>`` and ``plots/residuals/<diagnostic>``: time series of joint angles
  and per-frame IK residuals.

Open it with ``rerun recording.rrd``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from h2h.artifacts import bone_index_pairs
from h2h.atomic import atomic_path

_AXIS_RGB = np.array([[220, 40, 40], [40, 200, 40], [40, 80, 230]], np.uint8)  # x, y, z

_RESIDUAL_SERIES = (
    "wrist_error_mm",
    "palm_orientation_error_deg",
    "elbow_error_mm",
    "head_orientation_error_deg",
    "torso_orientation_error_deg",
)


def _robot_tree_edges(model, link_names=None) -> np.ndarray:
    """(E, 2) parent -> child pairs of indices into ``link_names`` (default ``model.link_names``).

    Uses :meth:`h2h.kinematics.KinematicModel.parent_link` (the URDF tree); links whose parent is
    not in ``link_names`` are skipped.
    """
    names = list(model.link_names if link_names is None else link_names)
    index = {n: i for i, n in enumerate(names)}
    edges = []
    for c, name in enumerate(names):
        parent = model.parent_link(name)
        if parent is not None and parent in index:
            edges.append((index[parent], c))
    return np.array(edges, np.int64).reshape(-1, 2)


def write_recording(
    path: str | os.PathLike,
    *,
    skeleton=None,
    labels=None,
    embodiment=None,
    calibration=None,
    frame_provider: Callable[[str, int], np.ndarray | None] | None = None,
    frame_indices: Mapping[str, np.ndarray] | None = None,
    T_world_robot: np.ndarray | None = None,
    image_stride: int = 5,
    image_max_width: int = 480,
    application_id: str = "h2h",
) -> Path:
    """Write an ``.rrd`` recording atomically and return its path.

    Args:
        path: output ``.rrd`` path.
        skeleton: :class:`h2h.artifacts.Skeleton` or None.
        labels: :class:`h2h.artifacts.Labels` or None.
        embodiment: :class:`h2h.embodiment.Embodiment` used for FK of ``labels.q``.
        calibration: :class:`h2h.capture.calibration.Calibration` (exo cameras) or None.
        frame_provider: ``(camera, frame_index) -> rgb (H, W, 3) uint8`` for camera images.
        frame_indices: per camera, the source frame index for each skeleton frame (T,), -1 when none.
        T_world_robot: (4, 4) where to draw the robot base in the world; default puts it 1 m beside
            the skeleton's mean position so the two do not overlap.
        image_stride: log one camera image every this many frames (recordings stay small).
        image_max_width: images are downscaled to at most this width [px].
    """
    import rerun as rr

    path = Path(path)
    rec = rr.RecordingStream(application_id, recording_id=f"{application_id}-{path.stem}")
    with atomic_path(path, suffix=".rrd") as tmp:
        rec.save(str(tmp))
        _log_episode(
            rec,
            skeleton,
            labels,
            embodiment,
            calibration,
            frame_provider,
            frame_indices,
            T_world_robot,
            image_stride,
            image_max_width,
        )
        rec.flush()
        rec.disconnect()
    return path


def _log_episode(  # noqa: C901 - logs each entity of one episode in the order rerun shows them
    rec,
    skeleton,
    labels,
    embodiment,
    calibration,
    frame_provider,
    frame_indices,
    T_world_robot,
    image_stride,
    image_max_width,
) -> None:
    import rerun as rr

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    if skeleton is not None:
        bones = bone_index_pairs(tuple(skeleton.keypoint_names))
        for t_idx, t_s in enumerate(skeleton.timestamps_s):
            rec.set_time("time", duration=float(t_s))
            pts = skeleton.positions_m[t_idx]  # (K, 3)
            ok = skeleton.valid[t_idx]
            rec.log("world/skeleton/keypoints", rr.Points3D(pts[ok], radii=0.01, colors=[40, 160, 255]))
            good = ok[bones[:, 0]] & ok[bones[:, 1]]
            strips = np.stack([pts[bones[good, 0]], pts[bones[good, 1]]], axis=1)  # (B, 2, 3)
            rec.log("world/skeleton/bones", rr.LineStrips3D(strips, radii=0.004, colors=[40, 160, 255]))
            rec.log("plots/skeleton/valid_fraction", rr.Scalars(float(ok.mean())))

    if labels is not None and embodiment is not None:
        labels.check_joint_order(embodiment.action_order)
        fk = embodiment.fk()
        T_links = fk.link_poses(labels.q)  # (T, L, 4, 4)
        if T_world_robot is None:
            T_world_robot = np.eye(4)
            if skeleton is not None and skeleton.valid.any():
                centre = np.nanmean(
                    np.where(skeleton.valid[..., None], skeleton.positions_m, np.nan), axis=(0, 1)
                )
                T_world_robot[:3, 3] = centre + np.array([0.0, 1.0, 0.0])
                T_world_robot[2, 3] = 0.0
        rec.log(
            "world/robot",
            rr.Transform3D(translation=T_world_robot[:3, 3], mat3x3=T_world_robot[:3, :3]),
            static=True,
        )
        edges = _robot_tree_edges(embodiment.model, fk.link_names)
        groups = {g: embodiment.group_indices(g) for g in embodiment.groups}
        names = list(labels.joint_names)
        for t_idx, t_s in enumerate(labels.timestamps_s):
            rec.set_time("time", duration=float(t_s))
            origins = T_links[t_idx, :, :3, 3]  # (L, 3)
            rec.log("world/robot/links", rr.Points3D(origins, radii=0.006, colors=[230, 120, 40]))
            if len(edges):
                rec.log(
                    "world/robot/tree",
                    rr.LineStrips3D(
                        np.stack([origins[edges[:, 0]], origins[edges[:, 1]]], 1),
                        radii=0.003,
                        colors=[230, 120, 40],
                    ),
                )
            # link frames: x (red), y (green), z (blue) axes, 3 cm long
            R = T_links[t_idx, :, :3, :3]  # (L, 3, 3) columns = link axes in the robot base frame
            vectors = 0.03 * np.swapaxes(R, 1, 2).reshape(-1, 3)  # (L * 3, 3): x, y, z of each link
            rec.log(
                "world/robot/frames",
                rr.Arrows3D(
                    origins=np.repeat(origins, 3, axis=0),
                    vectors=vectors,
                    colors=np.tile(_AXIS_RGB, (len(R), 1)),
                    radii=0.0015,
                ),
            )
            for g, idx in groups.items():
                for j in idx:
                    rec.log(f"plots/joints/{g}/{names[j]}", rr.Scalars(float(labels.q[t_idx, j])))
            for key in _RESIDUAL_SERIES:
                if key in labels.diagnostics:
                    vals = np.atleast_1d(np.asarray(labels.diagnostics[key][t_idx], float))
                    for k, v in enumerate(vals):
                        suffix = ("left", "right")[k] if vals.size == 2 else str(k) if vals.size > 1 else ""
                        if np.isfinite(v):
                            rec.log(
                                f"plots/residuals/{key}" + (f"/{suffix}" if suffix else ""),
                                rr.Scalars(float(v)),
                            )
            if "fingertip_error_mm" in labels.diagnostics:
                tips = np.asarray(labels.diagnostics["fingertip_error_mm"][t_idx], float).reshape(2, -1)
                for k, side in enumerate(("left", "right")):
                    if np.isfinite(tips[k]).any():
                        rec.log(
                            f"plots/residuals/fingertip_error_mm/{side}",
                            rr.Scalars(float(np.nanmean(tips[k]))),
                        )

    if calibration is not None:
        for name in calibration.names if hasattr(calibration, "names") else list(calibration):
            cam = calibration[name]
            w, h = cam.image_size
            scale = min(1.0, image_max_width / float(w))
            T_world_cam = np.asarray(cam.T_world_cam)
            entity = f"world/cameras/{name}"
            rec.log(
                entity,
                rr.Transform3D(translation=T_world_cam[:3, 3], mat3x3=T_world_cam[:3, :3]),
                static=True,
            )
            K = np.asarray(cam.K, float).copy()
            K[:2] *= scale
            rec.log(
                entity,
                rr.Pinhole(
                    image_from_camera=K,
                    resolution=[int(w * scale), int(h * scale)],
                    camera_xyz=rr.ViewCoordinates.RDF,
                    image_plane_distance=0.3,
                ),
                static=True,
            )
            if (
                frame_provider is None
                or skeleton is None
                or frame_indices is None
                or name not in frame_indices
            ):
                continue
            import cv2

            for t_idx in range(0, skeleton.num_frames, max(1, image_stride)):
                src = int(frame_indices[name][t_idx])
                if src < 0:
                    continue
                rgb = frame_provider(name, src)
                if rgb is None:
                    continue
                rec.set_time("time", duration=float(skeleton.timestamps_s[t_idx]))
                small = cv2.resize(rgb, (int(w * scale), int(h * scale)), interpolation=cv2.INTER_AREA)
                rec.log(entity, rr.Image(small).compress(jpeg_quality=80))
