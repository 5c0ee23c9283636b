"""Memory preflight of a fit: estimate the bytes a fit needs before it starts, and refuse
with one line when they exceed what the machine has.

The estimate adds the parts that grow with the problem (all float32):

- **pairs** (receiver x face form factors): `N x T` pairs without a grid, `N x K` with a
  grid of capacity `K`; a step's loss and gradient keep the form factors, their 9
  coordinate derivatives and the transposed tangents, :data:`BYTES_PER_PAIR` each
  (calibrated on XLA CPU with `compiled.memory_analysis()`, see `tests/test_optim.py`);
  the indirect-shadow factors add 4 bytes per pair; refreshing them casts the pairs' rays
  (origins, directions, lengths in float64) in batches, not all at once;
- **the solver's state**: `bfgs` a dense `P x P` inverse Hessian and the temporaries of its
  rank-two update (:data:`BFGS_MATRICES` matrices), `lbfgs` `2 x history + 8` vectors of
  `P`, `lm`/`gn` the dense Jacobian `R x P` and `P x P` normal equations (matrix-free
  `gn-cg`: a few vectors), `adam` 4 vectors; building the dense Jacobian pushes all `P`
  tangents through the pairs at once (forward mode), :data:`JACOBIAN_BYTES_PER_PAIR`
  per parameter and pair (for 6,000 parameters and 384,000 pairs that is 28 GB: two
  Sponza LM fits of that size were killed by the kernel before this term existed);
- **the exact colour stage**: the design `N x 3 x T` in float32, and per channel its dense
  float64 copy and its sparse CSR copy (20 bytes per entry).

Available memory: :func:`vlmfit.internal.available_memory`, the smaller of `MemAvailable` in
`/proc/meminfo` and the cgroup limit less its usage (`/sys/fs/cgroup/memory.max`);
`VLMFIT_MEMORY_LIMIT` (bytes, or with a `K`/`M`/`G` suffix) overrides both.
"""

from __future__ import annotations

import dataclasses

from vlmfit import VlmfitError
from vlmfit.internal import available_memory as available_memory

from ._solvers import DENSE_JACOBIAN_LIMIT, LBFGS_HISTORY

BYTES_PER_PAIR = 96
# forward-mode Jacobian of the residuals, per parameter and pair: XLA's compiled memory
# analysis of `jax.jacfwd(residuals)` gives 9.8-9.9 B on a Cornell problem (seed and
# shadowed models); see tests/test_fit_scale.py
JACOBIAN_BYTES_PER_PAIR = 12
OCCLUSION_BYTES_PER_PAIR = 4
BFGS_MATRICES = 4
# the process itself: JAX, XLA's compiled kernels, the scene and its ray caster (a Sponza
# generate at 2,000 faces peaked at 1.56 GiB resident with 0.2 GiB of pairs)
BASE_BYTES = 3 << 29  # 1.5 GiB
# refuse when the estimate exceeds this fraction of the available memory
HEADROOM = 0.85


@dataclasses.dataclass(frozen=True)
class MemoryEstimate:
    """Estimated bytes of a fit, by part (see the module docstring), and its sizes:
    `receivers` N, `faces` T, `pairs` (N x T, or N x K with a grid), `params` P,
    `residuals` R."""

    receivers: int
    faces: int
    pairs: int
    params: int
    residuals: int
    pairs_bytes: int
    solver_bytes: int
    colors_bytes: int
    base_bytes: int = BASE_BYTES

    @property
    def total(self) -> int:
        """Peak bytes: the base plus the larger of the colour stage and a solver step
        (the colour stage's arrays are freed before the solver starts)."""
        return self.base_bytes + max(self.colors_bytes, self.pairs_bytes + self.solver_bytes)

    def largest(self) -> str:
        """The part that dominates, in words."""
        parts = {"receiver x face pairs": self.pairs_bytes, "solver state": self.solver_bytes,
                 "colour stage": self.colors_bytes}
        return max(parts, key=parts.get)


def gib(n: float) -> str:
    """`n` bytes as GiB with one decimal (`"2.3 GiB"`)."""
    return f"{n / 2**30:.1f} GiB"


def _dense_jacobian(solver: str, params: int, residuals: int) -> bool:
    """Whether `solver` materialises the `R x P` Jacobian (`lm`, dense `gn`)."""
    return solver == "lm" or (solver == "gn" and params * residuals <= DENSE_JACOBIAN_LIMIT)


def solver_bytes(solver: str, params: int, residuals: int) -> int:
    """Bytes of a solver's state and per-step temporaries for `params` parameters and
    `residuals` residuals (float32)."""
    p, r = int(params), int(residuals)
    if solver == "bfgs":
        return 4 * BFGS_MATRICES * p * p
    if solver == "lbfgs":
        return 4 * (2 * LBFGS_HISTORY + 8) * p
    if solver == "adam":
        return 4 * 6 * p
    if solver == "gn-cg" or (solver == "gn" and p * r > DENSE_JACOBIAN_LIMIT):
        return 4 * (3 * r + 8 * p)
    # lm, dense gn: the Jacobian (and a copy), the normal equations and their factor
    return 4 * (2 * r * p + 3 * p * p)


def estimate_fit_bytes(receivers: int, faces: int, params: int, residuals: int,
                       solver: str, indirect_shadows: bool = True, colors_linear: bool = True,
                       capacity: int | None = None) -> MemoryEstimate:
    """A :class:`MemoryEstimate` from the sizes: `receivers` N (pixels over all views),
    `faces` T, `params` P, `residuals` R, the `solver`'s name, whether the model has
    indirect shadows, whether the exact colour stage runs, and the grid's `capacity`
    (`None`: no grid)."""
    n, t = int(receivers), int(faces)
    pairs = n * (t if capacity is None else min(t, int(capacity)))
    per_pair = BYTES_PER_PAIR + (OCCLUSION_BYTES_PER_PAIR if indirect_shadows else 0)
    colors = n * t * (3 * 4 + 8 + 20) if colors_linear else 0
    state = solver_bytes(solver, params, residuals)
    if _dense_jacobian(solver, int(params), int(residuals)):
        state += JACOBIAN_BYTES_PER_PAIR * int(params) * pairs
    return MemoryEstimate(n, t, pairs, int(params), int(residuals), pairs * per_pair,
                          state, colors)


def fit_memory_estimate(problem, solver: str, num_params: int, num_residuals: int,
                        colors_linear: bool = True) -> MemoryEstimate:
    """:func:`estimate_fit_bytes` for fitting `problem` (an :class:`optim.FitProblem`)
    with `solver`."""
    grid = getattr(problem, "grid", None)
    return estimate_fit_bytes(
        int(problem.data.target.shape[0]), int(problem.param.start.num_faces), num_params,
        num_residuals, solver, problem.model.indirect_shadows,
        colors_linear and problem.param.colors,
        None if grid is None else int(grid.capacity))


def check_memory(est: MemoryEstimate, available: int | None = None) -> MemoryEstimate:
    """Raise a one-line :class:`VlmfitError` if `est.total` exceeds :data:`HEADROOM` of
    the available memory (`available` bytes; default :func:`available_memory`), naming
    the size and what to change; else return `est`."""
    avail = available_memory() if available is None else available
    if avail is None or est.total <= HEADROOM * avail:
        return est
    hint = {"receiver x face pairs": "fewer faces (--budget), fewer pixels per view "
                                     "(--pixels) or fewer views",
            "solver state": "--solver lbfgs (no P x P matrix, no dense Jacobian)",
            "colour stage": "fewer faces or pixels, or --no-linear"}[est.largest()]
    raise VlmfitError(
        f"this fit needs about {gib(est.total)} ({est.receivers:,} receivers x "
        f"{est.faces:,} faces, {est.params:,} parameters; mostly {est.largest()}) but "
        f"{gib(avail)} is available: use {hint}")


def check_fit_memory(problem, solver: str, num_params: int, num_residuals: int,
                     colors_linear: bool = True, available: int | None = None):
    """:func:`check_memory` of :func:`fit_memory_estimate`."""
    return check_memory(fit_memory_estimate(problem, solver, num_params, num_residuals,
                                            colors_linear), available)
