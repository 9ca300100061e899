"""Option checks of the CLI that typer's ``min=``/``max=`` cannot express: usage errors (exit code 2)."""

from __future__ import annotations

import typer


def require_positive(**values: float | None) -> None:
    """A usage error (exit code 2) unless every given option value is > 0 (None: not given).

    Keyword names are the option names with ``_`` for ``-`` (``threshold_px`` -> ``--threshold-px``).
    """
    for name, v in values.items():
        if v is not None and not v > 0:
            raise typer.BadParameter(f"must be > 0, got {v:g}", param_hint=f"'--{name.replace('_', '-')}'")
