"""A tqdm bar (with ETA) behind the core's `progress(done, total)` callbacks."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def progress_bar(desc: str, unit: str, quiet: bool = False, unit_scale: bool = False):
    """Yields a `progress(done, total)` callback that draws a tqdm bar on stderr (made at
    the first call; a changed `total` resizes it), or `None` when `quiet`; the bar is
    closed on exit."""
    bar = None

    def progress(done, total):
        nonlocal bar
        from tqdm import tqdm

        if bar is None:
            bar = tqdm(total=total, desc=desc, unit=unit, unit_scale=unit_scale, leave=False)
        if total != bar.total:
            bar.total = total
            bar.refresh()
        bar.update(done - bar.n)

    try:
        yield None if quiet else progress
    finally:
        if bar is not None:
            bar.close()
