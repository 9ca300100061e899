"""Readable end-of-run tables of the CLI (recover, convert, demo): one definition each.

Every number comes from a stage's own summary; nothing here decides whether a run is good.
The per-clip verdict is the labels stage's (``label_verdict``, :func:`h2h.artifacts.labels.clip_verdict`),
shown as it is.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.table import Table

#: Column names of the reprojection table: the same words in ``recover`` and ``convert``.
REPROJECTION_COLUMNS = ("part", "all views (in-sample)", "leave-one-view-out")
PER_VIEW_PARTS = ("body", "left_hand", "right_hand")


def fmt(v: Any) -> str:
    """A short cell: ``-`` for missing, 3 significant digits for floats."""
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def per_view_table(rates: Mapping[str, Mapping[str, float]], from_files: Iterable[str] = ()) -> Table:
    """Fraction of frames with body / hands per view.

    Views whose 2D keypoints came from a keypoint file (``from_files``) were not detected: their
    row says so, and the title says what the numbers are.
    """
    from_files = set(from_files)
    detected = [v for v in rates if v not in from_files]
    if not detected:
        title = "keypoint coverage per view (given 2D keypoint files, not detected)"
    elif from_files:
        title = "detection rate per view (* = given 2D keypoint file, not detected)"
    else:
        title = "detection rate per view"
    t = Table(title=title)
    for col in ("view", *PER_VIEW_PARTS):
        t.add_column(col)
    for v, r in rates.items():
        name = f"{v} *" if v in from_files and detected else v
        t.add_row(name, *(fmt(r.get(k)) for k in PER_VIEW_PARTS))
    return t


def reprojection_table(in_sample: Mapping[str, Any], loo: Mapping[str, Any]) -> Table:
    """Median reprojection error [px] per body part, all views and leave-one-view-out."""
    t = Table(title=escape("median reprojection error [px]"))
    for col in REPROJECTION_COLUMNS:
        t.add_column(col)
    for part, v in in_sample.items():
        t.add_row(part, fmt(v), fmt(loo.get(part)))
    return t


def status_table(rows: Mapping[str, Mapping[str, int] | None]) -> Table:
    """Frames per status, one row per artifact (``{"skeleton": {"ok": 90, ...}, ...}``)."""
    names: list[str] = []
    for counts in rows.values():
        for k in counts or {}:
            if k not in names:
                names.append(k)
    t = Table(title="frames per status")
    for col in ("artifact", *names, "total"):
        t.add_column(col, justify="right" if col != "artifact" else "left")
    for art, counts in rows.items():
        counts = counts or {}
        t.add_row(art, *(str(counts.get(k, 0)) for k in names), str(sum(counts.values())))
    return t


def mapping_table(title: str, values: Mapping[str, Any], key: str = "name", value: str = "value") -> Table:
    """A two-column table of a flat mapping (nested mappings are shown as ``k=v`` lists)."""
    t = Table(title=escape(title))
    t.add_column(key)
    t.add_column(value)
    for k, v in values.items():
        if isinstance(v, Mapping):
            v = ", ".join(f"{a}={fmt(b)}" for a, b in v.items())
        t.add_row(str(k), fmt(v))
    return t


def print_convert_summary(out: Console, result) -> None:
    """The end-of-run tables of ``h2h convert`` (and ``h2h demo``)."""
    s = result.summary
    out.print(
        f"[bold]{s.get('frames', '?')} frames[/] at {fmt(s.get('fps'))} Hz, skeleton source "
        f"{s.get('skeleton_source', '?')}; output in {result.out_dir}"
    )
    st = Table(title="stages")
    for col in ("stage", "seconds", "frames", "frames/s", "cached"):
        st.add_column(col)
    for r in result.stages:
        st.add_row(r.stage, f"{r.seconds:.2f}", str(r.frames), "-" if r.fps is None else f"{r.fps:.1f}",
                   "yes" if r.cached else "")
    out.print(st)
    if s.get("detection_rate"):
        out.print(per_view_table(s["detection_rate"], s.get("keypoint_files") or ()))
    if s.get("reprojection_px_median"):
        out.print(reprojection_table(s["reprojection_px_median"], s.get("loo_reprojection_px_median") or {}))
    robots = s.get("robots") or {}  # `convert --robot A --robot B`: each robot's labels, none left out
    if not robots:
        if s.get("residual_medians"):
            out.print(mapping_table("median IK residuals", s["residual_medians"], "residual", "median"))
        out.print(status_table({"skeleton": s.get("skeleton_status"), "labels": s.get("label_status")}))
        print_verdict(out, s.get("label_verdict"))
    else:
        rows = {"skeleton": s.get("skeleton_status")}
        rows.update({f"labels ({name})": r.get("label_status") for name, r in robots.items()})
        out.print(status_table(rows))
        residuals = {name: r.get("residual_medians") or {} for name, r in robots.items()}
        if any(residuals.values()):
            out.print(columns_table("median IK residuals", residuals, "residual"))
        reasons = {name: (r.get("label_verdict") or {}).get("reasons") or {} for name, r in robots.items()}
        if any(reasons.values()):
            out.print(columns_table("label frames per reason", reasons, "reason", missing="0"))
        for name, r in robots.items():
            print_verdict(out, r.get("label_verdict"), robot=name, reasons=False)
            for note in r.get("notes", []):
                out.print(f"  note ({escape(name)}): {escape(note)}")
    out.print(mapping_table("outputs", {k: str(p) for k, p in result.paths.items()}, "output", "path"))


def columns_table(
    title: str, columns: Mapping[str, Mapping[str, Any]], key: str, missing: str = "-"
) -> Table:
    """One row per key, one column per name (``{"robot_a": {"wrist_error_mm": 1.2}, ...}``)."""
    keys: list[str] = []
    for values in columns.values():
        keys.extend(k for k in values if k not in keys)
    t = Table(title=escape(title))
    t.add_column(key)
    for name in columns:
        t.add_column(escape(name), justify="right")
    for k in keys:
        t.add_row(str(k), *(fmt(v[k]) if k in v else missing for v in columns.values()))
    return t


def print_verdict(
    out: Console, verdict: Mapping[str, Any] | None, robot: str | None = None, reasons: bool = True
) -> None:
    """The labels' own per-clip verdict (:func:`h2h.artifacts.labels.clip_verdict`), as it says
    (``robot``: whose labels, when a run has several robots; ``reasons``: the frames per reason too)."""
    if not verdict:
        return
    ok = verdict.get("ok_fraction")
    share = f": {100 * ok:.1f}% of frames ok" if isinstance(ok, float | int) else ""
    whose = f" {escape(robot)}" if robot else ""
    out.print(f"label verdict{whose} (labels stage): [bold]{escape(str(verdict.get('verdict')))}[/]{share}")
    if reasons and verdict.get("reasons"):
        out.print(mapping_table("label frames per reason", verdict["reasons"], "reason", "frames"))
