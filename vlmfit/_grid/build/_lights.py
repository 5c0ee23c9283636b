"""The builders' per-face light parameters: numpy arrays for the host, and the device's
structure of arrays with a null light for padding."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from vlmfit._errors import VlmfitError


def light_params(vlm, range_: float, radiance=None):
    """Per-face arrays used by the builders, as float32 numpy.

    Returns a dict with `c (T,3)`, `n (T,3)`, `R (T,)` (active radius, -1 for faces that
    are never candidates), `r (T,)`, `A (T,)`, `w (T,)` (priority weight)."""
    # numpy (float32) rather than the VLM's JAX properties: no eager dispatch per op,
    # which costs more than the arithmetic for per-frame rebuilds
    tri = np.asarray(vlm.vertices, np.float32)[np.asarray(vlm.faces)]
    c = tri.mean(axis=1)
    r = np.sqrt(((tri - c[:, None, :]) ** 2).sum(-1)).max(axis=1).astype(np.float32)
    sn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # 2 area x unit normal
    n2 = (sn * sn).sum(-1)
    ok = n2 > 1e-30
    norm = np.sqrt(np.where(ok, n2, 1.0)).astype(np.float32)
    n = np.where(ok[:, None], sn / norm[:, None], 0.0).astype(np.float32)
    area = np.where(ok, 0.5 * norm, 0.0).astype(np.float32)
    weight = np.asarray(vlm.colors if radiance is None else radiance, np.float32)
    if weight.shape != (tri.shape[0], 3):
        raise VlmfitError(f"build_grid: radiance must be ({tri.shape[0]}, 3), got "
                          f"{weight.shape}")
    w = np.maximum(weight.max(axis=1), 0.0).astype(np.float32)
    valid = (area > 0) & (r > 0) & np.isfinite(c).all(1)
    big_r = np.where(valid, np.float32(range_) * r, np.float32(-1.0)).astype(np.float32)
    return dict(c=c, n=n, R=big_r, r=r, A=area, w=w)


_SOA = ("c0", "c1", "c2", "n0", "n1", "n2", "R", "w", "A", "r")


def device_params(params):
    """The light parameters on the device as 1-D arrays (structure of arrays: XLA CPU
    gathers scalars from 1-D arrays several times faster than rows of `(T, 3)` ones),
    with a null light (index `T`, `R = -1`: never a candidate) appended for padding."""
    cols = {}
    for a in range(3):
        cols[f"c{a}"] = params["c"][:, a]
        cols[f"n{a}"] = params["n"][:, a]
    for key in ("R", "w", "A", "r"):
        cols[key] = params[key]
    return {key: jnp.asarray(np.append(np.asarray(v, np.float32),
                                       np.float32(-1.0 if key == "R" else 0.0)))
            for key, v in cols.items()}


def gather(p, idx, expand=lambda x: x):
    """`(c, n, R, w, A, r)` of lights `idx` from :func:`device_params` (3-tuples for
    `c`, `n`), each passed through `expand` (e.g. to add broadcast axes)."""
    g = {key: expand(p[key][idx]) for key in _SOA}
    return ((g["c0"], g["c1"], g["c2"]), (g["n0"], g["n1"], g["n2"]), g["R"], g["w"], g["A"],
            g["r"])
