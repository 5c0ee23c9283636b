"""Benchmarks: `python -m experiments.bench.NAME` (a table printed, CSV written)."""
