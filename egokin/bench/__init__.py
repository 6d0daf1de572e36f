"""Measurements behind docs/BENCHMARKS.md: physics parity and speed."""
