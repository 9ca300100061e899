"""``h2h demo``: a SYNTHETIC ego-exo session, rendered, then converted end to end.

1. :func:`h2h.synthetic.capture.make_synthetic_capture` scripts a demonstrator (ground-truth 3D
   keypoints) and calibrated exo cameras; :class:`h2h.synthetic.scene_render.DemonstratorRenderer`
   renders it (capsule limbs, a table with a cup and a box) from every exo camera (exact K, R, t,
   distortion and image size) and from the robot's head camera (ego view). Videos are H.264 MP4.
2. The real detector (MediaPipe, PERCEPTION's :func:`h2h.perception.detect_view`) is tried on
   the first frames of every rendered exo view. It is used only if it finds the demonstrator
   reliably (:data:`RELIABLE`: body and both hands in enough frames of every view); otherwise the
   known (noisy, synthetic) 2D keypoints are written in PERCEPTION's own format and referenced
   from ``session.yaml`` (precomputed-keypoint input), and the demo says so.
3. :func:`h2h.convert.pipeline.convert_session` runs the whole chain.

Everything is labelled synthetic: folder names, camera names, the instruction, the images.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from h2h.artifacts import KEYPOINT_NAMES, Skeleton, make_session
from h2h.capture.video import encode_mp4
from h2h.convert.pipeline import ConvertConfig, _write_json, convert_session
from h2h.errors import ConfigError, H2HError
from h2h.native_log import quiet_native_logs
from h2h.perception import PerceptionConfig, detect_view
from h2h.synthetic.capture import make_synthetic_capture
from h2h.synthetic.scene_render import EGO, DemonstratorRenderer, ego_camera_from_robot

#: Default clip length [s]: 4 s at 30 Hz is 120 frames, so one episode holds a 100-frame chunk
#: (LeRobot ACT's default chunk; lerobot-doctor's ``gate --policy act`` blocks shorter episodes).
DEMO_SECONDS = 4.0

#: Minimum per-view detection rates for the detector to count as reliable on the rendering.
RELIABLE: dict[str, float] = {"body": 0.9, "left_hand": 0.7, "right_hand": 0.7}


@dataclass
class DemoResult:
    """What :func:`run_demo` made: paths, detector decision and the conversion."""

    out_dir: Path
    session_path: Path
    videos: dict[str, Path]
    keypoint_source: str  # "mediapipe" | "precomputed_synthetic"
    detector_probe: dict[str, Any]
    convert: Any  # h2h.convert.pipeline.ConvertResult
    timings_s: dict[str, float] = field(default_factory=dict)
    mpjpe_mm: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        c = self.convert
        return {
            "synthetic": True,
            "out_dir": str(self.out_dir),
            "session": str(self.session_path),
            "videos": {k: str(v) for k, v in self.videos.items()},
            "keypoint_source": self.keypoint_source,
            "detector_probe": self.detector_probe,
            "dataset": str(c.paths.get("dataset", "")),
            "replay_video": str(c.paths.get("replay", "")),
            "side_by_side_video": str(c.paths.get("side_by_side", "")),
            "recording": str(c.paths.get("recording", "")),
            "report": str(c.paths.get("report", "")),
            "labels": str(c.paths.get("labels", "")),
            "skeleton": str(c.paths.get("skeleton", "")),
            "summary": c.summary,
            "stages": {r.stage: r._asdict() for r in c.stages},
            "keypoint_error_vs_ground_truth_mm": self.mpjpe_mm,
            "timings_s": self.timings_s,
        }


def _counted(items: list, progress: Callable[[int, int], None] | None, done: int, total: int):  # noqa: ANN202
    """``items``, telling ``progress(done + k, total)`` once the k-th was taken and handed back."""
    for k, item in enumerate(items, 1):
        yield item
        if progress:
            progress(done + k, total)


def probe_detector(
    frames_by_view: dict[str, list[np.ndarray]],
    fps: float,
    image_sizes: dict[str, tuple[int, int]],
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run the real detector on some frames of each view; returns rates and the decision.
    ``progress(done, total)``: frames detected so far, over every view.

    Returns:
        ``{"views": {camera: {"body", "left_hand", "right_hand"} rates}, "frames_per_view",
        "reliable": bool, "seconds", "error" (when the detector could not run)}``.
    """

    t0 = time.perf_counter()
    rates: dict[str, dict[str, float]] = {}
    error = None
    cfg = PerceptionConfig(mask=False)
    total, done = sum(len(f) for f in frames_by_view.values()), 0
    for cam, frames in frames_by_view.items():
        items = _counted([(i, i / fps, rgb) for i, rgb in enumerate(frames)], progress, done, total)
        done += len(frames)
        try:
            vk = detect_view(items, cam, image_sizes[cam], cfg, require_person=False)
            rates[cam] = {k: float(v) for k, v in vk.detection_rate().items()}
        except H2HError as exc:
            rates[cam] = {"body": 0.0, "left_hand": 0.0, "right_hand": 0.0}
            error = str(exc)
        except Exception as exc:  # noqa: BLE001 - the detector is optional here; say why it was not used
            rates[cam] = {"body": 0.0, "left_hand": 0.0, "right_hand": 0.0}
            error = f"{type(exc).__name__}: {exc}"
            break
    reliable = bool(rates) and all(
        all(r.get(k, 0.0) >= v for k, v in RELIABLE.items()) for r in rates.values()
    )
    out = {
        "views": rates,
        "frames_per_view": max((len(f) for f in frames_by_view.values()), default=0),
        "thresholds": dict(RELIABLE),
        "reliable": reliable,
        "seconds": time.perf_counter() - t0,
    }
    if error:
        out["error"] = error
    return out


def run_demo(
    out_dir: str | os.PathLike = "h2h_demo_synthetic",
    motion: str = "grasp",
    seconds: float = DEMO_SECONDS,
    fps: float = 30.0,
    num_cameras: int = 3,
    image_size: tuple[int, int] = (640, 360),
    ego_size: tuple[int, int] = (320, 240),
    probe_frames: int = 12,
    use_detector: bool | None = None,
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
    convert_config=None,
) -> DemoResult:
    """Generate, render and convert a SYNTHETIC ego-exo session (see the module docstring).

    Args:
        out_dir: output folder; gets ``synthetic_session/`` (the inputs) and ``converted_synthetic/``.
        motion: synthetic script (:data:`h2h.synthetic.capture.MOTIONS`).
        seconds, fps: clip length [s] and frame rate [Hz].
        num_cameras: exo cameras (>= 2 for triangulation).
        image_size: exo (width, height) [px]; ego_size: ego (width, height) [px].
        probe_frames: frames per view given to the real detector to measure its detection rate.
        use_detector: force (True) or skip (False) the detector; None decides from the probe.
        seed: synthetic seed.
        progress: optional ``progress(stage, done, total)``.
        convert_config: :class:`h2h.convert.pipeline.ConvertConfig` for the conversion.

    Returns:
        :class:`DemoResult`.
    """

    if not (seconds > 0 and fps > 0):
        raise ConfigError(f"the demo needs seconds > 0 and fps > 0, got seconds={seconds:g}, fps={fps:g}")
    if num_cameras < 2:
        raise ConfigError(f"the demo needs at least 2 exo cameras to triangulate, got {num_cameras}")
    note = progress or (lambda *_: None)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    out = Path(out_dir)
    sess_dir = out / "synthetic_session"

    t0 = time.perf_counter()
    cap = make_synthetic_capture(  # validates the motion and sizes before anything is written
        motion,
        seconds=seconds,
        fps=fps,
        num_cameras=num_cameras,
        noise_px=1.0,
        seed=seed,
        image_size=image_size,
    )
    sess_dir.mkdir(parents=True, exist_ok=True)
    idx = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    p0 = cap.positions_gt_m[0]
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = 0.5 * (p0[idx["left_hip"]] + p0[idx["right_hip"]])  # robot base at the pelvis
    ego = ego_camera_from_robot(T_world_base, *ego_size)
    cap.skeleton_gt.save(sess_dir / "skeleton_ground_truth_synthetic.npz")
    calib_path = cap.calibration.save(sess_dir / "calib.toml")
    T = cap.skeleton_gt.num_frames
    videos: dict[str, Path] = {}
    probe: dict[str, list[np.ndarray]] = {}
    with DemonstratorRenderer(cap, ego) as r:
        views = [*cap.camera_names, EGO]
        for k, cam in enumerate(views):
            def frames(cam=cam, k=k):
                for t in range(T):
                    rgb = r.render(t, cam)
                    if cam != EGO and t < probe_frames:
                        probe.setdefault(cam, []).append(rgb)
                    note("render (synthetic)", k * T + t + 1, len(views) * T)
                    yield rgb

            name = "ego_synthetic.mp4" if cam == EGO else f"{cam}.mp4"
            videos[cam] = encode_mp4(sess_dir / name, frames(), fps)[0]
    timings["render_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if use_detector is False:
        det = {"skipped": True, "reliable": False, "views": {}}
    else:
        n_probe = sum(len(f) for f in probe.values())
        note("detector probe", 0, n_probe)  # frames
        with quiet_native_logs(out / "detector_probe.log"):  # MediaPipe's C++ log lines (--verbose)
            det = probe_detector(probe, fps, {c: cap.calibration[c].image_size for c in cap.camera_names},
                                 progress=lambda i, n: note("detector probe", i, n))
        det["log"] = str(out / "detector_probe.log")
        note("detector probe", n_probe, n_probe)
    timings["detector_probe_s"] = time.perf_counter() - t0
    use = det["reliable"] if use_detector is None else bool(use_detector)
    keypoints = None
    if not use:
        keypoints = {
            c: cap.keypoints_2d[c].save(sess_dir / f"{c}_keypoints_synthetic.npz") for c in cap.camera_names
        }
    session = make_session(
        {c: videos[c] for c in cap.camera_names},
        calib_path,
        cap.instruction,
        ego=videos[EGO],
        output_fps=fps,
        keypoints=keypoints,
        root=sess_dir,
    )
    session_path = session.save(sess_dir / "session.yaml")

    t0 = time.perf_counter()
    cfg = convert_config or ConvertConfig(side_by_side_height=min(360, image_size[1]))
    res = convert_session(session_path, out / "converted_synthetic", cfg, progress=progress)
    timings["convert_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all

    rec = Skeleton.load(res.paths["skeleton"])
    mpjpe = {}
    if rec.num_frames == T:
        err = np.linalg.norm(rec.positions_m - cap.positions_gt_m, axis=-1)  # (T, K)
        for part, sl in (("body", slice(0, 15)), ("hands", slice(15, None))):
            e = err[:, sl][rec.valid[:, sl]]
            mpjpe[f"{part}_mean"] = float(1e3 * np.mean(e)) if e.size else float("nan")
            mpjpe[f"{part}_median"] = float(1e3 * np.median(e)) if e.size else float("nan")
    result = DemoResult(
        out, session_path, videos, "mediapipe" if use else "precomputed_synthetic", det, res, timings, mpjpe
    )

    _write_json(out / "demo_synthetic.json", result.to_dict())
    return result


__all__ = ["RELIABLE", "DemoResult", "probe_detector", "run_demo"]
