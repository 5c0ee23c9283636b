"""An independent reference for the grid's exact candidate test."""

from __future__ import annotations

import numpy as np


def qp_dist2(c, n, lo, hi):
    """Independent truth: min |x - c|^2 over the box and the half space (scipy SLSQP);
    None when the box lies behind the plane."""
    from scipy.optimize import minimize

    corners = np.array([[hi[a] if (k >> a) & 1 else lo[a] for a in range(3)] for k in range(8)])
    if ((corners - c) @ n).max() < 0:
        return None
    best = None
    for x0 in [np.clip(c, lo, hi), 0.5 * (lo + hi), corners[np.argmax((corners - c) @ n)]]:
        res = minimize(lambda x: np.sum((x - c) ** 2), x0, jac=lambda x: 2 * (x - c),
                       bounds=list(zip(lo, hi)), method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda x: (x - c) @ n,
                                     "jac": lambda x: n}], options={"ftol": 1e-14,
                                                                     "maxiter": 200})
        if res.success and (res.x - c) @ n >= -1e-9:
            best = res.fun if best is None else min(best, res.fun)
    return best
