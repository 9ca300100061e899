"""Sessions (session.yaml), calibration files and importers, ChArUco calibration, and timestamp-aligned video decoding."""
