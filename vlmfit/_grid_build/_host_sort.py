"""The selection's sort: the key kernel returns one uint32 word per (cell, light), and
the host sorts each cell's row of `word << 32 | light` as uint64 (key descending, then
the lower light index: `lax.top_k`'s order; non-candidates last), keeps its first
`capacity` entries and counts its candidates in the same pass."""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from ._context import BuildContext
from ._counts import node_cells

# the sort word of non-candidates
INVALID = np.uint32(0xFFFFFFFF)
# the host sort writes uint64 words as two uint32 halves (:func:`take_sorted`)
assert sys.byteorder == "little", "the grid builder's host sort assumes little endian"


def sort_hi(key):
    """uint32 upper word of the sort key of candidates: `hi << 32 | light` sorts ascending
    by key descending, then light index ascending (the order of `jax.lax.top_k` on keys
    in light order); non-candidates (`key < 0`) get `INVALID` and sort last. The light
    index is added on the host (:func:`take_sorted`): on XLA CPU a `(..., 2)` word stack
    costs the key kernel more than the host's two strided stores."""
    bits = jax.lax.bitcast_convert_type(jnp.where(key > 0, key, 0.0), jnp.uint32)  # -0 -> 0
    return jnp.where(key >= 0, jnp.uint32(0x7FFFFFFF) - bits, jnp.uint32(0xFFFFFFFF))


def take_sorted(hi, light, k, empty=-1):
    """Host side of :func:`sort_hi`: sort key words `hi (..., W)` uint32 of rows whose
    columns hold the lights `light` (broadcastable to `hi`) -> `(idx (..., k) int32
    light indices by priority, then `empty`; counts (...) int32 candidates per row)` via a
    row sort of `hi << 32 | light` as uint64: the whole float key, since most rows have
    near-equal priorities among their first entries (faces of one colour close to the
    cell), which truncated keys would reorder."""
    # candidates per row: a pass over the words (cheaper than a bisection on the sorted
    # rows)
    counts = (hi != INVALID).sum(-1, dtype=np.int32)
    v = np.empty(np.shape(hi), np.uint64)
    # the words written as their two uint32 halves (little endian: light, then key
    # word): two strided stores instead of a cast, a shift and an or
    half = v.view(np.uint32).reshape(v.shape + (2,))
    half[..., 1] = hi
    half[..., 0] = light
    # a whole-row sort beats partition + sort: numpy sorts uint64 with SIMD (AVX-512),
    # its partition does not
    v.sort(axis=-1)
    top = half[..., :k, :]
    idx = np.where(top[..., 1] == INVALID, np.int32(empty), top[..., 0].view(np.int32))
    if idx.shape[-1] < k:
        pad = np.full(idx.shape[:-1] + (k - idx.shape[-1],), empty, np.int32)
        idx = np.concatenate([idx, pad], -1)
    return idx, counts


def finish_rows(ctx: BuildContext, cells, counts, hi, lid, nodes):
    """Host side of a batch of the key kernel (:mod:`._select`): `hi` its sort words,
    `lid (m, W)` the lights of the batch's subtiles `nodes (m,)` in the first `W` columns
    of `hi` (the others padding); sorts the rows and writes their lists (`ctx.empty` in
    unused slots) to `cells` and their counts to `counts`."""
    m, width = lid.shape
    cell = node_cells(nodes, ctx.res, ctx.sub)
    idx, cnt = take_sorted(np.asarray(hi)[:m, :, :width], lid[:, None, :], ctx.capacity,
                           ctx.empty)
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
