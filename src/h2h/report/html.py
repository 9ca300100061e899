"""The quality report: one self-contained HTML file with PNG plots per episode.

For every episode it shows

1. detection rates per view and reprojection errors per body part (motion recovery),
2. per-stage IK residuals over time (fingertips, wrists, palms, elbows, head, torso),
3. limit activity and the velocity / acceleration used, as a fraction of the embodiment's bounds,
4. the frames whose status is degraded or failed, with their reasons,
5. a strip of robot frames (MuJoCo, when the embodiment is given) and links to the episode's videos.

Status thresholds (the retargeter's ``*_degraded_*`` options, the recovery's outlier threshold)
are drawn on the plots as dashed lines. The title names the task (the session's instruction, from
``summary.json``), not the output folder.

Plots are rendered with matplotlib (Agg) and embedded as base64 PNG, so the page has no external
references and can be mailed or archived as one file.

An *episode folder* holds ``labels.npz`` and optionally ``skeleton.npz`` and ``recovery.json``
(the summary ``h2h recover --json`` prints). :func:`find_episodes` finds them under a folder.
"""

from __future__ import annotations

import base64
import functools
import html
import io
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from h2h.artifacts import LABEL_STATUSES, Labels, Skeleton, status_counts
from h2h.atomic import atomic_path
from h2h.errors import H2HError
from h2h.recovery.config import RecoveryConfig
from h2h.retarget.retargeter import RetargetConfig

_BODY_PARTS = ("shoulder", "elbow", "wrist", "hip", "hand")


@dataclass
class EpisodeInputs:
    """What the report reads for one episode."""

    name: str
    labels: Labels
    skeleton: object | None = None  # h2h.artifacts.Skeleton
    recovery: dict = field(default_factory=dict)
    folder: Path | None = None  # where its files are (videos are linked from there)
    instruction: str | None = None  # the session's task text (summary.json of `h2h convert`)


#: Videos and recordings of an episode folder that the report links, in this order.
LINKED_OUTPUTS = (
    ("side_by_side.mp4", "side by side: skeleton on the exo views | robot"),
    ("replay.mp4", "robot replay"),
    ("overlay.mp4", "skeleton overlay on every exo view"),
    ("recording.rrd", "rerun recording (open with `rerun FILE`)"),
)


def default_thresholds() -> dict[str, float]:
    """Status thresholds drawn on the residual plots: the retargeter's defaults
    (:class:`h2h.retarget.retargeter.RetargetConfig`), keyed by diagnostic name."""

    cfg = RetargetConfig()
    return {
        "wrist_error_mm": cfg.wrist_degraded_mm,
        "fingertip_error_mm": cfg.fingertip_degraded_mm,
        "palm_orientation_error_deg": cfg.orientation_degraded_deg,
    }


def report_title(episodes: list[EpisodeInputs]) -> str:
    """``h2h quality report: <instruction>`` (one task), else the number of episodes and tasks."""
    tasks = list(dict.fromkeys(e.instruction for e in episodes if e.instruction))
    if len(tasks) == 1:
        return f"h2h quality report: {tasks[0]}"
    n = len(episodes)
    tail = f", {len(tasks)} tasks" if tasks else ""
    return f"h2h quality report: {n} episode{'s' if n != 1 else ''}{tail}"


def find_episodes(root: str | os.PathLike) -> list[EpisodeInputs]:
    """Every folder under ``root`` (itself included) that holds a ``labels.npz``, sorted by path."""

    root = Path(root)
    if not root.exists():
        raise H2HError(f"report input {root} does not exist; pass the output folder of `h2h convert`")
    found = sorted(p for p in root.rglob("labels.npz") if not any(s.startswith(".") for s in p.parts))
    if not found:
        raise H2HError(f"no labels.npz under {root}; run `h2h convert` (or `h2h retarget`) first")
    episodes = []
    for path in found:
        folder = path.parent
        skel_path = folder / "skeleton.npz"
        rec_path = folder / "recovery.json"
        summary_path = folder / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        episodes.append(
            EpisodeInputs(
                name=str(folder.relative_to(root)) if folder != root else folder.name,
                labels=Labels.load(path),
                skeleton=Skeleton.load(skel_path) if skel_path.exists() else None,
                recovery=json.loads(rec_path.read_text()) if rec_path.exists() else {},
                folder=folder,
                instruction=summary.get("instruction"),
            )
        )
    return episodes


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(nrows: int = 1, ncols: int = 1, size=(10.0, 3.2)):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    # constrained layout keeps titles, tick labels and the legends (outside the axes) apart
    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False, layout="constrained")
    return fig, axes


def _legend(ax, **kw) -> None:
    """A legend outside the axes, right of it, so it never covers the data or the title."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, **kw)


def plot_recovery(ep: EpisodeInputs, outlier_px: float | None = None) -> str | None:
    """Detection rate per view and median reprojection error per body part (PNG, base64)."""
    det = ep.recovery.get("detection_rate") or {}
    reproj = ep.recovery.get("reprojection_px") or {}
    loo = ep.recovery.get("loo_reprojection_px") or {}
    skel = ep.skeleton
    if not det and not reproj and skel is None:
        return None
    fig, axes = _figure(1, 2, size=(11.0, 3.4))
    ax = axes[0, 0]
    if det:
        views = list(det)
        kinds = sorted({k for v in det.values() for k in v})
        width = 0.8 / max(len(kinds), 1)
        for i, kind in enumerate(kinds):
            vals = [float(det[v].get(kind) or 0.0) for v in views]
            ax.bar(np.arange(len(views)) + i * width, vals, width, label=kind)
        ax.set_xticks(np.arange(len(views)) + 0.4 - width / 2, views)
        ax.set_ylim(0, 1.05)
        _legend(ax)
    elif skel is not None:
        ax.plot(skel.timestamps_s, skel.valid.mean(axis=1))
        ax.set_xlabel("time [s]")
    given = set(ep.recovery.get("keypoint_files") or ())
    if det and given >= set(det):
        ax.set_title("2D keypoint coverage (given keypoint files, not detected)", fontsize=9)
    elif det:
        ax.set_title("detection rate" + (f" ({', '.join(sorted(given))}: given keypoints)" if given else ""),
                     fontsize=9)
    else:
        ax.set_title("fraction of keypoints valid", fontsize=9)
    ax = axes[0, 1]
    if reproj or loo:
        parts = list(dict.fromkeys(list(reproj) + list(loo)))
        x = np.arange(len(parts))
        ax.bar(x - 0.2, [float(reproj.get(p) or np.nan) for p in parts], 0.4, label="all views")
        ax.bar(x + 0.2, [float(loo.get(p) or np.nan) for p in parts], 0.4, label="leave-one-view-out")
        ax.set_xticks(x, parts, rotation=30, fontsize=8)
        ax.set_ylabel("median reprojection [px]")
        if outlier_px:
            ax.axhline(outlier_px, color="k", ls="--", lw=0.8, label=f"outlier threshold {outlier_px:g} px")
        _legend(ax)
    elif skel is not None and np.isfinite(skel.reprojection_px).any():
        per_frame = np.nanmedian(np.where(skel.valid, skel.reprojection_px, np.nan), axis=1)
        ax.plot(skel.timestamps_s, per_frame)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("median reprojection [px]")
    ax.set_title("reprojection error")
    return _png(fig)


_RESIDUALS = (
    ("fingertip_error_mm", "fingertips, worst per hand, torso frame [mm]"),
    ("wrist_error_mm", "wrists [mm]"),
    ("palm_orientation_error_deg", "palm orientation [deg]"),
    ("elbow_error_mm", "elbows [mm]"),
    ("head_orientation_error_deg", "head [deg]"),
    ("torso_orientation_error_deg", "torso [deg]"),
)


def residual_panels(labels: Labels) -> list[tuple[str, str]]:
    """``(diagnostic, title)`` of the residual panels: those the labels hold with at least one finite
    value (a robot without a neck has no head residual: no empty panel)."""
    diag = labels.diagnostics
    return [(k, t) for k, t in _RESIDUALS if k in diag and np.isfinite(np.asarray(diag[k], float)).any()]


def plot_residuals(ep: EpisodeInputs, thresholds: dict[str, float] | None = None) -> str | None:
    """Per-stage IK residuals over time; one panel per diagnostic present in the labels, with the
    status threshold of that residual (``thresholds[key]``) as a dashed line."""
    present = residual_panels(ep.labels)
    if not present:
        return None
    t = ep.labels.timestamps_s
    ncols = 3
    nrows = int(np.ceil(len(present) / ncols))
    fig, axes = _figure(nrows, ncols, size=(13.0, 2.8 * nrows))
    thresholds = thresholds or {}
    for ax in axes.ravel()[len(present) :]:
        ax.axis("off")
    for ax, (key, title) in zip(axes.ravel(), present, strict=False):
        d = np.asarray(ep.labels.diagnostics[key], dtype=float)
        d = d.reshape(len(t), -1) if d.ndim > 1 else d[:, None]  # (T, n)
        if d.shape[1] == 10:  # (T, 2, 5) fingertips -> the worst per hand (what the status sees)
            d = np.fmax.reduce(d.reshape(len(t), 2, 5), axis=2)
        labels = ["left", "right"] if d.shape[1] == 2 else [None] * d.shape[1]
        for j in range(d.shape[1]):
            ax.plot(t, d[:, j], lw=1, label=labels[j])
        limit = ep.labels.thresholds.get(_THRESHOLD_OF.get(key, ""), thresholds.get(key))
        if limit is not None:  # the labels' own thresholds, else the retargeter's defaults
            ax.axhline(limit, color="k", ls="--", lw=0.8, label=f"degraded above {limit:g}")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("time [s]", fontsize=8)
        _legend(ax)
    return _png(fig)


#: Residual diagnostic -> the ``Labels.thresholds`` entry drawn on its plot.
_THRESHOLD_OF = {
    "fingertip_error_mm": "fingertip_mm",
    "wrist_error_mm": "wrist_mm",
    "palm_orientation_error_deg": "palm_deg",
}


def plot_limits(ep: EpisodeInputs, embodiment=None) -> str | None:
    """Limit activity per group, and the fraction of velocity / acceleration bounds used."""
    lab = ep.labels
    if lab.num_frames < 3:
        return None
    groups: dict[str, np.ndarray] = {"all": np.arange(len(lab.joint_names))}
    vmax = amax = None
    if embodiment is not None and tuple(embodiment.action_order) == lab.joint_names:
        groups = {g: embodiment.group_indices(g) for g in embodiment.groups}
        vmax, amax = embodiment.velocity_limit, embodiment.acceleration_limit
    dt = np.gradient(lab.timestamps_s)
    qd = np.gradient(lab.q, axis=0) / dt[:, None]  # (T, J) rad/s
    qdd = np.gradient(qd, axis=0) / dt[:, None]  # (T, J) rad/s^2
    fig, axes = _figure(3, 1, size=(10.0, 7.5))
    axes = axes.T  # (1, 3): one row of panels in code, stacked on the page for room for legends
    active = lab.diagnostics.get("limit_active")
    ax = axes[0, 0]
    if active is not None:
        active = np.asarray(active, bool)
        for g, idx in groups.items():
            ax.plot(lab.timestamps_s, active[:, idx].mean(axis=1), lw=1, label=g)
        ax.set_ylabel("fraction of joints at a limit")
        _legend(ax)
    ax.set_title("position-limit activity", fontsize=9)
    for ax, val, bound, name in ((axes[0, 1], qd, vmax, "velocity"), (axes[0, 2], qdd, amax, "acceleration")):
        for g, idx in groups.items():
            ratio = np.abs(val[:, idx]) / bound[idx] if bound is not None else np.abs(val[:, idx])
            ax.plot(lab.timestamps_s, ratio.max(axis=1), lw=1, label=g)
        ax.set_title(
            f"max |{name}| "
            + ("/ bound" if bound is not None else "[rad/s]" if name == "velocity" else "[rad/s^2]"),
            fontsize=9,
        )
        if bound is not None:
            ax.axhline(1.0, color="k", ls="--", lw=0.8, label="bound")
        _legend(ax)
        ax.set_xlabel("time [s]", fontsize=8)
    return _png(fig)


def _loo_table(ep: EpisodeInputs, worst: int = 12) -> str:
    """The recovery's weakest keypoints (leave-one-view-out median px) and the model's residual per view."""
    rec = ep.recovery or {}
    per_kp = rec.get("loo_reprojection_px_per_keypoint") or {}
    model = rec.get("model") or {}
    if not per_kp and not model:
        return ""
    rows = sorted(per_kp.items(), key=lambda kv: -kv[1])[:worst]
    out = ["<table><tr><th>keypoint (worst first)</th><th>leave-one-view-out [px]</th></tr>"]
    out += [f"<tr><td>{html.escape(k)}</td><td>{v:.1f}</td></tr>" for k, v in rows]
    for view, r in (model.get("residual_px_per_view") or {}).items():
        val = "-" if r is None else f"{r:.1f}"
        out.append(f"<tr><td>model residual, {html.escape(view)}</td><td>{val}</td></tr>")
    if model:
        out.append(f"<tr><td>frames model-filled</td><td>{model.get('frames_model_filled_any')} of "
                   f"{model.get('frames')}</td></tr>")
    return "".join(out) + "</table>"


def _verdict(ep: EpisodeInputs) -> str:
    """The clip verdict: ok fraction and frames per reason code."""
    v = ep.labels.verdict
    reasons = ", ".join(f"{html.escape(k)}: {n}" for k, n in v["reasons"].items()) or "none"
    thr = ", ".join(f"{html.escape(k)} {x:g}" for k, x in v["thresholds"].items())
    return (
        f"<p class='verdict {v['verdict']}'>Verdict: <b>{v['verdict']}</b>, "
        f"{100 * v['ok_fraction']:.1f}% of {v['frames']} frames ok. Frames per reason: {reasons}."
        + (f" Thresholds: {thr}." if thr else "")
        + "</p>"
    )


def _status_table(ep: EpisodeInputs, max_rows: int = 200) -> str:
    lab = ep.labels
    bad = np.flatnonzero(lab.status != "ok")
    counts = status_counts(lab.status, LABEL_STATUSES)
    head = ", ".join(f"{k}: {v}" for k, v in counts.items())
    if bad.size == 0:
        return f"<p>Status counts: {head}. No degraded or failed frames.</p>"
    rows = "".join(
        f"<tr><td>{i}</td><td>{lab.timestamps_s[i]:.3f}</td><td class='{lab.status[i]}'>{lab.status[i]}</td>"
        f"<td>{html.escape(str(lab.status_reason[i]))}</td></tr>"
        for i in bad[:max_rows]
    )
    more = f"<p>... and {bad.size - max_rows} more.</p>" if bad.size > max_rows else ""
    return (
        f"<p>Status counts: {head}.</p><table><tr><th>frame</th><th>t [s]</th><th>status</th>"
        f"<th>reason</th></tr>{rows}</table>{more}"
    )


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1300px;color:#222}
h1{font-size:1.6em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em}
img{max-width:100%;display:block;margin:.5em 0 1.5em} video{max-width:100%;display:block;margin:.3em 0 1em}
table{border-collapse:collapse;font-size:.85em} td,th{border:1px solid #ccc;padding:2px 6px}
.degraded{background:#fff3cd} .failed{background:#f8d7da} .synthetic{color:#a15c00;font-weight:bold}
"""


#: ``robot_view(labels, frame_indices) -> [(H, W, 3) uint8]``: robot images of those label frames
#: (the caller renders them, e.g. :func:`h2h.replay.video.robot_stills`; the report only lays out).
RobotView = Callable[[Labels, Sequence[int]], list]


def plot_robot_frames(ep: EpisodeInputs, robot_view: RobotView | None, n: int = 4) -> str | None:
    """``n`` robot frames evenly spread over the episode, captioned with time and status."""
    lab = ep.labels
    if robot_view is None:
        return None
    frames = [int(t) for t in np.unique(np.linspace(0, lab.num_frames - 1, n).round().astype(int))]
    images = robot_view(lab, frames)
    if not images:
        return None
    fig, axes = _figure(1, len(frames), size=(3.0 * len(frames), 3.6))
    for ax, t, img in zip(axes[0], frames, images, strict=True):
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f"t={lab.timestamps_s[t]:.2f} s, {lab.status[t]}", fontsize=9)
    return _png(fig)


def _links(ep: EpisodeInputs, report_dir: Path) -> str:
    """Links (relative to the report) to the videos and recordings in the episode's folder."""
    if ep.folder is None:
        return ""
    items = []
    for name, what in LINKED_OUTPUTS:
        path = ep.folder / name
        if not path.is_file():
            continue
        rel = html.escape(os.path.relpath(path.resolve(), report_dir.resolve()))
        items.append(f"<li><a href='{rel}'>{html.escape(name)}</a>: {html.escape(what)}</li>")
        if name.endswith(".mp4"):
            items.append(f"<video controls preload='metadata' src='{rel}'></video>")
    return f"<h3>Videos</h3><ul>{''.join(items)}</ul>" if items else ""


def build_report(
    episodes: list[EpisodeInputs],
    out_path: str | os.PathLike,
    title: str | None = None,
    embodiment=None,
    extra_summary: dict | None = None,
    thresholds: dict[str, float] | None = None,
    link_base: str | os.PathLike | None = None,
    progress: Callable[[int, int], None] | None = None,
    robot_view: RobotView | None = None,
) -> Path:
    """Write the self-contained HTML report atomically and return its path.

    Args:
        episodes: what to report on (:func:`find_episodes`).
        out_path: the ``.html`` to write.
        title: page title (default :func:`report_title`: the task's instruction).
        embodiment: the robot (residual groups, bounds, robot frames); None: generic plots only.
        extra_summary: rows of a summary table at the top.
        thresholds: status thresholds per residual (default :func:`default_thresholds`).
        link_base: the folder the report will be opened from (video links are relative to it;
            default: ``out_path``'s folder).
        progress: optional ``progress(done, total)`` in label frames, after each plot and each
            episode (monotone, ending at the episodes' total frames).
        robot_view: renders robot stills of label frames (:data:`RobotView`); None: no stills.
    """
    if not episodes:
        raise H2HError("no episodes to report on")

    title = title or report_title(episodes)
    thresholds = default_thresholds() if thresholds is None else thresholds
    outlier_px = RecoveryConfig().threshold_px
    report_dir = Path(link_base) if link_base is not None else Path(out_path).parent
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"
    ]
    if extra_summary:
        parts.append(
            "<table>"
            + "".join(
                f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>"
                for k, v in extra_summary.items()
            )
            + "</table>"
        )
    total = sum(e.labels.num_frames for e in episodes)
    done = 0
    if progress:
        progress(0, total)
    for ep in episodes:
        lab = ep.labels
        synthetic = (
            ep.skeleton is not None and "synthetic" in str(getattr(ep.skeleton, "source", ""))
        ) or "synthetic" in ep.name
        tag = " <span class='synthetic'>[synthetic]</span>" if synthetic else ""
        parts.append(f"<h2>Episode {html.escape(ep.name)}{tag}</h2>")
        parts.append(
            f"<p>{lab.num_frames} frames at {lab.fps:.2f} Hz, robot <code>{html.escape(lab.robot)}</code>, "
            f"{len(lab.joint_names)} joints.</p>"
        )
        parts.append(_verdict(ep))
        if ep.instruction:
            parts.append(f"<p>Task: <b>{html.escape(ep.instruction)}</b></p>")
        parts.append(_links(ep, report_dir))
        plot = functools.partial
        sections = (
            ("Robot frames (kinematic replay)", plot(plot_robot_frames, ep, robot_view)),
            ("Motion recovery: detection and reprojection", plot(plot_recovery, ep, outlier_px)),
            ("Per-stage IK residuals (dashed: status threshold)", plot(plot_residuals, ep, thresholds)),
            ("Limits, velocity and acceleration", plot(plot_limits, ep, embodiment)),
        )
        for k, (heading, draw) in enumerate(sections):
            img = draw()
            if img is not None:
                parts.append(
                    f"<h3>{heading}</h3><img alt='{html.escape(heading)}' src='data:image/png;base64,{img}'>"
                )
            if progress:  # the episode's frames, in steps of one plot (every plot covers all frames)
                progress(done + lab.num_frames * (k + 1) // (len(sections) + 1), total)
        loo = _loo_table(ep)
        if loo:
            parts.append("<h3>Motion recovery: where it is weak</h3>" + loo)
        parts.append("<h3>Degraded and failed frames</h3>" + _status_table(ep))
        done += lab.num_frames
        if progress:
            progress(done, total)
    parts.append("</body></html>")
    out_path = Path(out_path)
    with atomic_path(out_path) as tmp:
        tmp.write_text("".join(parts), encoding="utf-8")
    return out_path
