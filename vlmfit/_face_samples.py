"""Sample points on VLM faces: the quadrature of phase 1 and the targets of indirect
shadow rays.

A face `(a, b, c)` is split into `m^2` congruent sub-triangles (a lattice of order `m`);
its samples are their centroids, each of weight `1 / m^2`. In barycentric coordinates
`(u, v, w)` (point `u a + v b + w c`), for `i, j >= 0`, `i + j <= m - 1`:

- the "upward" sub-triangle `((i + 1/3) / m, (j + 1/3) / m)`,
- and, where `i + j <= m - 2`, the "downward" one `((i + 2/3) / m, (j + 2/3) / m)`,

in that order (`w = 1 - u - v`). Order 1 is the centroid alone (the seed's phase 1).
The rule integrates linear functions exactly and converges like `h^2` for smooth
integrands (`h` = the sub-triangle size).

A VLM face stands 1 cm or so *behind* the real surface it represents (seed 3.4), so rays
that must leave from (or arrive at) the lit surface use the **surface points**: for each
sample `q` with face normal `n`, the hit of the ray `q + t n` on a scene face of the same
object id within `max_offset`, lifted by `eps` along `n` (`q + eps n` where there is no
such hit). The GL renderer receives exactly these points (computed here, on the CPU).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from ._errors import VlmfitError

SHADOW_EPS = 1e-4  # metres: the lift of every shadow ray's start (vlmfit._visibility too)
MAX_ORDER = 8


@functools.cache
def sample_barycentrics(order: int) -> np.ndarray:
    """`(order^2, 3)` float32 barycentric coordinates `(u, v, w)` of the lattice samples
    (see the module docstring); equal weights `1 / order^2`."""
    m = int(order)
    if m < 1 or m > MAX_ORDER or m != order:
        raise VlmfitError(f"quadrature order must be an integer in 1..{MAX_ORDER}, got {order}")
    pts = []
    for i in range(m):
        for j in range(m - i):
            pts.append(((i + 1 / 3) / m, (j + 1 / 3) / m))
            if i + j <= m - 2:
                pts.append(((i + 2 / 3) / m, (j + 2 / 3) / m))
    b = np.asarray(pts, np.float64)
    out = np.stack([b[:, 0], b[:, 1], 1.0 - b[:, 0] - b[:, 1]], 1).astype(np.float32)
    out.setflags(write=False)
    return out


def sample_points(triangles, order: int = 1):
    """`(T, S, 3)` sample positions (`S = order^2`) of `triangles (T, 3, 3)`; a JAX
    function of the vertices (differentiable), float32 metres."""
    b = jnp.asarray(sample_barycentrics(order))
    return jnp.einsum("sv,tvk->tsk", b, jnp.asarray(triangles))


def surface_points(scene, vlm, order: int = 1, max_offset: float = 0.05,
                   eps: float = SHADOW_EPS) -> np.ndarray:
    """`(T, S, 3)` float64: the real surface point in front of each sample of each VLM
    face (same object id, any object for a merged face's id -1, within `max_offset`
    metres along the face normal), lifted by `eps`; the sample lifted by `eps` where no
    such surface is found."""
    q = np.asarray(sample_points(vlm.triangles, order), np.float64)
    t_faces, s = q.shape[:2]
    n = np.repeat(np.asarray(vlm.normals, np.float64), s, axis=0)
    ids = np.repeat(np.asarray(vlm.ids), s)
    c = q.reshape(-1, 3)
    if c.shape[0] == 0:
        return q
    t, prim = scene.ray_caster.intersect(c - 1e-6 * n, n)
    own = (prim >= 0) & (t <= max_offset)
    own &= (scene.ids[np.maximum(prim, 0)] == ids) | (ids == -1)  # -1: merged, any object
    t_own = np.where(own, t, 1e-6)  # t is inf for misses: keep inf * 0 out
    start = np.where(own[:, None], c + (t_own[:, None] - 1e-6) * n, c)
    return (start + eps * n).reshape(t_faces, s, 3)
