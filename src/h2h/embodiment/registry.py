"""Which robot: ``--robot NAME|PATH`` resolved to an :class:`~h2h.embodiment.Embodiment`.

Resolution of :func:`load_robot` (``None`` and ``"primeu"`` are the default robot):

1. a path: a robot folder (with ``embodiment.yaml``) or an ``embodiment.yaml`` file;
2. a name of a ready folder shipped in the package (``h2h/robots/NAME/embodiment.yaml``: PrimeU);
3. a name installed in the user robot folder (``$H2H_ROBOTS``, default ``~/.cache/h2h/robots``),
   built by ``h2h robot install NAME --from DIR``;
4. a name with a shipped mapping (``h2h/robots/NAME/mapping.yaml``, e.g. ``g1_brainco``) whose
   description folder (``source.folder`` in the mapping) is found under ``$H2H_SHARED/data`` or
   ``../shared/data`` / ``../../shared/data`` of the working directory: it is installed into the
   user robot folder on first use, then loaded as in 3.

Anything else is a :class:`~h2h.errors.ConfigError` naming the robots that are available and
how to install one. Third-party meshes are never copied into the package (only linked from the
user folder), so a large description stays where its licence put it.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

from h2h.embodiment.embodiment import Embodiment, load_primeu
from h2h.embodiment.generate import ROBOTS_DIR
from h2h.embodiment.importer import MAPPING_FILE, install_robot, load_mapping
from h2h.errors import ConfigError

DEFAULT_ROBOT = "primeu"


def user_robots_dir() -> Path:
    """Where installed robots live: ``$H2H_ROBOTS`` or ``~/.cache/h2h/robots``."""
    env = os.environ.get("H2H_ROBOTS")
    return Path(env) if env else Path.home() / ".cache" / "h2h" / "robots"


def packaged_robots() -> dict[str, str]:
    """Shipped robot names -> ``"ready"`` (files in the package) or ``"mapping"`` (install needed)."""
    out: dict[str, str] = {}
    for d in sorted(ROBOTS_DIR.iterdir()):
        if (d / "embodiment.yaml").is_file():
            out[d.name] = "ready"
        elif (d / MAPPING_FILE).is_file():
            out[d.name] = "mapping"
    return out


def installed_robots() -> list[str]:
    root = user_robots_dir()
    return (
        sorted(d.name for d in root.iterdir() if (d / "embodiment.yaml").is_file()) if root.is_dir() else []
    )


def find_source(name: str) -> Path | None:
    """The description folder of a shipped mapping, searched under the shared data folders."""
    mapping = load_mapping(ROBOTS_DIR / name / MAPPING_FILE)
    folder = mapping["source"].get("folder", name)
    roots = []
    if os.environ.get("H2H_SHARED"):
        roots.append(Path(os.environ["H2H_SHARED"]) / "data")
    cwd = Path.cwd()
    roots += [cwd.parent / "shared" / "data", cwd.parent.parent / "shared" / "data"]
    for r in roots:
        cand = r / folder
        if (cand / mapping["source"]["urdf"]).is_file():
            return cand
    return None


def install(
    name: str,
    source_dir: str | os.PathLike | None = None,
    dest_root: str | os.PathLike | None = None,
    copy_meshes: bool = False,
) -> Path:
    """Build the robot folder of a shipped mapping ``name`` into the user robot folder."""
    mapping = ROBOTS_DIR / name / MAPPING_FILE
    if not mapping.is_file():
        raise ConfigError(
            f"no mapping for robot {name!r} in the package; shipped mappings: "
            f"{[n for n, k in packaged_robots().items() if k == 'mapping']}"
        )
    src = Path(source_dir) if source_dir is not None else find_source(name)
    if src is None:
        folder = load_mapping(mapping)["source"].get("folder", name)
        raise ConfigError(
            f"robot {name!r} is not installed and its description folder {folder!r} was not found; "
            f"run `h2h robot install {name} --from PATH/TO/{folder}`"
        )
    load_robot.cache_clear()
    return install_robot(mapping, src, user_robots_dir() if dest_root is None else dest_root, copy_meshes)


@functools.cache
def _load_folder(path: Path) -> Embodiment:
    return Embodiment.from_yaml(path)


def load_robot(robot: str | os.PathLike | Embodiment | None = None) -> Embodiment:
    """Resolve ``--robot NAME|PATH`` (module docstring). ``None`` gives the default PrimeU."""
    if isinstance(robot, Embodiment):
        return robot
    if robot is None or str(robot) == DEFAULT_ROBOT:
        return load_primeu()
    spec = str(robot)
    p = Path(spec).expanduser()
    if p.exists():
        yaml_path = p / "embodiment.yaml" if p.is_dir() else p
        if not yaml_path.is_file():
            raise ConfigError(
                f"{p} is not a robot folder (no embodiment.yaml); build one with `h2h robot install`"
            )
        return _load_folder(yaml_path.resolve())
    if os.sep in spec or spec.endswith((".yaml", ".yml")):
        raise ConfigError(f"robot path {spec} does not exist")
    if (ROBOTS_DIR / spec / "embodiment.yaml").is_file():
        return _load_folder((ROBOTS_DIR / spec / "embodiment.yaml").resolve())
    installed = user_robots_dir() / spec / "embodiment.yaml"
    if installed.is_file():
        return _load_folder(installed.resolve())
    if (ROBOTS_DIR / spec / MAPPING_FILE).is_file():
        return _load_folder((install(spec) / "embodiment.yaml").resolve())
    known = sorted(set(packaged_robots()) | set(installed_robots()))
    raise ConfigError(f"unknown robot {spec!r}; available: {', '.join(known)} (or a robot folder path)")


load_robot.cache_clear = _load_folder.cache_clear  # type: ignore[attr-defined]
