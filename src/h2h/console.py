"""Terminal and JSON output shared by the CLI and the long-running stages: progress bars, JSON values."""

from __future__ import annotations

import json
import math
import os
import sys
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

# Off a terminal (a log file, a pipe, CI) rich would wrap every table and line at 80 columns:
# there, lines are not wrapped and tables take their natural width (up to 200 columns).
OFF_TERMINAL_WIDTH = 200


def make_console(stderr: bool = False) -> Console:
    """A rich console on stdout (or stderr) that does not wrap at 80 columns off a terminal."""
    stream = sys.stderr if stderr else sys.stdout
    tty = hasattr(stream, "isatty") and stream.isatty()
    width = None if tty or os.environ.get("COLUMNS") else OFF_TERMINAL_WIDTH
    return Console(stderr=stderr, width=width, soft_wrap=not tty)


console = make_console(stderr=True)


def to_jsonable(obj: Any) -> Any:
    """``obj`` with numpy values as Python ones, non-finite floats as None and paths as text."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "__fspath__"):
        return str(obj)
    return obj


def print_json(payload: Any) -> None:
    """Print ``payload`` as JSON on stdout (numpy values converted, non-finite floats -> null)."""
    print(json.dumps(to_jsonable(payload), indent=2))


def progress(disable: bool = False) -> Progress:
    """A rich progress bar on stderr (so ``--json`` stdout stays clean)."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=disable,
        transient=False,
    )


def require_positive(**values: float | None) -> None:
    """A usage error (exit code 2) unless every given option value is > 0 (None: not given).

    Keyword names are the option names with ``_`` for ``-`` (``threshold_px`` -> ``--threshold-px``).
    """
    import typer

    for name, v in values.items():
        if v is not None and not v > 0:
            raise typer.BadParameter(f"must be > 0, got {v:g}", param_hint=f"'--{name.replace('_', '-')}'")
