"""Synthetic generators (captures, robot-domain trajectories). Everything made here is labelled synthetic."""
