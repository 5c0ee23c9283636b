"""Independent float64 reference for the point-to-triangle form factor (tests only).

Written from the formula, not from `vlmfit/_formfactor/form_factor.py`: the triangle, relative to
the receiver, is clipped to the receiver's upper half space by Sutherland-Hodgman, and
the clipped polygon goes through Lambert's formula with `arccos` of normalised dot
products (seed Eq. 3.1):

    F = -1/(2 pi) sum_i n . (arccos(u_i . u_j) (u_i x u_j) / |u_i x u_j|),

`u_i` the unit vectors to the polygon's vertices. One-sided: 0 unless the receiver is on
the emitting side of `(b - a) x (c - a)`. Plain Python floats, one pair at a time.
"""

from __future__ import annotations

import math

import numpy as np


def _sub(u, v):
    return (u[0] - v[0], u[1] - v[1], u[2] - v[2])


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def clip_to_hemisphere(poly, n):
    """Sutherland-Hodgman: the part of polygon `poly` (vertices relative to the receiver)
    with `n . v >= 0`. Returns a list of 3-tuples (possibly empty)."""
    out = []
    m = len(poly)
    for k in range(m):
        cur, nxt = poly[k], poly[(k + 1) % m]
        hc, hn = _dot(n, cur), _dot(n, nxt)
        if hc >= 0.0:
            out.append(cur)
        if (hc >= 0.0) != (hn >= 0.0):
            t = hc / (hc - hn)
            out.append(tuple(cur[i] + t * (nxt[i] - cur[i]) for i in range(3)))
    return out


def lambert(poly, n):
    """`-1/(2 pi) sum n . (theta_ij c_ij / |c_ij|)` over the polygon's edges."""
    total = 0.0
    m = len(poly)
    for k in range(m):
        u, v = poly[k], poly[(k + 1) % m]
        lu, lv = math.sqrt(_dot(u, u)), math.sqrt(_dot(v, v))
        if lu == 0.0 or lv == 0.0:
            continue
        c = _cross(u, v)
        lc = math.sqrt(_dot(c, c))
        if lc <= 1e-300:
            continue
        cosang = max(-1.0, min(1.0, _dot(u, v) / (lu * lv)))
        total += _dot(n, c) / lc * math.acos(cosang)
    return -total / (2.0 * math.pi)


def form_factor_one(x, n, a, b, c):
    """Form factor from receiver `x` (normal `n`) to triangle `(a, b, c)`, float64."""
    x, n, a, b, c = (tuple(float(v) for v in w) for w in (x, n, a, b, c))
    tri_n = _cross(_sub(b, a), _sub(c, a))
    if _dot(_sub(a, x), tri_n) >= 0.0:
        return 0.0  # behind (or in) the emitting plane
    poly = clip_to_hemisphere([_sub(a, x), _sub(b, x), _sub(c, x)], n)
    if len(poly) < 3:
        return 0.0
    return max(lambert(poly, n), 0.0)


def form_factor_pairs(points, normals, triangles):
    """Matched pairs: `(M, 3)`, `(M, 3)`, `(M, 3, 3)` -> `(M,)` float64."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    return np.array([form_factor_one(x, n, *t) for x, n, t in zip(points, normals, triangles)])


def form_factor(points, normals, triangles):
    """All pairs: `(N, 3)`, `(N, 3)`, `(T, 3, 3)` -> `(N, T)` float64."""
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    triangles = np.asarray(triangles, np.float64)
    return np.array([[form_factor_one(x, n, *t) for t in triangles]
                     for x, n in zip(points, normals)])


def clipped_fraction(points, normals, triangles):
    """Fraction of front-facing pairs whose triangle straddles the receiver's horizon."""
    count = front = 0
    for x, n, t in zip(np.asarray(points, np.float64), np.asarray(normals, np.float64),
                       np.asarray(triangles, np.float64)):
        h = (t - x) @ n
        tri_n = np.cross(t[1] - t[0], t[2] - t[0])
        if np.dot(t[0] - x, tri_n) < 0:
            front += 1
            count += int(h.max() > 0 and h.min() < 0)
    return count / max(front, 1)
