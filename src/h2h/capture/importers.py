"""Import third-party calibration files into a :class:`~h2h.capture.calibration.Calibration`.

Supported formats:

- ``qualisys``: Qualisys QTM ``.qca.txt`` XML export. Per camera: ``transform`` gives the
  camera position in the world [mm] and a rotation; ``intrinsic`` gives focal lengths and the
  principal point in 1/64-pixel sensor units; ``fov_video`` gives the video crop on the sensor.
  The world is Z up. Conversion (the same conventions as Pose2Sim's ``calib_qca_fun``):

      M = [[r11, r12, r13], [r21, r22, r23], [r31, r32, r33]]   (as written in the file)
      R_cam_world = diag(1, -1, -1) @ M       (Qualisys camera looks along -z with y up;
                                               OpenCV looks along +z with y down)
      t_cam_world = -R_cam_world @ (x, y, z) / 1000
      fx, fy = focalLengthU / 64, focalLengthV / 64
      cx, cy = centerPointU / 64 - fov_video.left, centerPointV / 64 - fov_video.top
      image_size = (right - left + 1, bottom - top + 1)
      dist = (radialDistortion1, radialDistortion2, tangentalDistortion1, tangentalDistortion2,
              radialDistortion3) / distortion_scale         (distortion_scale = 1 by default)

  Checked line by line against Pose2Sim's ``calib_qca_fun`` / ``read_qca``: the rotation
  (Pose2Sim reads the file by column, transposes, inverts camera->world and rotates by pi about
  x, which is ``diag(1, -1, -1) @ M``), the translation, the 1/64 px focal length and principal
  point, and ``fov_video`` (left/top shift the principal point; every camera of pose2sim-single
  has ``fov_video`` = ``fov_video_max`` = the full 1088x1920 sensor, so the shift is 0) give the
  same K, R, t as Pose2Sim's own conversion of this file (``Calib_qualisys.toml`` in the Pose2Sim
  repository, equal to 1e-9). One difference: Pose2Sim also divides the distortion
  coefficients by 64. They are dimensionless (OpenCV model on normalized coordinates): a
  board calibration of the same four cameras (Pose2Sim's ``Calib_scene.toml``) finds
  k1 = -0.031..-0.053 and k2 = 0.009..0.151, matching the file's raw -0.046..-0.048 and
  0.135..0.140, not 1/64 of them. So h2h does not divide (``distortion_scale=64`` reproduces
  Pose2Sim; on pose2sim-single the two differ by < 0.3 px where the person is).
  ``viewrotation`` != 0 is refused (it rotates the image; see the error message).
  Cameras are named by their ``serial`` attribute (``cam01``..), in natural order, as Pose2Sim
  does, so they match the video file stems.
- ``pose2sim``: Pose2Sim / OpenCV TOML: ``[cam_xx]`` tables with ``name``, ``size = [w, h]``,
  ``matrix`` (K), ``distortions``, ``rotation`` (Rodrigues vector, world -> camera) and
  ``translation`` (world -> camera, metres).
- ``anipose``: aniposelib TOML: same layout as Pose2Sim, with translations in the board's length
  unit (pass ``translation_scale`` to convert to metres, e.g. 0.001 for a board given in mm).
- ``handpose3d``: the camera folder of TemugeB/handpose3d: ``c{i}.dat`` (``intrinsic:`` 3x3,
  ``distortion:`` k1 k2 p1 p2 k3) and ``rot_trans_c{i}.dat`` (``R:`` 3x3 and ``T:`` 3x1 world ->
  camera, ``x_cam = R x_world + T``; later blocks after a comment are ignored) for cameras
  ``cam{i}``. The translation unit is the calibration board's, which the files do not state:
  ``translation_scale`` (metres per unit) is required. The files hold no image size either:
  pass ``image_sizes`` (the CLI reads them from ``--video``).
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.errors import CalibrationError, UnknownNameError
from h2h.kinematics.lie import so3_exp

FORMATS: tuple[str, ...] = ("qualisys", "pose2sim", "anipose", "handpose3d", "h2h")

#: Qualisys (x right, y up, looking along -z) -> OpenCV (x right, y down, looking along +z).
_QUALISYS_TO_CV = np.diag([1.0, -1.0, -1.0])


def _natural_key(s: str) -> list:
    return [int(c) if c.isdigit() else c.lower() for c in re.split(r"(\d+)", s)]


def import_qualisys(path: str | os.PathLike, distortion_scale: float = 1.0) -> Calibration:
    """Read a Qualisys ``.qca.txt`` calibration (see the module docstring for the conversion).

    Args:
        path: the ``.qca.txt`` XML file.
        distortion_scale: divisor of the file's distortion coefficients (1: they are OpenCV
            coefficients as they stand; 64 reproduces Pose2Sim's conversion).

    Returns:
        A :class:`Calibration` of the active video cameras, in natural name order.
    """
    import xml.etree.ElementTree as ET

    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"Qualisys calibration not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise CalibrationError(f"{path}: not a Qualisys .qca.txt XML file ({exc})") from exc
    cams = []
    for i, cam in enumerate(root.findall("cameras/camera")):
        name = cam.get("serial") or f"cam{i + 1:02d}"
        if cam.get("active", "1") != "1":
            continue
        model = (cam.get("model") or "none").lower()
        if not any(k in model for k in ("video", "none")):
            continue  # marker-only cameras have no video
        if float(cam.get("viewrotation", "0") or 0) != 0:
            raise CalibrationError(
                f"{path}: camera {name!r} has viewrotation={cam.get('viewrotation')}; rotated Qualisys "
                "views are not supported; export the calibration with viewrotation 0"
            )
        tr, it, fov = cam.find("transform"), cam.find("intrinsic"), cam.find("fov_video")
        if tr is None or it is None or fov is None:
            raise CalibrationError(f"{path}: camera {name!r} lacks transform, intrinsic or fov_video")
        try:
            M = np.array([[float(tr.get(f"r{i}{j}")) for j in (1, 2, 3)] for i in (1, 2, 3)])
            pos_m = np.array([float(tr.get(c)) for c in "xyz"]) / 1000.0
            left, top = float(fov.get("left")), float(fov.get("top"))
            w = int(round(float(fov.get("right")) - left + 1))
            h = int(round(float(fov.get("bottom")) - top + 1))
            K = np.array(
                [
                    [
                        float(it.get("focalLengthU")) / 64.0,
                        float(it.get("skew", 0.0)),
                        float(it.get("centerPointU")) / 64.0 - left,
                    ],
                    [0.0, float(it.get("focalLengthV")) / 64.0, float(it.get("centerPointV")) / 64.0 - top],
                    [0.0, 0.0, 1.0],
                ]
            )
            dist = (
                np.array(
                    [
                        float(it.get(k, 0.0))
                        for k in (
                            "radialDistortion1",
                            "radialDistortion2",
                            "tangentalDistortion1",
                            "tangentalDistortion2",
                            "radialDistortion3",
                        )
                    ]
                )
                / distortion_scale
            )
        except (TypeError, ValueError) as exc:
            raise CalibrationError(
                f"{path}: camera {name!r} has a missing or non-numeric field ({exc})"
            ) from exc
        # Re-orthonormalise: the file stores ~16 digits, keep it an exact rotation.
        u, _, vt = np.linalg.svd(_QUALISYS_TO_CV @ M)
        R = u @ vt
        cams.append(CameraCalibration(name, (w, h), K, dist, R, -R @ pos_m))
    if not cams:
        raise CalibrationError(f"{path}: no active video camera found")
    cams.sort(key=lambda c: _natural_key(c.name))
    return Calibration.from_cameras(cams, source=str(path))


def _import_opencv_toml(path: Path, translation_scale: float, fmt: str) -> Calibration:
    if not path.is_file():
        raise CalibrationError(f"{fmt} calibration not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: not valid TOML ({exc})") from exc
    cams = []
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        missing = [k for k in ("size", "matrix", "rotation", "translation") if k not in table]
        if missing:
            raise CalibrationError(f"{path}: [{key}] lacks {missing}; is this a {fmt} calibration TOML?")
        name = str(table.get("name", key))
        if table.get("fisheye", False):
            raise CalibrationError(f"{path}: camera {name!r} is a fisheye model, which h2h does not support")
        try:
            rot = np.asarray(table["rotation"], dtype=np.float64)
            R = so3_exp(rot.reshape(3)) if rot.size == 3 else rot.reshape(3, 3)
            t = np.asarray(table["translation"], dtype=np.float64).reshape(3) * translation_scale
            size = tuple(int(round(float(v))) for v in table["size"])
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{path}: camera {name!r}: {exc}") from exc
        cams.append(CameraCalibration(name, size, table["matrix"], table.get("distortions", []), R, t))
    if not cams:
        raise CalibrationError(
            f"{path}: no camera tables found (expected [cam_xx] tables with size, matrix, ...)"
        )
    return Calibration.from_cameras(cams, source=str(path))


def import_pose2sim(path: str | os.PathLike, translation_scale: float = 1.0) -> Calibration:
    """Read a Pose2Sim calibration TOML (Rodrigues rotation and translation world -> camera, metres)."""
    return _import_opencv_toml(Path(path), translation_scale, "pose2sim")


def import_anipose(path: str | os.PathLike, translation_scale: float = 1.0) -> Calibration:
    """Read an aniposelib calibration TOML.

    Args:
        path: the TOML file.
        translation_scale: metres per unit of the file's translations (the board's unit; e.g.
            0.001 when the board was measured in mm).
    """
    return _import_opencv_toml(Path(path), translation_scale, "anipose")


def _dat_blocks(path: Path) -> dict[str, np.ndarray]:
    """``name:`` followed by rows of numbers -> {name: array}; stops at the first comment line."""
    blocks: dict[str, list[list[float]]] = {}
    key = None
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        if line.startswith("#"):
            break
        if line.endswith(":"):
            key = line[:-1].strip()
            blocks[key] = []
            continue
        if key is None:
            raise CalibrationError(f"{path}: numbers before any 'name:' line")
        try:
            blocks[key].append([float(v) for v in line.split()])
        except ValueError as exc:
            raise CalibrationError(f"{path}: {key}: {exc}") from exc
    return {k: np.array(v, dtype=np.float64) for k, v in blocks.items()}


def import_handpose3d(path: str | os.PathLike, translation_scale: float | None = None,
                      image_sizes: Mapping[str, tuple[int, int]] | None = None) -> Calibration:
    """Read a handpose3d camera folder (see the module docstring).

    Args:
        path: the folder with ``c0.dat``, ``rot_trans_c0.dat``, ``c1.dat``, ...
        translation_scale: metres per translation unit (required: the unit is not stated).
        image_sizes: ``{camera: (width, height)}`` of the videos (required).
    """
    root = Path(path)
    if translation_scale is None or not translation_scale > 0:
        raise CalibrationError(
            f"{root}: handpose3d translations are in the calibration board's unit, which the files do "
            "not state; pass translation_scale (--translation-scale METRES_PER_UNIT, e.g. the board's "
            "square size in metres)"
        )
    files = sorted(root.glob("c*.dat"), key=lambda p: _natural_key(p.stem))
    if not root.is_dir() or not files:
        raise CalibrationError(f"handpose3d calibration folder not found or empty (no c*.dat): {root}")
    cams = []
    for f in files:
        name = "cam" + f.stem[1:]
        size = (image_sizes or {}).get(name)
        if size is None:
            raise CalibrationError(
                f"{root}: no image size for camera {name!r}; pass its video (--video {name}.mp4)"
            )
        intr = _dat_blocks(f)
        ext_path = root / f"rot_trans_{f.stem}.dat"
        if not ext_path.is_file():
            raise CalibrationError(f"{root}: {ext_path.name} is missing for camera {name!r}")
        ext = _dat_blocks(ext_path)
        try:
            K, dist = intr["intrinsic"].reshape(3, 3), intr["distortion"].reshape(-1)
            R, t = ext["R"].reshape(3, 3), ext["T"].reshape(3)
        except (KeyError, ValueError) as exc:
            raise CalibrationError(f"{f} / {ext_path.name}: missing or malformed block ({exc})") from exc
        u, _, vt = np.linalg.svd(R)  # the files store ~8-16 digits: keep an exact rotation
        cams.append(CameraCalibration(name, tuple(size), K, dist, u @ vt, t * float(translation_scale)))
    return Calibration.from_cameras(cams, source=str(root))


def import_calibration(path: str | os.PathLike, format: str, **kwargs) -> Calibration:
    """Import ``path`` in ``format`` (one of :data:`FORMATS`); kwargs go to the format's importer."""
    fmt = format.lower()
    if fmt == "qualisys":
        return import_qualisys(path, **kwargs)
    if fmt == "pose2sim":
        return import_pose2sim(path, **kwargs)
    if fmt == "anipose":
        return import_anipose(path, **kwargs)
    if fmt == "handpose3d":
        return import_handpose3d(path, **kwargs)
    if fmt == "h2h":
        return Calibration.load(path)
    raise UnknownNameError("calibration format", format, FORMATS)


def fit_image_sizes(
    calibration: Calibration, image_sizes: Mapping[str, tuple[int, int]], max_crop_px: int = 16
) -> Calibration:
    """Adapt ``image_size`` to videos that are cropped at the right/bottom by a few pixels.

    Encoders pad or crop to multiples of 8/16 px (a 1088-px sensor row stored as 1080 px). When
    a video is smaller than the calibrated size by at most ``max_crop_px`` in each direction,
    the kept pixels are the top-left ones and K is unchanged, so only ``image_size`` changes.

    Raises:
        CalibrationError: a size differs by more than ``max_crop_px`` or is larger.
    """
    cams = []
    for name, cam in calibration.items():
        if name not in image_sizes:
            cams.append(cam)
            continue
        w, h = (int(v) for v in image_sizes[name])
        cw, ch = cam.image_size
        if (w, h) != (cw, ch):
            if not (0 <= cw - w <= max_crop_px and 0 <= ch - h <= max_crop_px):
                raise CalibrationError(
                    f"camera {name!r}: video {w}x{h} vs calibration {cw}x{ch} is not a small crop "
                    f"(<= {max_crop_px} px); recalibrate at the video resolution"
                )
            cam = cam.with_image_size((w, h))
        cams.append(cam)
    return Calibration.from_cameras(cams, source=calibration.source)
