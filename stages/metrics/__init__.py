"""Metrics comparing a layer's planned path with the GT path of the same frame (docs/metrics.md)."""
