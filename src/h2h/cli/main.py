"""Entry point of the ``h2h`` CLI.

Each command area lives in its own module with a ``register(app)`` function, so the CLI stays
a thin layer over library calls. Any :class:`h2h.errors.H2HError` becomes one line on stderr
and exit code 1; no traceback (set ``H2H_DEBUG=1`` to see one).
"""

from __future__ import annotations

import os
import sys

import typer

from h2h import __version__
from h2h.cli import (
    batch,
    cache,
    convert,
    export,
    importers,
    policy,
    recover,
    retarget,
    robot,
    session,
    tokenizer,
)
from h2h.errors import H2HError

app = typer.Typer(
    name="h2h",
    help="Human-to-humanoid: ego-exo videos -> 60-DoF PrimeU robot training data and FK-aware policies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# One module per command area. Each module defines register(app).
_AREAS = (
    robot,  # h2h robot build|measure|info|render
    session,  # h2h session make|check, h2h calib import|charuco
    recover,  # h2h recover
    retarget,  # h2h retarget
    export,  # h2h export
    convert,  # h2h convert, demo, replay, report
    cache,  # h2h cache prune
    importers,  # h2h import FORMAT SRC
    batch,  # h2h batch SOURCES
    tokenizer,  # h2h tokenizer fit|diagnose
    policy,  # h2h train, serve, eval-policy
)


@app.command("version")
def version() -> None:
    """Print the h2h version."""

    print(__version__)


def _register_all() -> None:
    for area in _AREAS:
        area.register(app)


_register_all()


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the process exit code."""
    try:
        rv = app(args=argv, standalone_mode=False)
    except H2HError as err:
        if os.environ.get("H2H_DEBUG"):
            raise
        print(f"h2h: error: {err}", file=sys.stderr)
        return 1
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        print("h2h: aborted", file=sys.stderr)
        return 130
    except Exception as err:
        # Usage errors (bad option, unknown command) from click or typer's vendored click:
        # they know how to print themselves as one usage line.
        if hasattr(err, "show") and isinstance(getattr(err, "exit_code", None), int):
            err.show()
            return err.exit_code
        if os.environ.get("H2H_DEBUG"):
            raise
        print(f"h2h: internal error: {type(err).__name__}: {err} (set H2H_DEBUG=1 for a traceback)",
              file=sys.stderr)
        return 2
    return rv if isinstance(rv, int) else 0  # click returns typer.Exit's code without standalone mode


if __name__ == "__main__":
    sys.exit(main())
