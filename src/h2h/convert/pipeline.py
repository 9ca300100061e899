"""``h2h convert``: one session -> skeleton, labels, LeRobot dataset, replays, recording, report.

Stages (:data:`STAGES`), each a small contract on files in ``out_dir``:

============  ==========================================  ===========================================
stage         reads                                       writes (in ``out_dir``)
============  ==========================================  ===========================================
recover       ``session.yaml`` + videos/keypoints/calib   ``skeleton.npz``, ``recovery.json``
retarget      ``skeleton.npz``                            ``labels.npz``
export        ``labels.npz`` + ego/wrist videos           ``dataset/`` (LeRobot v3.0)
replay        labels, skeleton, exo video                 ``replay.mp4`` (front|side), ``side_by_side.mp4``
recording     labels, skeleton, calibration, exo videos   ``recording.rrd``
report        ``out_dir`` episodes                        ``report.html``
============  ==========================================  ===========================================

Caching. Every stage has a key

    key_s = sha256(key_{s-1}, inputs_s, config_s, code_s)

where ``inputs`` are the bytes of the session files the stage reads, ``config`` the ``repr`` of its
frozen options and ``code`` the source text of the packages it runs (so editing the code
invalidates the cache). A stage's outputs are first written whole into
``out_dir/.cache/<stage>-<key[:16]>/`` (atomic folder), then copied into ``out_dir`` (atomic per
file). A rerun finds the entries of the stages that completed and only runs from the first stage
whose key changed or whose entry is missing, so a run that failed at stage s resumes at s.

Failure. Any exception inside stage s is raised as :class:`h2h.errors.StageError` naming s and
the cause; outputs of earlier stages are complete and unchanged (writes are atomic), and
``summary.json`` records which stages finished.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

import h2h
from h2h.artifacts import Labels, Session, Skeleton
from h2h.atomic import atomic_dir, atomic_path
from h2h.capture.calibration import Calibration
from h2h.capture.timeline import match_frames
from h2h.capture.video import VideoReader, timestamps
from h2h.console import to_jsonable
from h2h.dataset.export import export_labels
from h2h.embodiment import load_primeu
from h2h.errors import H2HError, StageError, UnknownNameError
from h2h.recovery.config import RecoveryConfig
from h2h.recovery.pipeline import recover_session
from h2h.replay.rerun_log import write_recording
from h2h.replay.video import write_replay_video, write_side_by_side
from h2h.report.html import build_report, find_episodes
from h2h.retarget.retargeter import RetargetConfig, retarget_skeleton

STAGES: tuple[str, ...] = ("recover", "retarget", "export", "replay", "recording", "report")

# packages whose source text is part of each stage's cache key
_STAGE_CODE: dict[str, tuple[str, ...]] = {
    "recover": ("capture", "perception", "recovery"),
    "retarget": ("retarget", "embodiment", "kinematics", "robots"),
    "export": ("dataset",),
    "replay": ("replay", "embodiment", "robots"),
    "recording": ("replay",),
    "report": ("report",),
}

_RESIDUALS = (
    "wrist_error_mm",
    "fingertip_error_mm",
    "palm_orientation_error_deg",
    "elbow_error_mm",
    "head_orientation_error_deg",
    "torso_orientation_error_deg",
)

ProgressFn = Callable[[str, int, int], None]


@dataclass(frozen=True)
class ConvertConfig:
    """Options of :func:`convert_session` (frozen; its ``repr`` is part of the cache keys).

    Attributes:
        recovery: :class:`h2h.recovery.pipeline.RecoveryConfig` (None: its defaults + the session's fps).
        retarget: :class:`h2h.retarget.retargeter.RetargetConfig` (None: defaults).
        perception: :class:`h2h.perception.PerceptionConfig` for views without keypoint files.
        workers: processes for per-view detection.
        export_image_size: (height, width) the dataset's videos are resized to; None = native.
        replay_size: (width, height) of each replay camera tile [px].
        side_by_side_height: panel height of the side-by-side video [px].
        side_by_side_camera: exo camera shown (None: the one that saw most keypoints).
        image_stride: camera images in the rerun recording every this many frames.
        cache: use and fill ``out_dir/.cache``.
    """

    recovery: Any = None
    retarget: Any = None
    perception: Any = None
    workers: int = 2
    export_image_size: tuple[int, int] | None = None
    replay_size: tuple[int, int] = (480, 360)
    side_by_side_height: int = 360
    side_by_side_camera: str | None = None
    image_stride: int = 5
    cache: bool = True


class StageRun(NamedTuple):
    """Timing of one stage: wall time [s], frames processed, frames per second (None for a cache
    hit, whose time only measures copying), cache hit."""

    stage: str
    seconds: float
    frames: int
    fps: float | None
    cached: bool


@dataclass
class ConvertResult:
    """Everything :func:`convert_session` wrote, and the summary it printed."""

    out_dir: Path
    paths: dict[str, Path]
    stages: list[StageRun]
    summary: dict[str, Any] = field(default_factory=dict)


# ----------------------------------------------------------------------------- hashing
def _sha_file(path: Path, h: hashlib._Hash) -> None:
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)


def _code_digest(packages: tuple[str, ...]) -> str:
    root = Path(h2h.__file__).parent
    h = hashlib.sha256(h2h.__version__.encode())
    for pkg in packages:
        base = root / pkg
        files = sorted(
            p for p in base.rglob("*") if p.is_file() and p.suffix in (".py", ".xml", ".urdf", ".yaml")
        )
        for p in files:
            h.update(str(p.relative_to(root)).encode())
            _sha_file(p, h)
    return h.hexdigest()


def _session_files(session) -> dict[str, Path]:
    files = {"session.yaml": Path(session.path)} if getattr(session, "path", None) else {}
    files["calibration"] = Path(session.calibration_path)
    for s in session.exo:
        files[f"exo:{s.name}"] = Path(s.path)
    if session.ego is not None:
        files["ego"] = Path(session.ego.path)
    for w in session.wrist:
        files[f"wrist:{w.name}"] = Path(w.path)
    for cam, p in session.keypoints.items():
        files[f"keypoints:{cam}"] = Path(p)
    return files


def _inputs_digest(session, which: tuple[str, ...] | None = None) -> str:
    """Digest of the session's files (all, or those whose key starts with one of ``which``)."""
    h = hashlib.sha256()
    for key, path in sorted(_session_files(session).items()):
        if which is not None and not key.startswith(which):
            continue
        h.update(key.encode())
        if path.is_file():
            _sha_file(path, h)
        else:
            h.update(b"<missing>")
    return h.hexdigest()


def _key(*parts: str) -> str:
    return hashlib.sha256("\x00".join(parts).encode()).hexdigest()


# ----------------------------------------------------------------------------- helpers
def _copy_into(src: Path, dst: Path) -> None:
    """Copy a file or folder from the cache into ``out_dir`` atomically."""
    if src.is_dir():
        with atomic_dir(dst) as tmp:
            shutil.copytree(src, tmp, dirs_exist_ok=True)
    else:
        with atomic_path(dst, suffix=dst.suffix) as tmp:
            shutil.copyfile(src, tmp)


def _write_json(path: Path, payload: Any) -> Path:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(to_jsonable(payload), indent=2))
    return path


def _counts(values: np.ndarray) -> dict[str, int]:
    names, n = np.unique(np.asarray(values).astype(str), return_counts=True)
    return {str(a): int(b) for a, b in zip(names, n, strict=True)}


def residual_medians(labels) -> dict[str, float | None]:
    """Median over frames (and sides/fingers) of each IK residual in ``labels.diagnostics``."""
    out: dict[str, float | None] = {}
    for key in _RESIDUALS:
        if key in labels.diagnostics:
            v = np.asarray(labels.diagnostics[key], float)
            out[key] = float(np.nanmedian(v)) if np.isfinite(v).any() else None
    return out


def _exo_frame_provider(session, skeleton, stride: int, max_width: int):
    """Decode, once, every ``stride``-th matched exo frame (downscaled) for the rerun recording."""
    import cv2

    frames: dict[tuple[str, int], np.ndarray] = {}
    indices: dict[str, np.ndarray] = {}
    for cam in session.exo_cameras:
        s = session.exo_stream(cam)
        ft = timestamps(s.path) + float(s.offset_s)
        period = float(np.median(np.diff(ft))) if ft.size > 1 else 1.0
        idx = match_frames(skeleton.timestamps_s, ft, 0.5 * period + 1e-6)
        indices[cam] = idx
        need = {int(i) for i in idx[:: max(1, stride)] if i >= 0}
        if not need:
            continue
        last = max(need)
        with VideoReader(s.path) as reader:
            for i, _, rgb in reader:
                if i in need:
                    h, w = rgb.shape[:2]
                    sc = min(1.0, max_width / w)
                    frames[(cam, i)] = (
                        cv2.resize(rgb, (int(w * sc), int(h * sc)), interpolation=cv2.INTER_AREA)
                        if sc < 1
                        else rgb
                    )
                if i >= last:
                    break
    return (lambda cam, i: frames.get((cam, int(i)))), indices


# ----------------------------------------------------------------------------- the job
def convert_session(
    session_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    config: ConvertConfig | None = None,
    progress: ProgressFn | None = None,
    embodiment=None,
    stages: tuple[str, ...] = STAGES,
) -> ConvertResult:
    """Run recover -> retarget -> export -> replay -> recording -> report on one session.

    Args:
        session_path: the ``session.yaml``.
        out_dir: output folder (created); see the module docstring for its layout.
        config: :class:`ConvertConfig`.
        progress: optional ``progress(stage, done, total)`` callback (per stage).
        embodiment: the robot (default: PrimeU).
        stages: run only a prefix-closed subset (e.g. without ``export``); later stages that
            need a skipped stage's output are skipped too.

    Returns:
        :class:`ConvertResult` with paths, per-stage timings and the summary (also written to
        ``out_dir/summary.json``).

    Raises:
        StageError: a stage failed (``.stage`` names it, ``.cause`` is the original error);
            the session could not even be loaded: stage ``"load"``.
    """

    config = config or ConvertConfig()
    out = Path(out_dir)
    bad = [s for s in stages if s not in STAGES]
    if bad:
        raise UnknownNameError("stage", bad[0], STAGES)
    note = progress or (lambda *_: None)
    try:
        session = Session.load(session_path)
    except Exception as exc:  # noqa: BLE001 - reported as a stage failure
        raise _stage_error("load", exc) from exc
    if embodiment is None:
        embodiment = load_primeu()
    out.mkdir(parents=True, exist_ok=True)
    cache_root = out / ".cache"
    paths: dict[str, Path] = {}
    runs: list[StageRun] = []
    summary: dict[str, Any] = {
        "session": str(Path(session_path).resolve()),
        "out_dir": str(out.resolve()),
        "instruction": session.instruction,
        "stages": {},
        "completed": [],
    }
    state: dict[str, Any] = {}
    prev = ""

    def finish_summary(status: str, error: str | None = None) -> None:
        summary["status"] = status
        if error:
            summary["error"] = error
        summary["stages"] = {r.stage: r._asdict() for r in runs}
        summary["paths"] = {k: str(v) for k, v in paths.items()}
        _write_json(out / "summary.json", summary)

    def run_stage(stage: str, key: str, outputs: dict[str, str], fn: Callable[[Path], int]) -> None:
        """Run ``fn(entry_dir) -> frames`` unless the cache has ``key``; then copy outputs into ``out``."""
        t0 = time.perf_counter()
        entry = cache_root / f"{stage}-{key[:16]}"
        cached = config.cache and (entry / "done.json").is_file()
        try:
            if cached:
                frames = int(json.loads((entry / "done.json").read_text()).get("frames", 0))
                note(stage, 1, 1)
            else:
                with atomic_dir(entry) as tmp:
                    frames = int(fn(tmp))
                    (tmp / "done.json").write_text(json.dumps({"stage": stage, "key": key, "frames": frames}))
            for name, rel in outputs.items():
                src = entry / rel
                if src.exists():
                    _copy_into(src, out / rel)
                    paths[name] = out / rel
            if not config.cache:
                shutil.rmtree(entry, ignore_errors=True)
        except Exception as exc:  # noqa: BLE001 - every failure names its stage
            err = _stage_error(stage, exc)
            runs.append(StageRun(stage, time.perf_counter() - t0, 0, 0.0, False))
            finish_summary("failed", str(err))
            raise err from exc
        dt = time.perf_counter() - t0
        # a cache hit only copied files: its time says nothing about the stage's speed
        fps = None if cached else (frames / dt if dt > 0 and frames else 0.0)
        runs.append(StageRun(stage, dt, frames, fps, bool(cached)))
        summary["completed"].append(stage)

    # --- recover

    rcfg = config.recovery or RecoveryConfig(output_fps=session.output_fps)
    k_rec = _key(
        "recover",
        _inputs_digest(session, ("session.yaml", "calibration", "exo:", "ego", "keypoints:")),
        repr(rcfg),
        repr(config.perception),
        _code_digest(_STAGE_CODE["recover"]),
    )

    def do_recover(d: Path) -> int:
        res = recover_session(
            session,
            d / "skeleton.npz",
            workers=config.workers,
            progress=lambda s, i, n: note("recover", i, n) if s == "detect" else None,
            config=rcfg,
            perception=config.perception,
        )
        rsum = dict(res.summary)
        rsum["skeleton_path"] = str(out / "skeleton.npz")
        _write_json(d / "recovery.json", rsum)
        note("recover", 1, 1)
        return res.skeleton.num_frames

    if "recover" in stages:
        run_stage(
            "recover", k_rec, {"skeleton": "skeleton.npz", "recovery_json": "recovery.json"}, do_recover
        )
        prev = k_rec
    else:
        return _finish(out, paths, runs, summary, finish_summary)

    skel = Skeleton.load(out / "skeleton.npz")
    rec_summary = json.loads((out / "recovery.json").read_text())
    state["skeleton"] = skel

    # --- retarget

    tcfg = config.retarget or RetargetConfig()
    k_ret = _key("retarget", prev, repr(tcfg), embodiment.name, _code_digest(_STAGE_CODE["retarget"]))

    def do_retarget(d: Path) -> int:
        note("retarget", 0, 1)
        lab = retarget_skeleton(skel, embodiment, tcfg)
        lab.save(d / "labels.npz")
        note("retarget", 1, 1)
        return lab.num_frames

    if "retarget" not in stages:
        return _finish(out, paths, runs, _fill_summary(summary, rec_summary, skel, None), finish_summary)
    run_stage("retarget", k_ret, {"labels": "labels.npz"}, do_retarget)

    labels = Labels.load(out / "labels.npz")
    _fill_summary(summary, rec_summary, skel, labels)

    # --- export
    if "export" in stages:
        k_exp = _key(
            "export",
            k_ret,
            _inputs_digest(session, ("ego", "wrist:")),
            repr(config.export_image_size),
            _code_digest(_STAGE_CODE["export"]),
        )

        def do_export(d: Path) -> int:
            note("export", 0, 1)
            res = export_labels(labels, session, d / "dataset", image_size=config.export_image_size)
            note("export", 1, 1)
            return int(res.frames_added)

        run_stage("export", k_exp, {"dataset": "dataset"}, do_export)

    # --- replay
    if "replay" in stages:
        k_rep = _key(
            "replay",
            k_ret,
            _inputs_digest(session, ("session.yaml", "calibration", "exo:")),
            repr((config.replay_size, config.side_by_side_height, config.side_by_side_camera)),
            _code_digest(_STAGE_CODE["replay"]),
        )

        def do_replay(d: Path) -> int:
            T = labels.num_frames
            w, h = config.replay_size
            write_replay_video(
                labels,
                d / "replay.mp4",
                width=w,
                height=h,
                embodiment=embodiment,
                progress=lambda i, n: note("replay", i, 2 * n),
            )
            write_side_by_side(
                d / "side_by_side.mp4",
                labels,
                skel,
                session,
                camera=config.side_by_side_camera,
                height=config.side_by_side_height,
                embodiment=embodiment,
                progress=lambda i, n: note("replay", n + i, 2 * n),
            )
            return 2 * T

        run_stage("replay", k_rep, {"replay": "replay.mp4", "side_by_side": "side_by_side.mp4"}, do_replay)

    # --- recording
    if "recording" in stages:
        k_rrd = _key(
            "recording",
            k_ret,
            _inputs_digest(session, ("session.yaml", "calibration", "exo:")),
            repr(config.image_stride),
            _code_digest(_STAGE_CODE["recording"]),
        )

        def do_recording(d: Path) -> int:
            note("recording", 0, 2)
            provider, indices = _exo_frame_provider(session, skel, config.image_stride, 480)
            note("recording", 1, 2)
            write_recording(
                d / "recording.rrd",
                skeleton=skel,
                labels=labels,
                embodiment=embodiment,
                calibration=Calibration.load(session.calibration_path),
                frame_provider=provider,
                frame_indices=indices,
                image_stride=config.image_stride,
            )
            note("recording", 2, 2)
            return labels.num_frames

        run_stage("recording", k_rrd, {"recording": "recording.rrd"}, do_recording)

    # --- report
    if "report" in stages:
        k_rpt = _key("report", k_rec, k_ret, _code_digest(_STAGE_CODE["report"]))

        def do_report(d: Path) -> int:
            note("report", 0, 1)
            extra = {
                "session": summary["session"],
                "instruction": session.instruction,
                "frames": summary.get("frames"),
                "label status": summary.get("label_status"),
                "skeleton status": summary.get("skeleton_status"),
            }
            build_report(
                find_episodes(out),
                d / "report.html",
                title=f"h2h quality report: {out.name}",
                embodiment=embodiment,
                extra_summary=extra,
            )
            note("report", 1, 1)
            return labels.num_frames

        run_stage("report", k_rpt, {"report": "report.html"}, do_report)
    return _finish(out, paths, runs, summary, finish_summary)


def _stage_error(stage: str, exc: BaseException) -> StageError:
    if isinstance(exc, StageError):
        return exc
    cause = exc if isinstance(exc, H2HError) else H2HError(f"{type(exc).__name__}: {exc}")
    err = StageError(stage, cause)
    err.__cause__ = exc
    return err


def _fill_summary(summary: dict, rec: dict, skel, labels) -> dict:
    summary["frames"] = int(skel.num_frames)
    summary["fps"] = float(skel.fps)
    summary["skeleton_source"] = str(skel.source)
    summary["detection_rate"] = rec.get("detection_rate", {})
    summary["reprojection_px_median"] = rec.get("reprojection_px", {})
    summary["loo_reprojection_px_median"] = rec.get("loo_reprojection_px", {})
    summary["skeleton_status"] = _counts(skel.frame_status)
    if labels is not None:
        summary["label_status"] = _counts(labels.status)
        summary["residual_medians"] = residual_medians(labels)
        if "limit_active" in labels.diagnostics:
            summary["limit_active_fraction"] = float(np.mean(labels.diagnostics["limit_active"]))
    return summary


def _finish(out: Path, paths, runs, summary, finish_summary) -> ConvertResult:
    finish_summary("ok")
    paths["summary"] = out / "summary.json"
    return ConvertResult(out, dict(paths), list(runs), summary)


__all__ = ["STAGES", "ConvertConfig", "ConvertResult", "StageRun", "convert_session", "residual_medians"]
