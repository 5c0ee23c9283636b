"""Experiments: benchmarks and the report (`python -m experiments.report`)."""
