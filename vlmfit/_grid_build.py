"""Builders of the candidate grid (seed 4.2): the exact candidate test, the priority
used when a cell overflows, the seed's brute-force builder and a fast tiled builder.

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

Cases 1-4 are cheap (:func:`cell_terms`, :func:`box_in_ball`); case 5, several times
their cost, arises in few cells: measured on Sponza at 100^3 x 100k, 0.92 M of the 51 M
cell tests of survivors whose subtile crosses their plane (3.5 M before case 4 took 73%
of them), 0.4 M of the count tests of lights whose tile or subtile crosses it (2.7 M
before). The fast builder finds those cells first and runs :func:`plane_hit` on them
alone.

Faces of zero area or zero radius are never candidates (they emit nothing).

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

**Seed builder** (`method="seed"`): every cell tests every light, in chunks of cells;
then a per-cell `top_k`. **Fast builder** (`method="fast"`), same lists:

1. *Tiles.* Lights are scattered to the tiles of `S^3` cells that their active
   hemisphere's bounding box covers. A conservative tile test (:func:`node_bounds`: the
   exact test with a slightly inflated hemisphere, corners inside a slightly shrunk one)
   drops tiles the light cannot reach and marks tiles wholly inside as *full*; it also
   bounds the priority over the tile's cells (`lb <= P <= ub`), packed to bfloat16 with
   `lb` rounded down and `ub` up (:func:`pack_bounds`: bounds stay bounds).
2. *Tile threshold.* `tau` = the `capacity`-th largest `lb` of the tile's full lights
   (one sort of (tile, lb) keys): every cell of the tile has at least `capacity`
   candidates of priority `>= tau`, so a light with `ub < tau` is in no list of the tile.
   Such full lights are only counted (per tile); such partial lights are only counted
   by exact per-cell tests on flat (light, tile) pairs, summed per tile cell.
3. *Subtiles* (second pruning level, `S` even: subtiles of `(S/2)^3` cells). For each
   tile, its remaining lights are classified against its 8 subtiles with the same test
   and bounds; a subtile's threshold is the larger of `tau` and a value reached by the
   `lb` of at least `capacity` of its full lights (bisection on the packed bits,
   :func:`_kth_bits`). Lights with `ub` below it are counted only (full: per subtile;
   partial: exact per-cell tests); the survivors are packed per subtile.
4. *Selection.* For each subtile the exact keys (:func:`cell_keys`, as in the seed
   builder) of its cells against its survivors are computed in JAX and returned as
   uint32 key words, with the failures of case 5 given as bit masks per (light,
   subtile), computed beforehand on the cells that need them (:func:`_plane_masks`);
   on the host each cell's row of `key word << 32 | light` is sorted once as uint64
   (key descending, then lower light index: `lax.top_k`'s order; non-candidates last)
   and its first `capacity` entries kept; its candidates are counted in the same pass
   over the words.

Counts are exact in every cell (overflowing ones too): each (light, cell) pair is
counted once, by a full tile or subtile, or by the exact test. Where a count-only tile
lies wholly in front of the light's plane (by a margin far above float32 rounding), the
exact test of its cells is the ball test alone (case 2); elsewhere cases 1-4 run on every
cell and case 5 on the cells that need it (:func:`_pair_state_impl`).

**Cost on XLA CPU** (measured, what shaped the kernels): each output of an elementwise
kernel gets a loop of its own over materialised shared intermediates (the gathers), so
kernels return one packed word (:func:`pack_bounds`: 28 against 8-12 ns per pair), not
four arrays, nor `(..., 2)` stacks; a reduction that consumes an expensive elementwise
producer makes XLA evaluate the producer again inside the reduction's loop, and an
`optimization_barrier` against that splits the producer into materialised loops, so
reductions run in a kernel of their own on a materialised output; a thread's dispatches
run in order (a small kernel dispatched behind large ones waited 0.9 s for them, and
1 ms when dispatched from another thread), so independent work is dispatched from a
host worker; scalar gathers from 1-D arrays are several times cheaper than row gathers
from `(T, 3)` ones; int32 vector division runs element by element, so index decoding
uses exact float32 arithmetic.
The host's work (compaction, the row sorts) runs on two worker threads while the main
thread runs the next JAX batch (numpy and XLA release the GIL; two rather than one:
measured 4-9% faster on 2 cores, the selection's sorts had been the bottleneck).

**Rounding.** The exact test's sums of products round each product on its own
(:func:`_mul`): XLA CPU fuses a product and its addition into one multiply-add where
they share a loop, which differs from kernel to kernel, and the builders' outputs
would differ where a light grazes a cell (measured once in 512k cells at 80^3).
"""

from __future__ import annotations

import collections
import concurrent.futures
import functools
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np

# relative safety factors for the conservative tile tests and priority bounds
_MARGIN_REL = 1e-4
_PRIO_REL = 1e-5


# ----------------------------------------------------------------------------------
# light parameters


def light_params(vlm, range_: float, radiance=None):
    """Per-face arrays used by the builders, as float32 numpy.

    Returns a dict with `c (T,3)`, `n (T,3)`, `R (T,)` (active radius, -1 for faces that
    are never candidates), `r (T,)`, `A (T,)`, `w (T,)` (priority weight)."""
    # numpy (float32) rather than the VLM's JAX properties: no eager dispatch per op,
    # which cost more than the arithmetic for per-frame rebuilds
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
        from ._errors import VlmfitError

        raise VlmfitError(f"build_grid: radiance must be ({tri.shape[0]}, 3), got "
                          f"{weight.shape}")
    w = np.maximum(weight.max(axis=1), 0.0).astype(np.float32)
    valid = (area > 0) & (r > 0) & np.isfinite(c).all(1)
    big_r = np.where(valid, np.float32(range_) * r, np.float32(-1.0)).astype(np.float32)
    return dict(c=c, n=n, R=big_r, r=r, A=area, w=w)


# ----------------------------------------------------------------------------------
# elementwise kernels (structure of arrays: each vector is a 3-tuple of arrays that
# broadcast together). Both builders call exactly these, so keys are bit-identical.


def _clip(x, lo, hi):
    return jnp.minimum(jnp.maximum(x, lo), hi)


_NEG_MAX = float(np.finfo(np.float32).min)


def _mul(a, b):
    """`a * b`, rounded to float32 before any addition uses it. XLA CPU turns a product
    and an addition that share a fused loop into one fused multiply-add (one rounding
    instead of two), and whether they share a loop depends on the kernel around them:
    measured, the same half-ball test counted a light in a cell in one kernel and not in
    another (the squared distance 2e-8 above `R^2`). The max against the most negative
    float (the identity on finite values and NaN; the compiler cannot drop it, it moves
    -inf) stands between them, so every kernel that calls the exact test (the seed
    builder's, the fast builder's) rounds alike."""
    return jnp.maximum(a * b, _NEG_MAX)


def _dot(u, v):
    """`u . v` of 3-tuples, each product rounded (:func:`_mul`)."""
    return _mul(u[0], v[0]) + _mul(u[1], v[1]) + _mul(u[2], v[2])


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
    front = _dot(n, d) >= 0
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
    d = [_clip(0.0, a[i], b[i]) for i in range(3)]
    s0 = _dot(n, d)

    def g(t):
        return _dot(n, [_clip(_mul(t, n[i]), a[i], b[i]) for i in range(3)])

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
    e = [_clip(_mul(ts, n[i]), a[i], b[i]) for i in range(3)]
    d2p = _dot(e, e)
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
    and needs no :func:`plane_hit` (measured on Sponza at 100^3 x 100k: 73% of the
    survivors' cells that would need it, 84% of the count tests' cells). Every builder
    takes this shortcut (mathematically :func:`plane_hit` is true there; computed alike,
    the builders agree bit for bit). `R < 0` is not checked here: every caller ands it
    with the ball test, which is false there."""
    far = [jnp.maximum(c[i] - lo[i], hi[i] - c[i]) for i in range(3)]
    return _dot(far, far) <= big_r * big_r


def ball_box(c, big_r, lo, hi):
    """The ball part of :func:`halfball_box`: `(|p - c| <= R, p - c, |p - c|^2)` with
    `p` the box's closest point to `c`. Where the whole box lies in front of the face's
    plane this is the whole test (case 2 of the module docstring)."""
    return _ball_rel(big_r, [lo[i] - c[i] for i in range(3)], [hi[i] - c[i] for i in range(3)])


def _ball_rel(big_r, a, b):
    """:func:`ball_box` from the box relative to the centre, `[a, b] = [lo - c, hi - c]`:
    `p - c = clip(0, a, b)` (bit for bit `clip(c, lo, hi) - c`)."""
    d = [_clip(0.0, a[i], b[i]) for i in range(3)]
    d2 = _dot(d, d)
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


def _cell_boxes(ijk, lo, h):
    """Boxes of integer cells: `ijk` 3-tuple of int arrays -> (lo 3-tuple, hi 3-tuple)."""
    blo = tuple(lo[a] + _mul(ijk[a].astype(jnp.float32), h[a]) for a in range(3))
    bhi = tuple(lo[a] + _mul((ijk[a] + 1).astype(jnp.float32), h[a]) for a in range(3))
    return blo, bhi


def _split3(x):
    return tuple(x[..., a] for a in range(3))


# ----------------------------------------------------------------------------------
# seed builder


def _cell_ijk(cell, res):
    nx, ny, nz = res
    return (cell // (ny * nz), (cell // nz) % ny, cell % nz)


def seed_args(params, lo, h, res, capacity, cell_chunk=None, n_chunks=None):
    """Arguments of `_seed_jit` (device parameters, then the static `res, k, chunk,
    n_chunks`): chunks of `cell_chunk` cells, all of the grid unless `n_chunks` says
    fewer (benchmarks time a subset)."""
    t = params["c"].shape[0]
    if cell_chunk is None:
        cell_chunk = int(max(8, min(4096, (1 << 21) // max(t, 1))))
    if n_chunks is None:
        n_chunks = -(-int(np.prod(res)) // cell_chunk)
    return ({key: jnp.asarray(v) for key, v in params.items()}, jnp.asarray(lo, jnp.float32),
            jnp.asarray(h, jnp.float32), tuple(int(v) for v in res), int(min(capacity, t)),
            int(cell_chunk), int(n_chunks))


def build_seed(params, lo, h, res, capacity, cell_chunk=None, empty=-1):
    """Brute force: every cell against every light. Returns `(cells (C,K) i32 with
    `empty` in the unused slots, counts (C,) i32)` as numpy."""
    num_cells = int(np.prod(res))
    args = seed_args(params, lo, h, res, capacity, cell_chunk)
    k = args[4]
    out_cells, out_counts = _seed_jit(*args)
    cells = np.array(out_cells[:num_cells], np.int32)  # writable: `empty` goes in place
    counts = np.asarray(out_counts)[:num_cells]
    if k < capacity:
        cells = np.concatenate([cells, np.full((num_cells, capacity - k), -1, np.int32)], 1)
    if empty != -1:
        np.putmask(cells, cells < 0, np.int32(empty))
    return cells, counts


def _seed_impl(p, lo, h, res, k, chunk, n_chunks):
    c = tuple(p["c"][None, :, a] for a in range(3))
    n = tuple(p["n"][None, :, a] for a in range(3))
    big_r, w, area, r = (p[key][None, :] for key in ("R", "w", "A", "r"))
    lo3 = _split3(lo)
    h3 = _split3(h)
    num_cells = int(np.prod(res))

    def one(start):
        cell = start + jnp.arange(chunk, dtype=jnp.int32)
        ijk = tuple(x[:, None] for x in _cell_ijk(cell, res))
        blo, bhi = _cell_boxes(ijk, lo3, h3)
        key = cell_keys(c, n, big_r, w, area, r, blo, bhi)  # (chunk, T)
        count = jnp.sum(key >= 0, axis=1, dtype=jnp.int32)
        val, idx = jax.lax.top_k(key, k)
        idx = jnp.where(val >= 0, idx.astype(jnp.int32), -1)
        count = jnp.where(cell < num_cells, count, 0)
        return idx, count

    starts = jnp.arange(n_chunks, dtype=jnp.int32) * chunk
    idx, count = jax.lax.map(one, starts)
    return idx.reshape(-1, k), count.reshape(-1)


_seed_jit = jax.jit(_seed_impl, static_argnums=(3, 4, 5, 6))


# ----------------------------------------------------------------------------------
# fast builder


_SOA = ("c0", "c1", "c2", "n0", "n1", "n2", "R", "w", "A", "r")


def _device_params(params):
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


def _gather(p, idx, expand=lambda x: x):
    """`(c, n, R, w, A, r)` of lights `idx` from :func:`_device_params` (3-tuples for
    `c`, `n`), each passed through `expand` (e.g. to add broadcast axes)."""
    g = {key: expand(p[key][idx]) for key in _SOA}
    return ((g["c0"], g["c1"], g["c2"]), (g["n0"], g["n1"], g["n2"]), g["R"], g["w"], g["A"],
            g["r"])


def _halfball_bbox(c, n, big_r):
    """`(T, 3)` lo and hi of the half ball's bounding box (numpy)."""
    # support of {|u| <= R, n.u >= 0} in direction +e_i: R if n_i >= 0 else
    # R sqrt(1 - n_i^2); in -e_i: R if n_i <= 0 else R sqrt(1 - n_i^2)
    side = np.sqrt(np.maximum(1.0 - n * n, 0.0))
    up = np.where(n >= 0, 1.0, side) * big_r[:, None]
    down = np.where(n <= 0, 1.0, side) * big_r[:, None]
    return c - down, c + up


def _tile_plan(params, lo, h, res, tile, margin):
    """Per light: tile index ranges of its half ball's (inflated) bounding box."""
    c, n, big_r = params["c"].astype(np.float64), params["n"].astype(np.float64), params["R"]
    valid = big_r >= 0
    rr = np.where(valid, big_r.astype(np.float64) + 2 * margin, 0.0)
    blo, bhi = _halfball_bbox(c - margin * n, n, rr)
    res = np.asarray(res)
    lo = np.asarray(lo, np.float64)
    h = np.asarray(h, np.float64)
    c0 = np.floor((blo - lo) / h).astype(np.int64)
    c1 = np.floor((bhi - lo) / h).astype(np.int64)
    c0 = np.clip(c0, 0, res - 1)
    c1 = np.clip(c1, 0, res - 1)
    inside = (bhi >= lo).all(1) & (blo <= lo + h * res).all(1) & valid
    t0 = c0 // tile
    t1 = c1 // tile
    ext = np.where(inside[:, None], t1 - t0 + 1, 0)
    return t0, ext


def node_bounds(c, n, big_r, w, area, r, blo, bhi, h3, margin):
    """Conservative classification of a light against a node (a box `[blo, bhi]` made of
    whole cells of size `h3`): `(hit, full, lb, ub)`. `hit` False: no cell of the node
    meets the half ball (tested with a slightly inflated one); `full`: every cell of
    the node lies inside it (tested with a slightly shrunk one); `lb <= P <= ub` for the
    priority `P` of any cell of the node. Arguments broadcast (3-tuples for vectors)."""
    # inflated half ball (contains the true one): centre c - m n, radius R + m
    c_in = tuple(c[a] - margin * n[a] for a in range(3))
    hit, _ = halfball_box(c_in, n, big_r + 2 * margin, blo, bhi)
    # shrunk half ball (contained in the true one): centre c + m n, radius R - 2m
    c_out = tuple(c[a] + margin * n[a] for a in range(3))
    rs = big_r - 3 * margin
    full = rs > 0
    for corner in range(8):
        x = tuple(bhi[a] if (corner >> a) & 1 else blo[a] for a in range(3))
        u = tuple(x[a] - c_out[a] for a in range(3))
        dd = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
        full = full & (dd <= rs * rs) & (n[0] * u[0] + n[1] * u[1] + n[2] * u[2] >= 0)
    far2 = 0.0
    for a in range(3):
        # the largest, over the node's cells, of the distance to the cell's closest
        # point: per axis the extreme cell's near face (cells form a product)
        far_a = jnp.maximum(jnp.maximum(c[a] - (blo[a] + h3[a]), (bhi[a] - h3[a]) - c[a]), 0.0)
        far2 = far2 + far_a * far_a
    # bounds on the priority of any cell of the node, with a relative safety factor
    d2_true = 0.0
    for a in range(3):
        da = _clip(c[a], blo[a], bhi[a]) - c[a]
        d2_true = d2_true + da * da
    zmin_t, zmax_t = plane_heights(c, n, blo, bhi)
    ub = priority(w, area, r, d2_true, zmin_t, zmax_t) * (1 + _PRIO_REL) + 1e-30
    # for the lower bound: the largest cell z_min and the smallest cell z_max over the
    # node (per axis at the extreme cells; the cells form a product)
    zmin_far, zmax_near = 0.0, 0.0
    for a in range(3):
        first_hi, last_lo = blo[a] + h3[a], bhi[a] - h3[a]
        pos = n[a] >= 0
        zmin_far = zmin_far + n[a] * (jnp.where(pos, last_lo, first_hi) - c[a])
        zmax_near = zmax_near + n[a] * (jnp.where(pos, first_hi, last_lo) - c[a])
    s_far = jnp.maximum(jnp.sqrt(far2) - r, zmin_far)
    lb = priority(w, area, r, jnp.square(jnp.maximum(s_far + r, 0.0)), s_far,
                  zmax_near) * (1 - _PRIO_REL)
    return hit, full, lb, ub


def pack_bounds(hit, lb, ub, flag_lb, flag_ub):
    """One uint32 word per (light, node) of :func:`node_bounds`' outputs: bits 30-16 hold
    `lb` rounded down and bits 14-0 `ub` rounded up to bfloat16 (both are >= 0, so the
    upper 16 bits of their float32 bits order them; the rounding keeps them bounds),
    bits 31 and 15 the flags; 0 for misses (`ub > 0` for a hit, so a hit's word is
    never 0). One output rather than four: XLA CPU evaluates each output of an
    elementwise kernel in a loop of its own and materialises what they share (measured
    on `node_bounds`: 28 ns per pair for four outputs, 8-12 ns for one word)."""
    ubits = jax.lax.bitcast_convert_type(ub, jnp.uint32)
    lbits = jax.lax.bitcast_convert_type(jnp.maximum(lb, 0.0), jnp.uint32)
    u16 = jnp.minimum((ubits + jnp.uint32(0xFFFF)) >> 16, jnp.uint32(0x7F80))  # <= +inf
    word = ((lbits >> 16) << 16) | u16
    word = word | jnp.where(flag_lb, jnp.uint32(1 << 31), jnp.uint32(0))
    word = word | jnp.where(flag_ub, jnp.uint32(1 << 15), jnp.uint32(0))
    return jnp.where(hit, word, jnp.uint32(0))


def bound_fields(word):
    """The fields of :func:`pack_bounds` words (numpy or JAX uint32 arrays): `(lb16,
    ub16, flag_lb, flag_ub)` with `lb16, ub16` int32, the upper 16 bits of the bounds'
    float32 bits (non-negative, so they order the bounds as the floats do)."""
    lb16 = ((word >> 16) & 0x7FFF).astype(np.int32)
    ub16 = (word & 0x7FFF).astype(np.int32)
    return lb16, ub16, (word >> 31) != 0, (word & (1 << 15)) != 0


def bf16_value(bits16):
    """float32 value (numpy) of the bfloat16 bits `bits16 >= 0` of :func:`bound_fields`."""
    return (np.asarray(bits16).astype(np.uint32) << np.uint32(16)).view(np.float32)


def unpack_bounds(word):
    """numpy inverse of :func:`pack_bounds` for hits: `(lb, ub, flag_lb, flag_ub)`, with
    `lb, ub` float32 (bfloat16 values)."""
    lb16, ub16, flag_lb, flag_ub = bound_fields(np.asarray(word, np.uint32))
    return bf16_value(lb16), bf16_value(ub16), flag_lb, flag_ub


def _tile_pairs_impl(p, t0, ext, starts, light, base, num, lo, h, res, tile, margin):
    """Classify the (light, tile) pairs `base ... base + num - 1` of the enumeration in
    light order (`light` their lights, padded; `starts (T,)` each light's first pair;
    a pair's tile is its index in the light's tile box, `ext` tiles per axis from `t0`,
    both 3-tuples of `(T,)` int32): 0 miss / 1 partial / 2 full; return per pair the
    tile's linear index and a word of :func:`pack_bounds`: 0 for misses, else the lb, ub
    priority bounds over the tile's cells, flags `full` (bit 31) and `front` (bit 15:
    the tile lies wholly in front of the light's plane)."""
    ntx, nty, ntz = (-(-res[a] // tile) for a in range(3))
    idx = jnp.arange(light.shape[0], dtype=jnp.int32)
    valid = idx < num
    local = jnp.maximum(base + idx - starts[light], 0)
    # mixed-radix decoding of `local` in float32 (exact: local < 2^23, checked by the
    # caller; XLA CPU divides int32 vectors element by element, about 3x slower)
    e2 = jnp.maximum(ext[2][light], 1).astype(jnp.float32)
    e1 = jnp.maximum(ext[1][light], 1).astype(jnp.float32)
    lf = local.astype(jnp.float32)
    rest = jnp.floor((lf + 0.5) / e2)
    txf = jnp.floor((rest + 0.5) / e1)
    tz = (lf - rest * e2).astype(jnp.int32)
    ty = (rest - txf * e1).astype(jnp.int32)
    tijk = (t0[0][light] + txf.astype(jnp.int32), t0[1][light] + ty, t0[2][light] + tz)
    blo, bhi = _node_box(tijk, lo, h, res, tile)
    g = _gather(p, light)
    hit, full, lb, ub = node_bounds(*g, blo, bhi, _split3(h), margin)
    tile_lin = (tijk[0] * nty + tijk[1]) * ntz + tijk[2]
    return tile_lin.astype(jnp.int32), pack_bounds(valid & hit, lb, ub, full,
                                                   _in_front(g[0], g[1], g[2], blo, bhi, margin))


def _in_front(c, n, big_r, blo, bhi, margin):
    """Does the box `[blo, bhi]` lie wholly in front of the light's plane, by a margin
    far above float32 rounding? Then the exact test of each of its cells is its ball
    test (:func:`ball_box`). The rounding of `n . (p - c)` grows with `|p - c| <= R`:
    hence the term in `R` (about 10x the float32 bound on it)."""
    return plane_heights(c, n, blo, bhi)[0] >= margin + 4e-6 * big_r


def _node_box(nijk, lo, h, res, edge):
    """Box of the grid cells of node `nijk` (3-tuple of int arrays, in units of `edge`
    cells), clipped to the grid."""
    cmin = tuple(nijk[a] * edge for a in range(3))
    cmax = tuple(jnp.minimum((nijk[a] + 1) * edge, res[a]) - 1 for a in range(3))
    lo3, h3 = _split3(lo), _split3(h)
    blo, _ = _cell_boxes(cmin, lo3, h3)
    _, bhi = _cell_boxes(cmax, lo3, h3)
    return blo, bhi


_tile_pairs_jit = jax.jit(_tile_pairs_impl, static_argnums=(9, 10))


def _pow2(x, lo=1):
    return int(max(lo, 1 << int(math.ceil(math.log2(max(int(x), 1))))))


def _pair_cells(tl, res, tile):
    """Cells of tiles `tl (P,)`: 3-tuple of `(P, S^3)` int arrays and the `inside`
    mask (cells past the grid's far faces are outside)."""
    _, nty, ntz = (-(-res[a] // tile) for a in range(3))
    s = tile
    loc = jnp.arange(s * s * s, dtype=jnp.int32)
    lx, ly, lz = loc // (s * s), (loc // s) % s, loc % s
    tx, ty, tz = tl // (nty * ntz), (tl // ntz) % nty, tl % ntz
    ijk = (tx[:, None] * s + lx[None], ty[:, None] * s + ly[None], tz[:, None] * s + lz[None])
    inside = (ijk[0] < res[0]) & (ijk[1] < res[1]) & (ijk[2] < res[2])
    return ijk, inside


def _pair_counts_impl(p, light, tl, acc, lo, h, res, tile):
    """Ball-test counts of flat (light, tile) pairs whose tile lies in front of the
    light's plane (by a margin: there the ball test alone decides, :func:`ball_box`),
    no padding to the tile's light count: adds each pair's hits to `acc (num_tiles,
    S^3)` int32, the candidate counts per tile cell (donated: updated in place, one
    buffer for all chunks). `p`: light params with a null light (index T, `R = -1`) for
    padding pairs."""
    ijk, inside = _pair_cells(tl, res, tile)
    blo, bhi = _cell_boxes(ijk, _split3(lo), _split3(h))
    c, _, big_r, _, _, _ = _gather(p, light, lambda x: x[:, None])
    hit = ball_box(c, big_r, blo, bhi)[0]
    return acc.at[tl].add((hit & inside).astype(jnp.int32))


_pair_counts_jit = jax.jit(_pair_counts_impl, static_argnums=(6, 7), donate_argnums=(3,))

# per-cell states of :func:`_pair_state_impl`: no candidate, a candidate, and a cell
# whose exact test needs :func:`plane_hit`
_CELL_MISS, _CELL_HIT, _CELL_PLANE = 0, 1, 2


def _pair_state_impl(p, light, tl, lo, h, res, tile):
    """The cheap part of the exact test (:func:`cell_terms`) on flat (light, tile)
    pairs: `(P, S^3)` int8 per cell, `_CELL_HIT` where the light is a candidate by the
    cheap part alone, `_CELL_PLANE` where the test needs :func:`plane_hit` (the ball
    meets the cell, whose closest point lies behind the plane, and the cell crosses
    it, but does not lie wholly in the ball: :func:`box_in_ball`), else `_CELL_MISS`
    (cells outside the grid too)."""
    ijk, inside = _pair_cells(tl, res, tile)
    blo, bhi = _cell_boxes(ijk, _split3(lo), _split3(h))
    c, n, big_r, _, _, _ = _gather(p, light, lambda x: x[:, None])
    ball, front, _, _, zmax = cell_terms(c, n, big_r, blo, bhi)
    ball = ball & inside
    cross = jnp.where(box_in_ball(c, big_r, blo, bhi), _CELL_HIT, _CELL_PLANE)
    state = jnp.where(front, _CELL_HIT, jnp.where(zmax >= 0, cross, _CELL_MISS))
    return jnp.where(ball, state, _CELL_MISS).astype(jnp.int8)


_pair_state_jit = jax.jit(_pair_state_impl, static_argnums=(5, 6))


def _state_counts_impl(state, tl, acc):
    """Adds the `_CELL_HIT` cells of `state (P, S^3)` of tiles `tl (P,)` to `acc
    (num_tiles, S^3)` (donated). A kernel of its own on the materialised states: in the
    state kernel, XLA CPU would evaluate the states again inside the scatter's loop."""
    return acc.at[tl].add((state == _CELL_HIT).astype(jnp.int32))


_state_counts_jit = jax.jit(_state_counts_impl, donate_argnums=(2,))


def _plane_items(state, m):
    """Host side of :func:`_pair_state_impl` on the first `m` pairs: the `_CELL_PLANE`
    cells as `(pair, q)` int64, the pair's index in the chunk and the cell's in its
    node."""
    st = np.asarray(state)[:m]
    return np.divmod(np.flatnonzero(st.reshape(-1) == _CELL_PLANE), st.shape[1])


def _item_cells(node, q, edge, ngrid):
    """`(i, j, k)` int32 of the cells `q` (index in the node) of nodes `node` (linear
    index in the grid `ngrid` of nodes of `edge` cells), by lookup tables (cheaper than
    vector division)."""
    _, ny, nz = ngrid
    nn = np.arange(int(np.prod(ngrid)))
    qq = np.arange(edge ** 3)
    base = ((nn // (ny * nz)) * edge, ((nn // nz) % ny) * edge, (nn % nz) * edge)
    off = (qq // (edge * edge), (qq // edge) % edge, qq % edge)
    return tuple((base[a].astype(np.int32)[node] + off[a].astype(np.int32)[q]) for a in range(3))


def _plane_items_impl(p, light, i, j, k, lo, h):
    """:func:`plane_hit` of lights `light (N,)` against the cells `(i, j, k)` (int32)."""
    blo, bhi = _cell_boxes((i, j, k), _split3(lo), _split3(h))
    c, n, big_r, _, _, _ = _gather(p, light)
    return plane_hit(c, n, big_r, blo, bhi)


_plane_items_jit = jax.jit(_plane_items_impl)


def _plane_tests(jp, light, ijk, lo, h, t):
    """:func:`plane_hit` of (light, cell) items on the device, in padded chunks (numpy
    bool)."""
    out = np.zeros(light.size, bool)
    if light.size == 0:
        return out
    chunk = min(1 << 20, _pow2(light.size, 1024))
    jobs = [(base, m, _plane_items_jit(jp, *args, lo, h)) for base, (*args, m) in zip(
        range(0, light.size, chunk), _flat_chunks(light, ijk[0], t, chunk, *ijk[1:]))]
    for base, m, hit in jobs:
        out[base:base + m] = np.asarray(hit)[:m]
    return out


def _add_tile_counts(counts, acc, ntiles, tile, res):
    """`counts (cells,)` += the per-tile-cell counts `acc (num_tiles, S^3)` of every tile
    (linear tile and cell order), through a strided view of the grid (measured at
    100^3: 2.3-2.7 ms against 12-21 ms with index arrays)."""
    a = acc.reshape(tuple(ntiles) + (tile,) * 3).transpose(0, 3, 1, 4, 2, 5)
    a = a.reshape(tuple(n * tile for n in ntiles))
    grid = counts.reshape(res)
    grid += a[:res[0], :res[1], :res[2]]


def _tile_cell_index(tiles, ntiles, tile, res):
    """`(n, S^3)` linear cell index of each tile's cells, -1 outside the grid."""
    _, nty, ntz = ntiles
    tiles = np.asarray(tiles, np.int64)
    loc = np.arange(tile ** 3)
    lx, ly, lz = loc // (tile * tile), (loc // tile) % tile, loc % tile
    tx, ty, tz = tiles // (nty * ntz), (tiles // ntz) % nty, tiles % ntz
    # the tile's first cell plus the offsets of its cells (a tile's cells are a box)
    first = ((tx * tile) * res[1] + ty * tile) * res[2] + tz * tile
    cell = first[:, None] + ((lx * res[1] + ly) * res[2] + lz)[None]
    # only tiles at the far faces of the grid have cells outside it
    edge = np.nonzero(((tx + 1) * tile > res[0]) | ((ty + 1) * tile > res[1])
                      | ((tz + 1) * tile > res[2]))[0]
    if edge.size:
        ok = ((tx[edge, None] * tile + lx[None] < res[0])
              & (ty[edge, None] * tile + ly[None] < res[1])
              & (tz[edge, None] * tile + lz[None] < res[2]))
        cell[edge] = np.where(ok, cell[edge], -1)
    return cell


def _flat_chunks(light, tl, null, chunk, *more):
    """Yield fixed-size chunks of the `(light, tile)` pairs (padded with the null light
    and tile 0), of any `more` int32 arrays alongside them (padded with 0), and the
    number of real pairs in each."""
    for base in range(0, light.size, chunk):
        m = min(chunk, light.size - base)
        out = []
        for x, fill in ((light, null), (tl, 0), *((y, 0) for y in more)):
            y = np.full(chunk, fill, np.int32)
            y[:m] = x[base:base + m]
            out.append(y)  # numpy: the jitted kernel transfers it
        yield (*out, m)


def _count_stage(light, tl, counts, jp, lo, h, res, tile, t, num_tiles, ntiles, chunk,
                 host, work, front=False):
    """Candidate counts of (light, tile) pairs. `front`: every pair's tile lies in front
    of its light's plane (:func:`_pair_counts_impl`); else the cheap part of the test
    runs on every cell (:func:`_pair_state_impl`) and :func:`plane_hit` on the cells
    that need it, found by the host workers at the end. Appends the dispatch of each
    chunk to the deque `work` and returns a function that adds the counts to `counts`
    once called (it first runs what is left of `work`)."""
    if light.size == 0:
        return lambda: None
    chunk = min(chunk, _pow2(light.size, 1024))
    # summed on the device: the chunks run back to back, one transfer
    acc = [jnp.zeros((num_tiles, tile ** 3), jnp.int32)]
    states = []

    def step(pl, pt, m):
        if front:
            acc[0] = _pair_counts_jit(jp, pl, pt, acc[0], lo, h, res, tile)
        else:
            state = _pair_state_jit(jp, pl, pt, lo, h, res, tile)
            acc[0] = _state_counts_jit(state, pt, acc[0])
            states.append((pl, pt, state, m))

    for args in _flat_chunks(light, tl, t, chunk):
        work.append(functools.partial(step, *args))

    def finish():
        _drain(work)
        _add_tile_counts(counts, np.asarray(acc[0]), ntiles, tile, res)
        if states:
            # the host workers are idle by now (measured: submitted with the dispatch,
            # the jobs waiting on the device held up the row sorts, 1.26 x the time;
            # behind the first key batch, 1.13 x)
            jobs = [(pl, pt, host.submit(_plane_items, st, m)) for pl, pt, st, m in states]
            items = [(pl[pair], pt[pair], q) for pl, pt, f in jobs for pair, q in [f.result()]]
            il = np.concatenate([x[0] for x in items])
            ijk = _item_cells(np.concatenate([x[1] for x in items]),
                              np.concatenate([x[2] for x in items]), tile, ntiles)
            hit = _plane_tests(jp, il, ijk, lo, h, t)
            lin = (ijk[0][hit].astype(np.int64) * res[1] + ijk[1][hit]) * res[2] + ijk[2][hit]
            np.add(counts, np.bincount(lin, minlength=counts.size).astype(np.int32),
                   out=counts)

    return finish


def default_tile(res) -> int:
    """Tile edge (cells) for the fast builder, for `m^3` cells: 8 from `m = 95` (subtiles
    of 4^3 cells; measured on Sponza at 100^3: 0.65, 0.78, 0.89 x the time of tile 6
    with 10k, 50k, 100k lights), 6 from `m = 70` (subtiles of 3^3 cells; 17-26% faster
    than 4 at 100^3, 8% at 80^3, even at 60^3, 10% slower at 50^3; tile 8 there was
    0.90 x at 80^3 but 1.05 x at 90^3 and 1.2 x at 75^3, too uneven to use), else
    `2 + m / 25` in [2, 4] (measured before the subtile level: smaller tiles prune
    better, larger ones enumerate fewer pairs). Even tiles get the subtile level
    (subtiles of `tile / 2`)."""
    m = float(np.cbrt(np.prod(res)))
    if m >= 95:
        return 8
    if m >= 70:
        return 6
    return int(min(4, max(2, round(2 + m / 25))))


_T = [0.0, 0.0]


def _tick(what, info=None):
    """Debug log of the stage just finished: wall and CPU time since the last tick, and
    `info()` (evaluated only when debug logging is on: it may scan large arrays)."""
    import logging
    import resource
    import time

    log = logging.getLogger(__name__)
    if not log.isEnabledFor(logging.DEBUG):
        return
    info = info() if info is not None else ()
    now = time.perf_counter()
    ru = resource.getrusage(resource.RUSAGE_SELF)
    cpu = ru.ru_utime + ru.ru_stime
    log.debug("%s %.3f s cpu %.3f %s", what, now - _T[0], cpu - _T[1], info)
    _T[0] = now
    _T[1] = cpu


def build_fast(params, lo, h, res, capacity, tile=None, pair_chunk=1 << 22, empty=-1):
    """Tiled builder; same output as :func:`build_seed`, with `empty` in the unused
    slots (-1 like :func:`build_seed`, or the grid's sentinel). Returns `(cells,
    counts)`; `cells` is 64-byte aligned, so `jax.device_put` takes it without a copy
    (measured for 100^3 x 32 lists: 10 against 70-78 ms)."""
    with concurrent.futures.ThreadPoolExecutor(_HOST_WORKERS,
                                               thread_name_prefix="grid-host") as host:
        # host worker threads: numpy releases the GIL, so they sort and compact while
        # the main thread runs the next JAX batches; they alone write `cells` and
        # `counts` while they have work, each batch to cells of its own (a tile's or a
        # subtile's cells belong to one batch)
        return _build_fast(host, params, lo, h, res, capacity, tile, pair_chunk, empty)


def _compact_pairs(pl, out, dest, n):
    """Host side of a chunk of :func:`_tile_pairs_impl`: writes the pairs that are not
    misses (light, tile, word) to `dest` (three arrays) from index `n`; returns how
    many."""
    tl, word = (np.asarray(x) for x in out)
    keep = word != 0
    m = int(np.count_nonzero(keep))
    for src, d in zip((pl, tl, word), dest):
        np.compress(keep, src, out=d[n:n + m])
    return m


def _aligned_full(shape, value, dtype, align=64):
    """`np.full(shape, value, dtype)` whose data starts on an `align`-byte boundary."""
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    raw = np.empty(size + align, np.uint8)
    off = -raw.ctypes.data % align
    out = raw[off:off + size].view(dtype).reshape(shape)
    out.fill(value)
    return out


def _build_fast(host, params, lo, h, res, capacity, tile, pair_chunk, empty):
    _tick("start")
    res = tuple(int(v) for v in res)
    tile = default_tile(res) if tile is None else int(tile)
    num_cells = int(np.prod(res))
    ntiles = tuple(-(-res[a] // tile) for a in range(3))
    num_tiles = int(np.prod(ntiles))
    k = int(capacity)
    t = params["c"].shape[0]
    margin = float(_MARGIN_REL * np.max(h))
    jpn = _device_params(params)
    lo_j, h_j = jnp.asarray(lo, jnp.float32), jnp.asarray(h, jnp.float32)

    # 1. (light, tile) pairs, enumerated in light order, in chunks of whole lights
    t0, ext = _tile_plan(params, lo, h, res, tile, margin)
    per_light = ext.prod(axis=1)
    starts = np.concatenate([[0], np.cumsum(per_light)]).astype(np.int64)
    if starts[-1] >= 2**31 - 2 * pair_chunk:
        raise ValueError("build_grid: too many light-tile pairs; use a larger tile")
    if per_light.size and per_light.max() >= 2**23:
        raise ValueError("build_grid: a light covers too many tiles; use a larger tile")
    t0_j = tuple(jnp.asarray(t0[:, a], jnp.int32) for a in range(3))
    ext_j = tuple(jnp.asarray(ext[:, a], jnp.int32) for a in range(3))
    total_pairs = int(starts[-1])
    chunk = min(_pow2(total_pairs, 1024), int(pair_chunk))
    pair_light = np.repeat(np.arange(t, dtype=np.int32), per_light)
    starts_j = jnp.asarray(starts[:-1], jnp.int32)
    jobs = []  # all dispatched first, then compacted (the worker thread did not help here)
    for base in range(0, total_pairs, chunk):
        pl = np.zeros(chunk, np.int32)
        m = min(chunk, total_pairs - base)
        pl[:m] = pair_light[base:base + m]
        out = _tile_pairs_jit(jpn, t0_j, ext_j, starts_j, pl, np.int32(base),
                              np.int32(m), lo_j, h_j, res, tile, margin)
        jobs.append((pl, out))
    # the pairs that are not misses, compacted straight into one buffer per array
    light, tl = np.empty(total_pairs, np.int32), np.empty(total_pairs, np.int32)
    word = np.empty(total_pairs, np.uint32)
    n = 0
    for pl, out in jobs:
        n += _compact_pairs(pl, out, (light, tl, word), n)
    light, tl, word = light[:n], tl[:n], word[:n]
    lb16, ub16, full, in_front = bound_fields(word)
    del word

    _tick("pairs", lambda: light.size)
    # 2. per tile: threshold tau = k-th largest lb among full lights; prune full lights
    # whose ub < tau (they cannot enter any cell's list of that tile; counted only)
    # (in the bfloat16 bits of the packed bounds: lb and ub >= 0, so bits order them)
    tau16 = np.full(num_tiles, -1, np.int32)  # -1: no threshold
    if full.any():
        # one sort: tile ascending, lb descending (uint32 keys while the tiles fit)
        wide = num_tiles > 1 << 17
        key = (tl[full].astype(np.int64) << 15) | (0x7FFF - lb16[full].astype(np.int64))
        key = key if wide else key.astype(np.uint32)
        key.sort()
        ft = (key >> 15).astype(np.int32)
        first = np.searchsorted(ft, np.arange(num_tiles), side="left")
        size = np.diff(np.append(first, ft.size))
        has = size >= k
        tau16[has] = 0x7FFF - (key[first[has] + k - 1] & 0x7FFF).astype(np.int32)
    del lb16
    # a light whose best priority over the tile is below tau cannot enter any list of
    # the tile: full ones are only counted (per tile), partial ones only tested
    low = ub16 < tau16[tl]
    pruned = full & low
    pruned_count = np.bincount(tl[pruned], minlength=num_tiles).astype(np.int32)
    count_only = ~full & low
    sel = ~low
    _tick("prune", lambda: dict(pruned=int(pruned.sum()), count_only=int(count_only.sum()),
                                in_front=int((count_only & in_front).sum()),
                                sel=int(sel.sum()), sel_full=int((sel & full).sum())))

    cells = _aligned_full((num_cells, k), empty, np.int32)
    counts = np.zeros(num_cells, np.int32)
    # every cell gets its tile's count of pruned full lights
    _add_tile_counts(counts, np.broadcast_to(pruned_count[:, None], (num_tiles, tile ** 3)),
                     ntiles, tile, res)
    flat_chunk = _pow2(max(1024, (1 << 21) // tile ** 3))
    dense = dict(jp=jpn, lo=lo_j, h=h_j, res=res, tile=tile, t=t, num_tiles=num_tiles,
                 ntiles=ntiles, chunk=flat_chunk)
    finish = []  # count-only work runs on the device while the selection goes on
    work = collections.deque()
    for front in (True, False):
        m = count_only & (in_front == front)
        finish.append(_count_stage(light[m], tl[m], counts, host=host, work=work,
                                   front=front, **dense))
    _tick("count-only")
    sub = tile // 2 if tile % 2 == 0 else tile
    finish.append(_select_stage(light[sel], tl[sel], tau16, cells, counts, jpn, lo_j, h_j,
                                res, tile, sub, k, t, margin, host, work, empty))
    _tick("select")
    # the host workers are idle now: the main thread alone adds the deferred counts
    for f in finish:
        f()
    _tick("select-count")
    return cells, counts


# ----------------------------------------------------------------------------------
# fast builder, selection: second pruning level and a packed sort


_INVALID = np.uint32(0xFFFFFFFF)
# the host sort writes uint64 words as two uint32 halves (:func:`_take_sorted`)
assert sys.byteorder == "little", "the grid builder's host sort assumes little endian"
# batches of exact keys in flight while the host sorts earlier ones (each about 4 MB)
_LOOKAHEAD = 8
# host worker threads (measured on 2 cores: 2 against 1, 4-9% faster; 3 no faster)
_HOST_WORKERS = 2


def _sort_hi(key):
    """uint32 upper word of the sort key of candidates: `hi << 32 | light` sorts ascending
    by key descending, then light index ascending (the order of `jax.lax.top_k` on keys
    in light order); non-candidates (`key < 0`) get `_INVALID` and sort last. The light
    index is added on the host (:func:`_take_sorted`): a `(..., 2)` word stack costs the
    key kernel about a third more on XLA CPU."""
    bits = jax.lax.bitcast_convert_type(jnp.where(key > 0, key, 0.0), jnp.uint32)  # -0 -> 0
    return jnp.where(key >= 0, jnp.uint32(0x7FFFFFFF) - bits, jnp.uint32(0xFFFFFFFF))


def _take_sorted(hi, light, k, empty=-1):
    """Host side of :func:`_sort_hi`: sort key words `hi (..., W)` uint32 of rows whose
    columns hold the lights `light` (broadcastable to `hi`) -> `(idx (..., k) int32
    light indices by priority, then `empty`; counts (...) int32 candidates per row)` via a
    row sort of `hi << 32 | light` as uint64. (Sorting truncated uint32 words with the
    column's rank in the low bits sorts 3.7x faster, but most rows have near-equal
    priorities among their first entries, faces of one colour close to the cell:
    measured on Sponza at 100^3, 69% of the rows come out in another order with 24 key
    bits.)"""
    # candidates per row: a pass over the words (measured per 4096 rows: 0.11-0.31 ms at
    # widths 64-192 against 0.35-0.6 ms for a bisection on the sorted rows, even at 384)
    counts = (hi != _INVALID).sum(-1, dtype=np.int32)
    v = np.empty(np.shape(hi), np.uint64)
    # the words written as their two uint32 halves (little endian: light, then key
    # word): two strided stores instead of a cast, a shift and an or (2-3x faster)
    half = v.view(np.uint32).reshape(v.shape + (2,))
    half[..., 1] = hi
    half[..., 0] = light
    # a whole-row sort beats partition + sort: numpy sorts uint64 with SIMD (AVX-512),
    # its partition does not (measured at widths 64-128: 0.30-0.51 s against
    # 0.44-0.69 s per million rows)
    v.sort(axis=-1)
    top = half[..., :k, :]
    idx = np.where(top[..., 1] == _INVALID, np.int32(empty), top[..., 0].view(np.int32))
    if idx.shape[-1] < k:
        pad = np.full(idx.shape[:-1] + (k - idx.shape[-1],), empty, np.int32)
        idx = np.concatenate([idx, pad], -1)
    return idx, counts


def _kth_bits(b, mask, lo_b, k, iters):
    """A threshold `T >= lo_b` per row such that at least `k` entries of the row with
    `mask` have `b >= T` (or `T = lo_b`): bisection on the int32 values `b >= 0` (the
    order-preserving bits of non-negative floats)."""
    b = jnp.where(mask, b, -1)
    # with at least k masked entries their smallest value is reached by all of them
    enough = jnp.sum(mask, axis=-1) >= k
    b_min = jnp.min(jnp.where(mask, b, jnp.int32(0x7FFFFFFF)), axis=-1)
    lo_b = jnp.where(enough, jnp.maximum(lo_b, b_min), lo_b)
    hi_b = jnp.max(b, axis=-1) + 1
    hi_b = jnp.maximum(hi_b, lo_b)
    for _ in range(iters):
        mid = lo_b + (hi_b - lo_b) // 2
        ok = jnp.sum(b >= mid[..., None], axis=-1) >= k
        lo_b = jnp.where(ok, mid, lo_b)
        hi_b = jnp.where(ok, hi_b, mid)
    return lo_b


def _subnode_cells(sub):
    loc = jnp.arange(sub ** 3, dtype=jnp.int32)
    return loc // (sub * sub), (loc // sub) % sub, loc % sub


def _subtile_bounds_impl(p, lights, tiles, lo, h, res, tile, sub, margin):
    """Second pruning level for a batch of tiles, first kernel. `lights (B, M)` padded
    with the null light (index T), `tiles (B,)` linear tile index. Classifies the tile's
    lights against its `(tile/sub)^3` subtiles (:func:`node_bounds`): words `(B, nsub,
    M)` of :func:`pack_bounds` (flag bit 31: full). One output, and a kernel of its own:
    XLA CPU splits a kernel with several outputs, or with an `optimization_barrier`,
    into loops over materialised intermediates (measured on Sponza batches: 6.7 ns per
    (light, subtile) here and 14 ns with :func:`_subtile_state_impl`, against 23 ns for
    both in one kernel with a barrier)."""
    _, nty, ntz = (-(-res[a] // tile) for a in range(3))
    ns = tile // sub
    nsub = ns ** 3
    qloc = jnp.arange(nsub, dtype=jnp.int32)
    qx, qy, qz = qloc // (ns * ns), (qloc // ns) % ns, qloc % ns
    t = tiles[:, None]
    tx, ty, tz = t // (nty * ntz), (t // ntz) % nty, t % ntz
    sijk = (tx * ns + qx, ty * ns + qy, tz * ns + qz)  # (B, nsub) in subtile units
    s_in = (sijk[0] * sub < res[0]) & (sijk[1] * sub < res[1]) & (sijk[2] * sub < res[2])
    blo, bhi = _node_box(tuple(x[..., None] for x in sijk), lo, h, res, sub)
    c, n, big_r, w, area, r = _gather(p, lights, lambda x: x[:, None, :])
    hit, full, lb, ub = node_bounds(c, n, big_r, w, area, r, blo, bhi, _split3(h), margin)
    return pack_bounds(hit & s_in[..., None], lb, ub, full, _in_front(c, n, big_r, blo, bhi,
                                                                      margin))


_subtile_bounds_jit = jax.jit(_subtile_bounds_impl, static_argnums=(5, 6, 7, 8))


def _subtile_state_impl(word, tau16, k, iters):
    """Second kernel: from the words of :func:`_subtile_bounds_impl` and `tau16 (B,)`,
    the bfloat16 bits of the tile's threshold (0: none), a subtile's threshold is the
    largest of `tau` and a value that at
    least `k` of its full lights' lower bounds reach (:func:`_kth_bits`): no cell of the
    subtile keeps a light whose upper bound is below it. The thresholds work on the
    packed bfloat16 bits (lb rounded down, ub up, tau down), so bounds stay bounds: a
    light is dropped only where its true upper bound is below the threshold.

    Returns `state (B, nsub, M)` int8 (:data:`_STATE`), packed on the host: not in the
    subtile; a partial light that is not a survivor (counted by exact tests: the ball
    test alone where the subtile lies in front of the light); a full light that is not
    a survivor (counted in every cell); a survivor (upper bound >= the threshold) whose
    subtile crosses its plane (some cells may need :func:`plane_hit`:
    :func:`_plane_masks`), or one whose keys need only the ball test (full, or the
    subtile in front)."""
    hit = word != 0
    lb16, ub16, full, front = bound_fields(word)
    thr = _kth_bits(lb16, hit & full, jnp.broadcast_to(tau16[:, None], word.shape[:2]), k,
                    iters)
    st = _STATE
    part = jnp.where(front, st.partial_front, st.partial)
    cls = jnp.where(hit, jnp.where(full, st.full, part), st.none).astype(jnp.int8)
    surv = jnp.where(full | front, st.survivor_easy, st.survivor).astype(jnp.int8)
    return jnp.where(hit & (ub16 >= thr[..., None]), surv, cls)


# states of a (light, subtile) pair from :func:`_subtile_state_impl`
_STATE = collections.namedtuple("_State", "none partial partial_front full survivor "
                                          "survivor_easy")(0, 1, 2, 3, 4, 5)


_subtile_state_jit = jax.jit(_subtile_state_impl, static_argnums=(2, 3))


def _select_rows_impl(p, lights, masks, nodes, lo, h, res, sub):
    """Exact keys of the cells of subtiles `nodes (B,)` (linear index in the grid of
    subtiles) against `lights (B, W)` (null-padded): sort key words `(B, sub^3, W)` of
    :func:`_sort_hi`. `masks`: a tuple of `(B, W)` uint32 words, bit `q % 32` of word
    `q // 32` set where :func:`plane_hit` fails for the subtile's cell `q` and the exact
    test needs it (:func:`_plane_masks`), so the kernel computes the cheap part alone.
    The candidate counts are counted on the host (:func:`_take_sorted`): a
    reduction in this kernel would make XLA CPU evaluate the keys again inside the
    count's loop, an `optimization_barrier` against that splits the kernel into
    materialised loops, and a kernel of its own cost 0.2 s of CPU at 100^3 x 100k."""
    _, sy, sz = (-(-res[a] // sub) for a in range(3))
    cx, cy, cz = _subnode_cells(sub)
    sx_, sy_, sz_ = nodes // (sy * sz), (nodes // sz) % sy, nodes % sz
    ijk = (sx_[:, None] * sub + cx[None], sy_[:, None] * sub + cy[None],
           sz_[:, None] * sub + cz[None])
    inside = (ijk[0] < res[0]) & (ijk[1] < res[1]) & (ijk[2] < res[2])
    clo, chi = _cell_boxes(tuple(x[..., None] for x in ijk), _split3(lo), _split3(h))
    c, n, big_r, w, area, r = _gather(p, lights, lambda x: x[:, None, :])
    q = jnp.arange(sub ** 3, dtype=jnp.uint32)[None, :, None]
    word = masks[0][:, None, :]
    for i in range(1, len(masks)):
        word = jnp.where(q >= 32 * i, masks[i][:, None, :], word)
    plane = ((word >> (q & jnp.uint32(31))) & jnp.uint32(1)) == 0
    key = cell_keys(c, n, big_r, w, area, r, clo, chi, plane=plane)
    key = jnp.where(inside[..., None], key, -1.0)
    return _sort_hi(key)


_select_rows_jit = jax.jit(_select_rows_impl, static_argnums=(6, 7))


def _node_cells(nodes, res, edge):
    """`(n, edge^3)` linear cell index of nodes of `edge` cells (linear index in the grid
    of nodes), -1 outside the grid."""
    nn = tuple(-(-res[a] // edge) for a in range(3))
    return _tile_cell_index(np.asarray(nodes), nn, edge, res)


def _width_buckets(m):
    """Padded widths for row lengths `m`: powers of two and 1.5 x powers of two."""
    m = np.maximum(np.asarray(m), 1)
    p2 = _pow2_array(m)
    p15 = (p2 // 4) * 3
    return np.where((p15 >= m) & (p15 >= 8), p15, p2)


def _bucketed_rows(values, seg_len, widths, per_row, budget, null):
    """Rows of segments (consecutive in `values`, lengths `seg_len`), bucketed by their
    padded `widths`: yields per bucket the indices of its segments, their rows
    `(rows, width)` (null-padded, `rows` a multiple of `batch`) and `batch`, the rows per
    kernel call (a power of two with about `budget` entries of `per_row` each)."""
    order = np.argsort(widths, kind="stable")
    values, pos = _regroup(values, seg_len, order)  # each bucket's segments contiguous
    w, n = widths[order], seg_len[order]
    edges = np.flatnonzero(np.diff(w)) + 1
    for r0, r1 in zip(np.r_[0, edges], np.r_[edges, w.size]):
        width, nb = int(w[r0]), int(r1 - r0)
        batch = min(_pow2(max(1, budget // (per_row * width))), _pow2(nb))
        rows = -(-nb // batch) * batch
        lid = _pad_segments(values[pos[r0]:pos[r0] + n[r0:r1].sum()], n[r0:r1], width, null,
                            rows)
        yield order[r0:r1], lid, batch


def _regroup(values, seg_len, order):
    """`values` (an array, or a list of arrays gathered alike) made of consecutive
    segments (lengths `seg_len`) with the segments put in `order` (one gather); returns
    it and each reordered segment's start."""
    cnt = seg_len[order]
    pos = np.cumsum(cnt) - cnt
    src = (np.cumsum(seg_len) - seg_len)[order]
    size = int(seg_len.sum())
    idx = np.repeat(src - pos, cnt) + np.arange(size)
    if isinstance(values, list):
        return [v[idx] for v in values], pos
    return values[idx], pos


def _pad_segments(values, seg_len, width, null, rows, dtype=np.int32):
    """`(rows, width)` rows (`rows >= seg_len.size`) whose first ones hold the consecutive
    segments of `values` (lengths `seg_len`, each <= width), null-padded."""
    out = np.full((rows, width), null, dtype)
    out[:seg_len.size][np.arange(width) < seg_len[:, None]] = values
    return out


def _finish_rows(cells, counts, hi, lid, nodes, res, sub, k, empty):
    """Host side of a batch of :func:`_select_rows_impl`: `hi` its sort words, `lid (m,
    W)` the lights of the batch's subtiles `nodes (m,)` in the first `W` columns of `hi`
    (the others padding); sorts the rows and writes their lists (`empty` in unused
    slots) and counts."""
    m, width = lid.shape
    cell = _node_cells(nodes, res, sub)
    idx, cnt = _take_sorted(np.asarray(hi)[:m, :, :width], lid[:, None, :], k, empty)
    _write_lists(cells, counts, cell, idx, cnt)


def _write_lists(cells, counts, cell, idx, cnt):
    """`cells[cell] = idx`, `counts[cell] += cnt` where `cell >= 0` (`cell (...,)` of
    distinct cells, `idx (..., k)`, `cnt (...,)`)."""
    if cell.min(initial=0) < 0:
        ok = cell >= 0
        cell, idx, cnt = cell[ok], idx[ok], cnt[ok]
    else:  # no masked copies where every cell is inside the grid (most batches)
        cell, idx, cnt = cell.reshape(-1), idx.reshape(-1, idx.shape[-1]), cnt.reshape(-1)
    cells[cell] = idx
    counts[cell] += cnt


def _pow2_array(x):
    """Elementwise smallest power of two `>= max(x, 1)` (int64 numpy)."""
    x = np.maximum(np.asarray(x), 1)
    return 1 << np.ceil(np.log2(x)).astype(np.int64)


# rows (subtile cells) per key kernel call, and subtiles (measured at 100^3 and 50^3:
# 4096 rows of 128 subtiles of 27 cells, 1024 rows of 128 subtiles of 8 cells; more rows
# pad more, fewer cost more calls)
_ROWS_PER_CALL = 4096
_SUBTILES_PER_CALL = 128


def _classify_host(out, lid, nodes, counts, geo):
    """Host side of one batch of :func:`_subtile_state_impl` (runs on a host worker
    thread) for rows of lights `lid (m, M)` of tiles `nodes (m,)`: adds the counts of
    full non-survivors to `counts` and returns the survivors in (tile, subtile, light)
    order with a flag for those whose exact test may need :func:`plane_hit` (the
    subtile crosses the light's plane), the busy subtiles, their numbers of survivors,
    and the partial non-survivors `(lights, subtiles)` (those with the subtile in front
    of the light, the others)."""
    ns, (nty, ntz), (qx, qy, qz), sgrid = geo["ns"], geo["ngrid"][1:], geo["q"], geo["sgrid"]
    m = nodes.size
    state = np.asarray(out)[:m]
    tx, ty, tz = nodes // (nty * ntz), (nodes // ntz) % nty, nodes % ntz
    sx, sy, sz = tx[:, None] * ns + qx, ty[:, None] * ns + qy, tz[:, None] * ns + qz
    s_ok = (sx < sgrid[0]) & (sy < sgrid[1]) & (sz < sgrid[2])
    snode = np.where(s_ok, (sx * sgrid[1] + sy) * sgrid[2] + sz, 0)  # (m, nsub)
    # full lights that are not survivors: counted in every cell of the child
    cnt_full = np.count_nonzero(state == _STATE.full, axis=-1)[s_ok]
    if cnt_full.any():
        cell = _node_cells(snode[s_ok], geo["res"], geo["sub"])
        okc = cell >= 0
        counts[cell[okc]] += np.broadcast_to(cnt_full[:, None], cell.shape)[okc]
    lid_b = np.broadcast_to(lid[:, None, :], state.shape)
    snode_b = np.broadcast_to(snode[..., None], state.shape)
    parts = [(lid_b[x], snode_b[x]) for x in (state == _STATE.partial_front,
                                              state == _STATE.partial)]
    surv = state >= _STATE.survivor  # either kind
    n_surv = np.count_nonzero(surv, axis=-1)
    busy_q = n_surv > 0
    return lid_b[surv], state[surv] == _STATE.survivor, snode[busy_q], n_surv[busy_q], parts


def _subtile_stage(values, seg_len, nodes, tau, edge, child, counts, jpn, lo, h, res, k, t,
                   margin, host, work, iters):
    """The second pruning level: the lights of tiles of `edge` cells (segments of
    `values` with lengths `seg_len`, tile linear indices `nodes`, thresholds `tau` as
    bfloat16 bits, 0 for none) classified against each tile's subtiles of `child`
    cells. Adds the counts of the full non-survivors; returns the survivors of the busy
    subtiles and their flags (:func:`_classify_host`), the subtiles, their numbers of
    survivors, and the functions that add the counts of the partial non-survivors
    (their exact tests are dispatched here)."""
    ns = edge // child
    nsub = ns ** 3
    ngrid = tuple(-(-res[a] // edge) for a in range(3))
    sgrid = tuple(-(-res[a] // child) for a in range(3))
    qloc = np.arange(nsub)
    geo = dict(ns=ns, ngrid=ngrid, q=(qloc // (ns * ns), (qloc // ns) % ns, qloc % ns),
               sgrid=sgrid, res=res, sub=child)
    jobs = []
    widths = _pow2_array(np.maximum(seg_len, 8))
    # the host worker compacts each batch while the main thread runs the next
    for sel, lid, batch in _bucketed_rows(values, seg_len, widths, nsub, 1 << 20, t):
        nb = sel.size
        node_pad = np.zeros(lid.shape[0], np.int32)
        node_pad[:nb] = nodes[sel]
        tau_pad = np.zeros(lid.shape[0], np.int32)
        tau_pad[:nb] = tau[sel]
        for i in range(0, nb, batch):
            word = _subtile_bounds_jit(jpn, lid[i:i + batch], node_pad[i:i + batch], lo, h,
                                       res, edge, child, margin)
            out = _subtile_state_jit(word, tau_pad[i:i + batch], k, iters)
            m = min(batch, nb - i)
            jobs.append(host.submit(_classify_host, out, lid[i:i + m], node_pad[i:i + m],
                                    counts, geo))
    res_ = [f.result() for f in jobs]
    surv, general, child_nodes, n_surv = (np.concatenate([r[j] for r in res_])
                                          for j in range(4))
    finish = []
    # partial non-survivors: exact per-cell tests, dispatched now (they overlap the
    # host's later work instead of following it)
    for j, front in enumerate((True, False)):
        pl_ = np.concatenate([r[4][j][0] for r in res_])
        pn_ = np.concatenate([r[4][j][1] for r in res_])
        finish.append(_count_stage(pl_, pn_, counts, jpn, lo, h, res, child, t,
                                   int(np.prod(sgrid)), sgrid,
                                   _pow2(max(1024, (1 << 21) // child ** 3)), host,
                                   work, front=front))
    return surv, general, child_nodes, n_surv, finish


def _select_stage(light, tl, tau16, cells, counts, jpn, lo, h, res, tile, sub, k, t,
                  margin, host, work, empty, iters=8):
    """Lists of the cells of the tiles of (light, tile) pairs `light, tl` that survived
    the tile pruning (`tau16`: the bfloat16 bits of the tile thresholds, per tile, -1
    for none), through the subtiles of `sub` cells; adds their counts,
    except those of the partial non-survivors: their exact tests run on the device
    while the keys are sorted, and the returned function adds them (call it once the
    host workers are done)."""
    if light.size == 0:
        return lambda: None
    key = (tl.astype(np.int64) << 32) | light.astype(np.int64)
    key.sort()
    tl = (key >> 32).astype(np.int32)
    light = (key & 0xFFFFFFFF).astype(np.int32)
    del key
    m_t = np.bincount(tl, minlength=tau16.size)
    busy = np.nonzero(m_t > 0)[0]
    # each tile's row: its lights in light order (`light` is sorted by tile)
    surv, general, nodes, n_surv, finish = _subtile_stage(
        light, m_t[busy], busy, np.maximum(tau16[busy], 0), tile, sub, counts, jpn, lo, h,
        res, k, t, margin, host, work, iters)
    _tick("classify", lambda: dict(subtiles=nodes.size, survivors=surv.size,
                                   general=int(general.sum())))
    # the count-only work, dispatched from a host worker while the main thread computes
    # the plane masks: XLA CPU runs a thread's dispatches in order, so from this thread
    # it would hold up the masks' kernels
    dispatched = host.submit(_drain, work)
    masks = _plane_masks(surv, general, nodes, n_surv, jpn, lo, h, res, sub, t, host)
    _tick("plane masks")
    q3 = sub ** 3
    # batches of consecutive subtiles in order of their numbers of survivors (so in
    # width order), padded to the widest of each; consecutive batches of the same width
    # are padded at once
    widths = _width_buckets(np.maximum(n_surv, 8))
    order = np.argsort(n_surv, kind="stable")
    (surv, *masks), pos = _regroup([surv, *masks], n_surv, order)
    n_surv, widths, nodes = n_surv[order], widths[order], nodes[order]
    # subtiles per call: a power of two <= rows / q3, at most _SUBTILES_PER_CALL (the
    # more subtiles in a call, the wider their rows are padded)
    step = min(_SUBTILES_PER_CALL, max(1, _pow2(_ROWS_PER_CALL // q3 + 1) // 2))
    starts = np.arange(0, nodes.size, step)
    bw = np.maximum.reduceat(widths, starts)
    run_edges = np.flatnonzero(np.diff(bw) != 0) + 1
    dispatched.result()
    pending = collections.deque()
    for r0, r1 in zip(np.r_[0, run_edges], np.r_[run_edges, starts.size]):
        s0, s1 = int(starts[r0]), min(int(r1) * step, nodes.size)
        rows = (r1 - r0) * step
        nrow = np.zeros(rows, np.int32)
        nrow[:s1 - s0] = nodes[s0:s1]
        seg = slice(pos[s0], pos[s0] + n_surv[s0:s1].sum())
        lid = _pad_segments(surv[seg], n_surv[s0:s1], int(bw[r0]), t, rows)
        mrow = [_pad_segments(mk[seg], n_surv[s0:s1], int(bw[r0]), 0, rows, np.uint32)
                for mk in masks]
        for i in range(0, s1 - s0, step):
            m = min(step, s1 - s0 - i)
            # numpy arguments straight to the jitted kernel: one transfer, no eager op
            hi = _select_rows_jit(jpn, lid[i:i + step], tuple(x[i:i + step] for x in mrow),
                                  nrow[i:i + step], lo, h, res, sub)
            # the host sorts only the columns in use: past the call's most survivors they
            # are padding (measured at 100^3 x 100k: 137 M of the kernels' 166 M entries)
            used = int(n_surv[s0 + i:s0 + i + m].max())
            pending.append(host.submit(_finish_rows, cells, counts, hi, lid[i:i + m, :used],
                                       nrow[i:i + m], res, sub, k, empty))
            if len(pending) > _LOOKAHEAD:
                pending.popleft().result()
    while pending:
        pending.popleft().result()
    return lambda: [f() for f in finish]


def _drain(work):
    """Runs the functions in the deque `work` in order."""
    while work:
        work.popleft()()


def _plane_masks(surv, general, nodes, n_surv, jpn, lo, h, res, sub, t, host):
    """Per survivor (`surv`, in subtile order: `n_surv` each of subtiles `nodes`), the
    words of :func:`_select_rows_impl`'s masks: a bit set for each cell of its subtile
    whose exact test needs :func:`plane_hit` and fails it (elsewhere the bits are 0).
    Only the `general` survivors (the subtile crosses the light's plane) can have such
    cells: the cheap part of the test finds them (:func:`_pair_state_impl`), and the
    plane test runs on those alone (measured on Sponza at 100^3 x 100k: 0.92 M cells of
    the 51 M of the general survivors, 88% of which pass; the set bits, 0.1 M, are the
    failures)."""
    q3 = sub ** 3
    n64 = -(-q3 // 64)
    m64 = np.zeros((surv.size, n64), np.uint64)
    # the kernel's uint32 words: the halves of the uint64 ones (little endian)
    masks = [m64.view(np.uint32)[:, i] for i in range(-(-q3 // 32))]
    g = np.flatnonzero(general)
    if g.size == 0:
        return masks
    sgrid = tuple(-(-res[a] // sub) for a in range(3))
    gl, gn = surv[g], np.repeat(nodes, n_surv)[g]
    chunk = min(_pow2(max(1024, (1 << 21) // q3)), _pow2(g.size, 1024))
    jobs = [(base, host.submit(_plane_items, _pair_state_jit(jpn, pl, pt, lo, h, res, sub), m))
            for base, (pl, pt, m) in zip(range(0, g.size, chunk),
                                         _flat_chunks(gl, gn, t, chunk))]
    items = [(base + pair, q) for base, f in jobs for pair, q in [f.result()]]
    pair = np.concatenate([x[0] for x in items])
    q = np.concatenate([x[1] for x in items])
    hit = _plane_tests(jpn, gl[pair], _item_cells(gn[pair], q, sub, sgrid), lo, h, t)
    # the bits of the cells that fail it (few); items come in (survivor, cell) order,
    # so the bits of a mask word are contiguous
    miss = ~hit
    word = g[pair[miss]] * n64 + (q[miss] >> 6)
    if word.size:
        first = np.flatnonzero(np.r_[True, word[1:] != word[:-1]])
        bit = np.left_shift(np.uint64(1), (q[miss] & 63).astype(np.uint64))
        m64.reshape(-1)[word[first]] = np.bitwise_or.reduceat(bit, first)
    return masks
