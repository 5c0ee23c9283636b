"""app: the application layer, the `vlmfit` command line.

The layers, each using only the ones below it:

- `vlmfit` — the core model: scenes, VLMs and their files, lights, the form factor,
  shading, visibility, the candidate grid, references and images;
- `optim` (fitting) and `render` (the moderngl real-time renderer) — on the core;
- `app` — the command line (`app.cli`, one module per command in `app.commands`), which
  parses arguments, draws progress bars and prints, on all of them;
- `experiments` — the report, benchmarks and studies (scripts run from a checkout).

The core never imports `optim`, `render`, `app` or `experiments` (tests/test_layers.py).
"""
