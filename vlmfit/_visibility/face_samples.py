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
such hit). Where none is found, :func:`surface_reach` lets the search go on, in front
and behind (a surface facing the same way), for merged faces that cut through bent
clusters. The GL renderer receives exactly these points (computed here, on the CPU).
"""

from __future__ import annotations

import contextlib
import functools

import jax.numpy as jnp
import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._vlm.vlm import MERGED_ID

SHADOW_EPS = 1e-4  # metres: the lift of every shadow ray's start (visibility.py too)
# metres: how far a sample that finds no surface within `max_offset` in front searches
# on, in front and behind (0: no further search); :func:`surface_reach` sets it for a
# block. 0.2 was chosen on the training view 0 of Sponza and Sibenik
# (experiments.merged_ladder: merged-VLM phase 1 against the bound 0.100 -> 0.087 and
# 0.172 -> 0.100; 0.5 was no better)
LIFT_REACH = 0.2
_reach = [LIFT_REACH]
MAX_ORDER = 8


@functools.cache
def sample_barycentrics(order: int) -> np.ndarray:
    """`(order^2, 3)` float32 barycentric coordinates `(u, v, w)` of the lattice samples
    (see the module docstring); equal weights `1 / order^2`."""
    m = int(order)
    if m < 1 or m > MAX_ORDER or m != order:
        raise VlmfitError(f"quadrature order must be an integer in 1..{MAX_ORDER}, got {order}")
    out = lattice_barycentrics(m).astype(np.float32)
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
    return _lift_to_surface(scene, c, n, ids, max_offset, eps).reshape(t_faces, s, 3)


def ragged_surface_points(scene, vlm, orders, max_offset: float = 0.05,
                          eps: float = SHADOW_EPS) -> np.ndarray:
    """`(S_total, 3)` float64: :func:`surface_points` for the per-face lattices of
    :func:`ragged_samples` (`orders (T,)`)."""
    face, bary = ragged_samples(orders)
    tri = np.asarray(vlm.triangles, np.float64)
    c = np.einsum("sv,svk->sk", bary, tri[face])
    if c.shape[0] == 0:
        return c
    n = np.asarray(vlm.normals, np.float64)[face]
    return _lift_to_surface(scene, c, n, np.asarray(vlm.ids)[face], max_offset, eps)


@contextlib.contextmanager
def surface_reach(metres: float):
    """Within the block, every surface-point lift (:func:`surface_points`,
    :func:`ragged_surface_points`, so phase 1 and the indirect-shadow targets) searches
    on to `metres` for a sample that finds no surface within `max_offset` in front of it
    (default :data:`LIFT_REACH`)."""
    if not metres >= 0:
        raise VlmfitError(f"surface reach must be >= 0 metres, got {metres!r}")
    old = _reach[0]
    _reach[0] = float(metres)
    try:
        yield
    finally:
        _reach[0] = old


def _lift_to_surface(scene, c, n, ids, max_offset, eps):
    t, prim = scene.ray_caster.intersect(c - 1e-6 * n, n)
    match = (prim >= 0) & ((scene.ids[np.maximum(prim, 0)] == ids) | (ids == MERGED_ID))
    own = match & (t <= max_offset)  # a merged face (id -1) takes any object
    t_own = np.where(own, t, 1e-6)  # t is inf for misses: keep inf * 0 out
    start = np.where(own[:, None], c + (t_own[:, None] - 1e-6) * n, c)
    reach = _reach[0]
    miss = np.flatnonzero(~own)
    if reach > 0 and len(miss):
        # a merged face through a bent cluster: the nearest surface of its object within
        # `reach`, in front (as above) or behind it facing the same way
        cm, nm = c[miss], n[miss]
        tf = np.where(match[miss] & (t[miss] <= reach), t[miss], np.inf)
        tb, pb = scene.ray_caster.intersect(cm + 1e-6 * nm, -nm)
        safe = np.maximum(pb, 0)
        back = (pb >= 0) & (tb <= reach)
        back &= np.einsum("ij,ij->i", scene.normals[safe].astype(np.float64), nm) > 0
        back &= (scene.ids[safe] == ids[miss]) | (ids[miss] == MERGED_ID)
        tb = np.where(back, tb, np.inf)
        step = np.where(tf <= tb, tf - 1e-6, -(tb - 1e-6))
        found = np.isfinite(np.minimum(tf, tb))
        start[miss] = np.where(found[:, None],
                               cm + np.where(found, step, 0.0)[:, None] * nm, cm)
    return start + eps * n


@functools.cache
def lattice_barycentrics(order: int) -> np.ndarray:
    """`(order^2, 3)` float64 barycentrics of the order-`order` lattice, any order >= 1
    (what :func:`sample_barycentrics` returns in float32 for orders up to its cap)."""
    m = int(order)
    if m < 1 or m != order:
        raise VlmfitError(f"lattice order must be a positive integer, got {order}")
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    ok = i + j <= m - 1
    i, j = i[ok], j[ok]  # row-major: i outer, j inner, as sample_barycentrics
    up = np.stack([(i + 1 / 3) / m, (j + 1 / 3) / m], -1)
    down = np.stack([(i + 2 / 3) / m, (j + 2 / 3) / m], -1)
    has_down = i + j <= m - 2
    # interleave: each up sample followed by its down sample where there is one
    pts = np.empty((len(i) + has_down.sum(), 2))
    slot = np.arange(len(i)) + np.concatenate([[0], np.cumsum(has_down)[:-1]])
    pts[slot] = up
    pts[slot[has_down] + 1] = down[has_down]
    out = np.stack([pts[:, 0], pts[:, 1], 1.0 - pts[:, 0] - pts[:, 1]], 1)
    out.setflags(write=False)
    return out


def lattice_cell(u, v, order) -> np.ndarray:
    """Index (in :func:`lattice_barycentrics` order) of the order-`order` lattice
    sub-triangle that holds the point of barycentrics `(u, v, 1 - u - v)`; `u, v` and
    `order` broadcast (numpy arrays, `order >= 1`)."""
    m = np.asarray(order, np.int64)
    u = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
    v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
    i = np.clip(np.floor(u * m).astype(np.int64), 0, m - 1)
    j = np.clip(np.floor(v * m).astype(np.int64), 0, m - 1 - i)
    down = ((u * m - i) + (v * m - j) > 1.0) & (i + j <= m - 2)
    # samples before row i: sum over rows r < i of (2 (m - r) - 1)
    before = i * (2 * m - 1) - i * (i - 1)
    return before + 2 * j + down


def face_orders(triangles, spacing: float, min_order: int = 1, max_order: int = 64):
    """`(T,)` int lattice orders that grow with face size: `ceil(longest edge / spacing)`
    clipped to `[min_order, max_order]` (`spacing` in metres; samples then lie about
    `spacing / 2` apart or closer)."""
    if not spacing > 0:
        raise VlmfitError(f"sample spacing must be positive, got {spacing!r}")
    tri = np.asarray(triangles, np.float64)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(1)
    return np.clip(np.ceil(edges / spacing), min_order, max_order).astype(np.int64)


def ragged_samples(orders):
    """Per-face lattices of varying order, flattened: `(face (S,) int64, bary (S, 3)
    float64)` with face `t`'s `orders[t]^2` samples contiguous and in lattice order."""
    orders = np.asarray(orders, np.int64)
    faces, bary = [], []
    for m in np.unique(orders):
        idx = np.flatnonzero(orders == m)
        b = lattice_barycentrics(int(m))
        faces.append(np.repeat(idx, len(b)))
        bary.append(np.tile(b, (len(idx), 1)))
    if not faces:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    face = np.concatenate(faces)
    b = np.concatenate(bary)
    order = np.argsort(face, kind="stable")
    return face[order], b[order]


def point_triangle_distance(point, triangles) -> np.ndarray:
    """`(T,)` float64 metres from `point (3,)` to the nearest point of each of
    `triangles (T, 3, 3)` (the closest point on the solid triangle, not its plane)."""
    p = np.asarray(point, np.float64)
    tri = np.asarray(triangles, np.float64)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    n = np.cross(ab, ac)
    nn = np.einsum("ij,ij->i", n, n)
    # inside the prism over the face: the distance to its plane
    inside = np.ones(len(tri), bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, p - u), n) >= 0
    plane = np.abs(np.einsum("ij,ij->i", ap, n)) / np.sqrt(np.where(nn > 0, nn, 1.0))
    best = np.full(len(tri), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):  # else the nearest of the three edges
        e = v - u
        ee = np.einsum("ij,ij->i", e, e)
        t = np.clip(np.einsum("ij,ij->i", p - u, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(u + t[:, None] * e - p, axis=1))
    return np.where(inside & (nn > 0), plane, best)


def light_orders(triangles, lights, ratio: float, max_order: int = 64,
                 min_distance: float = 0.01) -> np.ndarray:
    """`(T,)` int lattice orders that grow near point lights: `ceil(longest edge / (ratio
    * d))`, `d` = the face's distance to the nearest positional light (at least
    `min_distance` metres), clipped to `[1, max_order]`; directional lights split
    nothing. A point light's irradiance changes by about `2 h / d` across a cell of size
    `h` at distance `d`, so `ratio` bounds that change where it is largest."""
    from vlmfit._scene.lights import DirectionalLight

    if not ratio > 0:
        raise VlmfitError(f"light split ratio must be positive, got {ratio!r}")
    tri = np.asarray(triangles, np.float64)
    d = np.full(len(tri), np.inf)
    for light in lights:
        if not isinstance(light, DirectionalLight):
            d = np.minimum(d, point_triangle_distance(light.position, tri))
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(1)
    m = np.ceil(edges / (ratio * np.maximum(d, min_distance)))
    return np.clip(np.nan_to_num(m, nan=1.0, posinf=1.0), 1, max_order).astype(np.int64)
