"""The main job: ``h2h convert`` (session -> dataset, replays, recording, report) and ``h2h demo``.

Heavy imports stay inside the functions; ``import h2h.convert`` is light.
"""

from __future__ import annotations

__all__ = ["STAGES", "ConvertConfig", "ConvertResult", "convert_session", "run_demo", "DemoResult"]


def __getattr__(name: str):
    if name in ("STAGES", "ConvertConfig", "ConvertResult", "convert_session"):
        from h2h.convert import pipeline

        return getattr(pipeline, name)
    if name in ("run_demo", "DemoResult"):
        from h2h.convert import demo

        return getattr(demo, name)
    raise AttributeError(name)
