"""Benchmarks: stability, accuracy (work-precision) and performance."""
