"""Training tuples, the LeRobot v3.0 writer (pyarrow + PyAV) and the chunk loader."""
