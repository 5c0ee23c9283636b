"""Adapter from the report to `optim`'s fitting API.

Thin on purpose: it builds `optim.FitProblem` (targets = the project's path-traced
references, or synthetic targets), calls `optim.fit(problem, solver=...)` and turns the
`FitResult` into :class:`FitOutcome`.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

import optim

from ._common import NotRun

__all__ = ["Fitter", "FitOutcome", "NotRun"]


@dataclasses.dataclass
class FitOutcome:
    """A finished fit: the fitted `vlm`, wall `seconds` (problem set-up excluded),
    the `solver` chain, `steps`, `status` and `message` (optim's words), `ok` (optim's
    `FitResult.ok`), per-step `losses` and `times` (seconds since the fit's start)."""

    vlm: object
    seconds: float
    solver: str
    steps: int
    status: str
    message: str
    ok: bool
    start_loss: float
    best_loss: float
    losses: tuple = ()
    times: tuple = ()


def outcome(res) -> FitOutcome:
    return FitOutcome(vlm=res.vlm, seconds=float(res.wall_time),
                      solver="+".join(res.solvers) or "-", steps=int(res.steps),
                      status=str(res.status), message=str(res.message), ok=bool(res.ok),
                      start_loss=float(res.start_loss), best_loss=float(res.best_loss),
                      losses=tuple(float(x) for x in res.losses),
                      times=tuple(float(x) for x in res.times))


# fit budgets per report mode: steps, sampled pixels per training view
BUDGET = {"smoke": {"steps": 2, "pixels": 96, "max_faces": 0},
          "quick": {"steps": 8, "pixels": 128, "max_faces": 64},
          "full": {"steps": 20, "pixels": 512, "max_faces": 544}}


class Fitter:
    """Fits of Cornell VLMs to the report's training references."""

    def __init__(self, ctx):
        self.fit_fn = optim.fit
        self.FitProblem = optim.FitProblem
        self.TrainingView = optim.TrainingView
        self.Parameterisation = optim.Parameterisation
        self.ctx = ctx

    def max_faces(self, mode):
        return BUDGET[mode]["max_faces"]

    def training_views(self, targets=None, weights=None):
        """optim TrainingViews of the report's training views; `targets` default to the
        path-traced references."""
        cb = self.ctx["cornell"]
        refs = cb.train_refs()
        out = []
        for k, ref in enumerate(refs):
            t = ref.indirect if targets is None else targets[k]
            w = None if weights is None else weights[k]
            out.append(self.TrainingView(ref.view.camera, tuple(ref.view.lights),
                                         np.asarray(t, np.float32), w, name=f"train{k}"))
        return out

    def problem(self, start_vlm, mode, views=None, **kw):
        cb = self.ctx["cornell"]
        views = self.training_views() if views is None else views
        kw.setdefault("pixels_per_view", BUDGET[mode]["pixels"])
        kw.setdefault("model", cb.model)  # the same model as the report's renders
        return self.FitProblem(cb.scene, self.Parameterisation(start_vlm), views, **kw)

    def colours_only(self, label, vlm, mode):
        """The VLM with the exact non-negative colours for its geometry
        (`optim.fit_colors_linear` on the default problem)."""
        prob = self._problem_for(label, vlm, mode)
        y0, _ = optim.fit_colors_linear(prob, prob.param.init())
        return prob.param.numpy_vlm(y0)

    def _problem_for(self, label, vlm, mode):
        cache = self.ctx.setdefault("problem_cache", {})
        if label not in cache:
            cache[label] = self.default_problem(vlm, mode)
        return cache[label]

    def default_problem(self, vlm, mode):
        cb = self.ctx["cornell"]
        refs = cb.train_refs()
        return optim.default_problem(cb.scene, vlm, [r.view for r in refs],
                               [np.asarray(r.indirect, np.float32) for r in refs],
                               pixels_per_view=BUDGET[mode]["pixels"])

    def run(self, problem, solver, mode, steps=None, params=None, **kw) -> FitOutcome:
        steps = BUDGET[mode]["steps"] if steps is None else steps
        kw.setdefault("fallback", None)
        res = self.fit_fn(problem, solver=solver, max_steps=int(steps), params=params, **kw)
        return outcome(res)

    def fit_cornell(self, label, vlm, mode, solver="lm", steps=None):
        """Fit `vlm` (positions and colours) to the path-traced training references with
        the fitting contributor's default problem (`optim.default_problem`: positions
        free, their priors) and `optim.fit(colors_linear=True)` (the exact colour stage
        first, then `solver`).

        Returns `(FitOutcome, problem, snapshots)`, snapshots = `(step, seconds, params,
        loss)` after every step. Cached per `(label, solver, steps)` in the shared
        context, so sections 2 and 3 share the same fit."""
        steps = BUDGET[mode]["steps"] if steps is None else int(steps)
        cache = self.ctx.setdefault("fit_cache", {})
        key = (label, solver, steps)
        if key not in cache:
            t0 = time.perf_counter()
            prob = self._problem_for(label, vlm, mode)
            snaps = []

            def callback(p):
                snaps.append((p.step, p.elapsed,
                              {k: np.asarray(v) for k, v in p.params.items()}, p.loss))

            out = self.run(prob, solver, mode, steps, callback=callback, colors_linear=True)
            out.setup_seconds = time.perf_counter() - t0 - out.seconds
            cache[key] = (out, prob, snaps)
        return cache[key]
