"""The exact point-to-triangle form factor, clipped at the receiver's horizon.

For a receiving point `x` with unit normal `n` and a triangle `(a, b, c)` that emits on
the side of `(b - a) x (c - a)`, the differential form factor is Lambert's formula
(Baum, Rushmeier and Winget 1989; seed Eq. 3.1)

    F = -1/(2 pi) * sum_edges  n . (theta_ij * (r_i x r_j) / |r_i x r_j|),

over the edges of the triangle clipped to the half space `n . (v - x) >= 0`, with
`r_i = v_i - x` and `theta_ij = atan2(|r_i x r_j|, r_i . r_j)` the angle an edge
subtends. The leading minus makes `F >= 0` for a triangle whose front faces `x`; a
receiver behind the triangle's plane gets `F = 0` (one-sided lights). `pi * L * F` is
the irradiance from a triangle of uniform radiance `L`.

Clipping a triangle by a plane keeps each edge's part above the horizon and adds at
most one closing segment in the horizon plane, from the point where the boundary
leaves the hemisphere to the point where it re-enters. The kernel therefore has a fixed
shape (3 edge terms + 1 horizon term) and vectorises over any broadcast of receivers
and triangles: all-pairs `(N, T)` for dense shading, gathered `(N, K)` for the grid.

Every division and square root is guarded by the double-where idiom, so values and
gradients stay finite for points on the triangle's plane, on an edge or a vertex,
edge-on and zero-area triangles, and triangles crossing or below the horizon.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

_INV_2PI = 1.0 / (2.0 * math.pi)
# Below these (metres^2 x metres^2 and metres), the sine of an edge's angle and the
# horizon crossing are treated as degenerate; the term they guard vanishes there.
_TINY_CROSS = 1e-24
_TINY_HEIGHT = 1e-12


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _sub(u, v):
    return (u[0] - v[0], u[1] - v[1], u[2] - v[2])


def _select(cond, u, v):
    return tuple(jnp.where(cond, ui, vi) for ui, vi in zip(u, v))


def _edge_term(s, e, n):
    """`n . (s x e) * angle(s, e) / |s x e|`, finite (and 0) when `s x e` vanishes."""
    c = _cross(s, e)
    q = _dot(c, c)
    ok = q > _TINY_CROSS * _dot(s, s) * _dot(e, e) + 1e-38
    length = jnp.sqrt(jnp.where(ok, q, 1.0))
    angle = jnp.arctan2(length, _dot(s, e))
    return jnp.where(ok, _dot(n, c) * angle / length, 0.0)


def form_factor_components(p, n, a, b, c):
    """Form factor on structure-of-arrays inputs that broadcast against each other.

    **Arguments:** `p`, `n`, `a`, `b`, `c`: each a 3-tuple `(x, y, z)` of arrays, the
    receiving points, their unit normals and the triangles' vertices. Any shapes that
    broadcast together, e.g. `(N, 1)` receivers against `(1, T)` triangles.

    **Returns:** the form factor, an array of the broadcast shape, `>= 0`.
    """
    r = (_sub(a, p), _sub(b, p), _sub(c, p))
    tri_n = _cross(_sub(b, a), _sub(c, a))
    front = _dot(r[0], tri_n) < 0.0  # x lies on the emitting side of the plane
    h = tuple(_dot(n, ri) for ri in r)
    above = tuple(hi > 0.0 for hi in h)

    total = 0.0
    exit_pt = (0.0, 0.0, 0.0)
    entry_pt = (0.0, 0.0, 0.0)
    clipped = False
    for i, j in ((0, 1), (1, 2), (2, 0)):
        crosses = above[i] != above[j]
        den = h[i] - h[j]
        ok = crosses & (jnp.abs(den) > _TINY_HEIGHT)
        t = jnp.where(ok, h[i] / jnp.where(ok, den, 1.0), 0.5)
        x_ij = tuple(r[i][k] + t * (r[j][k] - r[i][k]) for k in range(3))
        start = _select(above[i], r[i], x_ij)
        end = _select(above[j], r[j], x_ij)
        total = total + jnp.where(above[i] | above[j], _edge_term(start, end, n), 0.0)
        leaves = above[i] & ~above[j]
        enters = ~above[i] & above[j]
        exit_pt = _select(leaves, x_ij, exit_pt)
        entry_pt = _select(enters, x_ij, entry_pt)
        clipped = clipped | leaves
    total = total + jnp.where(clipped, _edge_term(exit_pt, entry_pt, n), 0.0)
    return jnp.where(front, jnp.maximum(-total, 0.0) * _INV_2PI, 0.0)


def _split(x, axis_shape):
    x = jnp.asarray(x)
    return tuple(x[..., k].reshape(axis_shape) for k in range(3))


@jax.jit
def form_factor(points, normals, triangles):
    """Point-to-triangle form factors for all pairs.

    **Arguments:**

    - `points`: `(N, 3)` receiving points, world space (metres).
    - `normals`: `(N, 3)` unit normals of the receivers.
    - `triangles`: `(T, 3, 3)` triangle vertices; a triangle emits on the side of
      `(b - a) x (c - a)`.

    **Returns:** `(N, T)` form factors in `[0, 1]`; `pi * L * F` is the irradiance from a
    triangle of radiance `L`. Differentiable, with finite gradients everywhere.
    """
    points = jnp.asarray(points)
    triangles = jnp.asarray(triangles)
    n_pts, n_tri = points.shape[0], triangles.shape[0]
    p = _split(points, (n_pts, 1))
    n = _split(normals, (n_pts, 1))
    a = _split(triangles[:, 0], (1, n_tri))
    b = _split(triangles[:, 1], (1, n_tri))
    c = _split(triangles[:, 2], (1, n_tri))
    return form_factor_components(p, n, a, b, c)


@jax.jit
def form_factor_pairs(points, normals, triangles):
    """Form factors for matched pairs: `points (..., 3)`, `normals (..., 3)` against
    `triangles (..., 3, 3)` of the same leading shape. Returns `(...)`."""
    points = jnp.asarray(points)
    triangles = jnp.asarray(triangles)
    shape = points.shape[:-1]
    p = _split(points, shape)
    n = _split(normals, shape)
    a = _split(triangles[..., 0, :], shape)
    b = _split(triangles[..., 1, :], shape)
    c = _split(triangles[..., 2, :], shape)
    return form_factor_components(p, n, a, b, c)
