"""The self-contained HTML quality report."""
