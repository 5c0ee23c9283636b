"""Shared pieces of the report (`experiments/report/`): the machine, timing with
median and spread, CSV and markdown tables, charts, and the section runner that turns a
missing third-party module into "not run: missing dependency X" instead of a crash (a
failing import of the project's own code is a bug, and raises).

Every number a section returns comes from the run; nothing here invents data.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import math
import os
import platform
import time
import traceback

import numpy as np

from ..common import columns, write_records  # noqa: F401 - the report's names too

# the `model` cell of a table whose rows shade nothing (grid build times)
NOT_SHADED = "not shaded"


class NotRun(Exception):
    """A section (or part of one) cannot run here; the message is the reason."""


# the project's own top-level packages: an ImportError of one of them is a bug, not an
# absent dependency
PROJECT_PACKAGES = ("vlmfit", "optim", "render", "app", "experiments")


def missing_dependency(exc: ImportError) -> str | None:
    """The name of the third-party module whose absence raised `exc`; `None` when `exc`
    is not a missing module (a name that cannot be imported) or the module is the
    project's own (:data:`PROJECT_PACKAGES`)."""
    if isinstance(exc, ModuleNotFoundError) and exc.name:
        if exc.name.split(".")[0] not in PROJECT_PACKAGES:
            return exc.name
    return None


def machine() -> dict:
    """The machine the report ran on: platform, CPU count, Python, JAX devices."""
    info = {"platform": platform.platform(), "processor": platform.processor() or
            platform.machine(), "cpu_count": os.cpu_count(),
            "cpus_usable": (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                            else os.cpu_count()),
            "python": platform.python_version()}
    try:
        import jax

        info["jax"] = jax.__version__
        info["jax_devices"] = ", ".join(str(d) for d in jax.devices())
    except Exception as exc:  # noqa: BLE001 - only descriptive
        info["jax"] = f"unavailable ({exc})"
    return info


def machine_line(m: dict) -> str:
    """One line naming the machine, for figure titles and captions."""
    return f"{m['platform']}, {m['cpu_count']} CPUs ({m['cpus_usable']} usable)"


@dataclasses.dataclass(frozen=True)
class Timing:
    """Wall-clock repeats of one measurement, seconds."""

    samples: tuple

    @property
    def median(self) -> float:
        return float(np.median(self.samples))

    @property
    def spread(self) -> float:
        """Half the interquartile range (0 for fewer than 2 repeats)."""
        if len(self.samples) < 2:
            return 0.0
        q1, q3 = np.percentile(self.samples, [25, 75])
        return float(q3 - q1) / 2.0

    @property
    def min(self) -> float:
        return float(np.min(self.samples))

    @property
    def max(self) -> float:
        return float(np.max(self.samples))


def time_call(fn, repeats: int, warmup: int = 1) -> tuple:
    """Call `fn()` `warmup` times, then time `repeats` calls; returns `(Timing, last
    result)`. `fn` must block until its work is done (e.g. `np.asarray` of a JAX
    result, `ctx.finish()`)."""
    out = None
    for _ in range(warmup):
        out = fn()
    samples = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        samples.append(time.perf_counter() - t0)
    return Timing(tuple(samples)), out


def fmt(x) -> str:
    """A table cell: numbers with 4 significant digits, the rest as text."""
    if isinstance(x, bool) or x is None:
        return "" if x is None else str(x)
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        if x == 0:
            return "0"
        return f"{x:.4g}"
    return str(x)


def write_csv(path: str, rows) -> str:
    """Rows (list of dicts) to CSV with the same cell formatting as the markdown."""
    import vlmfit

    cols = columns(rows)
    with vlmfit.internal.atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([fmt(r.get(c)) for c in cols])
    return path


def markdown_table(rows, max_rows: int | None = None) -> str:
    """Rows as a GitHub markdown table (cells formatted as in the CSV)."""
    if not rows:
        return "_(no rows)_\n"
    cols = columns(rows)
    shown = rows if max_rows is None else rows[:max_rows]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in shown:
        lines.append("| " + " | ".join(fmt(r.get(c)).replace("|", "/") for c in cols) + " |")
    if len(shown) < len(rows):
        lines.append(f"\n_({len(rows) - len(shown)} more rows in the CSV)_")
    return "\n".join(lines) + "\n"


def new_figure(ncols: int = 1, width: float = 6.4, height: float = 4.4):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, list(axes[0])


def save_figure(fig, path: str, machine_text: str, note: str = "") -> str:
    """Save with the machine (and a note such as "median of 5, bars = half IQR") in the
    figure's footer."""
    import textwrap

    import matplotlib.pyplot as plt

    foot = machine_text + (f"; {note}" if note else "")
    width = int(fig.get_figwidth() * 17)
    foot = "\n".join(textwrap.wrap(foot, width))
    lines = foot.count("\n") + 1
    fig.text(0.01, 0.005, foot, fontsize=7, ha="left", va="bottom", color="0.3")
    fig.tight_layout(rect=(0, min(0.3, 0.12 * lines / fig.get_figheight()), 1, 1))
    import vlmfit

    with vlmfit.internal.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return path


def cached_scene(ctx, path):
    """`vlmfit.load_scene(path)`, loaded once per report run (the default camera's size
    does not matter: every section passes its own cameras)."""
    import vlmfit

    cache = ctx.setdefault("scenes", {})
    if path not in cache:
        cache[path] = vlmfit.load_scene(path)
    return cache[path]


@contextlib.contextmanager
def quiet_grid_log():
    """Silence the grid's overflow warnings (the report records overflow in its tables)."""
    import logging

    log = logging.getLogger("vlmfit._grid")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


@dataclasses.dataclass
class SectionResult:
    """What a section produced: tables (name -> rows), figures (file names), text
    (markdown paragraphs), headline facts (name -> value), or the reason it did not run."""

    title: str
    tables: dict = dataclasses.field(default_factory=dict)
    figures: list = dataclasses.field(default_factory=list)
    text: list = dataclasses.field(default_factory=list)
    headline: dict = dataclasses.field(default_factory=dict)
    not_run: str | None = None
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    notes: list = dataclasses.field(default_factory=list)  # parts that did not run


def run_section(title: str, fn, *args, log=print, **kwargs) -> SectionResult:
    """Run `fn(*args, **kwargs) -> SectionResult`; a :class:`NotRun`, or a third-party
    module that is not installed (:func:`missing_dependency`), becomes `not_run`; an
    ImportError of the project's own code raises; another exception is reported with its
    type and message (and logged with its traceback), so one failing section does not
    lose the others."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    try:
        res = fn(*args, **kwargs)
    except NotRun as exc:
        res = SectionResult(title, not_run=str(exc))
    except ImportError as exc:
        name = missing_dependency(exc)
        if name is None:
            raise
        res = SectionResult(title, not_run=f"missing dependency: {name}")
    except Exception as exc:  # noqa: BLE001 - a report must survive one broken section
        log(traceback.format_exc())
        res = SectionResult(title, not_run=f"failed: {type(exc).__name__}: {exc}")
    res.seconds = time.perf_counter() - t0
    res.cpu_seconds = time.process_time() - c0
    return res
