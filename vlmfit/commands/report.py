"""`vlmfit report`: run the speed-against-accuracy experiments and write a report."""

from __future__ import annotations


def register(sub):
    p = sub.add_parser(
        "report", help="chart speed against accuracy (writes DIR/report.md, PNG, CSV)",
        description="Run the experiments (Pareto front of error against frame time, "
                    "solvers, VLM size, the seed's tables on this machine, the stability "
                    "map) and write DIR/report.md with PNG charts and CSV tables beside it. "
                    "The default size finishes in under 30 minutes on 2 CPU cores, "
                    "--quick in under 5.")
    from experiments.report import build_parser

    build_parser(p)
    # the report times every first compilation: no cache kept between runs
    p.set_defaults(func=run, xla_cache=False)


def run(args) -> int:
    from experiments.report import main

    argv = ["--out", args.out, "--tolerance", str(args.tolerance)]
    if args.quick:
        argv.append("--quick")
    if args.smoke:
        argv.append("--smoke")
    if args.only:
        argv += ["--only", *args.only]
    if args.repeats:
        argv += ["--repeats", str(args.repeats)]
    return main(argv)
