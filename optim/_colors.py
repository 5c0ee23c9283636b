"""The exact colours-only stage: for fixed geometry the VLM image is linear in the face
colours, so the data term plus the colour priors (ridge towards the start colours,
neighbour smoothness) is a bounded linear least-squares problem per colour channel,
solved with `scipy.optimize.lsq_linear` under `colors >= 0`.

The priors' rows are sparse (one entry per face for the ridge, two per neighbour pair
for the smoothness), so the system is a sparse matrix of `N + T + pairs` rows: nothing
`T x T` is built. Up to :data:`BVLS_MAX_FACES` free faces it is solved exactly by
bounded-variable least squares (an active-set method on a dense copy); above, by
scipy's trust-region reflective method with LSMR inner solves on the sparse matrix,
whose memory is that of the matrix (`8 (N + 3 T) T`-ish bytes for a dense data block).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import lsq_linear

# up to this many free faces the bounded problem is solved by BVLS on a dense matrix
BVLS_MAX_FACES = 400


def color_system(a, b, c0, free, pairs, ridge: float, smooth: float):
    """The bounded least-squares system of one channel: `(M, rhs)` with `M` a sparse
    CSR matrix `(N + F + P, F)` over the `F` free faces and `rhs` its right side.

    `a (N, T)`: the channel's data design (weighted), `b (N,)` its weighted target,
    `c0 (T,)`: start colours (the ridge's pull, and the fixed faces' colours),
    `free (T,)` bool, `pairs (P, 2)` int: neighbour faces, `ridge`, `smooth`: weights."""
    a = np.asarray(a, np.float64)
    t = len(c0)
    fidx = np.flatnonzero(free)
    rows = [sp.csr_matrix(a[:, free])]
    rhs = [b - a[:, ~free] @ c0[~free]]
    if ridge > 0:
        rows.append(np.sqrt(ridge) * sp.identity(len(fidx), format="csr"))
        rhs.append(np.sqrt(ridge) * c0[free])
    if smooth > 0 and len(pairs):
        pairs = np.asarray(pairs)
        k = len(pairs)
        d = sp.csr_matrix((np.r_[np.ones(k), -np.ones(k)],
                           (np.r_[np.arange(k), np.arange(k)], np.r_[pairs[:, 0], pairs[:, 1]])),
                          shape=(k, t))
        rows.append(np.sqrt(smooth) * d[:, fidx])
        rhs.append(-np.sqrt(smooth) * (d[:, ~free] @ c0[~free]))
    return sp.vstack(rows, format="csr"), np.concatenate(rhs)


def solve_bounded(m, rhs, max_color: float = np.inf, tol: float = 1e-10):
    """`argmin |m x - rhs|^2` subject to `0 <= x <= max_color` (`m` sparse): BVLS on a
    dense copy for up to :data:`BVLS_MAX_FACES` columns, else trust-region reflective
    with LSMR. Returns scipy's `OptimizeResult`."""
    if m.shape[1] <= BVLS_MAX_FACES:
        return lsq_linear(m.toarray(), rhs, bounds=(0.0, max_color), method="bvls")
    return lsq_linear(m, rhs, bounds=(0.0, max_color), method="trf", lsq_solver="lsmr",
                      tol=tol, max_iter=200)


def bounded_colors(a, b, anchor, free, pairs, ridge: float, smooth: float,
                   max_color: float = np.inf):
    """The free faces' colours `(F, 3)` minimising the data term plus the priors, per
    channel (:func:`color_system`, :func:`solve_bounded`), clipped to `[0, max_color]`,
    and the solver's status per channel. `a (N, 3, T)`, `b (N, 3)`: the weighted design
    and target; `anchor (T, 3)`: the ridge's pull and the fixed faces' colours."""
    x, status = [], []
    for c in range(3):
        m, rhs = color_system(a[:, c, :], b[:, c], anchor[:, c], free, pairs, ridge, smooth)
        res = solve_bounded(m, rhs, max_color)
        x.append(np.clip(res.x, 0.0, max_color))
        status.append(int(res.status))
    return np.stack(x, 1), status


def start_gain(a, b, c0, free) -> float:
    """The least-squares scale `g >= 0` of the free faces' start colours: `argmin_g
    |A (g c0_free + c0_fixed) - b|^2` over all channels (`a (N, 3, T)`, `b (N, 3)`, `c0
    (T, 3)`, `free (T,)` bool; 1 where the start predicts nothing)."""
    a = np.asarray(a, np.float64)
    pf = np.einsum("nct,tc->nc", a[:, :, free], c0[free])
    px = np.einsum("nct,tc->nc", a[:, :, ~free], c0[~free])
    den = float(np.sum(pf * pf))
    if not den > 0:
        return 1.0
    return max(float(np.sum(pf * (np.asarray(b, np.float64) - px))) / den, 0.0)


def fit_colors_linear(problem, params, ridge: float | None = None, max_color: float = np.inf):
    """Best non-negative colours for the current geometry (and visibility).

    **Arguments:**

    - `problem`: the :class:`FitProblem` (its colours must not be frozen).
    - `params`: current parameters (geometry is kept).
    - `ridge`: weight of the pull towards the start colours (default: the problem's
      `priors.ridge`); the problem's smoothness weight is used as is.
    - `max_color`: optional upper bound.

    **Returns:** `(params, info)`: parameters with the new raw colours, and a dict with
    the solver status per channel (`status`) and the method (`method`).
    """
    import jax.numpy as jnp

    from ._params import inverse_softplus

    param = problem.param
    if not param.colors:
        return params, {"skipped": "colours are frozen"}
    ridge = problem.priors.ridge if ridge is None else float(ridge)
    smooth = problem.priors.smooth
    a, b = problem.color_design(params)  # (n, 3, T), (n, 3)
    c0 = np.asarray(param.start.colors, np.float64)
    free = np.asarray(param._face_free)
    gain = None
    if problem.priors.ridge_gain and ridge > 0:
        gain = start_gain(a, b, c0, free)
        c0 = np.where(free[:, None], gain * c0, c0)
        problem.ridge_anchor = jnp.asarray(c0, jnp.float32)
    cur = np.asarray(param.face_colors(params), np.float64)
    pairs = np.asarray(problem._pairs)
    out = cur.copy()
    out[free], status = bounded_colors(a, b, c0, free, pairs, ridge, smooth, max_color)
    new = dict(params)
    new["colors"] = jnp.asarray(np.asarray(inverse_softplus(out)))
    method = "bvls" if free.sum() <= BVLS_MAX_FACES else "trf-lsmr"
    return new, {"status": status, "method": method, "gain": gain}
