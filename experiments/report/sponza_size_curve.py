"""Sponza's held-out error against VLM size, unfitted and fitted: the report's section
3b (:mod:`experiments.report._size_large`, `vlmfit generate`'s pipeline and defaults)
on its own, with sizes and steps of your choice.

Writes `size_large.csv` (full precision, after every size) and `size_large.png` to `--out`, with the
machine's load and the process's peak memory beside the timings.

    python -m experiments.report.sponza_size_curve --out out/sponza_size_curve \\
        [--sizes 500 1000 2000 4000 8000 16000] [--steps N]

`--steps` defaults to `vlmfit generate`'s; `VLMFIT_MEMORY_LIMIT` bounds the memory the
fits may plan for (the pixels per view are halved until the preflight accepts a fit).
"""

from __future__ import annotations

import argparse
import os


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--sizes", type=int, nargs="+", help="budgets (default: the report's "
                   "full size, 500 to 16,000 faces)")
    p.add_argument("--steps", type=int, help="solver steps (default: vlmfit generate's)")
    a = p.parse_args(argv)
    import vlmfit

    from . import _size_large as sl
    from ._common import NotRun, machine, machine_line, write_records

    try:
        sl.sponza_path()
    except NotRun as exc:
        print(f"sponza_size_curve: not run: {exc}")
        return 2
    vlmfit.enable_compilation_cache()
    os.makedirs(a.out, exist_ok=True)
    csv = os.path.join(a.out, "size_large.csv")
    res = sl.run({"machine_line": machine_line(machine())}, a.out, "full", sizes=a.sizes,
                 steps=a.steps, on_row=lambda rows: write_records(csv, rows))
    for line in res.text + res.notes:
        print(line)
    print(res.headline["large_scene_size_curve"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
