"""The selection's sort: one uint32 word per (cell, light) (:func:`sort_hi`), and the
host sorts each cell's row of `word << 32 | light` as uint64 (key descending, then the
lower light index: `lax.top_k`'s order; non-candidates last), keeps its first
`capacity` entries and counts its candidates. Rows longer than :data:`PARTIAL_FROM`
words are partitioned at their `capacity`-th word and only the words before it sorted.

The uint64 rows are sorted in a scratch buffer that each host worker keeps for the
whole build (:class:`._context.SortScratch`): a fresh buffer per batch is fresh memory,
and its first touch (page faults, the kernel zeroing it) costs about as much as writing
it.

Two ways in, with the same lists: :func:`finish_keys`, where the compiled passes
(:mod:`._rows_native`) compute the rows' words from the lights and write the sorted
rows' lists and counts; and :func:`finish_rows`, numpy's passes over the device key
kernel's words. numpy's sort is the same in both."""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

import vlmfit._grid.build._rows_native as _rows_native
from vlmfit._grid.build._context import BuildContext
from vlmfit._grid.build._counts import node_cells

# the sort word of non-candidates
INVALID = np.uint32(0xFFFFFFFF)
# rows longer than this are partitioned before their first `k` words are sorted
# (:func:`sort_rows`): numpy sorts rows of up to 256 uint64 words in one SIMD sorting
# network, and partitions them in the same network; past it a sort costs about 1.5 x a
# partition (3.3-4.2 against 1.6-2.2 ns per word, rows of 257-1024 words)
PARTIAL_FROM = 256
# the smallest uint64 sort word of a non-candidate
_FIRST_INVALID = np.uint64(INVALID) << np.uint64(32)
# the host sort writes uint64 words as two uint32 halves (:func:`sort_rows`)
assert sys.byteorder == "little", "the grid builder's host sort assumes little endian"


def sort_hi(key):
    """uint32 upper word of the sort key of candidates: `hi << 32 | light` sorts ascending
    by key descending, then light index ascending (the order of `jax.lax.top_k` on keys
    in light order); non-candidates (`key < 0`) get `INVALID` and sort last. The light
    index is added on the host (:func:`sort_rows`): on XLA CPU a `(..., 2)` word stack
    costs the key kernel more than the host's two strided stores."""
    bits = jax.lax.bitcast_convert_type(jnp.where(key > 0, key, 0.0), jnp.uint32)  # -0 -> 0
    return jnp.where(key >= 0, jnp.uint32(0x7FFFFFFF) - bits, jnp.uint32(0xFFFFFFFF))


def sort_rows(hi, light, scratch=None, k=None):
    """Row sort of :func:`sort_hi` words `hi (..., W)` uint32 whose columns hold the
    lights `light` (int32, broadcastable to `hi`): returns `(half, counts)`, `half
    (..., W, 2)` uint32 the sorted `hi << 32 | light` words as their (light, key word)
    halves (in `scratch`'s buffer when given, :class:`._context.SortScratch`), and `counts (...)`
    int32 the candidates per row. The sort word is the whole float key, since most rows
    have near-equal priorities among their first entries (faces of one colour close to
    the cell), which truncated keys would reorder.

    `k`: only the first `k` words of each row are needed: where a row is longer than
    :data:`PARTIAL_FROM`, it is partitioned at its `k`-th word and only the first `k`
    are sorted (the words past them are the row's others, in no order)."""
    shape = np.shape(hi)
    v = np.empty(shape, np.uint64) if scratch is None else scratch.get(shape)
    # the words written as their two uint32 halves (little endian: light, then key
    # word): two strided stores instead of a cast, a shift and an or
    half = v.view(np.uint32).reshape(shape + (2,))
    half[..., 1] = hi
    half[..., 0] = np.asarray(light).view(np.uint32)  # a bit copy, no cast
    if sort_words(v, k):
        # candidates per row: a pass over the words (a partitioned row is not sorted
        # past its first k words)
        counts = (hi != INVALID).sum(-1, dtype=np.int32)
    else:
        counts = _sorted_counts(v)
    return half, counts


def sort_words(v, k=None) -> bool:
    """Sorts the rows of uint64 words `v (..., W)` in place, or where only their first
    `k` words are needed and `W > PARTIAL_FROM`, partitions them at the `k`-th word and
    sorts the first `k` (the words past them are the row's others, in no order). Returns
    whether it partitioned."""
    width = v.shape[-1]
    partial = k is not None and 0 < k < width and width > PARTIAL_FROM
    if partial:
        v.partition(k - 1, axis=-1)
        v[..., :k].sort(axis=-1)
    else:
        v.sort(axis=-1)
    return partial


def _sorted_counts(v):
    """Candidates per sorted row of words `v (..., W)` uint64 (C-contiguous): the length
    of the prefix below the first non-candidate word, by a bisection over all rows at
    once (`log2 W` gathers of one word per row: 0.6x the time of a pass over the rows'
    words at 100^3 x 64)."""
    width = v.shape[-1]
    flat = v.reshape(-1)
    base = np.arange(0, flat.size, width, dtype=np.intp) - 1
    pos = np.zeros(base.size, np.intp)
    step = 1 << max(width.bit_length() - 1, 0)
    while step and width:
        cand = pos + step
        # the word before `cand` (clamped into the row), a candidate's iff `cand` fits
        below = flat[base + np.minimum(cand, width)] < _FIRST_INVALID
        pos = np.where((cand <= width) & below, cand, pos)
        step >>= 1
    return pos.astype(np.int32).reshape(v.shape[:-1])


def take_sorted(hi, light, k, empty=-1):
    """:func:`sort_rows` as lists: `(idx (..., k) int32 light indices by priority, then
    `empty`; counts (...) int32 candidates per row)`."""
    half, counts = sort_rows(hi, light, k=k)
    top = half[..., :k, :]
    idx = np.where(top[..., 1] == INVALID, np.int32(empty), top[..., 0].view(np.int32))
    if idx.shape[-1] < k:
        pad = np.full(idx.shape[:-1] + (k - idx.shape[-1],), empty, np.int32)
        idx = np.concatenate([idx, pad], -1)
    return idx, counts


def finish_rows(ctx: BuildContext, cells, counts, hi, lid, nodes):
    """Host side of a batch of the key kernel (:mod:`._select`): `hi` its sort words,
    `lid (m, W)` the lights of the batch's subtiles `nodes (m,)` in the first `W` columns
    of `hi` (the others padding); sorts the rows and writes their lists to `cells`
    and adds their counts to `counts`. The batch's rows of `cells` must hold `ctx.empty`
    in every slot (as the builder's fresh lists do): only the slots of candidates are
    written."""
    m, width = lid.shape
    cell = node_cells(nodes, ctx.res, ctx.sub).reshape(-1)
    kk = min(ctx.capacity, width)
    half, cnt = sort_rows(np.asarray(hi)[:m, :, :width], lid[:, None, :], ctx.scratch, kk)
    # the first kk light indices of each sorted row (a strided view of the scratch)
    top = half[..., :kk, 0].view(np.int32).reshape(-1, kk)
    cnt = cnt.reshape(-1)
    if cell.min(initial=0) < 0:
        ok = cell >= 0
        cell, top, cnt = cell[ok], top[ok], cnt[ok]
    short = np.flatnonzero(cnt < kk)
    if 4 * short.size > cnt.size:
        # mostly rows of fewer than kk candidates (sparse scenes): one masked pass
        cells[cell, :kk] = np.where(np.arange(kk) < cnt[:, None], top, np.int32(ctx.empty))
    else:
        cells[cell, :kk] = top
        if short.size:  # their slots past the candidates back to empty
            rows = top[short]
            rows[np.arange(kk) >= cnt[short, None]] = ctx.empty
            cells[cell[short], :kk] = rows
    counts[cell] += cnt


def finish_keys(ctx: BuildContext, table, cells, counts, lid, nodes, width):
    """:func:`finish_rows` with the sort words computed on the host too
    (:func:`._rows_native.key_words`, the seed builder's keys bit for bit): `lid (m, >=
    width)` the lights of subtiles `nodes (m,)` (null-padded), `width` the columns in
    use; `table` the light arrays (:class:`._rows_native.KeyTable`)."""
    m = nodes.size
    q = ctx.sub ** 3
    cell = node_cells(nodes, ctx.res, ctx.sub).reshape(-1)
    kk = min(ctx.capacity, width)
    v = ctx.scratch.get((m * q, width))
    cnt = np.empty(m * q, np.int32)
    _rows_native.key_words(table, lid, nodes, ctx.lo, ctx.h, ctx.res, ctx.sub, v, cnt)
    sort_words(v, kk)
    _rows_native.write_lists(v, kk, np.ascontiguousarray(cell, np.int64), cnt, cells, counts)

