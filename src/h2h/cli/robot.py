"""``h2h robot build|install|list|info|measure|render``: robots as data (PrimeU by default)."""

from __future__ import annotations

from pathlib import Path

import typer

from h2h.console import console, print_json
from h2h.embodiment.generate import build_primeu
from h2h.embodiment.measure import format_table, measure_mjcf
from h2h.embodiment.registry import install, installed_robots, load_robot, packaged_robots, user_robots_dir
from h2h.errors import EmbodimentError, UnknownNameError
from h2h.replay.render import SceneRenderer, save_png, side_by_side

robot_app = typer.Typer(
    help="Robots: build PrimeU, install one from a URDF + mapping (g1_brainco), inspect, measure, render.",
    no_args_is_help=True,
)

ROBOT_HELP = "Robot: a name (primeu, g1_brainco, ...) or a robot folder path. Default: primeu."


def robot_option():  # noqa: ANN201 - a typer.Option
    """The ``--robot NAME|PATH`` option shared by every command that needs an embodiment."""
    return typer.Option(None, "--robot", help=ROBOT_HELP)


@robot_app.command("build")
def build(
    out: Path | None = typer.Option(
        None, "-o", "--out", help="Output folder (default: the package's robots/primeu)."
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


@robot_app.command("install")
def install_cmd(
    name: str = typer.Argument(..., help="A robot with a shipped mapping, e.g. g1_brainco."),
    source: Path | None = typer.Option(
        None, "--from", help="The description folder (URDF + meshes). Default: found under ../shared/data."
    ),
    to: Path | None = typer.Option(
        None, "-o", "--out", "--to", help="Robots folder (default: $H2H_ROBOTS or ~/.cache/h2h/robots)."
    ),
    copy_meshes: bool = typer.Option(False, "--copy-meshes", help="Copy the meshes instead of linking them."),
) -> None:
    """Build a robot folder (URDF, MJCF, scene, embodiment.yaml) from a third-party URDF + our mapping."""

    path = install(name, source, to, copy_meshes)
    console.print(f"installed {name}: {path}")


@robot_app.command("list")
def list_cmd(json_out: bool = typer.Option(False, "--json", help="Print as JSON.")) -> None:
    """Robots shipped with h2h (ready or needing `install`) and robots installed for this user."""

    payload = {
        "packaged": packaged_robots(),
        "installed": installed_robots(),
        "robots_dir": str(user_robots_dir()),
    }
    if json_out:
        print_json(payload)
        return
    for n, kind in payload["packaged"].items():
        state = "installed" if n in payload["installed"] or kind == "ready" else "needs `h2h robot install`"
        print(f"  {n:<14} {state}")


@robot_app.command("measure")
def measure(
    robot: str | None = robot_option(),
    json_out: bool = typer.Option(False, "--json", help="Print the measurements as JSON."),
) -> None:
    """Measure shoulder breadth, shoulder-to-head, reach and hand length from the model files."""

    emb = load_robot(robot)
    if emb.mjcf_path is None:
        raise EmbodimentError(f"{emb.name} has no MJCF to measure; build its folder with `h2h robot install`")
    meas = measure_mjcf(emb.mjcf_path)
    if json_out:
        print_json({"robot": emb.name, **meas.as_dict()})
    else:
        print(format_table(meas))
        print(
            f"Human: ANSUR II 50th-percentile male; Robot: {emb.name}, measured from {emb.mjcf_path.name}; "
            "Paper: PrimeU (paper table)."
        )


@robot_app.command("info")
def info(
    robot: str | None = robot_option(),
    json_out: bool = typer.Option(False, "--json", help="Print as JSON."),
) -> None:
    """Print DoF, action order, groups, sites, mimic and frozen joints."""

    emb = load_robot(robot)
    payload = emb.info()
    if json_out:
        print_json(payload)
        return
    print(f"{emb.name}: {emb.dof} DoF, {len(emb.sites)} sites")
    for g, names in emb.groups.items():
        idx = emb.group_indices(g)
        print(f"  {g:<11} [{idx[0]:2d}:{idx[-1] + 1:2d}] {', '.join(names)}")
    print(f"  sites: {', '.join(emb.sites)}")
    for n, m in payload["mimic_joints"].items():
        print(f"  mimic: {n} = {m['multiplier']:g} * {m['follows']} + {m['offset']:g}")
    if payload["frozen_joints"]:
        frozen = ", ".join(f"{n}={v['value']:g}" for n, v in payload["frozen_joints"].items())
        print(f"  fixed (not actuated): {frozen}")


@robot_app.command("render")
def render(
    out: Path = typer.Option(
        Path("robot.png"), "-o", "--out", help="PNG to write (front and side views side by side)."
    ),
    robot: str | None = robot_option(),
    keyframe: str = typer.Option("home", "--keyframe", help="Keyframe to render (or 'zero')."),
    views: str = typer.Option("front,side", help="Comma-separated camera names, rendered side by side."),
    width: int = typer.Option(640, "--width", min=16, help="Width of each view [px]."),
    height: int = typer.Option(720, "--height", min=16, help="Height [px]."),
) -> None:
    """Render the robot with MuJoCo (MUJOCO_GL=egl): front and side views (or --views) side by side."""
    import numpy as np

    emb = load_robot(robot)
    if emb.scene_path is None:
        raise EmbodimentError(f"{emb.name} has no scene to render; build its folder with `h2h robot install`")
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
