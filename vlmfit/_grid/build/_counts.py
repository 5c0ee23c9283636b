"""Candidate counts by exact per-cell tests, for the (light, node) pairs that the
pruning keeps out of the lists (partial lights below a threshold), and the per-cell
plane tests (case 5 of the exact test) that the counts and the lists share.

Where a pair's node lies wholly in front of the light's plane (by a margin far above
float32 rounding), the exact test of its cells is the ball test alone (case 2); elsewhere
the cheap part of the test (cases 1-4) runs on every cell and :func:`plane_hit` on the
cells that need it. The per-node counts are summed on the device (one buffer for all
chunks, one transfer) and added to the grid's through a strided view.
"""

from __future__ import annotations

import dataclasses
import typing

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._grid.build._context import BuildContext, node_grid, pow2
from vlmfit._grid.build._exact import (
    ball_box,
    box_in_ball,
    cell_boxes,
    cell_terms,
    plane_hit,
    split3,
)
from vlmfit._grid.build._lights import gather


class CountPairs(typing.NamedTuple):
    """(light, node) pairs to count: `light`, `node` `(P,)` int32 (linear index in the
    grid of nodes of `edge` cells); `front`: every pair's node lies wholly in front of
    its light's plane (:func:`in_front`)."""

    light: np.ndarray
    node: np.ndarray
    edge: int
    front: bool


@dataclasses.dataclass(frozen=True)
class PendingCounts:
    """What :func:`dispatch_counts` left on the device for :func:`add_counts`: `acc
    (num_nodes, edge^3)` int32 counts per node cell (None: no pairs), and per chunk of
    pairs that may need plane tests `(lights, nodes, state, m)` (:func:`_pair_state_impl`
    states, `m` real pairs)."""

    edge: int
    acc: jax.Array | None
    states: tuple


def dispatch_counts(ctx: BuildContext, pairs: CountPairs, chunk=None) -> PendingCounts:
    """Dispatches the counting kernels of `pairs` in chunks of `chunk` pairs (default
    about 2^21 cells per chunk): the ball test where `pairs.front`, else the cheap part
    of the exact test, whose states say which cells need :func:`plane_hit`."""
    light, node, edge = pairs.light, pairs.node, pairs.edge
    if light.size == 0:
        return PendingCounts(edge, None, ())
    if chunk is None:
        chunk = pow2(max(1024, (1 << 21) // edge ** 3))
    chunk = min(chunk, pow2(light.size, 1024))
    acc = jnp.zeros((int(np.prod(node_grid(ctx.res, edge))), edge ** 3), jnp.int32)
    states = []
    for pl, pt, m in flat_chunks(light, node, ctx.num_lights, chunk):
        if pairs.front:
            acc = _pair_counts_jit(ctx.lights, pl, pt, acc, ctx.lo_dev, ctx.h_dev, ctx.res,
                                   edge)
        else:
            state = pair_state_jit(ctx.lights, pl, pt, ctx.lo_dev, ctx.h_dev, ctx.res, edge)
            acc = _state_counts_jit(state, pt, acc)
            states.append((pl, pt, state, m))
    return PendingCounts(edge, acc, tuple(states))


def add_counts(ctx: BuildContext, pending: PendingCounts, counts) -> None:
    """Adds the counts of :func:`dispatch_counts` to `counts (cells,)` int32: the
    per-cell counts summed on the device, then the cells that pass :func:`plane_hit`
    (found from the states by the host workers, tested on the device). Call it once the
    host workers are idle: their jobs here wait on the device and would hold up others."""
    if pending.acc is None:
        return
    edge, res = pending.edge, ctx.res
    ngrid = node_grid(res, edge)
    add_tile_counts(counts, np.asarray(pending.acc), ngrid, edge, res)
    if not pending.states:
        return
    jobs = [(pl, pt, ctx.host.submit(plane_items, st, m)) for pl, pt, st, m in pending.states]
    items = [(pl[pair], pt[pair], q) for pl, pt, f in jobs for pair, q in [f.result()]]
    il = np.concatenate([x[0] for x in items])
    ijk = item_cells(np.concatenate([x[1] for x in items]),
                     np.concatenate([x[2] for x in items]), edge, ngrid)
    hit = plane_tests(ctx, il, ijk)
    lin = (ijk[0][hit].astype(np.int64) * res[1] + ijk[1][hit]) * res[2] + ijk[2][hit]
    np.add(counts, np.bincount(lin, minlength=counts.size).astype(np.int32), out=counts)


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
    blo, bhi = cell_boxes(ijk, split3(lo), split3(h))
    c, _, big_r, _, _, _ = gather(p, light, lambda x: x[:, None])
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
    blo, bhi = cell_boxes(ijk, split3(lo), split3(h))
    c, n, big_r, _, _, _ = gather(p, light, lambda x: x[:, None])
    ball, front, _, _, zmax = cell_terms(c, n, big_r, blo, bhi)
    ball = ball & inside
    cross = jnp.where(box_in_ball(c, big_r, blo, bhi), _CELL_HIT, _CELL_PLANE)
    state = jnp.where(front, _CELL_HIT, jnp.where(zmax >= 0, cross, _CELL_MISS))
    return jnp.where(ball, state, _CELL_MISS).astype(jnp.int8)


pair_state_jit = jax.jit(_pair_state_impl, static_argnums=(5, 6))


def _state_counts_impl(state, tl, acc):
    """Adds the `_CELL_HIT` cells of `state (P, S^3)` of tiles `tl (P,)` to `acc
    (num_tiles, S^3)` (donated). A kernel of its own on the materialised states: in the
    state kernel, XLA CPU would evaluate the states again inside the scatter's loop."""
    return acc.at[tl].add((state == _CELL_HIT).astype(jnp.int32))


_state_counts_jit = jax.jit(_state_counts_impl, donate_argnums=(2,))


def plane_items(state, m):
    """Host side of :func:`_pair_state_impl` on the first `m` pairs: the `_CELL_PLANE`
    cells as `(pair, q)` int64, the pair's index in the chunk and the cell's in its
    node."""
    st = np.asarray(state)[:m]
    return np.divmod(np.flatnonzero(st.reshape(-1) == _CELL_PLANE), st.shape[1])


def item_cells(node, q, edge, ngrid):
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
    blo, bhi = cell_boxes((i, j, k), split3(lo), split3(h))
    c, n, big_r, _, _, _ = gather(p, light)
    return plane_hit(c, n, big_r, blo, bhi)


_plane_items_jit = jax.jit(_plane_items_impl)


def plane_tests(ctx: BuildContext, light, ijk):
    """:func:`plane_hit` of the lights `light (N,)` against the cells `ijk` (3-tuple of
    `(N,)` int32) on the device, in padded chunks: `(N,)` numpy bool."""
    out = np.zeros(light.size, bool)
    if light.size == 0:
        return out
    chunk = min(1 << 20, pow2(light.size, 1024))
    jobs = [(base, m, _plane_items_jit(ctx.lights, *args, ctx.lo_dev, ctx.h_dev))
            for base, (*args, m) in zip(range(0, light.size, chunk),
                                        flat_chunks(light, ijk[0], ctx.num_lights, chunk,
                                                    *ijk[1:]))]
    for base, m, hit in jobs:
        out[base:base + m] = np.asarray(hit)[:m]
    return out


def add_tile_counts(counts, acc, ntiles, tile, res):
    """`counts (cells,)` += the per-tile-cell counts `acc (num_tiles, S^3)` of every tile
    (linear tile and cell order), through a strided view of the grid (several times
    faster than index arrays)."""
    a = acc.reshape(tuple(ntiles) + (tile,) * 3).transpose(0, 3, 1, 4, 2, 5)
    a = a.reshape(tuple(n * tile for n in ntiles))
    grid = counts.reshape(res)
    grid += a[:res[0], :res[1], :res[2]]


def tile_cell_index(tiles, ntiles, tile, res):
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


def node_cells(nodes, res, edge):
    """`(n, edge^3)` linear cell index of nodes of `edge` cells (linear index in the grid
    of nodes), -1 outside the grid."""
    return tile_cell_index(np.asarray(nodes), node_grid(res, edge), edge, res)


def flat_chunks(light, tl, null, chunk, *more):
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
