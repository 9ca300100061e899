"""Terminal and JSON output shared by the CLI and the long-running stages: progress bars, JSON values."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

console = Console(stderr=True)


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
