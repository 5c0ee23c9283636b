"""Stages 1 and 2 of the fast builder: the (light, tile) pairs and the tile thresholds.

1. *Tiles.* Each light's pairs are the tiles of `S^3` cells that its active
   hemisphere's (inflated) bounding box covers, enumerated in light order on the device
   and classified there (:func:`node_bounds`): misses are dropped, tiles wholly inside
   the half ball are *full*, and each pair gets bounds `lb <= P <= ub` of the priority
   over the tile's cells.
2. *Tile threshold.* `tau` = the `capacity`-th largest `lb` of the tile's full lights:
   every cell of the tile has at least `capacity` candidates of priority `>= tau`, so a
   light with `ub < tau` is in no list of the tile (it is only counted).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._grid.build._context import BuildContext, pow2
from vlmfit._grid.build._exact import split3
from vlmfit._grid.build._lights import gather
from vlmfit._grid.build._nodes import bound_fields, in_front, node_bounds, node_box, pack_bounds


@dataclasses.dataclass(frozen=True)
class TilePairs:
    """The (light, tile) pairs that are not misses, in light order.

    - `light`, `tile`: `(P,)` int32 light and linear tile index.
    - `lb16`, `ub16`: `(P,)` int32 bfloat16 bits of the priority bounds over the tile's
      cells (:func:`bound_fields`: they order as the bounds do).
    - `full`: `(P,)` bool, every cell of the tile is a candidate.
    - `front`: `(P,)` bool, the tile lies wholly in front of the light's plane
      (:func:`in_front`).
    """

    light: np.ndarray
    tile: np.ndarray
    lb16: np.ndarray
    ub16: np.ndarray
    full: np.ndarray
    front: np.ndarray


def tile_pairs(ctx: BuildContext, pair_chunk: int) -> TilePairs:
    """Stage 1: every light's (light, tile) pairs classified on the device in chunks of
    `pair_chunk` pairs (all dispatched first, then compacted on the host)."""
    t = ctx.num_lights
    t0, ext = tile_plan(ctx.params, ctx.lo, ctx.h, ctx.res, ctx.tile, ctx.margin)
    per_light = ext.prod(axis=1)
    starts = np.concatenate([[0], np.cumsum(per_light)]).astype(np.int64)
    if starts[-1] >= 2**31 - 2 * pair_chunk:
        raise ValueError("build_grid: too many light-tile pairs; use a larger tile")
    if per_light.size and per_light.max() >= 2**23:
        raise ValueError("build_grid: a light covers too many tiles; use a larger tile")
    t0_j = tuple(jnp.asarray(t0[:, a], jnp.int32) for a in range(3))
    ext_j = tuple(jnp.asarray(ext[:, a], jnp.int32) for a in range(3))
    total_pairs = int(starts[-1])
    chunk = min(pow2(total_pairs, 1024), int(pair_chunk))
    pair_light = np.repeat(np.arange(t, dtype=np.int32), per_light)
    starts_j = jnp.asarray(starts[:-1], jnp.int32)
    jobs = []
    for base in range(0, total_pairs, chunk):
        pl = np.zeros(chunk, np.int32)
        m = min(chunk, total_pairs - base)
        pl[:m] = pair_light[base:base + m]
        out = _tile_pairs_jit(ctx.lights, t0_j, ext_j, starts_j, pl, np.int32(base),
                              np.int32(m), ctx.lo_dev, ctx.h_dev, ctx.res, ctx.tile,
                              ctx.margin)
        jobs.append((pl, out))
    # the pairs that are not misses, compacted straight into one buffer per array
    light, tl = np.empty(total_pairs, np.int32), np.empty(total_pairs, np.int32)
    word = np.empty(total_pairs, np.uint32)
    n = 0
    for pl, out in jobs:
        n += _compact_pairs(pl, out, (light, tl, word), n)
    light, tl, word = light[:n], tl[:n], word[:n]
    lb16, ub16, full, front = bound_fields(word)
    return TilePairs(light=light, tile=tl, lb16=lb16, ub16=ub16, full=full, front=front)


def tile_thresholds(ctx: BuildContext, pairs: TilePairs) -> np.ndarray:
    """Stage 2: `(num_tiles,)` int32 per tile the bfloat16 bits of `tau`, the
    `capacity`-th largest `lb` of its full lights, -1 for tiles with fewer full lights
    (no threshold). The bits order as the bounds do (both are >= 0)."""
    k, num_tiles = ctx.capacity, ctx.num_tiles
    tau16 = np.full(num_tiles, -1, np.int32)
    full = pairs.full
    if full.any():
        # one sort: tile ascending, lb descending (uint32 keys while the tiles fit)
        wide = num_tiles > 1 << 17
        key = ((pairs.tile[full].astype(np.int64) << 15)
               | (0x7FFF - pairs.lb16[full].astype(np.int64)))
        key = key if wide else key.astype(np.uint32)
        key.sort()
        ft = (key >> 15).astype(np.int32)
        first = np.searchsorted(ft, np.arange(num_tiles), side="left")
        size = np.diff(np.append(first, ft.size))
        has = size >= k
        tau16[has] = 0x7FFF - (key[first[has] + k - 1] & 0x7FFF).astype(np.int32)
    return tau16


def _halfball_bbox(c, n, big_r):
    """`(T, 3)` lo and hi of the half ball's bounding box (numpy)."""
    # support of {|u| <= R, n.u >= 0} in direction +e_i: R if n_i >= 0 else
    # R sqrt(1 - n_i^2); in -e_i: R if n_i <= 0 else R sqrt(1 - n_i^2)
    side = np.sqrt(np.maximum(1.0 - n * n, 0.0))
    up = np.where(n >= 0, 1.0, side) * big_r[:, None]
    down = np.where(n <= 0, 1.0, side) * big_r[:, None]
    return c - down, c + up


def tile_plan(params, lo, h, res, tile, margin):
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
    # caller; XLA CPU divides int32 vectors element by element, several times slower)
    e2 = jnp.maximum(ext[2][light], 1).astype(jnp.float32)
    e1 = jnp.maximum(ext[1][light], 1).astype(jnp.float32)
    lf = local.astype(jnp.float32)
    rest = jnp.floor((lf + 0.5) / e2)
    txf = jnp.floor((rest + 0.5) / e1)
    tz = (lf - rest * e2).astype(jnp.int32)
    ty = (rest - txf * e1).astype(jnp.int32)
    tijk = (t0[0][light] + txf.astype(jnp.int32), t0[1][light] + ty, t0[2][light] + tz)
    blo, bhi = node_box(tijk, lo, h, res, tile)
    g = gather(p, light)
    hit, full, lb, ub = node_bounds(*g, blo, bhi, split3(h), margin)
    tile_lin = (tijk[0] * nty + tijk[1]) * ntz + tijk[2]
    return tile_lin.astype(jnp.int32), pack_bounds(valid & hit, lb, ub, full,
                                                   in_front(g[0], g[1], g[2], blo, bhi, margin))


_tile_pairs_jit = jax.jit(_tile_pairs_impl, static_argnums=(9, 10))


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
