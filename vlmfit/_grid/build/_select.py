"""Stage 4 of the fast builder: the lists of the survivors' subtiles.

For each subtile the exact keys (:func:`cell_keys`, as in the seed builder) of its cells
against its survivors become sort words (:func:`sort_hi`); the host sorts each cell's
row and keeps its first `capacity` entries. Two ways, with the same lists:

- **On the host** (:func:`_select_host`, where the compiled row passes are built:
  :func:`keys_on_host`): the host workers compute each batch's sort words in compiled
  code, the plane test (case 5 of the exact test, :func:`plane_hit`) inline where it is
  needed, and sort and write its rows (:func:`finish_keys`). No kernel output to map and
  read back (206 M words of 4 bytes at Sponza 100^3 x 100k, capacity 64), no padding
  columns, no separate plane test pass.
- **On the device** (no compiler, or `VLMFIT_NATIVE=0`): the key kernel
  (:func:`_select_rows_impl`) returns the words and the host sorts them
  (:func:`finish_rows`). The failures of the plane test are found beforehand on the
  cells that need them and passed to the key kernel as bit masks per (light, subtile)
  (:func:`plane_masks`), so the key kernel computes the cheap part of the test alone.
"""

from __future__ import annotations

import collections
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import vlmfit._grid.build._rows_native as _rows_native
from vlmfit._grid.build._context import BuildContext, node_grid, pow2, pow2_array
from vlmfit._grid.build._counts import (
    flat_chunks,
    item_cells,
    pair_state_jit,
    plane_items,
    plane_tests,
)
from vlmfit._grid.build._exact import cell_boxes, cell_keys, split3
from vlmfit._grid.build._host_sort import finish_keys, finish_rows, sort_hi
from vlmfit._grid.build._lights import gather
from vlmfit._grid.build._subtiles import Survivors, pad_segments, regroup

# batches of exact keys in flight while the host sorts earlier ones (each a few MB)
_LOOKAHEAD = 8
# rows (subtile cells) per key kernel call, and at most this many subtiles: more rows
# pad more, fewer cost more calls
_ROWS_PER_CALL = 4096
_SUBTILES_PER_CALL = 128
# entries (cells x padded survivors) per key kernel call at most, where a whole call of
# subtiles would pass it (only the widest subtiles: the normal calls stay below it)
_ENTRIES_PER_CALL = _ROWS_PER_CALL * 2048
# sort words per batch of the host's key pass (:func:`_select_host`) at most, unless one
# subtile has more (8 MB). Sponza 100^3 x 100k, capacity 64, one process, medians of 5:
# 1.80 / 1.59 / 1.43 / 1.43 / 1.42 / 1.59 s from 2^17 to 2^22 words; Sibenik 0.93 / 0.86 /
# 1.03 s and Conference 0.75 / 0.71 / 0.82 s at 2^18 / 2^20 / 2^22 (smaller batches cost
# more in calls and Python than they gain in cache, larger ones lose the cache)
_HOST_WORDS = 1 << 20


def plane_masks(ctx: BuildContext, surv: Survivors) -> list:
    """Per survivor, the words of the key kernel's masks (:func:`_select_rows_impl`): a
    bit set for each cell of its subtile whose exact test needs :func:`plane_hit` and
    fails it (elsewhere the bits are 0); a list of `(N,)` uint32 arrays, word `i` for
    the cells `32 i ... 32 i + 31`. Only the `general` survivors (the subtile crosses
    the light's plane) can have such cells: the cheap part of the test finds them
    (:func:`_pair_state_impl`), and the plane test runs on those alone (few cells; most
    of them pass, so few bits are set)."""
    sub = ctx.sub
    q3 = sub ** 3
    n64 = -(-q3 // 64)
    m64 = np.zeros((surv.light.size, n64), np.uint64)
    # the kernel's uint32 words: the halves of the uint64 ones (little endian)
    masks = [m64.view(np.uint32)[:, i] for i in range(-(-q3 // 32))]
    g = np.flatnonzero(surv.general)
    if g.size == 0:
        return masks
    gl, gn = surv.light[g], np.repeat(surv.nodes, surv.n_surv)[g]
    chunk = min(pow2(max(1024, (1 << 21) // q3)), pow2(g.size, 1024))
    jobs = [(base, ctx.host.submit(plane_items, pair_state_jit(
                ctx.lights, pl, pt, ctx.lo_dev, ctx.h_dev, ctx.res, sub), m))
            for base, (pl, pt, m) in zip(range(0, g.size, chunk),
                                         flat_chunks(gl, gn, ctx.num_lights, chunk))]
    items = [(base + pair, q) for base, f in jobs for pair, q in [f.result()]]
    pair = np.concatenate([x[0] for x in items])
    q = np.concatenate([x[1] for x in items])
    hit = plane_tests(ctx, gl[pair], item_cells(gn[pair], q, sub, node_grid(ctx.res, sub)))
    # the bits of the cells that fail it (few); items come in (survivor, cell) order,
    # so the bits of a mask word are contiguous
    miss = ~hit
    word = g[pair[miss]] * n64 + (q[miss] >> 6)
    if word.size:
        first = np.flatnonzero(np.r_[True, word[1:] != word[:-1]])
        bit = np.left_shift(np.uint64(1), (q[miss] & 63).astype(np.uint64))
        m64.reshape(-1)[word[first]] = np.bitwise_or.reduceat(bit, first)
    return masks


@dataclasses.dataclass(frozen=True)
class KeyBatches:
    """The survivors laid out for the key kernel: subtiles in order of their numbers of
    survivors (so in width order), in calls of `rows` subtiles padded to the call's
    widest subtile.

    - `light`, `masks`: the survivors and their mask words (:func:`plane_masks`) in that
      order; `pos`: each subtile's first survivor in them.
    - `nodes`, `n_surv`: the subtiles and their numbers of survivors, in that order.
    - `runs`: `(s0, s1, rows, width)` per run of consecutive calls of one shape: the
      subtiles `s0 ... s1 - 1`, `rows` subtiles per call, `width` padded columns (a run
      is padded at once).
    """

    light: np.ndarray
    masks: list
    pos: np.ndarray
    nodes: np.ndarray
    n_surv: np.ndarray
    runs: list


def key_batches(ctx: BuildContext, surv: Survivors, masks) -> KeyBatches:
    """Orders the survivors (and their masks) into the key kernel's calls: `step`
    subtiles per call (about `_ROWS_PER_CALL` cells), fewer where that would pass
    `_ENTRIES_PER_CALL` entries (the widest subtiles, where one subtile can have many
    times the survivors of the others); the last of those calls holds no padding
    subtiles beyond a power of two."""
    q3 = ctx.sub ** 3
    widths = _width_buckets(np.maximum(surv.n_surv, 8))
    order = np.argsort(surv.n_surv, kind="stable")
    (light, *masks), pos = regroup([surv.light, *masks], surv.n_surv, order)
    n_surv, widths, nodes = surv.n_surv[order], widths[order], surv.nodes[order]
    # subtiles per call: a power of two <= rows / q3, at most _SUBTILES_PER_CALL (the
    # more subtiles in a call, the wider their rows are padded)
    step = min(_SUBTILES_PER_CALL, max(1, pow2(_ROWS_PER_CALL // q3 + 1) // 2))
    runs, i, total = [], 0, nodes.size
    while i < total:
        rows = step
        end = min(i + rows, total)
        width = int(widths[i:end].max())
        while rows > 1 and rows * q3 * width > _ENTRIES_PER_CALL:
            rows //= 2
            end = min(i + rows, total)
            width = int(widths[i:end].max())
        if rows < step and end - i < rows:
            rows = pow2(end - i)
        if runs and runs[-1][1] == i and runs[-1][2:] == (rows, width):
            runs[-1] = (runs[-1][0], end, rows, width)
        else:
            runs.append((i, end, rows, width))
        i = end
    return KeyBatches(light=light, masks=masks, pos=pos, nodes=nodes, n_surv=n_surv,
                      runs=runs)


def keys_on_host(cells) -> bool:
    """Whether the selection computes its keys on the host (:func:`_select_host`: the
    compiled row passes are there and `cells` is C-contiguous), which needs no plane
    masks (:func:`plane_masks`): the host's key pass runs the plane test itself."""
    return _rows_native.available() and cells.flags.c_contiguous


def select_lists(ctx: BuildContext, kb: KeyBatches, cells, counts, on_host: bool) -> None:
    """Writes the lists of the survivors' subtiles' cells to `cells` and adds their
    candidates to `counts`. `on_host` (:func:`keys_on_host`, decided once per build: the
    batches hold plane masks only without it): the host workers compute the keys too
    (:func:`_select_host`); else the main thread dispatches the key kernels and the host
    workers sort their rows (at most `_LOOKAHEAD` batches ahead of the sorts)."""
    if on_host:
        _select_host(ctx, kb, cells, counts)
        return
    t, nodes, n_surv = ctx.num_lights, kb.nodes, kb.n_surv
    pending = collections.deque()
    ctx.clock.add_steps(sum(-(-(s1 - s0) // step) for s0, s1, step, _ in kb.runs))
    q3 = ctx.sub ** 3
    for s0, s1, step, width in kb.runs:
        # the run's output buffers, each donated to a later call of the run once the host
        # has sorted its rows: XLA CPU maps a large output afresh on every call, whose
        # first touch (page faults, the kernel zeroing it) costs about as much as the
        # kernel's writes
        free = []
        rows = -(-(s1 - s0) // step) * step
        nrow = np.zeros(rows, np.int32)
        nrow[:s1 - s0] = nodes[s0:s1]
        seg = slice(kb.pos[s0], kb.pos[s0] + n_surv[s0:s1].sum())
        lid = pad_segments(kb.light[seg], n_surv[s0:s1], width, t, rows)
        mrow = [pad_segments(mk[seg], n_surv[s0:s1], width, 0, rows, np.uint32)
                for mk in kb.masks]
        for i in range(0, s1 - s0, step):
            m = min(step, s1 - s0 - i)
            # batches the host has finished hand their buffers back first (fewer fresh
            # ones per run)
            while pending and pending[0][0].done():
                _retire(pending.popleft(), ctx)
            out = free.pop() if free else _empty_out(step, q3, width)
            # numpy arguments straight to the jitted kernel: one transfer, no eager op
            hi = _select_rows_jit(ctx.lights, lid[i:i + step],
                                  tuple(x[i:i + step] for x in mrow), nrow[i:i + step],
                                  ctx.lo_dev, ctx.h_dev, out, ctx.res, ctx.sub)
            # the host sorts only the columns in use: past the call's most survivors they
            # are padding (most of the kernels' entries)
            used = int(n_surv[s0 + i:s0 + i + m].max())
            pending.append((ctx.host.submit(finish_rows, ctx, cells, counts, hi,
                                            lid[i:i + m, :used], nrow[i:i + m]), hi, free))
            if len(pending) > _LOOKAHEAD:
                _retire(pending.popleft(), ctx)
    while pending:
        _retire(pending.popleft(), ctx)


def _select_host(ctx: BuildContext, kb: KeyBatches, cells, counts) -> None:
    """:func:`select_lists` on the host workers alone: per batch of subtiles, the sort
    words (:func:`._rows_native.key_words`, the seed builder's bit for bit, only the
    columns in use), the row sort and the lists (:func:`finish_keys`)."""
    table = _rows_native.KeyTable(ctx.lights)
    t, nodes, n_surv = ctx.num_lights, kb.nodes, kb.n_surv
    q3 = ctx.sub ** 3
    jobs = []
    for s0, s1, step, width in kb.runs:
        seg = slice(kb.pos[s0], kb.pos[s0] + n_surv[s0:s1].sum())
        lid = pad_segments(kb.light[seg], n_surv[s0:s1], width, t, s1 - s0)
        # subtiles per batch: its words within about _HOST_WORDS
        sub_step = max(1, min(step, _HOST_WORDS // (q3 * width)))
        for i in range(0, s1 - s0, sub_step):
            b = slice(i, min(i + sub_step, s1 - s0))
            used = int(n_surv[s0 + b.start:s0 + b.stop].max())
            jobs.append(ctx.host.submit(finish_keys, ctx, table, cells, counts, lid[b],
                                        nodes[s0 + b.start:s0 + b.stop], used))
    ctx.clock.add_steps(len(jobs))
    for job in jobs:
        job.result()
        ctx.clock.step()


def _retire(job, ctx):
    """Waits for a batch's host side and hands its output buffer back to its run."""
    future, hi, free = job
    future.result()
    free.append(hi)
    ctx.clock.step()


def _empty_out(rows, q3, width):
    """A fresh output buffer of the key kernel, `(rows, q3, width)` uint32."""
    return jnp.empty((rows, q3, width), jnp.uint32)


def _width_buckets(m):
    """Padded widths for row lengths `m`: powers of two and 1.5 x powers of two."""
    m = np.maximum(np.asarray(m), 1)
    p2 = pow2_array(m)
    p15 = (p2 // 4) * 3
    return np.where((p15 >= m) & (p15 >= 8), p15, p2)


def _subnode_cells(sub):
    """`(i, j, k)` offsets of the `sub^3` cells of a subtile, in linear order."""
    loc = jnp.arange(sub ** 3, dtype=jnp.int32)
    return loc // (sub * sub), (loc // sub) % sub, loc % sub


def _select_rows_impl(p, lights, masks, nodes, lo, h, out, res, sub):
    """Exact keys of the cells of subtiles `nodes (B,)` (linear index in the grid of
    subtiles) against `lights (B, W)` (null-padded): sort key words `(B, sub^3, W)` of
    :func:`sort_hi`. `masks`: a tuple of `(B, W)` uint32 words, bit `q % 32` of word
    `q // 32` set where :func:`plane_hit` fails for the subtile's cell `q` and the exact
    test needs it (:func:`plane_masks`), so the kernel computes the cheap part alone.
    The candidates are counted on the host (:func:`finish_rows`): a reduction in this
    kernel would make XLA CPU evaluate the keys again inside the count's loop, an
    `optimization_barrier` against that splits the kernel into materialised loops, and
    a kernel of its own costs more than the host's pass over the words.

    `out`: a `(B, sub^3, W)` uint32 buffer that the kernel's output replaces (donated,
    unread: XLA writes the keys into it instead of fresh memory)."""
    del out
    _, sy, sz = (-(-res[a] // sub) for a in range(3))
    cx, cy, cz = _subnode_cells(sub)
    sx_, sy_, sz_ = nodes // (sy * sz), (nodes // sz) % sy, nodes % sz
    ijk = (sx_[:, None] * sub + cx[None], sy_[:, None] * sub + cy[None],
           sz_[:, None] * sub + cz[None])
    inside = (ijk[0] < res[0]) & (ijk[1] < res[1]) & (ijk[2] < res[2])
    clo, chi = cell_boxes(tuple(x[..., None] for x in ijk), split3(lo), split3(h))
    c, n, big_r, w, area, r = gather(p, lights, lambda x: x[:, None, :])
    q = jnp.arange(sub ** 3, dtype=jnp.uint32)[None, :, None]
    word = masks[0][:, None, :]
    for i in range(1, len(masks)):
        word = jnp.where(q >= 32 * i, masks[i][:, None, :], word)
    plane = ((word >> (q & jnp.uint32(31))) & jnp.uint32(1)) == 0
    key = cell_keys(c, n, big_r, w, area, r, clo, chi, plane=plane)
    key = jnp.where(inside[..., None], key, -1.0)
    return sort_hi(key)


_select_rows_jit = jax.jit(_select_rows_impl, static_argnums=(7, 8), donate_argnums=(6,),
                           keep_unused=True)
