"""Robots as data: the PrimeU spec and generator, embodiment.yaml, and Embodiment (names -> indices).

``from h2h.embodiment import Embodiment, load_primeu``. See ``docs/CONTRACTS.md`` ("Embodiment API")
and ``h2h/robots/primeu/README.md`` for the derivation of the PrimeU-compatible model.
"""

from h2h.embodiment.embodiment import Embodiment, SiteDef, load_primeu

__all__ = ["Embodiment", "SiteDef", "load_primeu"]
