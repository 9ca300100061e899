"""One step of one session: plain functions that :mod:`h2h.batch.engine` runs as Ray tasks.

A session's steps are ``import`` (importer rows only) and then each selected stage of
:data:`h2h.convert.pipeline.STAGES`. Step ``s`` calls :func:`h2h.convert.pipeline.convert_session`
with the selected stages up to ``s``: the stages before ``s`` are hits of convert's content-hash
cache (their outputs are copied, not recomputed), so a step does the work of exactly one stage,
and a rerun of the batch skips what is finished. Nothing here imports Ray.

Layout of one session's outputs, ``OUT/sessions/<id>/``::

    import/          the importer's skeleton session (importer rows)
    (convert)        skeleton.npz, labels.npz, dataset/, report.html, summary.json, .cache/
    batch.json       written last, atomically: the outcome (status, one-line error, per-step
                     timings, label verdict). A session is finished when this says ``ok`` for the
                     same spec, options and code (:func:`finished_record`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from h2h.artifacts import Session, Skeleton
from h2h.artifacts.session import load_yaml
from h2h.atomic import atomic_path
from h2h.batch.cpus import bound_cpus, thread_ids
from h2h.batch.sources import SessionSpec
from h2h.convert.pipeline import STAGES, ConvertConfig, _code_digest, convert_session
from h2h.embodiment import DEFAULT_ROBOT, load_robot
from h2h.errors import H2HError, SessionError, StageError
from h2h.importers import import_source
from h2h.recovery.config import RecoveryConfig

IMPORT_STEP = "import"
MARKER = "batch.json"
#: Stages that need exo videos and a calibration (skipped for skeleton sessions).
EXO_STAGES = ("replay", "recording")
#: Fraction of ok label frames below which a session's label verdict is ``degraded``.
DEGRADED_BELOW_OK_FRACTION = 0.5


def session_dir(out_root: str | os.PathLike, spec_id: str) -> Path:
    return Path(out_root) / "sessions" / spec_id


def steps_of(spec: SessionSpec, stages: tuple[str, ...]) -> tuple[str, ...]:
    """The steps of ``spec``: ``import`` for importer rows, then ``stages``."""
    return ((IMPORT_STEP,) if spec.kind == "import" else ()) + tuple(stages)


def step_tasks(
    steps: tuple[str, ...], cpus: Callable[[str], float], per_step: bool = False
) -> list[tuple[str, ...]]:
    """``steps`` cut into the Ray tasks that run them: runs of consecutive steps that declare the
    same CPUs (``cpus(step)``), or one task per step (``per_step``). Each task is one process
    doing its steps one after another."""
    tasks: list[list[str]] = []
    for step in steps:
        if tasks and not per_step and cpus(tasks[-1][-1]) == cpus(step):
            tasks[-1].append(step)
        else:
            tasks.append([step])
    return [tuple(t) for t in tasks]


def work_estimate(spec: SessionSpec) -> tuple[int, int]:
    """What a session costs, to submit the longest first: ``(1 if it has exo videos else 0,
    bytes of its input files)``. Detection on exo videos costs about a thousand times more per
    frame than retargeting a given skeleton, so video sessions come first, then larger inputs.
    An importer row counts its source file only. A file that cannot be read counts 0 (the
    session then fails on its own, with its own error)."""
    if spec.kind != "session":
        return 0, _size(spec.path)
    try:
        session = Session.load(spec.path)
    except Exception:  # noqa: BLE001 - an estimate never fails the batch: the task reports the error
        return 0, 0
    files = [s.path for s in (*session.exo, *session.wrist)] + [session.skeleton, *session.keypoints.values()]
    if session.ego is not None:
        files.append(session.ego.path)
    return int(bool(session.exo)), sum(_size(f) for f in files if f is not None)


def _size(path: str | os.PathLike) -> int:
    try:
        return os.stat(path).st_size
    except OSError:
        return 0


def run_key(spec: SessionSpec, config: dict[str, Any]) -> str:
    """What a finished record must match: the spec, the batch options and the convert code."""
    code = _code_digest(("importers", "batch", "convert"))
    payload = json.dumps({"spec": spec.to_dict(), "config": config, "code": code}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def one_line(exc: BaseException) -> str:
    """The error as one line (user errors as they are; others with their type)."""
    text = str(exc) if isinstance(exc, H2HError) else f"internal error: {type(exc).__name__}: {exc}"
    text = " ".join(text.split())
    return text if len(text) <= 400 else text[:397] + "..."


@functools.lru_cache(maxsize=4)
def _embodiment(name: str):
    return load_robot(name)


def convert_config(config: dict[str, Any]) -> ConvertConfig:
    """The :class:`ConvertConfig` of the batch options."""
    recovery = None
    if config.get("output_fps"):
        recovery = RecoveryConfig(output_fps=float(config["output_fps"]))
    size = config.get("image_size")
    return ConvertConfig(
        recovery=recovery,
        workers=int(config.get("detect_workers", 1)),
        export_image_size=tuple(size) if size else None,
    )


def _session_has_exo(session_yaml: Path) -> bool:
    """Whether the session lists exo videos (else it is a skeleton session); convert checks the rest."""
    if not session_yaml.is_file():
        raise SessionError(f"session file not found: {session_yaml}")
    try:
        data = load_yaml(session_yaml.read_text())
    except yaml.YAMLError as exc:
        raise SessionError(f"{session_yaml}: not valid YAML ({' '.join(str(exc).split())})") from exc
    return isinstance(data, dict) and bool(data.get("exo"))


def _do_import(spec: SessionSpec, sdir: Path) -> tuple[Path, Skeleton]:
    res = import_source(spec.format, spec.path, sdir / "import", **spec.options)
    return res.session_path, res.skeleton


def _new_outcome(spec: SessionSpec) -> dict[str, Any]:
    return {
        "id": spec.id,
        "kind": spec.kind,
        "format": spec.format,
        "source": str(spec.path),
        "status": "running",
        "error": None,
        "failed_step": None,
        "steps": {},
        "skipped_steps": [],
        "tasks": [],
        "session_yaml": str(spec.path) if spec.kind == "session" else None,
        "pid": os.getpid(),
    }


def run_steps(
    spec_dict: dict[str, Any],
    out_root: str,
    config: dict[str, Any],
    steps: list[str],
    prev: dict[str, Any] | None,
    last_step: str,
    key: str,
    cpus: float | None = None,
) -> dict[str, Any]:
    """Run ``steps`` (consecutive steps of one session) in this process, kept to the ``cpus`` the
    task declares (:func:`h2h.batch.cpus.bound_cpus`; None: not kept); returns the session's
    outcome so far (a JSON-ready dict).

    The convert stages among ``steps`` run in one :func:`convert_session` call (the stages of
    earlier tasks are its cache hits), so the skeleton and labels are loaded once per task, not
    once per stage. Per step: its own wall and CPU time (``steps``); per task: the whole task's
    (``tasks``, which also counts what lies between stages: loading the session, the cache hits).
    A failed outcome passes through unchanged; the task with ``last_step`` writes ``batch.json``
    with ``key`` (:func:`run_key`). Never raises for a session's own failure.
    """
    spec = SessionSpec(
        spec_dict["id"],
        spec_dict["kind"],
        Path(spec_dict["path"]),
        spec_dict["format"],
        dict(spec_dict["options"]),
    )
    sdir = session_dir(out_root, spec.id)
    sdir.mkdir(parents=True, exist_ok=True)
    out = dict(prev) if prev is not None else _new_outcome(spec)
    if out["status"] != "failed":
        t0, c0, started = time.perf_counter(), time.process_time(), time.time()  # binding included
        with bound_cpus(cpus) if cpus is not None else contextlib.nullcontext() as binding:
            _run_bound(out, spec, sdir, config, steps)
            out["tasks"] = [*out.get("tasks", []), {
                "steps": list(steps), "pid": os.getpid(), "started_unix": started,
                "seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
                "declared_cpus": cpus, **(binding.as_dict() if binding else {}),
                "threads_at_end": _thread_count(),
            }]  # fmt: skip
    if last_step in steps:
        _finish(out, sdir, key)
    return out


def _run_bound(
    out: dict[str, Any], spec: SessionSpec, sdir: Path, config: dict[str, Any], steps: list[str]
) -> None:
    """The steps of one task; a session's failure is recorded in ``out``, never raised."""
    t0, c0 = time.perf_counter(), time.process_time()
    step, skeleton = steps[0], None
    try:
        if step == IMPORT_STEP:
            path, skeleton = _do_import(spec, sdir)
            out["session_yaml"], out["input"] = str(path), "skeleton"  # importers write skeleton sessions
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            out["steps"][step] = _timing(dt, dc, skeleton.num_frames, False)
        stages = [s for s in steps if s != IMPORT_STEP]
        if stages:
            step = stages[0]
            # the skeleton the import step of this task wrote goes to recover in memory
            _convert_steps(out, sdir, config, stages, skeleton)
    except Exception as exc:  # noqa: BLE001 - a session's failure is its outcome, not the batch's
        failed = exc.stage if isinstance(exc, StageError) and exc.stage in steps else step
        out.update(status="failed", error=one_line(exc), failed_step=failed)


def _thread_count() -> int | None:
    """Threads of this process now (Linux), to see what the stages started."""
    return len(thread_ids()) or None


def _convert_steps(
    out: dict[str, Any], sdir: Path, config: dict[str, Any], stages: list[str],
    skeleton: Skeleton | None = None,
) -> None:
    """The convert stages ``stages`` of a session in one :func:`convert_session` call; ``skeleton``:
    the session's given skeleton in memory (the import step of this task wrote it), or None."""
    session_yaml = Path(out["session_yaml"])
    if "input" not in out:
        out["input"] = "video" if _session_has_exo(session_yaml) else "skeleton"
    if out["input"] != "video":
        out["skipped_steps"].extend(s for s in stages if s in EXO_STAGES)
    selected = [s for s in config["stages"] if s not in out["skipped_steps"]]
    mine = [s for s in stages if s in selected]
    if not mine:
        return
    res = convert_session(
        session_yaml,
        sdir,
        convert_config(config),
        embodiment=_embodiment(config.get("robot", DEFAULT_ROBOT)),
        stages=tuple(selected[: selected.index(mine[-1]) + 1]),
        skeleton=skeleton,
    )
    for run in res.stages:
        if run.stage in mine:
            out["steps"][run.stage] = _timing(run.seconds, run.cpu_seconds, run.frames, run.cached)
    out["summary"] = _summary_subset(res.summary)
    if "export" in mine and "dataset" in res.paths:
        out["dataset"] = str(res.paths["dataset"])


def _timing(seconds: float, cpu_seconds: float, frames: int, cached: bool) -> dict[str, Any]:
    return {"seconds": seconds, "cpu_seconds": cpu_seconds, "frames": int(frames), "cached": bool(cached)}


def _summary_subset(summary: dict[str, Any]) -> dict[str, Any]:
    keys = (
        "frames",
        "fps",
        "skeleton_source",
        "instruction",
        "skeleton_status",
        "label_status",
        "residual_medians",
        "label_verdict",
        "verdict",
    )
    return {k: summary[k] for k in keys if k in summary}


def label_verdict(summary: dict[str, Any]) -> dict[str, Any]:
    """``{verdict, ok_fraction}`` of a session's labels.

    The convert summary's own verdict is used when it has one (``label_verdict``/``verdict``);
    otherwise: ``failed`` when no label frame is ok, ``degraded`` when fewer than
    :data:`DEGRADED_BELOW_OK_FRACTION` are, else ``ok``.
    """
    counts = summary.get("label_status") or {}
    n = sum(counts.values())
    frac = counts.get("ok", 0) / n if n else 0.0
    own = summary.get("label_verdict") or summary.get("verdict")
    if isinstance(own, dict):
        own = own.get("verdict") or own.get("status")
    if own:
        return {"verdict": str(own), "ok_fraction": frac, "rule": "convert summary"}
    if not n:
        return {"verdict": "none", "ok_fraction": 0.0, "rule": "no labels"}
    verdict = (
        "failed" if counts.get("ok", 0) == 0 else ("degraded" if frac < DEGRADED_BELOW_OK_FRACTION else "ok")
    )
    return {"verdict": verdict, "ok_fraction": frac, "rule": f"ok fraction vs {DEGRADED_BELOW_OK_FRACTION}"}


def _finish(out: dict[str, Any], sdir: Path, key: str) -> dict[str, Any]:
    if out["status"] != "failed":
        out["status"] = "ok"
    out["label"] = label_verdict(out.get("summary", {}))
    out["run_id"] = uuid.uuid4().hex
    out["key"] = key
    out["finished_unix"] = time.time()
    write_marker(sdir, out)
    return out


def write_marker(sdir: Path, outcome: dict[str, Any]) -> None:
    """Write ``batch.json`` atomically (the session's finished record)."""
    with atomic_path(sdir / MARKER) as tmp:
        tmp.write_text(json.dumps(outcome, indent=2, default=str))


def finished_record(out_root: str | os.PathLike, spec: SessionSpec, key: str) -> dict[str, Any] | None:
    """The ``ok`` record of ``spec`` from an earlier run with the same ``key``, if its outputs are whole."""
    sdir = session_dir(out_root, spec.id)
    try:
        rec = json.loads((sdir / MARKER).read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if rec.get("status") != "ok" or rec.get("key") != key:
        return None
    if rec.get("dataset") and not (Path(rec["dataset"]) / "meta" / "info.json").is_file():
        return None
    return rec


__all__ = [
    "STAGES",
    "finished_record",
    "label_verdict",
    "run_key",
    "run_steps",
    "session_dir",
    "step_tasks",
    "steps_of",
    "work_estimate",
]
