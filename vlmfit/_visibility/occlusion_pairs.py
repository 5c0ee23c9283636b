"""Which receiver-face pairs deserve a full occlusion estimate.

A 2,000-face VLM of a level has faces metres across, whose occlusion is estimated from a
lattice of up to 64 rays per receiver-face pair (:meth:`vlmfit.ShadingModel.
occlusion_orders`); cast for every pair of every pixel, that is hundreds of millions of
rays per image. Most pairs matter little to a receiver: its unoccluded irradiance is
`sum_t L_t F_t`, and a few faces carry most of the form-factor sum.

:func:`split_pairs` ranks each receiver's pairs by their unoccluded form factor `F` (the
clipped form factor that shading multiplies by the occlusion) and splits them into:

- **full**: the largest pairs, until their sum reaches `keep` of the receiver's total:
  these get the model's full estimator;
- **tail**: the other pairs with `F > 0`: one ray each (a cheap estimate in `[0, 1]`,
  whose error in the image is bounded by `(1 - keep)` of the receiver's unoccluded
  form-factor sum times the brightest face's radiance);
- pairs with `F = 0` (behind the face's plane, or the face below the receiver's
  horizon) need no ray at all: whatever their occlusion, they add nothing.
"""

from __future__ import annotations

import numpy as np

PAIRS_PER_BLOCK = 1 << 20  # receiver-face pairs whose form factors are computed at once


def pair_form_factors(points, normals, triangles, faces, rows_per_call: int):
    """`(N, K)` float32 unoccluded form factors of receivers `points, normals (N, 3)`
    against faces `faces (N, K)` of `triangles (T, 3, 3)` (entries outside `[0, T)`: 0).

    Evaluated `rows_per_call` rows at a time (the last call padded, so one compiled
    kernel serves every call)."""
    from vlmfit._formfactor.form_factor import form_factor_pairs

    p = np.asarray(points, np.float32)
    nrm = np.asarray(normals, np.float32)
    tri = np.asarray(triangles, np.float32)
    n, k = faces.shape
    valid = (faces >= 0) & (faces < len(tri))
    fs = np.where(valid, faces, 0)
    out = np.zeros((n, k), np.float32)
    if n == 0 or k == 0 or len(tri) == 0:
        return out
    rows = max(1, min(rows_per_call, n))
    for a in range(0, n, rows):
        b = min(a + rows, n)
        idx = np.arange(a, a + rows).clip(max=n - 1)  # pad with the last row
        pp = np.broadcast_to(p[idx][:, None], (rows, k, 3))
        nn = np.broadcast_to(nrm[idx][:, None], (rows, k, 3))
        f = np.asarray(form_factor_pairs(pp, nn, tri[fs[idx]]))
        out[a:b] = f[:b - a]
    return np.where(valid, out, 0.0).astype(np.float32)


def split_pairs(ff, keep: float):
    """Rank each row's pairs by form factor and split them (see the module docstring).

    **Arguments:** `ff (N, K)` float form factors (>= 0); `keep` in `(0, 1]`.

    **Returns:** `(order, n_full, n_positive)`: `order (N, K)` int, each row's columns by
    decreasing form factor; `n_full (N,)`: how many of the first columns of `order` are
    *full* pairs (the fewest whose sum reaches `keep` of the row's total, 0 for a row
    whose total is 0); `n_positive (N,)`: how many have `F > 0` (the *tail* is columns
    `n_full .. n_positive - 1` of `order`)."""
    ff = np.asarray(ff, np.float64)
    order = np.argsort(-ff, axis=1, kind="stable")
    srt = np.take_along_axis(ff, order, axis=1)
    cum = np.cumsum(srt, axis=1)
    total = cum[:, -1:] if ff.shape[1] else np.zeros((ff.shape[0], 1))
    n_pos = (srt > 0).sum(axis=1)
    n_full = np.minimum((cum < keep * total).sum(axis=1) + 1, n_pos)
    return order, n_full, n_pos


def columns(order, start, stop):
    """`(cols (N, W), ok (N, W))`: for each row `r`, the entries `order[r, start[r]:
    stop[r]]` left-aligned (W = the widest row), `ok` marking the real ones."""
    n = order.shape[0]
    width = int(np.max(stop - start, initial=0))
    j = start[:, None] + np.arange(width)[None]
    ok = j < stop[:, None]
    cols = np.take_along_axis(order, np.minimum(j, max(order.shape[1] - 1, 0)), axis=1) \
        if width and order.shape[1] else np.zeros((n, width), np.int64)
    return cols, ok
