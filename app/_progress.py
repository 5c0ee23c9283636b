"""Progress of long work, as a person reading it wants it: a tqdm bar (with ETA) on a
terminal; where the output is a log (not a terminal), one line at most every
`LOG_INTERVAL_S` seconds and one when the work ends, instead of a bar redrawn into the
file at every step."""

from __future__ import annotations

import sys
import time

LOG_INTERVAL_S = 10.0


class Progress:
    """`total` units of work named `desc` (`unit`: what one is). :meth:`update` sets how
    many are done (with `postfix` values to show beside the count); :meth:`close` (or the
    end of a `with` block) ends it. `stream` (default `sys.stderr`) and `interactive`
    (default: whether `stream` is a terminal) pick the bar or the log lines; `unit_scale`:
    the bar shows counts with SI prefixes (1.2M ray), as tqdm's option."""

    def __init__(self, total: int, desc: str, unit: str, stream=None,
                 interactive: bool | None = None, interval: float = LOG_INTERVAL_S,
                 unit_scale: bool = False):
        self.total, self.desc, self.unit = int(total), desc, unit
        self.stream = sys.stderr if stream is None else stream
        if interactive is None:
            isatty = getattr(self.stream, "isatty", None)
            interactive = bool(isatty and isatty())
        self.interval = float(interval)
        self.n = 0
        self.postfix = {}
        self._bar = None
        self._last = None  # the time of the last log line
        self._closed = False
        if interactive:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, unit=unit, leave=False,
                             file=self.stream, unit_scale=unit_scale)
        self._t0 = time.perf_counter()

    def update(self, n: int, total: int | None = None, **postfix) -> None:
        """`n` units done (of `total`, when it changed); `postfix`: shown beside it."""
        self.n = int(n)
        if total is not None:
            self.total = int(total)
        self.postfix.update(postfix)
        if self._bar is not None:
            if total is not None:
                self._bar.total = self.total
            self._bar.n = self.n
            if postfix:
                self._bar.set_postfix(self.postfix, refresh=False)
            self._bar.refresh()
            return
        now = time.perf_counter()
        if self._last is None or now - self._last >= self.interval:
            self._log(now)

    def _log(self, now) -> None:
        self._last = now
        extra = "".join(f", {k} {v}" for k, v in self.postfix.items())
        print(f"{self.desc}: {self.n}/{self.total} {self.unit}{extra} "
              f"({now - self._t0:.0f} s)", file=self.stream, flush=True)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        else:
            self._log(time.perf_counter())

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
