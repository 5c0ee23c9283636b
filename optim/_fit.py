"""`fit`: drive a solver step by step on a :class:`FitProblem`.

optimistix's own entry points run the whole solve inside one jit. To report the loss of
every iteration, checkpoint, refresh the fixed inputs (shadow visibility, grid) and
react to Ctrl-C, :func:`fit` instead calls `solver.init` once and then
`solver.step` + `solver.terminate` under `eqx.filter_jit` in a Python loop, as
optimistix's iterative loop does (`optimistix/_iterate.py`): the solver state's static
part is fixed at init and only its arrays travel between steps, so each step compiles
once.

Failures are never hidden: a non-finite loss or iterate, or a solver result other than
success, stops the stage with `status` and a `message` naming the cause; the best finite
parameters are kept. With `fallback="adam"`, a failed `lm`/`gn`/`bfgs` stage continues
from the best parameters with Adam. Checkpoints (the best parameters so far) are written
atomically every `checkpoint_every` steps; `resume=True` continues from one (the
parameters, step count and loss history; the solver's own state, e.g. LM damping or
Adam moments, starts afresh). A
`KeyboardInterrupt` (Ctrl-C, or raised by the callback) writes the checkpoint and the
best VLM (if `vlm_path`) and is re-raised.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

import vlmfit

from ._checkpoint import load_checkpoint, save_checkpoint
from ._memory import check_fit_memory
from ._solvers import SOLVERS, make_solver, scalable_solver

log = logging.getLogger(__name__)

STATUSES = ("converged", "max_steps", "failed", "nonfinite", "interrupted")


@dataclasses.dataclass
class FitProgress:
    """What the callback gets after every step."""

    step: int
    loss: float
    best_loss: float
    solver: str
    elapsed: float
    params: dict


@dataclasses.dataclass
class FitResult:
    """The outcome of :func:`fit`.

    `params`/`vlm`: the best parameters and their VLM; `losses`: loss after each step
    (index 0 = start); `times`: seconds since the start at each entry; `status`: one of
    `converged`, `max_steps`, `failed`, `nonfinite`, `interrupted`; `message`: the
    cause in words; `solvers`: the solver of each stage run; `fell_back`: whether the
    fallback ran."""

    params: dict
    vlm: vlmfit.VLM
    losses: list
    times: list
    status: str
    message: str
    solvers: list
    fell_back: bool
    steps: int
    start_loss: float
    best_loss: float
    wall_time: float

    @property
    def ok(self) -> bool:
        return self.status in ("converged", "max_steps")

    def summary(self) -> dict:
        return {"status": self.status, "message": self.message, "solvers": self.solvers,
                "fell_back": self.fell_back, "steps": self.steps,
                "start_loss": self.start_loss, "best_loss": self.best_loss,
                "wall_time_s": self.wall_time}


def _jitted(problem, choice):
    """Per problem and solver: (init, step, loss) functions compiled once."""
    cache = problem.__dict__.setdefault("_fit_jit_cache", {})
    key = (choice.name, id(choice.solver.__class__), repr(choice.solver))
    if key in cache:
        return cache[key]
    solver = choice.solver
    tags = frozenset()
    if choice.kind == "least_squares":
        def fn(y, args):
            return problem.residuals(y, args), None
    else:
        def fn(y, args):
            return problem.loss(y, args), None

    @eqx.filter_jit
    def init(y, args):
        f_struct, aux_struct = jax.eval_shape(lambda: fn(y, args))
        state = solver.init(fn, y, args, {}, f_struct, aux_struct, tags)
        return eqx.partition(state, eqx.is_array)

    statics = {}

    def step(y, dyn, args):
        return _step(y, dyn, args, statics["static"])

    @eqx.filter_jit
    def _step(y, dyn, args, static):
        state = eqx.combine(dyn, static.value)
        y2, state2, _ = solver.step(fn, y, args, {}, state, tags)
        done, result = solver.terminate(fn, y2, args, {}, state2, tags)
        finite = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(x))
                                      for x in jax.tree_util.tree_leaves(y2)]))
        return y2, eqx.filter(state2, eqx.is_array), done, result, finite

    loss = eqx.filter_jit(problem.loss)
    cache[key] = (init, step, loss, statics)
    return cache[key]


class _Static:
    """Hashable-by-identity holder for the solver state's static part."""

    def __init__(self, value):
        self.value = value

    def __hash__(self):
        return id(self)

    def __eq__(self, other):
        return self is other


def _to_jax(params):
    return {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}


def fit(problem, solver: str = "bfgs", max_steps: int = 100, tol: float = 1e-5, callback=None,
        checkpoint_path: str | None = None, checkpoint_every: int = 10, resume: bool = False,
        fallback: str | None = "adam", learning_rate: float = 0.01, params: dict | None = None,
        vlm_path: str | None = None, colors_linear: bool = False,
        divergence: float = 10.0, check_memory: bool = True) -> FitResult:
    """Fit the problem's parameters.

    **Arguments:**

    - `problem`: the :class:`FitProblem`.
    - `solver`: `"lm"`, `"gn"`, `"gn-cg"`, `"bfgs"`, `"lbfgs"` or `"adam"` (see
      `optim._solvers`).
      Default BFGS: on the Cornell fit it reaches the lowest loss and held-out error, with
      steps far cheaper than LM's (`python -m experiments.bench.fit_solvers` compares them).
    - `max_steps`: solver steps in all (fallback included).
    - `tol`: relative tolerance on loss and parameter change (`atol = tol / 100`).
    - `callback`: `callback(FitProgress)` after every step; may raise
      `KeyboardInterrupt` to stop (checkpoint and VLM are written first).
    - `checkpoint_path`, `checkpoint_every`: atomic `.npz` checkpoints of the best
      parameters; `resume=True` starts from the checkpoint (steps already taken count).
    - `fallback`: solver to continue with when a stage fails (`None`: stop).
    - `learning_rate`: Adam's step size.
    - `params`: start parameters (default: the problem's identity parameters).
    - `vlm_path`: write the best VLM here (PLY) at the end or on interrupt.
    - `colors_linear`: first solve the colours exactly (bounded linear least squares)
      for the start geometry.
    - `divergence`: a loss above `divergence` x the best so far is a failure
      ("diverged"), e.g. a Gauss-Newton step far too large.
    - `check_memory`: before the first step, estimate the bytes the fit needs
      (:func:`optim.fit_memory_estimate`) and raise a one-line :class:`VlmfitError`
      naming them if they exceed the memory available (:func:`optim.check_fit_memory`).

    `bfgs` on more than :data:`optim._solvers.BFGS_MAX_PARAMS` parameters runs `lbfgs`
    (:func:`optim._solvers.scalable_solver`); the result's `solvers` names it.

    **Returns:** a :class:`FitResult`.
    """
    if solver not in SOLVERS:
        raise vlmfit.VlmfitError(f"unknown solver {solver!r}; choose one of "
                                 f"{', '.join(SOLVERS)}")
    t0 = time.perf_counter()
    y = _to_jax(problem.param.init() if params is None else params)
    losses, times, done_steps = [], [], 0
    if resume and checkpoint_path and os.path.isfile(checkpoint_path):
        saved, meta = load_checkpoint(checkpoint_path)
        if set(saved) != set(y) or any(np.shape(saved[k]) != y[k].shape for k in y):
            raise vlmfit.VlmfitError(f"{checkpoint_path}: checkpoint does not match this "
                                     "problem's parameters")
        y = _to_jax(saved)
        done_steps = int(meta.get("step", 0))
        losses = list(meta.get("losses", []))
        times = list(meta.get("times", []))
        t0 -= times[-1] if times else 0.0
    problem.refresh(y, force=True)
    n_params = sum(int(np.size(v)) for v in y.values())
    n_res = int(jax.eval_shape(problem.residuals, y, problem.args).shape[0])
    asked, solver = solver, scalable_solver(solver, n_params)
    if solver != asked:
        log.info("%s: %d parameters; running %s (no dense P x P matrix)", asked, n_params,
                 solver)
    if check_memory:
        check_fit_memory(problem, solver, n_params, n_res,
                         colors_linear=colors_linear and not losses)
    if colors_linear and not losses:
        from ._colors import fit_colors_linear

        y, info = fit_colors_linear(problem, y)
        if info.get("gain") is not None:
            log.info("colour stage: the ridge pulls towards %.3f x the start colours",
                     info["gain"])
        y = _to_jax(y)
    first = float(problem.loss(y, problem.args))
    if not math.isfinite(first):
        raise vlmfit.VlmfitError("the loss of the start parameters is not finite")
    if not losses:
        losses, times = [first], [time.perf_counter() - t0]
    best_y, best_loss = y, first
    start_loss = losses[0]
    status, message = "max_steps", f"stopped at the step budget ({max_steps})"
    solvers_run, fell_back = [], False
    stage = solver

    def save(step):
        if checkpoint_path:
            save_checkpoint(checkpoint_path, {k: np.asarray(v) for k, v in best_y.items()},
                            {"step": step, "losses": losses, "times": times,
                             "best_loss": best_loss, "solvers": solvers_run})

    step = done_steps
    notes = []
    try:
        while step < max_steps:
            choice = make_solver(stage, rtol=tol, atol=tol * 1e-2,
                                 learning_rate=learning_rate,
                                 jacobian_entries=n_params * n_res)
            init, step_fn, loss_fn, statics = _jitted(problem, choice)
            solvers_run.append(stage)
            dyn, static = init(y, problem.args)
            statics.setdefault("static", _Static(static))
            failed = None
            status, message = "max_steps", f"{stage}: stopped at the step budget ({max_steps})"
            while step < max_steps:
                y_new, dyn, done, result, finite = step_fn(y, dyn, problem.args)
                step += 1
                loss = float(loss_fn(y_new, problem.args))
                if not (bool(finite) and math.isfinite(loss)):
                    what = "loss" if bool(finite) else "parameters"
                    failed = ("nonfinite", f"{stage}: non-finite {what} at step {step} "
                                           "(step too large or a degenerate VLM); kept the "
                                           "best finite parameters")
                    break
                if loss > divergence * best_loss:
                    failed = ("failed", f"{stage}: diverged at step {step} (loss {loss:.4g} "
                                        f"is {loss / best_loss:.0f} x the best, "
                                        f"{best_loss:.4g}); kept the best parameters")
                    break
                y = y_new
                losses.append(loss)
                times.append(time.perf_counter() - t0)
                if loss < best_loss:
                    best_y, best_loss = y, loss
                if callback is not None:
                    callback(FitProgress(step, loss, best_loss, stage, times[-1], y))
                if checkpoint_path and step % max(checkpoint_every, 1) == 0:
                    save(step)
                if result != optx.RESULTS.successful:
                    cause = str(optx.RESULTS[result]).strip().split("\n")[0]
                    failed = ("failed", f"{stage}: solver failed at step {step}: {cause}")
                    break
                if bool(done):
                    status, message = "converged", (f"{stage}: converged at step {step} "
                                                    f"(tolerance {tol:g})")
                    break
                if problem.tick(y):  # visibility / grid changed: restart the solver state
                    dyn, _ = init(y, problem.args)
            if failed is None:
                break
            status, message = failed
            log.warning(message)
            notes.append(message)
            if fallback and stage != fallback and step < max_steps:
                stage, fell_back = fallback, True
                y = best_y
                problem.refresh(y, force=True)
                continue
            break
        if fell_back and notes and notes[-1] != message:
            message = "; ".join(notes + [message])
        elif len(notes) > 1:
            message = "; ".join(notes)
    except KeyboardInterrupt:
        save(step)
        vlm = problem.param.numpy_vlm(best_y).with_model(problem.model)
        if vlm_path:
            vlmfit.save_vlm(vlm.validate("fitted VLM"), vlm_path)
        raise
    save(step)
    vlm = problem.param.numpy_vlm(best_y).with_model(problem.model).validate("fitted VLM")
    if vlm_path:
        vlmfit.save_vlm(vlm, vlm_path)
    return FitResult(params=best_y, vlm=vlm, losses=losses, times=times, status=status,
                     message=message, solvers=solvers_run, fell_back=fell_back, steps=step,
                     start_loss=start_loss, best_loss=best_loss,
                     wall_time=time.perf_counter() - t0)
