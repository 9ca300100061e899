"""Shared test fixtures: where ../shared lives, and skip helpers for optional data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "0")

REPO_ROOT = Path(__file__).resolve().parents[1]


def _find_shared() -> Path | None:
    env = os.environ.get("H2H_SHARED")
    candidates = [Path(env)] if env else []
    candidates += [REPO_ROOT.parent / "shared", REPO_ROOT.parent.parent / "shared"]
    for c in candidates:
        if (c / "data").is_dir():
            return c
    return None


SHARED = _find_shared()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; skips the test when it is absent."""
    if SHARED is None:
        pytest.skip("../shared/data not present")
    return SHARED / "data"


def shared_path(*parts: str) -> Path:
    """Path under ``../shared/data``, skipping the calling test when it does not exist."""
    if SHARED is None:
        pytest.skip("../shared/data not present")
    p = SHARED.joinpath("data", *parts)
    if not p.exists():
        pytest.skip(f"{p} not present")
    return p


@pytest.fixture(scope="session")
def g1_robot(tmp_path_factory) -> Path:
    """The G1 + BrainCo robot folder, built once per session from ../shared/data/g1-brainco into a
    temporary robots folder (``$H2H_ROBOTS`` points there, so ``--robot g1_brainco`` finds it)."""
    src = shared_path("g1-brainco")
    from h2h.embodiment.registry import install

    root = tmp_path_factory.mktemp("robots")
    os.environ["H2H_ROBOTS"] = str(root)
    return install("g1_brainco", src, root)
