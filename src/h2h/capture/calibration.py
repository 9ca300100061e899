"""Camera calibration: a pinhole + OpenCV-distortion model per camera, in one world frame.

Conventions (also written into every native calibration file header):

- World frame: metres, Z up (as Qualisys/Pose2Sim labs and the robot base).
- Extrinsics map world -> camera: ``x_cam = R_cam_world @ x_world + t_cam_world``.
- Camera frame: OpenCV (x right, y down, z forward along the optical axis).
- Pixels: origin at the centre of the top-left pixel, ``u`` to the right, ``v`` down;
  ``image_size = (width, height)`` of the decoded video frames, in pixels.
- Distortion: OpenCV ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` applied to normalized coordinates.

Projection of a world point ``X`` (what :meth:`CameraCalibration.project` computes):

    x_c = R X + t,   (x, y) = (x_c / z_c, y_c / z_c)
    r^2 = x^2 + y^2,  radial = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
    x_d = x radial + 2 p1 x y + p2 (r^2 + 2 x^2),   y_d = y radial + p1 (r^2 + 2 y^2) + 2 p2 x y
    (u, v) = (fx x_d + s y_d + cx,  fy y_d + cy)

Native TOML layout::

    h2h_calibration = 1
    [cameras.cam01]
    image_size = [1088, 1920]
    K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    dist = [k1, k2, p1, p2, k3]
    R = [[...], [...], [...]]     # world -> camera rotation
    t = [tx, ty, tz]              # world -> camera translation, metres
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from h2h.atomic import atomic_path
from h2h.errors import CalibrationError, UnknownNameError

FORMAT_VERSION = 1

_HEADER = """\
# h2h native camera calibration (format h2h_calibration = 1)
# World frame: metres, Z up. Extrinsics map world -> camera: x_cam = R @ x_world + t (t in metres).
# Camera frame: OpenCV (x right, y down, z forward). Pixels: (u right, v down), origin at the centre
# of the top-left pixel. image_size = [width, height] of the decoded frames, in pixels.
# K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in pixels. dist = OpenCV (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
"""


def _toml_key(name: str) -> str:
    import re

    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else '"' + name.replace('"', '\\"') + '"'


def _toml_array(value: list) -> str:
    """Inline TOML array; floats via repr so they read back bit-exactly."""
    if isinstance(value, list):
        return "[" + ", ".join(_toml_array(v) for v in value) + "]"
    return repr(float(value))


def _as_matrix(value: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{what} is not numeric: {value!r}") from exc
    if arr.shape != shape:
        raise CalibrationError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{what} contains NaN or inf: {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class CameraCalibration:
    """One calibrated camera.

    Attributes:
        name: camera name (matches the session's exo ``camera``).
        image_size: ``(width, height)`` of the decoded frames [px].
        K: (3, 3) intrinsic matrix [px].
        dist: (n,) OpenCV distortion coefficients, n in {0, 4, 5, 8}.
        R_cam_world: (3, 3) rotation world -> camera.
        t_cam_world: (3,) translation world -> camera [m].
    """

    name: str
    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R_cam_world: np.ndarray
    t_cam_world: np.ndarray

    def __post_init__(self) -> None:
        what = f"camera {self.name!r}"
        try:
            w, h = (int(v) for v in self.image_size)
        except (TypeError, ValueError) as exc:
            raise CalibrationError(
                f"{what}: image_size must be [width, height], got {self.image_size!r}"
            ) from exc
        if w <= 0 or h <= 0:
            raise CalibrationError(f"{what}: image_size must be positive, got {[w, h]}")
        K = _as_matrix(self.K, (3, 3), f"{what}: K")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or K[2, 2] != 1.0 or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0:
            raise CalibrationError(f"{what}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        dist = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        if dist.size not in (0, 4, 5, 8) or not np.all(np.isfinite(dist)):
            raise CalibrationError(
                f"{what}: dist must hold 0, 4, 5 or 8 finite OpenCV coefficients, got {dist.tolist()}"
            )
        R = _as_matrix(self.R_cam_world, (3, 3), f"{what}: R")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise CalibrationError(f"{what}: R is not a rotation matrix (R R^T != I or det < 0)")
        t = _as_matrix(np.asarray(self.t_cam_world, dtype=np.float64).reshape(-1), (3,), f"{what}: t")
        for attr, val in (
            ("image_size", (w, h)),
            ("K", K),
            ("dist", dist),
            ("R_cam_world", R),
            ("t_cam_world", t),
        ):
            if isinstance(val, np.ndarray):
                val.setflags(write=False)
            object.__setattr__(self, attr, val)

    # --- derived quantities -----------------------------------------------------------------
    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix ``K [R | t]`` (no distortion) [px]."""
        return self.K @ np.hstack([self.R_cam_world, self.t_cam_world[:, None]])

    @property
    def T_world_cam(self) -> np.ndarray:
        """(4, 4) pose of the camera in the world (camera -> world), metres."""
        T = np.eye(4)
        T[:3, :3] = self.R_cam_world.T
        T[:3, 3] = -self.R_cam_world.T @ self.t_cam_world
        return T

    @property
    def position_world_m(self) -> np.ndarray:
        """(3,) optical centre in the world frame [m]: ``-R^T t``."""
        return -self.R_cam_world.T @ self.t_cam_world

    @property
    def dist5(self) -> np.ndarray:
        """Distortion padded to at least 5 coefficients (k1, k2, p1, p2, k3, ...)."""
        d = self.dist
        return np.concatenate([d, np.zeros(max(0, 5 - d.size))]) if d.size < 5 else d

    # --- maps -------------------------------------------------------------------------------
    def world_to_cam(self, points_world: np.ndarray) -> np.ndarray:
        """Transform world points into the camera frame.

        Args:
            points_world: (..., 3) points in the world frame [m].

        Returns:
            (..., 3) points in the camera frame [m].
        """
        p = np.asarray(points_world, dtype=np.float64)
        return p @ self.R_cam_world.T + self.t_cam_world

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Project world points to distorted pixel coordinates (the cv2 model, see module doc).

        Points at or behind the camera (``z_cam <= 1e-9``) project to NaN.

        Args:
            points_world: (..., 3) world points [m].

        Returns:
            (..., 2) pixel coordinates ``(u, v)`` [px].
        """
        pc = self.world_to_cam(points_world)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = pc[..., :2] / np.where(z > 1e-9, z, np.nan)[..., None]
        xd = self._distort(xy)
        K = self.K
        u = K[0, 0] * xd[..., 0] + K[0, 1] * xd[..., 1] + K[0, 2]
        v = K[1, 1] * xd[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def _distort(self, xy: np.ndarray) -> np.ndarray:
        d = np.zeros(8)
        d[: self.dist.size] = self.dist
        k1, k2, p1, p2, k3, k4, k5, k6 = d
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_points(self, uv: np.ndarray) -> np.ndarray:
        """Map distorted pixels to ideal normalized image coordinates (``x_c/z_c, y_c/z_c``).

        Uses ``cv2.undistortPoints`` iterated to convergence (100 iterations max, eps 1e-10);
        NaN inputs stay NaN. Round trip with :meth:`project` is exact to ~1e-9 px.

        Args:
            uv: (..., 2) pixel coordinates [px].

        Returns:
            (..., 2) normalized coordinates (dimensionless).
        """
        import cv2

        uv = np.asarray(uv, dtype=np.float64)
        flat = uv.reshape(-1, 2).copy()  # (N, 2)
        out = np.full_like(flat, np.nan)
        ok = np.all(np.isfinite(flat), axis=1)
        K = self.K.copy()
        if K[0, 1] != 0.0:  # OpenCV ignores skew: remove it first, u' = u - s (v - cy) / fy
            flat[:, 0] -= K[0, 1] * (flat[:, 1] - K[1, 2]) / K[1, 1]
            K[0, 1] = 0.0
        if ok.any():
            und = cv2.undistortPoints(
                flat[ok].reshape(-1, 1, 2),
                K,
                self.dist5,
                None,
                None,
                None,
                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10),
            )
            out[ok] = und.reshape(-1, 2)
        return out.reshape(uv.shape)

    def in_image(self, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(...,) bool: pixel lies inside the image (``-0.5 <= u < w - 0.5``), shrunk by ``margin_px``."""
        uv = np.asarray(uv, dtype=np.float64)
        w, h = self.image_size
        with np.errstate(invalid="ignore"):
            return (
                (uv[..., 0] >= -0.5 + margin_px)
                & (uv[..., 0] < w - 0.5 - margin_px)
                & (uv[..., 1] >= -0.5 + margin_px)
                & (uv[..., 1] < h - 0.5 - margin_px)
            )

    def with_image_size(self, image_size: tuple[int, int]) -> CameraCalibration:
        """Same camera for frames cropped at the right/bottom (K unchanged, new ``image_size``)."""
        return CameraCalibration(
            self.name, tuple(image_size), self.K, self.dist, self.R_cam_world, self.t_cam_world
        )

    def to_dict(self) -> dict:
        """Plain-python table for the native TOML file."""
        return {
            "image_size": [int(v) for v in self.image_size],
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R": self.R_cam_world.tolist(),
            "t": self.t_cam_world.tolist(),
        }

    @classmethod
    def from_dict(cls, name: str, table: Mapping) -> CameraCalibration:
        """Inverse of :meth:`to_dict`; raises :class:`CalibrationError` on missing keys."""
        missing = [k for k in ("image_size", "K", "R", "t") if k not in table]
        if missing:
            raise CalibrationError(
                f"camera {name!r}: missing keys {missing} (need image_size, K, dist, R, t)"
            )
        return cls(
            name=name,
            image_size=tuple(table["image_size"]),
            K=table["K"],
            dist=table.get("dist", []),
            R_cam_world=table["R"],
            t_cam_world=table["t"],
        )


@dataclass(frozen=True, eq=False)
class Calibration(Mapping[str, CameraCalibration]):
    """An ordered mapping camera name -> :class:`CameraCalibration`, all in one world frame."""

    cameras: dict[str, CameraCalibration] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self) -> None:
        cams = dict(self.cameras)
        for name, cam in cams.items():
            if cam.name != name:
                raise CalibrationError(f"camera key {name!r} differs from its name {cam.name!r}")
        object.__setattr__(self, "cameras", cams)

    @classmethod
    def from_cameras(cls, cameras: Iterable[CameraCalibration], source: str = "") -> Calibration:
        """Build from a sequence of cameras (names must be unique)."""
        cams: dict[str, CameraCalibration] = {}
        for c in cameras:
            if c.name in cams:
                raise CalibrationError(f"duplicate camera name {c.name!r}")
            cams[c.name] = c
        return cls(cams, source)

    # Mapping protocol
    def __getitem__(self, name: str) -> CameraCalibration:
        try:
            return self.cameras[name]
        except KeyError:
            raise UnknownNameError("camera", name, self.cameras) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in file order."""
        return tuple(self.cameras)

    def subset(self, names: Iterable[str]) -> Calibration:
        """The cameras ``names`` (in that order); unknown name -> :class:`UnknownNameError`."""
        return Calibration({n: self[n] for n in names}, self.source)

    def projection_matrices(self, names: Iterable[str] | None = None) -> np.ndarray:
        """(C, 3, 4) stacked ``P`` for ``names`` (default: all, in order)."""
        names = self.names if names is None else tuple(names)
        return np.stack([self[n].P for n in names])

    def check_covers(
        self, names: Iterable[str], image_sizes: Mapping[str, tuple[int, int]] | None = None
    ) -> None:
        """Check that every camera in ``names`` is calibrated and (optionally) has the given frame size.

        Args:
            names: camera names a session uses.
            image_sizes: optional ``{name: (width, height)}`` of the decoded videos [px].

        Raises:
            CalibrationError: naming the missing cameras or the mismatching sizes, and how to fix it.
        """
        names = list(names)
        missing = [n for n in names if n not in self.cameras]
        if missing:
            raise CalibrationError(
                f"calibration{' ' + self.source if self.source else ''} has {len(self.cameras)} camera(s) "
                f"{list(self.cameras)} but the session needs {len(names)}: {missing} not calibrated; "
                "calibrate them or rename the exo cameras to match"
            )
        if image_sizes:
            bad = []
            for n in names:
                if n in image_sizes:
                    got = tuple(int(v) for v in image_sizes[n])
                    if got != tuple(self.cameras[n].image_size):
                        bad.append(
                            f"{n}: video {got[0]}x{got[1]} vs calibration "
                            f"{self.cameras[n].image_size[0]}x{self.cameras[n].image_size[1]}"
                        )
            if bad:
                raise CalibrationError(
                    "image sizes do not match the calibration (" + "; ".join(bad) + "); recalibrate at the "
                    "video resolution, or, if the video is only an encoder crop of a few pixels, re-import "
                    "with `h2h calib import ... --video VIDEO` (fits image_size)"
                )

    # --- native TOML ------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> Calibration:
        """Read a native calibration TOML (see module docstring)."""
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(f"calibration file not found: {path}")
        try:
            data = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{path}: not valid TOML ({exc})") from exc
        if "cameras" not in data:
            raise CalibrationError(
                f"{path}: no [cameras.<name>] tables; is this a Pose2Sim/anipose file? "
                "convert it with `h2h calib import FILE --format pose2sim|anipose -o calib.toml`"
            )
        version = data.get("h2h_calibration", FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise CalibrationError(f"{path}: unsupported h2h_calibration version {version} (expected 1)")
        try:
            cams = [CameraCalibration.from_dict(str(n), t) for n, t in data["cameras"].items()]
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: {exc}") from exc
        if not cams:
            raise CalibrationError(f"{path}: the calibration has no cameras")
        return cls.from_cameras(cams, source=str(path))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the native TOML atomically; returns ``path``."""
        path = Path(path)
        lines = [f"h2h_calibration = {FORMAT_VERSION}", ""]
        for name, cam in self.cameras.items():
            d = cam.to_dict()
            lines.append(f"[cameras.{_toml_key(name)}]")
            lines.append(f"image_size = [{d['image_size'][0]}, {d['image_size'][1]}]")
            for key in ("K", "dist", "R", "t"):
                lines.append(f"{key} = {_toml_array(d[key])}")
            lines.append("")
        body = "\n".join(lines)
        with atomic_path(path) as tmp:
            tmp.write_text(_HEADER + body)
        return path
