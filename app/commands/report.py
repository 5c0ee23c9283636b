"""`vlmfit report`: run the speed-against-accuracy experiments and write a report.

The report is `python -m experiments.report` of the source checkout this package sits in
(`experiments/` beside `app/`): the experiments stand on the application, not under it,
so the command runs them as a child process instead of importing them."""

from __future__ import annotations

import os
import subprocess
import sys

# `experiments.report.SECTION_ORDER` (tests/test_report.py checks that they agree)
SECTIONS = ("pareto", "pareto_large", "solvers", "size", "size_large", "seed", "stability")


def add_report_arguments(p):
    """The report's options, shared with `python -m experiments.report`."""
    p.add_argument("--out", default="out/report", help="output folder (default out/report)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="the CI size: under 10 minutes")
    g.add_argument("--smoke", action="store_true", help="the test size: seconds")
    p.add_argument("--tolerance", type=float, default=0.12,
                   help="held-out error the Pareto pick must reach (default 0.12)")
    p.add_argument("--only", nargs="+", choices=SECTIONS, help="run these sections only")
    p.add_argument("--repeats", type=int, help="timing repeats (default per mode)")
    return p


def register(sub):
    p = sub.add_parser(
        "report", help="chart speed against accuracy (writes DIR/report.md, PNG, CSV)",
        description="Run the experiments (Pareto front of error against frame time, "
                    "solvers, VLM size, the seed's tables on this machine, the stability "
                    "map) and write DIR/report.md with PNG charts and CSV tables beside it. "
                    "The default size takes about 75 minutes on 2 CPU cores (45 of them "
                    "the Sponza size curve), --quick under 10.")
    add_report_arguments(p)
    # the report times every first compilation: no cache kept between runs
    p.set_defaults(func=run, xla_cache=False)


def report_mode(args) -> str:
    return "smoke" if args.smoke else "quick" if args.quick else "full"


def checkout_root() -> str:
    """The source checkout whose `experiments/report/` the command runs: the folder
    above this package. :class:`vlmfit.VlmfitError` when it has none (an installed copy
    without the repository)."""
    from vlmfit import VlmfitError

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    if not os.path.isfile(os.path.join(root, "experiments", "report", "__main__.py")):
        raise VlmfitError(f"vlmfit report runs experiments/report/ of a source checkout; "
                          f"none beside this installation ({root})")
    return root


def report_argv(args) -> list:
    """The `python -m experiments.report` arguments of the parsed `args`."""
    argv = ["--out", os.path.abspath(args.out), "--tolerance", repr(args.tolerance)]
    argv += {"smoke": ["--smoke"], "quick": ["--quick"], "full": []}[report_mode(args)]
    if args.only:
        argv += ["--only", *args.only]
    if args.repeats is not None:
        argv += ["--repeats", str(args.repeats)]
    return argv


def run(args) -> int:
    cmd = [sys.executable, "-m", "experiments.report", *report_argv(args)]
    return subprocess.run(cmd, cwd=checkout_root()).returncode
