"""The exact colours-only stage: for fixed geometry the VLM image is linear in the face
colours, so the data term plus the colour priors (ridge towards the start colours,
neighbour smoothness) is a bounded linear least-squares problem per colour channel,
solved with `scipy.optimize.lsq_linear` under `colors >= 0`."""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear


def fit_colors_linear(problem, params, ridge: float | None = None, max_color: float = np.inf):
    """Best non-negative colours for the current geometry (and visibility).

    **Arguments:**

    - `problem`: the :class:`FitProblem` (its colours must not be frozen).
    - `params`: current parameters (geometry is kept).
    - `ridge`: weight of the pull towards the start colours (default: the problem's
      `priors.ridge`); the problem's smoothness weight is used as is.
    - `max_color`: optional upper bound.

    **Returns:** `(params, info)`: parameters with the new raw colours, and a dict with
    the data loss before/after and the solver status per channel.
    """
    from ._params import inverse_softplus

    param = problem.param
    if not param.colors:
        return params, {"skipped": "colours are frozen"}
    ridge = problem.priors.ridge if ridge is None else float(ridge)
    smooth = problem.priors.smooth
    a, b = problem.color_design(params)  # (n, 3, T), (n, 3)
    c0 = np.asarray(param.start.colors, np.float64)
    free = np.asarray(param._face_free)
    cur = np.asarray(param.face_colors(params), np.float64)
    pairs = np.asarray(problem._pairs)
    t = c0.shape[0]
    out = cur.copy()
    status = []
    for c in range(3):
        ac = a[:, c, :].astype(np.float64)
        rows, rhs = [ac[:, free]], [b[:, c] - ac[:, ~free] @ c0[~free, c]]
        if ridge > 0:
            rows.append(np.sqrt(ridge) * np.eye(t)[free][:, free])
            rhs.append(np.sqrt(ridge) * c0[free, c])
        if smooth > 0 and len(pairs):
            d = np.zeros((len(pairs), t))
            d[np.arange(len(pairs)), pairs[:, 0]] = 1.0
            d[np.arange(len(pairs)), pairs[:, 1]] = -1.0
            rows.append(np.sqrt(smooth) * d[:, free])
            rhs.append(-np.sqrt(smooth) * d[:, ~free] @ c0[~free, c])
        res = lsq_linear(np.concatenate(rows), np.concatenate(rhs), bounds=(0.0, max_color),
                         method="bvls" if free.sum() <= 400 else "trf")
        out[free, c] = res.x
        status.append(int(res.status))
    new = dict(params)
    new["colors"] = np.asarray(inverse_softplus(out))
    import jax.numpy as jnp

    new["colors"] = jnp.asarray(new["colors"])
    return new, {"status": status}
