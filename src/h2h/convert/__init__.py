"""The main job: ``h2h convert`` (session -> dataset, replays, recording, report) and ``h2h demo``."""

from __future__ import annotations

from h2h.convert.demo import DemoResult, run_demo
from h2h.convert.pipeline import STAGES, ConvertConfig, ConvertResult, convert_session

__all__ = ["STAGES", "ConvertConfig", "ConvertResult", "convert_session", "run_demo", "DemoResult"]
