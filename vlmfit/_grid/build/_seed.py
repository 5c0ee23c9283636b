"""The seed's brute-force builder (`method="seed"`): every cell tests every light, in
chunks of cells, then a per-cell `top_k` of the keys."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._grid.build._exact import cell_boxes, cell_keys, split3


def cell_ijk(cell, res):
    """`(i, j, k)` of linear cell indices `cell` (row `(i * ny + j) * nz + k`)."""
    _, ny, nz = res
    return (cell // (ny * nz), (cell // nz) % ny, cell % nz)


def seed_args(params, lo, h, res, capacity, cell_chunk=None, n_chunks=None):
    """Arguments of `seed_jit` (device parameters, then the static `res, k, chunk,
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
    out_cells, out_counts = seed_jit(*args)
    cells = np.array(out_cells[:num_cells], np.int32)  # writable: `empty` goes in place
    counts = np.asarray(out_counts)[:num_cells]
    if k < capacity:
        cells = np.concatenate([cells, np.full((num_cells, capacity - k), -1, np.int32)], 1)
    if empty != -1:
        np.putmask(cells, cells < 0, np.int32(empty))
    return cells, counts


def _seed_impl(p, lo, h, res, k, chunk, n_chunks):
    """Lists `(n_chunks * chunk, k)` int32 (-1 in unused slots) and counts of the cells
    `0 ... n_chunks * chunk - 1` (those past the grid count 0), `p` the light parameters
    of :func:`vlmfit._grid.build.light_params` on the device."""
    c = tuple(p["c"][None, :, a] for a in range(3))
    n = tuple(p["n"][None, :, a] for a in range(3))
    big_r, w, area, r = (p[key][None, :] for key in ("R", "w", "A", "r"))
    lo3 = split3(lo)
    h3 = split3(h)
    num_cells = int(np.prod(res))

    def one(start):
        cell = start + jnp.arange(chunk, dtype=jnp.int32)
        ijk = tuple(x[:, None] for x in cell_ijk(cell, res))
        blo, bhi = cell_boxes(ijk, lo3, h3)
        key = cell_keys(c, n, big_r, w, area, r, blo, bhi)  # (chunk, T)
        count = jnp.sum(key >= 0, axis=1, dtype=jnp.int32)
        val, idx = jax.lax.top_k(key, k)
        idx = jnp.where(val >= 0, idx.astype(jnp.int32), -1)
        count = jnp.where(cell < num_cells, count, 0)
        return idx, count

    starts = jnp.arange(n_chunks, dtype=jnp.int32) * chunk
    idx, count = jax.lax.map(one, starts)
    return idx.reshape(-1, k), count.reshape(-1)


seed_jit = jax.jit(_seed_impl, static_argnums=(3, 4, 5, 6))
