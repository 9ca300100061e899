"""Robots as data: the PrimeU spec and generator, embodiment.yaml, and Embodiment (names -> indices)."""
