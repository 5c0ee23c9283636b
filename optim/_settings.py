"""How a fit is set up: :class:`FitSettings` (the solver, what moves, the residual, the
priors, the model), artist targets, the memory preflight of a generation, the held-out
references' samples and the budgets a tolerance search walks. The workflows that run a fit
into an output folder are the application's (:mod:`app`)."""

from __future__ import annotations

import dataclasses

import vlmfit
from vlmfit import VlmfitError

from ._evaluate import DEFAULT_MODEL
from ._memory import check_memory, estimate_fit_bytes
from ._priors import Priors
from ._solvers import SOLVERS, scalable_solver

# the budgets `run_generate` walks (below the largest) when it searches for a tolerance
SEARCH_BUDGETS = (8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512)


@dataclasses.dataclass(frozen=True)
class FitSettings:
    """How a workflow fits: the solver and its budget, what moves, the residual and
    the priors (the `vlmfit fit` / `vlmfit generate` options of the same names).

    `positions`: `"free"`, `"normal"` or `"frozen"`; `pixels`: random pixels per view in
    the residual; `relative`: divide residuals by `target + eps`; `colors_linear`: the
    exact bounded linear colour stage first; `spp`: reference samples per pixel;
    `fallback`: solver after a failure (`None`: stop); `model`: the shading model;
    `free_objects`: object ids whose faces alone move (empty: all; `vlmfit fit --objects`);
    `distributed`: split the receivers over all devices of all processes
    (:func:`optim.sharded_fit_problem`; process 0 writes the outputs)."""

    solver: str = "bfgs"
    steps: int = 100
    tol: float = 1e-5
    positions: str = "free"
    pixels: int = 256
    relative: bool = False
    colors_linear: bool = True
    priors: Priors = Priors()
    spp: int = 256
    learning_rate: float = 0.01
    fallback: str | None = "adam"
    checkpoint_every: int = 10
    resume: bool = False
    seed: int = 0
    model: object = DEFAULT_MODEL
    free_objects: tuple = ()
    distributed: bool = False

    def __post_init__(self):
        if self.solver not in SOLVERS:
            raise VlmfitError(f"unknown solver {self.solver!r}; choose one of "
                              f"{', '.join(SOLVERS)}")
        if self.fallback is not None and self.fallback not in SOLVERS:
            raise VlmfitError(f"the fallback solver must be one of {', '.join(SOLVERS)} or "
                              f"None, got {self.fallback!r}")


def load_targets(views, targets, masks=None, exposures=None):
    """Artist targets for `views`: `(images, weights)` from the image paths `targets`
    and optional mask paths `masks` (one per target; see :func:`vlmfit.load_target`);
    `exposures`: per target, the paint exposure of a painted PNG (`paint.json`)."""
    if masks and not targets:
        raise VlmfitError("masks need target images")
    if len(targets) != len(views):
        raise VlmfitError(f"{len(targets)} target images for {len(views)} views")
    masks = masks or [None] * len(views)
    if len(masks) != len(views):
        raise VlmfitError(f"{len(masks)} mask images for {len(views)} targets")
    images, weights = [], []
    for v, t, m, e in zip(views, targets, masks, exposures or [None] * len(views)):
        img, w = vlmfit.load_target(t, v.camera, m, exposure=e)
        images.append(img)
        weights.append(None if m is None else w)
    return images, weights


def preflight_generate(views, budget: int, settings: FitSettings, available=None):
    """Before any reference is rendered: the :class:`optim.MemoryEstimate` of fitting a
    `budget`-face VLM to `views` with `settings` (receivers: `settings.pixels` per view
    at most; parameters: free vertices bounded by `3 x budget`), or a one-line
    :class:`VlmfitError` if it exceeds the available memory (:func:`optim.check_memory`).
    The fit checks again with the exact sizes."""
    n = sum(min(settings.pixels, v.camera.width * v.camera.height) for v in views)
    t = int(budget)
    verts = 0 if settings.positions == "frozen" else 3 * t
    params = 3 * verts + 3 * t
    model = vlmfit.shading_model(settings.model)
    est = estimate_fit_bytes(n, t, params, 3 * n + 12 * t,
                             scalable_solver(settings.solver, params),
                             model.indirect_shadows, settings.colors_linear)
    return check_memory(est, available)


def heldout_samples(spp: int, heldout_spp: int | None = None) -> int:
    """Samples per pixel of `vlmfit generate`'s held-out references: `heldout_spp` when
    given, else the larger of the training references' `spp` and 1,024 (the held-out
    references' noise is part of the error they measure)."""
    return max(int(spp), 1024) if heldout_spp is None else int(heldout_spp)


