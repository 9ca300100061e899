"""The batch report: ``OUT/batch_report.json`` and ``OUT/batch_report.html``.

Per session: status, one-line error, label-quality verdict, frames, where the motion came from.
Throughput per stage, per input kind (``video``: recovered from exo videos; ``skeleton``: an
imported or given skeleton): frames per second per core = frames / (stage seconds x the CPUs the
step declared), over the steps that ran in this run (cache hits and reused sessions excluded),
and a row :data:`OVERHEAD` for what the tasks did besides their steps.
Projection: core-hours to convert :data:`CORPUS_HOURS` hours at :data:`CORPUS_FPS` Hz (the
paper's corpus: 1,500 h, about 81M frames) at those per-core rates, per stage and in total.
"""

from __future__ import annotations

import dataclasses
import html
import json
from pathlib import Path
from typing import Any

from h2h.atomic import atomic_path

CORPUS_HOURS = 1500.0
CORPUS_FPS = 15.0


#: The throughput row of what a task does besides its steps (loading the session, the cache hits
#: of earlier tasks' stages, the summary): the task's own time minus its steps' times.
OVERHEAD = "overhead"


def _add(acc_kind: dict, step: str, frames: int, secs: float, cpus: float, cpu_s: float) -> None:
    acc = acc_kind.setdefault(
        step, {"frames": 0, "seconds": 0.0, "core_seconds": 0.0, "cpu_seconds": 0.0, "sessions": 0}
    )
    acc["frames"] += int(frames)
    acc["seconds"] += secs
    acc["core_seconds"] += secs * cpus
    acc["cpu_seconds"] += cpu_s
    acc["sessions"] += 1


def _overhead(o: dict[str, Any], stage_cpus) -> tuple[float, float, float]:
    """(seconds, core-seconds, CPU seconds) of ``o``'s tasks outside their steps."""
    steps = o.get("steps") or {}
    secs = core = cpu = 0.0
    for task in o.get("tasks") or []:
        own = [steps[s] for s in task["steps"] if s in steps]
        if not own or all(t.get("cached") for t in own):
            continue
        dt = max(0.0, float(task["seconds"]) - sum(float(t["seconds"]) for t in own))
        secs += dt
        core += dt * float(stage_cpus(task["steps"][0]))
        cpu += max(0.0, float(task["cpu_seconds"]) - sum(float(t.get("cpu_seconds", 0.0)) for t in own))
    return secs, core, cpu


def throughput(outcomes: list[dict[str, Any]], stage_cpus) -> dict[str, dict[str, dict[str, float]]]:
    """``{input kind: {step: {frames, seconds, core_seconds, cpu_seconds, fps_per_core}}}``, plus
    the :data:`OVERHEAD` row per kind (frames: the sessions' frames)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for o in outcomes:
        if o.get("reused"):
            continue
        kind = o.get("input", "skeleton" if o.get("kind") == "import" else "video")
        frames = 0
        for step, t in (o.get("steps") or {}).items():
            if t.get("cached") or not t.get("frames"):
                continue
            secs = float(t.get("stage_seconds") or t["seconds"])
            cpu = float(t.get("cpu_seconds", 0.0))
            _add(out.setdefault(kind, {}), step, t["frames"], secs, float(stage_cpus(step)), cpu)
            frames = max(frames, int(t["frames"]))
        secs, core, cpu = _overhead(o, stage_cpus)
        if frames and (secs or cpu):
            _add(out.setdefault(kind, {}), OVERHEAD, frames, secs, core / secs if secs else 1.0, cpu)
    for steps in out.values():
        for acc in steps.values():
            acc["fps_per_core"] = acc["frames"] / acc["core_seconds"] if acc["core_seconds"] > 0 else None
            acc["cpu_ms_per_frame"] = 1e3 * acc["cpu_seconds"] / acc["frames"] if acc["frames"] else None
    return out


def projection(rates: dict[str, dict[str, dict[str, float]]]) -> dict[str, Any]:
    """Core-hours for the corpus at the measured per-core rates, per input kind and stage.

    ``core_hours_*`` use wall time x declared CPUs (what a cluster reservation costs; inflated on a
    machine shared with other work); ``cpu_hours_*`` use the tasks' CPU time (the work itself).
    """
    frames = CORPUS_HOURS * 3600.0 * CORPUS_FPS
    out: dict[str, Any] = {"corpus_hours": CORPUS_HOURS, "corpus_fps": CORPUS_FPS, "corpus_frames": frames}
    for kind, steps in rates.items():
        per = {s: frames / a["fps_per_core"] / 3600.0 for s, a in steps.items() if a.get("fps_per_core")}
        cpu = {
            s: frames * a["cpu_ms_per_frame"] / 1e3 / 3600.0
            for s, a in steps.items()
            if a.get("cpu_ms_per_frame")
        }
        out[kind] = {
            "core_hours_per_stage": per,
            "core_hours_total": sum(per.values()),
            "cpu_hours_per_stage": cpu,
            "cpu_hours_total": sum(cpu.values()),
        }
    return out


def _session_rows(outcomes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for o in outcomes:
        s = o.get("summary", {})
        rows.append(
            {
                "id": o["id"],
                "kind": o.get("kind"),
                "input": o.get("input"),
                "format": o.get("format") or None,
                "source": o.get("source"),
                "skeleton_source": s.get("skeleton_source"),
                "status": o["status"],
                "merged": o.get("merged", False),
                "episodes": o.get("episodes"),
                "error": o.get("error"),
                "failed_step": o.get("failed_step"),
                "merge_note": o.get("merge_note"),
                "frames": s.get("frames"),
                "instruction": s.get("instruction"),
                "label_status": s.get("label_status"),
                "label_verdict": (o.get("label") or {}).get("verdict"),
                "label_ok_fraction": (o.get("label") or {}).get("ok_fraction"),
                "reused": bool(o.get("reused")),
                "skipped_steps": o.get("skipped_steps", []),
                "steps": o.get("steps", {}),
            }
        )
    return rows


def write_report(
    out: Path,
    outcomes: list[dict[str, Any]],
    merge: dict[str, Any],
    config,
    wall_s: float,
    phases: dict[str, float] | None = None,
):
    """Write ``batch_report.json`` and ``batch_report.html`` in ``out``; returns both paths.

    ``phases``: the driver's wall time per phase (preparing, Ray start, sessions, Ray stop, merge).
    """
    rates = throughput(outcomes, config.cpus)
    ok = sum(o["status"] == "ok" for o in outcomes)
    payload = {
        "sessions": len(outcomes),
        "succeeded": ok,
        "failed": len(outcomes) - ok,
        "merged": sum(bool(o.get("merged")) for o in outcomes),
        "reused_from_earlier_run": sum(bool(o.get("reused")) for o in outcomes),
        "wall_seconds": wall_s,
        "phases": dict(phases or {}),
        "dataset": merge,
        "throughput": rates,
        "projection": projection(rates),
        "config": dataclasses.asdict(config),
        "per_session": _session_rows(outcomes),
    }
    rj = out / "batch_report.json"
    with atomic_path(rj) as tmp:
        tmp.write_text(json.dumps(payload, indent=2, default=str))
    rh = out / "batch_report.html"
    with atomic_path(rh) as tmp:
        tmp.write_text(_html(payload))
    return rj, rh


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def _table(head: list[str], rows: list[list[Any]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _html(p: dict[str, Any]) -> str:
    sess = _table(
        ["session", "input", "source", "status", "merged", "label verdict", "ok fraction", "frames", "error"],
        [
            [
                r["id"],
                r["input"],
                r["skeleton_source"] or r["format"],
                r["status"],
                r["merged"],
                r["label_verdict"],
                r["label_ok_fraction"],
                r["frames"],
                r["error"] or r["merge_note"],
            ]
            for r in p["per_session"]
        ],
    )
    thr = _table(
        ["input", "stage", "sessions", "frames", "core-s", "frames/s/core", "CPU ms/frame"],
        [
            [k, s, a["sessions"], a["frames"], a["core_seconds"], a["fps_per_core"], a["cpu_ms_per_frame"]]
            for k, steps in p["throughput"].items()
            for s, a in steps.items()
        ],
    )
    pr = p["projection"]
    kinds = {k: v for k, v in pr.items() if isinstance(v, dict)}
    proj = _table(
        ["input", "stage", "core-hours (wall x CPUs)", "CPU-hours"],
        [
            [k, s, h, v["cpu_hours_per_stage"].get(s)]
            for k, v in kinds.items()
            for s, h in v["core_hours_per_stage"].items()
        ]
        + [[k, "total", v["core_hours_total"], v["cpu_hours_total"]] for k, v in kinds.items()],
    )
    ds = p["dataset"]
    style = (
        "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #ccc;padding:3px 8px;font-size:13px}th{background:#eee}"
    )
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>h2h batch report</title>"
        f"<style>{style}</style></head><body><h1>h2h batch report</h1>"
        f"<p>{p['succeeded']} of {p['sessions']} sessions succeeded, {p['failed']} failed, "
        f"{p['merged']} merged ({p['reused_from_earlier_run']} finished in an earlier run); "
        f"wall {p['wall_seconds']:.1f} s.</p>"
        f"<p>Merged dataset: {html.escape(_fmt(ds.get('path')))}, {ds.get('episodes', 0)} episodes, "
        f"{ds.get('frames', 0)} frames, {ds.get('tasks', 0)} tasks; dropped video keys: "
        f"{html.escape(json.dumps(ds.get('dropped_video_keys', {})))}</p>"
        f"<h2>Sessions</h2>{sess}<h2>Throughput per stage</h2>{thr}"
        f"<h2>Projection: {pr['corpus_hours']:g} h of video at {pr['corpus_fps']:g} Hz "
        f"({pr['corpus_frames']:.3g} frames)</h2>{proj}</body></html>"
    )
