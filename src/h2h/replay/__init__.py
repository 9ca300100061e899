"""MuJoCo replay videos, side-by-side videos and rerun recordings."""
