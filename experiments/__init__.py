"""Experiments: scripts run from the checkout's root, not an installed library.

- `experiments.report`: the speed-against-accuracy report (`python -m experiments.report`)
  and its sections;
- `experiments.bench`: the benchmarks (`python -m experiments.bench.grid`, ...);
- `experiments.studies`: one-off studies behind the defaults (`python -m
  experiments.studies.gap_split`, ...);
- `experiments.common`, what they share; `experiments/views/`, their view files.
"""
