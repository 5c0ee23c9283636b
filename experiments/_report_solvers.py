"""Report section placeholder: solvers (wired to the contributors' experiment functions)."""

from __future__ import annotations

from ._report_common import NotRun


def run(ctx, out_dir, mode, *args):
    raise NotRun("not wired yet")
