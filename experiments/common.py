"""What the report, the benchmarks and the studies share: their records written as CSV."""

from __future__ import annotations

import csv
import os


def columns(rows) -> list:
    """Every key of `rows` (a list of dicts) in first-seen order."""
    cols = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def write_records(path: str, rows) -> str:
    """Rows (list of dicts) to CSV at full precision, atomically (the folder is made):
    the columns are every key in first-seen order; a missing cell is empty."""
    import vlmfit

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with vlmfit.internal.atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns(rows))
        w.writeheader()
        w.writerows(rows)
    return path
