"""h2h: human-to-humanoid.

Turns synchronized ego-exo videos of bimanual manipulation into 60-DoF PrimeU-compatible
robot training data, and trains FK-aware VLA action heads on it. Heavy dependencies
(torch, mediapipe, mujoco, ...) are imported where they are used, so ``import h2h`` is light.
"""

__version__ = "0.1.0"
