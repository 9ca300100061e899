"""Where the benchmarks find ``../shared/data`` (the third-party test data; never copied in)."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def shared_data() -> Path | None:
    """``$H2H_SHARED/data``, ``../shared/data`` or ``../../shared/data``; None when absent."""
    env = os.environ.get("H2H_SHARED")
    for c in ([Path(env)] if env else []) + [REPO.parent / "shared", REPO.parent.parent / "shared"]:
        if (c / "data").is_dir():
            return c / "data"
    return None
