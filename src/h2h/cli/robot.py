"""``h2h robot build|measure|info|render``: the PrimeU-compatible embodiment."""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.console import console, print_json
from h2h.embodiment import load_primeu
from h2h.embodiment.generate import build_primeu
from h2h.embodiment.measure import format_table, measure_mjcf
from h2h.errors import UnknownNameError
from h2h.replay.render import SceneRenderer, save_png, side_by_side

robot_app = typer.Typer(
    help="The PrimeU-compatible 60-DoF embodiment: build, measure, inspect, render.", no_args_is_help=True
)


@robot_app.command("build")
def build(
    out: Path | None = typer.Option(
        None, "--out", help="Output folder (default: the package's robots/primeu)."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print the written files as JSON."),
) -> None:
    """Regenerate primeu.urdf, primeu.xml, scene.xml and embodiment.yaml from the spec."""

    written = build_primeu(out)
    if json_out:
        print_json({"written": {k: str(v) for k, v in written.items()}})
    else:
        for name, path in written.items():
            console.print(f"wrote {name}: {path}")


@robot_app.command("measure")
def measure(json_out: bool = typer.Option(False, "--json", help="Print the measurements as JSON.")) -> None:
    """Measure shoulder breadth, shoulder-to-head, reach and hand length from the model files."""

    meas = measure_mjcf(load_primeu().mjcf_path)
    if json_out:
        print_json(meas.as_dict())
    else:
        print(format_table(meas))
        print(
            "Human: ANSUR II 50th-percentile male; Robot: measured from primeu.xml; "
            "Paper: PrimeU (paper table)."
        )


@robot_app.command("info")
def info(json_out: bool = typer.Option(False, "--json", help="Print as JSON.")) -> None:
    """Print DoF, action order, groups and sites."""

    emb = load_primeu()
    payload = emb.info()
    if json_out:
        print_json(payload)
        return
    print(f"{emb.name}: {emb.dof} DoF, {len(emb.sites)} sites")
    for g, names in emb.groups.items():
        idx = emb.group_indices(g)
        print(f"  {g:<11} [{idx[0]:2d}:{idx[-1] + 1:2d}] {', '.join(names)}")
    print(f"  sites: {', '.join(emb.sites)}")


@robot_app.command("render")
def render(
    out: Path = typer.Option(
        Path("robot.png"), "--out", help="PNG to write (front and side views side by side)."
    ),
    keyframe: str = typer.Option("home", "--keyframe", help="Keyframe to render (or 'zero')."),
    views: str = typer.Option("front,side", help="Comma-separated camera names, rendered side by side."),
    width: int = typer.Option(640, help="Width of each view [px]."),
    height: int = typer.Option(720, help="Height [px]."),
) -> None:
    """Render the robot with MuJoCo (MUJOCO_GL=egl): front and side views (or --views) side by side."""
    import numpy as np

    emb = load_primeu()
    if keyframe == "zero":
        q = np.zeros(emb.dof)
    elif keyframe in emb.keyframes:
        q = emb.keyframes[keyframe]
    else:
        raise UnknownNameError("keyframe", keyframe, [*emb.keyframes, "zero"])
    with SceneRenderer(emb.scene_path, emb.action_order, width, height) as r:
        img = side_by_side([r.render(q, v.strip()) for v in views.split(",") if v.strip()])
    save_png(out, img)
    console.print(f"wrote {out} ({img.shape[1]}x{img.shape[0]})")


def register(app: typer.Typer) -> None:
    """Add ``h2h robot ...`` to the top-level app."""
    app.add_typer(robot_app, name="robot")
