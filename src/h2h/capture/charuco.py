"""ChArUco calibration: intrinsics per camera and all extrinsics in one world frame.

Pipeline (:func:`calibrate_charuco`):

1. Detect ChArUco corners in every frame of every camera (``cv2.aruco.CharucoDetector``).
   Frame ``k`` of every camera must show the board at the same instant (synchronized videos or
   image lists in the same order).
2. Intrinsics per camera: ``cv2.calibrateCamera`` on the frames with >= ``min_corners``
   corners, giving K, distortion, and the board pose ``T_cam_board[c, k]`` in each frame.
3. Extrinsics: the world is the board at the reference frame ``k_ref`` (the frame seen by the
   most cameras), re-oriented by ``T_world_board`` (default: a board lying face up on the floor,
   giving a Z-up world). Cameras that do not see ``k_ref`` are chained through frames shared
   with already placed cameras: ``T_cam_world[c] = T_cam_board[c, k] T_cam_board[p, k]^-1
   T_cam_world[p]`` (rotations averaged over all shared frames).
4. Joint refinement (bundle adjustment, intrinsics fixed): camera poses and the board poses of
   every used frame minimise the corner reprojection error over all cameras and frames
   (``scipy.optimize.least_squares``, Huber loss 1 px). The board pose at ``k_ref`` is fixed
   (it defines the world).

The report gives the reprojection RMS [px] per camera and overall after step 4.

Board frame (OpenCV's): origin at the board's top-left outer corner, x along the squares_x
direction, y along squares_y, z = x cross y (into the board, away from a camera that sees its
printed face). A board lying face up on the floor therefore has z pointing down, and the world
``T_world_board = diag(1, -1, -1)`` (180 deg about x) has Z up.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from h2h.capture.calibration import Calibration, CameraCalibration
from h2h.capture.video import VideoReader
from h2h.errors import CalibrationError, UnknownNameError
from h2h.kinematics.lie import so3_exp

#: Board lying face up on the floor -> world with Z up (rotation by pi about the board x axis).
T_WORLD_BOARD_FLOOR = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board definition.

    Attributes:
        squares_x: number of chessboard squares along x.
        squares_y: number of chessboard squares along y.
        square_length_m: side of one square [m].
        marker_length_m: side of one ArUco marker [m] (< square_length_m).
        dictionary: OpenCV predefined dictionary name, e.g. ``"DICT_5X5_100"``.
        legacy_pattern: use the pre-4.6 OpenCV layout (calib.io boards with an even row count).
    """

    squares_x: int = 7
    squares_y: int = 5
    square_length_m: float = 0.04
    marker_length_m: float = 0.03
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise CalibrationError(
                f"a ChArUco board needs >= 3x3 squares, got {self.squares_x}x{self.squares_y}"
            )
        if not 0 < self.marker_length_m < self.square_length_m:
            raise CalibrationError(
                f"marker_length_m ({self.marker_length_m}) must be in "
                f"(0, square_length_m={self.square_length_m})"
            )

    def cv2_board(self):
        """The ``cv2.aruco.CharucoBoard``."""
        import cv2

        names = [n for n in dir(cv2.aruco) if n.startswith("DICT_")]
        if self.dictionary not in names:
            raise UnknownNameError("ArUco dictionary", self.dictionary, names)
        dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_length_m, self.marker_length_m, dic
        )
        board.setLegacyPattern(self.legacy_pattern)
        return board

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the board [m]."""
        return self.squares_x * self.square_length_m, self.squares_y * self.square_length_m

    @property
    def corners_board_m(self) -> np.ndarray:
        """(N, 3) inner chessboard corners in the board frame [m], indexed by ChArUco id."""
        return np.asarray(self.cv2_board().getChessboardCorners(), dtype=np.float64)

    def image(self, px_per_square: int = 100, margin_squares: float = 0.5) -> tuple[np.ndarray, float, int]:
        """Render the board texture.

        Returns:
            ``(gray uint8 (H, W), px_per_m, margin_px)``: board point ``(X, Y)`` [m] is at texture
            pixel ``(margin_px + X * px_per_m, margin_px + Y * px_per_m)`` (pixel edges).
        """
        margin = int(round(margin_squares * px_per_square))
        w = self.squares_x * px_per_square
        h = self.squares_y * px_per_square
        img = self.cv2_board().generateImage(
            (w + 2 * margin, h + 2 * margin), marginSize=margin, borderBits=1
        )
        return img, px_per_square / self.square_length_m, margin


def _pose_matrix(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.asarray(rvec, dtype=np.float64).reshape(3))
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def _camera_rays(cam: CameraCalibration, supersample: int) -> np.ndarray:
    """(H*s, W*s, 2) normalized undistorted ray directions for the sub-pixel grid."""
    w, h = cam.image_size
    s = supersample
    u = (np.arange(w * s) + 0.5) / s - 0.5
    v = (np.arange(h * s) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(u, v)  # (H*s, W*s)
    return cam.undistort_points(np.stack([uu, vv], axis=-1))


def render_board_views(
    board: CharucoBoard,
    cameras: Calibration,
    T_world_board: Sequence[np.ndarray],
    px_per_square: int = 120,
    supersample: int = 2,
    background: int = 90,
    noise_std: float = 0.0,
    seed: int = 0,
) -> dict[str, list[np.ndarray]]:
    """SYNTHETIC: render the board as seen by known cameras, for tests and demos.

    Each output pixel's ray (through the camera's distortion model) is intersected with the
    board plane and the board texture is sampled there (bilinear), with ``supersample`` x
    ``supersample`` anti-aliasing.

    Args:
        board: the board.
        cameras: ground-truth cameras (world frame).
        T_world_board: one (4, 4) board pose in the world per frame.
        px_per_square: texture resolution.
        supersample: sub-pixels per pixel side.
        background: gray level outside the board.
        noise_std: Gaussian pixel noise (gray levels).
        seed: noise seed.

    Returns:
        ``{camera: [gray uint8 (H, W) per frame]}``.
    """
    import cv2

    tex, ppm, margin = board.image(px_per_square)
    rng = np.random.default_rng(seed)
    out: dict[str, list[np.ndarray]] = {}
    for name, cam in cameras.items():
        rays = _camera_rays(cam, supersample)  # (Hs, Ws, 2)
        d_cam = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=-1)  # (Hs, Ws, 3)
        w, h = cam.image_size
        frames = []
        for T_wb in T_world_board:
            T_board_cam = _inv(T_wb) @ cam.T_world_cam
            o = T_board_cam[:3, 3]
            d = d_cam @ T_board_cam[:3, :3].T  # (Hs, Ws, 3) in board frame
            with np.errstate(divide="ignore", invalid="ignore"):
                s = -o[2] / d[..., 2]
            X = o[0] + s * d[..., 0]
            Y = o[1] + s * d[..., 1]
            bad = ~(np.isfinite(s) & (s > 0))
            mapx = (margin + X * ppm - 0.5).astype(np.float32)
            mapy = (margin + Y * ppm - 0.5).astype(np.float32)
            mapx[bad] = -1e4
            mapy[bad] = -1e4
            img = cv2.remap(
                tex, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=background
            )
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
            if noise_std > 0:
                img += rng.normal(0.0, noise_std, img.shape)
            frames.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
        out[name] = frames
    return out


class Detection(NamedTuple):
    """ChArUco corners found in one frame: ``ids (n,)`` and ``uv (n, 2)`` [px]."""

    ids: np.ndarray
    uv: np.ndarray


def detect_charuco(image: np.ndarray, board: CharucoBoard, _detector=None) -> Detection:
    """Detect ChArUco corners in one image (gray or RGB uint8)."""
    import cv2

    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    det = _detector or cv2.aruco.CharucoDetector(board.cv2_board())
    corners, ids, _, _ = det.detectBoard(gray)
    if ids is None or len(ids) == 0:
        return Detection(np.zeros(0, np.int64), np.zeros((0, 2)))
    return Detection(ids.reshape(-1).astype(np.int64), corners.reshape(-1, 2).astype(np.float64))


def _iter_frames(source, stride: int) -> Iterator[np.ndarray]:
    """Frames of one camera, decoded lazily (a long board video is never held in memory).

    ``source`` is a video path (every ``stride``-th frame is yielded), or a sequence of images
    (uint8 arrays or image paths, all used).
    """
    import cv2

    if isinstance(source, str | os.PathLike):
        for i, _, rgb in VideoReader(Path(source)):
            if i % stride == 0:
                yield rgb
        return
    for item in source:
        if isinstance(item, str | os.PathLike):
            img = cv2.imread(str(item), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise CalibrationError(f"cannot read image {item}")
            yield img
        else:
            yield np.asarray(item)


@dataclass(frozen=True)
class CharucoReport:
    """Quality of a ChArUco calibration.

    Attributes:
        rms_px: overall corner reprojection RMS after the joint refinement [px].
        per_camera_rms_px: ``{camera: RMS}`` after the joint refinement [px].
        intrinsic_rms_px: ``{camera: RMS}`` of the per-camera ``cv2.calibrateCamera`` [px].
        frames_used: ``{camera: number of frames with >= min_corners corners}``.
        reference_frame: the frame whose board pose defines the world.
        chained: ``{camera: camera it was chained through}`` (the reference cameras map to itself).
    """

    rms_px: float
    per_camera_rms_px: dict[str, float]
    intrinsic_rms_px: dict[str, float]
    frames_used: dict[str, int]
    reference_frame: int
    chained: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "rms_px": self.rms_px,
            "per_camera_rms_px": self.per_camera_rms_px,
            "intrinsic_rms_px": self.intrinsic_rms_px,
            "frames_used": self.frames_used,
            "reference_frame": self.reference_frame,
            "chained": self.chained,
        }


class CharucoResult(NamedTuple):
    calibration: Calibration
    report: CharucoReport


def _average_rotation(Rs: list[np.ndarray]) -> np.ndarray:
    u, _, vt = np.linalg.svd(np.sum(Rs, axis=0))
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, -1] *= -1
        R = u @ vt
    return R


def calibrate_charuco(  # noqa: C901 - one pass in the documented order: detect, intrinsics, extrinsics, checks
    views: Mapping[str, object],
    board: CharucoBoard,
    T_world_board: np.ndarray | None = None,
    min_corners: int = 8,
    stride: int = 1,
    fix_k3: bool = True,
    refine: bool = True,
) -> CharucoResult:
    """Calibrate several synchronized cameras from views of one ChArUco board.

    Args:
        views: ``{camera: video path | list of images (uint8) | list of image paths}``; frame
            ``k`` of every camera shows the board at the same instant.
        board: the board.
        T_world_board: (4, 4) world <- board at the reference frame; default
            :data:`T_WORLD_BOARD_FLOOR` (board face up on the floor, Z-up world).
        min_corners: frames with fewer detected corners are ignored.
        stride: use every ``stride``-th frame of video sources (frame ``k`` = video frame
            ``k * stride``); image lists are used whole.
        fix_k3: estimate (k1, k2, p1, p2) only (k3 = 0), which is stabler with few frames.
        refine: run the joint bundle adjustment of extrinsics and board poses.

    Returns:
        ``(Calibration, CharucoReport)``.

    Raises:
        CalibrationError: a camera sees the board in fewer than 3 frames, or cannot be
            connected to the others through a shared frame.
    """
    import cv2

    if not views:
        raise CalibrationError("calibrate_charuco: no cameras given")
    T_world_board = T_WORLD_BOARD_FLOOR if T_world_board is None else np.asarray(T_world_board, float)
    obj_all = board.corners_board_m  # (N, 3)
    detector = cv2.aruco.CharucoDetector(board.cv2_board())
    names = list(views)
    det: dict[str, dict[int, Detection]] = {}
    sizes: dict[str, tuple[int, int]] = {}
    for n in names:
        det[n] = {}
        num_frames = 0
        for k, img in enumerate(_iter_frames(views[n], stride)):
            num_frames += 1
            size = (img.shape[1], img.shape[0])
            if sizes.setdefault(n, size) != size:
                raise CalibrationError(
                    f"camera {n!r}: frame {k} is {size[0]}x{size[1]}, frame 0 was "
                    f"{sizes[n][0]}x{sizes[n][1]}; all frames of a camera need one size"
                )
            d = detect_charuco(img, board, detector)
            if d.ids.size >= min_corners:
                det[n][k] = d
        if num_frames == 0:
            raise CalibrationError(f"camera {n!r}: no frames given")
        if len(det[n]) < 3:
            raise CalibrationError(
                f"camera {n!r}: the board was found (>= {min_corners} corners) in {len(det[n])} of "
                f"{num_frames} frames; need >= 3 with varied tilts (check the board definition: "
                f"{board.squares_x}x{board.squares_y} {board.dictionary})"
            )
    # --- intrinsics per camera ------------------------------------------------------------
    K: dict[str, np.ndarray] = {}
    dist: dict[str, np.ndarray] = {}
    T_cb: dict[str, dict[int, np.ndarray]] = {}
    intr_rms: dict[str, float] = {}
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    for n in names:
        ks = sorted(det[n])
        obj = [obj_all[det[n][k].ids].astype(np.float32) for k in ks]
        img = [det[n][k].uv.astype(np.float32) for k in ks]
        rms, Kc, dc, rvecs, tvecs = cv2.calibrateCamera(obj, img, sizes[n], None, None, flags=flags)
        K[n], dist[n] = Kc, dc.reshape(-1)[:5]
        intr_rms[n] = float(rms)
        T_cb[n] = {k: _pose_matrix(r, t) for k, r, t in zip(ks, rvecs, tvecs, strict=True)}
    # --- extrinsics: reference frame and chaining ----------------------------------------
    all_frames = sorted({k for n in names for k in det[n]})
    k_ref = max(all_frames, key=lambda k: (sum(k in det[n] for n in names), -k))
    T_cw: dict[str, np.ndarray] = {}
    chained: dict[str, str] = {}
    T_board_world_ref = _inv(T_world_board)
    for n in names:
        if k_ref in det[n]:
            T_cw[n] = T_cb[n][k_ref] @ T_board_world_ref
            chained[n] = n
    while len(T_cw) < len(names):
        progress = False
        for n in names:
            if n in T_cw:
                continue
            cands = []
            for p in list(T_cw):
                for k in set(det[n]) & set(det[p]):
                    cands.append((p, T_cb[n][k] @ _inv(T_cb[p][k]) @ T_cw[p]))
            if cands:
                R = _average_rotation([c[1][:3, :3] for c in cands])
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = np.mean([c[1][:3, 3] for c in cands], axis=0)
                T_cw[n] = T
                chained[n] = cands[0][0]
                progress = True
        if not progress:
            lost = [n for n in names if n not in T_cw]
            raise CalibrationError(
                f"cameras {lost} never see the board at the same time as the others; record frames "
                "where the board is visible to them and to at least one placed camera"
            )
    # Board poses in the world per frame (average over the cameras that see it).
    T_wb: dict[int, np.ndarray] = {}
    for k in all_frames:
        ests = [_inv(T_cw[n]) @ T_cb[n][k] for n in names if k in det[n]]
        T = np.eye(4)
        T[:3, :3] = _average_rotation([e[:3, :3] for e in ests])
        T[:3, 3] = np.mean([e[:3, 3] for e in ests], axis=0)
        T_wb[k] = T
    T_wb[k_ref] = T_world_board.copy()
    if refine and len(names) >= 1:
        T_cw, T_wb = _bundle_adjust(names, det, obj_all, K, dist, T_cw, T_wb, k_ref)
    # --- report ------------------------------------------------------------------------
    cams = []
    per_cam: dict[str, float] = {}
    sq_all = []
    for n in names:
        R = T_cw[n][:3, :3]
        t = T_cw[n][:3, 3]
        cam = CameraCalibration(n, sizes[n], K[n], dist[n], R, t)
        cams.append(cam)
        errs = []
        for k, d in det[n].items():
            Xw = obj_all[d.ids] @ T_wb[k][:3, :3].T + T_wb[k][:3, 3]
            errs.append(np.sum((cam.project(Xw) - d.uv) ** 2, axis=1))
        e = np.concatenate(errs)
        per_cam[n] = float(np.sqrt(np.mean(e)))
        sq_all.append(e)
    rms = float(np.sqrt(np.mean(np.concatenate(sq_all))))
    report = CharucoReport(rms, per_cam, intr_rms, {n: len(det[n]) for n in names}, int(k_ref), chained)
    return CharucoResult(Calibration.from_cameras(cams, source="charuco"), report)


def _bundle_adjust(names, det, obj_all, K, dist, T_cw, T_wb, k_ref):
    """Refine camera poses and board poses (intrinsics fixed); board at ``k_ref`` fixed.

    Residual of corner i seen by camera c in frame k (vectorized over all corners):
    ``pi_c(R_c (R_k X_i + t_k) + t_c) - uv_i`` with ``pi_c`` the camera's distorted projection.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix
    from scipy.spatial.transform import Rotation

    C = len(names)
    frames = [k for k in sorted(T_wb) if k != k_ref]
    fidx = {k: i for i, k in enumerate(frames)}
    F = len(frames)

    def pack(T):
        return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])

    x0 = np.concatenate([pack(T_cw[n]) for n in names] + [pack(T_wb[k]) for k in frames])
    # Flatten every observed corner.
    cam_i, frm_i, Xb, uv = [], [], [], []
    for ci, n in enumerate(names):
        for k, d in det[n].items():
            cam_i.append(np.full(d.ids.size, ci))
            frm_i.append(np.full(d.ids.size, fidx.get(k, -1)))  # -1 = the fixed reference board
            Xb.append(obj_all[d.ids])
            uv.append(d.uv)
    cam_i, frm_i = np.concatenate(cam_i), np.concatenate(frm_i)
    Xb, uv = np.concatenate(Xb), np.concatenate(uv)  # (M, 3), (M, 2)
    Ks = np.stack([K[n] for n in names])  # (C, 3, 3)
    Ds = np.zeros((C, 5))
    for ci, n in enumerate(names):
        Ds[ci, : min(5, dist[n].size)] = dist[n][:5]
    is_ref = frm_i < 0
    Xw_ref = Xb[is_ref] @ T_wb[k_ref][:3, :3].T + T_wb[k_ref][:3, 3]

    def residuals(x):
        cam = x[: 6 * C].reshape(C, 6)
        R_c = Rotation.from_rotvec(cam[:, :3]).as_matrix()  # (C, 3, 3)
        Xw = np.empty_like(Xb)
        Xw[is_ref] = Xw_ref
        if F:
            brd = x[6 * C :].reshape(F, 6)
            R_b = Rotation.from_rotvec(brd[:, :3]).as_matrix()  # (F, 3, 3)
            f = frm_i[~is_ref]
            Xw[~is_ref] = np.einsum("mij,mj->mi", R_b[f], Xb[~is_ref]) + brd[f, 3:]
        Xc = np.einsum("mij,mj->mi", R_c[cam_i], Xw) + cam[cam_i, 3:]  # (M, 3)
        xy = Xc[:, :2] / Xc[:, 2:3]
        k1, k2, p1, p2, k3 = Ds[cam_i].T
        r2 = np.sum(xy**2, axis=1)
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x_, y_ = xy[:, 0], xy[:, 1]
        xd = x_ * radial + 2 * p1 * x_ * y_ + p2 * (r2 + 2 * x_ * x_)
        yd = y_ * radial + p1 * (r2 + 2 * y_ * y_) + 2 * p2 * x_ * y_
        Km = Ks[cam_i]
        u = Km[:, 0, 0] * xd + Km[:, 0, 1] * yd + Km[:, 0, 2]
        v = Km[:, 1, 1] * yd + Km[:, 1, 2]
        return np.column_stack([u - uv[:, 0], v - uv[:, 1]]).ravel()

    # Sparsity: corner (c, k) depends on camera c and board k only.
    M = cam_i.size
    sparsity = lil_matrix((2 * M, x0.size), dtype=np.int8)
    rows = np.repeat(np.arange(M), 2) * 2 + np.tile([0, 1], M)
    for j in range(6):
        sparsity[rows, 6 * np.repeat(cam_i, 2) + j] = 1
        nr = ~np.repeat(is_ref, 2)
        sparsity[rows[nr], 6 * C + 6 * np.repeat(frm_i, 2)[nr] + j] = 1
    sol = least_squares(
        residuals,
        x0,
        jac_sparsity=sparsity,
        loss="huber",
        f_scale=1.0,
        max_nfev=100,
        ftol=1e-6,
        tr_solver="lsmr",
        tr_options={"atol": 1e-12, "btol": 1e-12, "maxiter": 2000},
    )
    x = sol.x
    T_cw = {n: _pose_matrix(x[6 * i : 6 * i + 3], x[6 * i + 3 : 6 * i + 6]) for i, n in enumerate(names)}
    T_wb = dict(T_wb)
    for k in frames:
        j = 6 * C + 6 * fidx[k]
        T_wb[k] = _pose_matrix(x[j : j + 3], x[j + 3 : j + 6])
    return T_cw, T_wb
