"""The solvers a fit can use, by name.

| name    | optimistix solver                                     | problem         |
|---------|-------------------------------------------------------|-----------------|
| `lm`    | `LevenbergMarquardt`, Cholesky on the normal equations| least squares   |
| `gn`    | `GaussNewton`, dense SVD or matrix-free normal CG     | least squares   |
| `gn-cg` | `GaussNewton` with `lineax.Normal(lineax.CG)`         | least squares   |
| `bfgs`  | `BFGS` (backtracking line search), dense P x P inverse| minimise        |
| `lbfgs` | `LBFGS` (10 pairs of history, backtracking Armijo)    | minimise        |
| `adam`  | `OptaxMinimiser(optax.adam)`                          | minimise        |

`gn` switches to the matrix-free linear solve when the Jacobian would exceed
`dense_limit` entries (residuals x parameters).

`bfgs` keeps a dense inverse Hessian: `4 P^2` bytes and several temporaries of that size
per step, 2.3 GB at 24,000 parameters. :func:`scalable_solver` names the solver a fit
uses instead when `P` exceeds :data:`BFGS_MAX_PARAMS`: `lbfgs`, whose state is
`O(history x P)`.
"""

from __future__ import annotations

import dataclasses

import lineax as lx
import optax
import optimistix as optx

from vlmfit import VlmfitError

SOLVERS = ("lm", "gn", "gn-cg", "bfgs", "lbfgs", "adam")
DENSE_JACOBIAN_LIMIT = 20_000_000
# above this many parameters a `bfgs` fit runs `lbfgs` (the dense matrix alone would be
# 4 * 6000^2 bytes = 144 MB, and its rank-two updates cost O(P^2) time per step)
BFGS_MAX_PARAMS = 6000
LBFGS_HISTORY = 10


def scalable_solver(name: str, num_params: int) -> str:
    """The solver a fit of `num_params` parameters runs for the requested `name`:
    `lbfgs` in place of `bfgs` above :data:`BFGS_MAX_PARAMS`, else `name`."""
    return "lbfgs" if name == "bfgs" and num_params > BFGS_MAX_PARAMS else name


@dataclasses.dataclass(frozen=True)
class SolverChoice:
    """A constructed solver: `solver` (optimistix), `kind` ("least_squares" or
    "minimise"), `name`, and `matrix_free` (whether the linear solve is CG)."""

    name: str
    solver: object
    kind: str
    matrix_free: bool = False


def make_solver(name: str, rtol: float = 1e-5, atol: float = 1e-7,
                learning_rate: float = 0.01, jacobian_entries: int = 0,
                dense_limit: int = DENSE_JACOBIAN_LIMIT, cg_steps: int = 50) -> SolverChoice:
    """Build the solver called `name` (see the module table)."""
    if name == "lm":
        # Cholesky on the damped normal equations: an order of magnitude faster per step
        # than optimistix's default QR at our sizes (thousands of residuals, hundreds of
        # parameters), and the damping keeps J^T J + lambda I positive definite.
        return SolverChoice(name, optx.LevenbergMarquardt(
            rtol=rtol, atol=atol, linear_solver=lx.Normal(lx.Cholesky())), "least_squares")
    if name in ("gn", "gn-cg"):
        cg = name == "gn-cg" or jacobian_entries > dense_limit
        ls = (lx.Normal(lx.CG(rtol=1e-5, atol=1e-9, max_steps=cg_steps)) if cg
              else lx.AutoLinearSolver(well_posed=False))  # SVD: rank-deficient J is fine
        return SolverChoice(name, optx.GaussNewton(rtol=rtol, atol=atol, linear_solver=ls),
                            "least_squares", matrix_free=cg)
    if name == "bfgs":
        return SolverChoice(name, optx.BFGS(rtol=rtol, atol=atol), "minimise")
    if name == "lbfgs":
        return SolverChoice(name, optx.LBFGS(rtol=rtol, atol=atol,
                                             history_length=LBFGS_HISTORY), "minimise")
    if name == "adam":
        return SolverChoice(name, optx.OptaxMinimiser(optax.adam(learning_rate), rtol=rtol,
                                                      atol=atol), "minimise")
    raise VlmfitError(f"unknown solver {name!r}; choose one of {', '.join(SOLVERS)}")
