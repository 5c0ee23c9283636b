"""app: the application layer, the `vlmfit` command line.

The layers, each using only the ones below it:

- `vlmfit` — the core model: scenes, VLMs and their files, lights, the form factor,
  shading, visibility, the candidate grid, references and images;
- `optim` (fitting) and `render` (the moderngl real-time renderer) — on the core;
- `app` — the command line (`app.cli`, one module per command in `app.commands`), which
  parses arguments, draws progress bars and prints, on all of them;
- `experiments` — the report, benchmarks and studies (scripts run from a checkout).

The core never imports `optim`, `render`, `app` or `experiments` (tests/test_boundaries.py).

The workflows the commands run, each writing an output folder: :func:`run_fit` and
:func:`fit_to_folder` (`vlmfit fit`), :func:`run_generate` (`vlmfit generate`),
:func:`run_evaluate` (`vlmfit evaluate`), :func:`run_demo` (`vlmfit demo`). They report
progress with :class:`Progress`: a bar on a terminal, a log line at most every 10 s in a
log.
"""

import importlib

# the workflows are loaded when first used, so that `vlmfit --help` (app.cli) stays free of
# optim and JAX
_EXPORTS = {
    "HELDOUT_NAMES": "._demo", "run_demo": "._demo",
    "write_loss_curve": "._outputs", "write_summary": "._outputs",
    "write_view_images": "._outputs", "Progress": "._progress",
    "fit_to_folder": "._workflows", "run_evaluate": "._workflows", "run_fit": "._workflows",
    "run_generate": "._workflows",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    raise AttributeError(f"module 'app' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_EXPORTS))
