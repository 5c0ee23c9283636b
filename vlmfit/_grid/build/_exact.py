"""The exact candidate test and the overflow priority (seed 4.2), as elementwise JAX.

**The candidate test.** Light `l` (a VLM face with centroid `c`, unit emitting normal
`n`, farthest-vertex distance `r`) has the *active hemisphere*
`H_l = {x : |x - c| <= R, n . (x - c) >= 0}` with `R = range * r`. It is a candidate of
the cell with box `X` iff `H_l` and `X` intersect. The test is exact: with
`p = clamp(c, X)` the closest point of the box to `c`,

1. `|p - c| > R`: the ball misses the box, no candidate;
2. else `n . (p - c) >= 0`: `p` itself lies in `H_l`, candidate;
3. else, if the box lies wholly behind the plane (its largest height `z_max = max n .
   (x - c)` over the box is negative), no candidate;
4. else, if the whole box lies in the ball (its farthest point from `c` is within `R`:
   :func:`box_in_ball`), candidate (the box has a point in front of the plane);
5. else the closest point of `X ∩ {n . (x - c) >= 0}` to `c` lies on the plane. By the
   KKT conditions of `min |x - c|^2` over the box and the half space it is
   `x(t*) = clamp(c + t* n, X)` with `t* >= 0` the root of the monotone, piecewise
   linear `g(t) = n . (clamp(c + t n, X) - c)` (each component of the clamp is monotone
   in `t` with the sign of `n_i`). `g` bends only at the 6 values of `t` where a
   coordinate of `c + t n` meets a face of the box, so `t*` is found exactly by
   evaluating `g` there and interpolating linearly between the last breakpoint with
   `g < 0` and the first with `g >= 0`. Candidate iff `|x(t*) - c| <= R`
   (:func:`plane_hit`).

Cases 1-4 are cheap (:func:`cell_terms`, :func:`box_in_ball`); case 5 costs several
times as much and arises in few cells, so the fast builder finds those cells first and
runs :func:`plane_hit` on them alone. Faces of zero area or zero radius are never
candidates (they emit nothing).

**Priority** (used only when a cell has more than `capacity` candidates): an upper
bound of the light's contribution to any point of the cell,

    P(l, cell) = w_l * min(1, A_l / (pi s^2) * min(1, z_max / s)),
    s = max(d - r_l, z_min, 0),

with `d` the distance from the centroid to the closest point of the cell's box,
`z_min`, `z_max` the smallest and largest height `n . (x - c)` of the box over the
face's plane, `A_l` the area and `w_l` the largest channel of the face's radiance (or
of its colour when no radiance is given). `s` bounds the distance from the cell to the
triangle from below, and with `dF = cos_r cos_l dA / (pi |x - y|^2)`,
`cos_l = z / |x - y| <= z_max / s`, `cos_r <= 1`, the form factor of the triangle from
any point of the cell is at most `A / (pi s^2) * min(1, z_max / s)`; `F <= 1` always.
A cell keeps its `capacity` candidates of largest `P`, ties broken by the lower face
index; lists are stored in that order, so the first `k` slots of a list are the list a
capacity-`k` grid would keep.

**Rounding.** The test's sums of products round each product on its own (:func:`mul`):
XLA CPU fuses a product and its addition into one multiply-add where they share a loop,
which differs from kernel to kernel, and the builders' lists would differ where a light
grazes a cell.

Vectors are 3-tuples of arrays that broadcast together (structure of arrays). Both
builders call exactly these functions, so their keys are bit-identical.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np


def clip(x, lo, hi):
    """`min(max(x, lo), hi)` (broadcasting)."""
    return jnp.minimum(jnp.maximum(x, lo), hi)


_NEG_MAX = float(np.finfo(np.float32).min)


def mul(a, b):
    """`a * b`, rounded to float32 before any addition uses it. XLA CPU turns a product
    and an addition that share a fused loop into one fused multiply-add (one rounding
    instead of two), and whether they share a loop depends on the kernel around them, so
    the same half-ball test could count a light in a cell in one kernel and not in
    another. The max against the most negative float (the identity on finite values and
    NaN; the compiler cannot drop it, it moves -inf) stands between them, so every
    kernel that calls the exact test (the seed builder's, the fast builder's) rounds
    alike."""
    return jnp.maximum(a * b, _NEG_MAX)


def dot(u, v):
    """`u . v` of 3-tuples, each product rounded (:func:`mul`)."""
    return mul(u[0], v[0]) + mul(u[1], v[1]) + mul(u[2], v[2])


def cell_terms(c, n, big_r, lo, hi):
    """The cheap part of the exact test, per (light, box): `(ball, front, d2, zmin,
    zmax)`: the ball meets the box (`d2 = |p - c|^2 <= R^2`, `p` the box's closest point
    to `c`), `p` lies in front of the plane (`n . (p - c) >= 0`), and the smallest and
    largest height `n . (x - c)` over the box (:func:`plane_heights`). Where `ball` and
    not `front`, the exact test needs :func:`plane_hit` only if `zmax >= 0` (the box
    crosses the plane) and the box does not lie wholly in the ball
    (:func:`box_in_ball`). Arguments broadcast (3-tuples for vectors)."""
    a = [lo[i] - c[i] for i in range(3)]
    b = [hi[i] - c[i] for i in range(3)]
    ball, d, d2 = _ball_rel(big_r, a, b)
    front = dot(n, d) >= 0
    zmin, zmax = plane_heights(c, n, lo, hi)
    return ball, front, d2, zmin, zmax


def plane_hit(c, n, big_r, lo, hi):
    """Case 5 of the module docstring: for a box whose closest point `p` to `c` lies
    behind the plane (and which crosses it), does the box's closest point on the plane
    lie within `R` of `c`?

    Works relative to the centre: with `a = lo - c`, `b = hi - c` the box's point of
    `c + t n` is `c + clip(t n, a, b)`, so `g(t) = n . clip(t n, a, b)`."""
    a = [lo[i] - c[i] for i in range(3)]
    b = [hi[i] - c[i] for i in range(3)]
    d = [clip(0.0, a[i], b[i]) for i in range(3)]
    s0 = dot(n, d)

    def g(t):
        return dot(n, [clip(mul(t, n[i]), a[i], b[i]) for i in range(3)])

    zero = jnp.zeros_like(s0)
    ta, ga = zero, s0  # last breakpoint with g < 0 (t = 0 has g = s0 < 0 in case 5)
    tb = jnp.full_like(s0, jnp.inf)
    gb = zero
    inv_n = inverse_normal(n)
    for i in range(3):
        for bound in (a[i], b[i]):
            t = jnp.maximum(bound * inv_n[i], 0.0)
            gt = g(t)
            neg = gt < 0
            upd_a = neg & (t > ta)
            ta = jnp.where(upd_a, t, ta)
            ga = jnp.where(upd_a, gt, ga)
            upd_b = (~neg) & (t < tb)
            tb = jnp.where(upd_b, t, tb)
            gb = jnp.where(upd_b, gt, gb)
    feasible = jnp.isfinite(tb)
    den = jnp.where(feasible, gb - ga, 1.0)
    den = jnp.where(den > 0, den, 1.0)
    ts = ta + (-ga) * (jnp.where(feasible, tb, ta) - ta) / den
    e = [clip(mul(ts, n[i]), a[i], b[i]) for i in range(3)]
    d2p = dot(e, e)
    return feasible & (d2p <= big_r * big_r)


def halfball_box(c, n, big_r, lo, hi):
    """Exact test: does the half ball `|x - c| <= R, n . (x - c) >= 0` meet the box
    `[lo, hi]`? Returns `(hit, d2)` with `d2` the squared distance from `c` to the box.
    `c, n, lo, hi`: 3-tuples of broadcastable arrays; `big_r`: array (negative: never).
    It is `ball & (front | (zmax >= 0 & (box_in_ball | plane_hit)))` (:func:`cell_terms`,
    :func:`box_in_ball`, :func:`plane_hit`): every builder decides it in this form, the
    fast one computing :func:`plane_hit` only where it decides."""
    ball, front, d2, _, zmax = cell_terms(c, n, big_r, lo, hi)
    plane = box_in_ball(c, big_r, lo, hi) | plane_hit(c, n, big_r, lo, hi)
    return ball & (front | ((zmax >= 0) & plane)), d2


def box_in_ball(c, big_r, lo, hi):
    """Case 4 of the module docstring: the box lies wholly in the ball (its farthest
    point from `c` is within `R`), so a box that crosses the plane meets the half ball
    and needs no :func:`plane_hit`; it decides most of the cells that would need it.
    Every builder takes this shortcut (mathematically :func:`plane_hit` is true there;
    computed alike, the builders agree bit for bit). `R < 0` is not checked here:
    every caller ands it with the ball test, which is false there."""
    far = [jnp.maximum(c[i] - lo[i], hi[i] - c[i]) for i in range(3)]
    return dot(far, far) <= big_r * big_r


def ball_box(c, big_r, lo, hi):
    """The ball part of :func:`halfball_box`: `(|p - c| <= R, p - c, |p - c|^2)` with
    `p` the box's closest point to `c`. Where the whole box lies in front of the face's
    plane this is the whole test (case 2 of the module docstring)."""
    return _ball_rel(big_r, [lo[i] - c[i] for i in range(3)], [hi[i] - c[i] for i in range(3)])


def _ball_rel(big_r, a, b):
    """:func:`ball_box` from the box relative to the centre, `[a, b] = [lo - c, hi - c]`:
    `p - c = clip(0, a, b)` (bit for bit `clip(c, lo, hi) - c`)."""
    d = [clip(0.0, a[i], b[i]) for i in range(3)]
    d2 = dot(d, d)
    ball = d2 <= big_r * big_r
    return ball & (big_r >= 0), d, d2


def inverse_normal(n):
    """`1 / n_i`, 0 where `n_i == 0` (a 3-tuple)."""
    return tuple(jnp.where(x != 0, 1.0 / jnp.where(x != 0, x, 1.0), 0.0) for x in n)


def plane_heights(c, n, lo, hi):
    """`(z_min, z_max)`: the smallest and largest `n . (x - c)` over the box."""
    zmin, zmax = 0.0, 0.0
    for i in range(3):
        u, v = n[i] * (lo[i] - c[i]), n[i] * (hi[i] - c[i])
        zmin = zmin + jnp.minimum(u, v)
        zmax = zmax + jnp.maximum(u, v)
    return zmin, zmax


def priority(w, area, r, d2, zmin, zmax):
    """Upper bound of the contribution `L F` of a face to any point of a box (see the
    module docstring): with `s = max(sqrt(d2) - r, z_min, 0)` a lower bound of the
    distance from the box to the triangle, `F <= min(1, A / (pi s^2) * min(1, z_max / s))`
    (`dF = cos_r cos_l dA / (pi |x - y|^2)` with `cos_l = z / |x - y|`, `z <= z_max`)."""
    s = jnp.maximum(jnp.maximum(jnp.sqrt(d2) - r, zmin), 0.0)
    ok = s > 0
    s_safe = jnp.where(ok, s, 1.0)
    bound = area / (jnp.float32(math.pi) * s_safe * s_safe)
    bound = bound * jnp.clip(zmax / s_safe, 0.0, 1.0)
    ff = jnp.where(ok, jnp.minimum(bound, 1.0), 1.0)
    return w * ff


def cell_keys(c, n, big_r, w, area, r, lo, hi, plane=None):
    """Count key per (cell, light): the priority where the light is a candidate, else
    -1. Arguments broadcast (3-tuples for vectors). `plane`: `box_in_ball |
    plane_hit` where the exact test needs it (:func:`cell_terms`; elsewhere anything);
    None computes it."""
    ball, front, d2, zmin, zmax = cell_terms(c, n, big_r, lo, hi)
    if plane is None:
        plane = box_in_ball(c, big_r, lo, hi) | plane_hit(c, n, big_r, lo, hi)
    hit = ball & (front | ((zmax >= 0) & plane))
    return jnp.where(hit, priority(w, area, r, d2, zmin, zmax), -1.0)


def cell_boxes(ijk, lo, h):
    """Boxes of integer cells: `ijk` 3-tuple of int arrays -> (lo 3-tuple, hi 3-tuple)."""
    blo = tuple(lo[a] + mul(ijk[a].astype(jnp.float32), h[a]) for a in range(3))
    bhi = tuple(lo[a] + mul((ijk[a] + 1).astype(jnp.float32), h[a]) for a in range(3))
    return blo, bhi


def split3(x):
    """The last axis of `x (..., 3)` as a 3-tuple."""
    return tuple(x[..., a] for a in range(3))
