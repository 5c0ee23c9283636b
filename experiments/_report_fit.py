"""Adapter from the report to the fitting contributor's `optim` package.

Thin on purpose: it calls their public functions and turns what they return into
`FitOutcome`; it raises :class:`NotRun` while `optim` has no fit interface yet.
"""

from __future__ import annotations

import dataclasses
import time

from ._report_common import NotRun

__all__ = ["Fitter", "FitOutcome", "NotRun"]


@dataclasses.dataclass
class FitOutcome:
    vlm: object
    seconds: float
    solver: str
    steps: int
    status: str
    converged: bool
    losses: tuple = ()
    times: tuple = ()


class Fitter:
    def __init__(self, ctx):
        try:
            import optim
        except ImportError as exc:
            raise NotRun(f"optim is not importable ({exc})") from exc
        self.fit = getattr(optim, "fit", None)
        if self.fit is None:
            raise NotRun("optim.fit does not exist yet")
        self.ctx = ctx
        self.optim = optim

    def max_faces(self, mode):
        return {"smoke": 64, "quick": 136}.get(mode, 544)

    def fit_cornell(self, vlm, mode, solver=None, steps=None) -> FitOutcome:
        raise NotRun("adapter to optim.fit not written yet")
