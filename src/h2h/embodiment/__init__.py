"""Robots as data: the PrimeU spec and generator, embodiment.yaml, and Embodiment (names -> indices).

``from h2h.embodiment import Embodiment, load_primeu``. See ``docs/CONTRACTS.md`` ("Embodiment API")
and ``h2h/robots/primeu/README.md`` for the derivation of the PrimeU-compatible model.
"""

from h2h.embodiment.embodiment import Embodiment, SiteDef, load_primeu
from h2h.embodiment.registry import DEFAULT_ROBOT, load_robot

__all__ = ["DEFAULT_ROBOT", "Embodiment", "SiteDef", "load_primeu", "load_robot"]
