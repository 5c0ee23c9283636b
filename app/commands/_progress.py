"""The core's `progress(done, total)` callbacks as :class:`app._progress.Progress`: a
bar on a terminal, a log line at most every 10 s otherwise."""

from __future__ import annotations

import contextlib

from app._progress import Progress


@contextlib.contextmanager
def progress_bar(desc: str, unit: str, quiet: bool = False, unit_scale: bool = False):
    """Yields a `progress(done, total)` callback (its :class:`Progress` made at the first
    call; a changed `total` resizes it), or `None` when `quiet`; closed on exit.
    `unit_scale`: the bar's counts with SI prefixes (:class:`Progress`)."""
    shown = None

    def progress(done, total):
        nonlocal shown
        if shown is None:
            shown = Progress(total, desc, unit, unit_scale=unit_scale)
        shown.update(done, total=total if total != shown.total else None)

    try:
        yield None if quiet else progress
    finally:
        if shown is not None:
            shown.close()
