"""The fast builder (`method="fast"`): the stages of one build, in order.

1. *Tiles* (:mod:`._tiles`): the (light, tile) pairs, classified with bounds.
2. *Tile thresholds* (:mod:`._tiles`): per tile `tau`; full lights with `ub < tau` are
   counted per tile, partial ones with `ub < tau` by exact per-cell tests
   (:mod:`._counts`), the others go on.
3. *Subtiles* (:mod:`._subtiles`): the same against each tile's subtiles, with a
   subtile threshold; its survivors go on, the others are counted.
4. *Selection* (:mod:`._select`, :mod:`._host_sort`): exact keys of the survivors'
   subtiles' cells, sorted per cell on the host (the keys computed on the host too where
   the compiled row passes are built, :mod:`._rows_native`; else by a device kernel,
   with plane masks computed before it).

Counts are exact in every cell (overflowing ones too): each (light, cell) pair is
counted once, by a full tile or subtile, by an exact count test, or by the selection.

**Threads.** XLA CPU runs one thread's dispatches in order (a small kernel dispatched
behind large ones waits for them), so independent device work is dispatched from a host
worker: the count kernels go from a worker while the main thread dispatches the plane
masks' kernels. The host's own work (compaction, the row sorts) runs on the workers
while the main thread dispatches the next JAX batch; numpy and XLA release the GIL. The
lists' array is allocated and filled on a worker at the start of the build, so its first
touch runs beside the stages before the selection instead of holding up the main thread.
With the compiled key pass the selection is host work alone: the two workers take its
batches in turn. Without it, the main thread dispatches the key kernel, which writes
into output buffers that the host has finished with (donated back to their run of
calls), since XLA CPU maps each large output afresh.
"""

from __future__ import annotations

import concurrent.futures

import numpy as np

from vlmfit._grid.build._context import BuildContext, aligned_full
from vlmfit._grid.build._counts import CountPairs, add_counts, add_tile_counts, dispatch_counts
from vlmfit._grid.build._select import key_batches, keys_on_host, plane_masks, select_lists
from vlmfit._grid.build._subtiles import Survivors, classify_subtiles
from vlmfit._grid.build._tiles import tile_pairs, tile_thresholds

# host worker threads: on 2 cores, two keep the row sorts off the critical path where one
# does not, and three are no faster
_HOST_WORKERS = 2


def default_tile(res) -> int:
    """Tile edge (cells) of the fast builder for `m^3` cells: 8 from `m = 95` (subtiles
    of 4^3 cells), 6 from `m = 70` (subtiles of 3^3 cells), else `2 + m / 25` rounded,
    in [2, 4]. Larger tiles enumerate fewer (light, tile) pairs, smaller ones prune
    better; even tiles get the subtile level (subtiles of `tile / 2`)."""
    m = float(np.cbrt(np.prod(res)))
    if m >= 95:
        return 8
    if m >= 70:
        return 6
    return int(min(4, max(2, round(2 + m / 25))))


def build_fast(params, lo, h, res, capacity, tile=None, pair_chunk=1 << 22, empty=-1,
               progress=None):
    """Tiled builder; same output as :func:`build_seed`, with `empty` in the unused
    slots (-1 like :func:`build_seed`, or the grid's sentinel).

    **Arguments:** `params` from :func:`light_params`; `lo`, `h`: `(3,)` float32 numpy,
    the grid's min corner and cell size; `res`: `(nx, ny, nz)`; `capacity`; `tile`: tile
    edge in cells (default :func:`default_tile`); `pair_chunk`: (light, tile) pairs per
    kernel call of stage 1; `progress`: optional `progress(done, total)` callback in
    steps (stages and selection batches; `total` grows once the batches are known).

    **Returns:** `(cells (C, capacity) int32, counts (C,) int32)`; `cells` is 64-byte
    aligned, so `jax.device_put` takes it without a copy.
    """
    res = tuple(int(v) for v in res)
    tile = default_tile(res) if tile is None else int(tile)
    with concurrent.futures.ThreadPoolExecutor(_HOST_WORKERS,
                                               thread_name_prefix="grid-host") as host:
        ctx = BuildContext.create(params, lo, h, res, capacity, tile, host, empty, progress)
        return _build(ctx, int(pair_chunk))


def _build(ctx: BuildContext, pair_chunk: int):
    clock = ctx.clock
    # the lists' array (fresh memory: 256 MB at 100^3 x 64, whose first touch costs more
    # than filling it) is made on a host worker while the stages before the selection run
    cells_job = ctx.host.submit(aligned_full, (ctx.num_cells, ctx.capacity), ctx.empty,
                                np.int32)
    pairs = tile_pairs(ctx, pair_chunk)
    clock.tick("pairs", lambda: pairs.light.size)
    tau16 = tile_thresholds(ctx, pairs)
    # a light whose best priority over the tile is below tau cannot enter any list of
    # the tile: full ones are only counted (per tile), partial ones only tested
    low = pairs.ub16 < tau16[pairs.tile]
    pruned = pairs.full & low
    count_only = ~pairs.full & low
    sel = ~low
    clock.tick("prune", lambda: dict(
        pruned=int(pruned.sum()), count_only=int(count_only.sum()),
        in_front=int((count_only & pairs.front).sum()), sel=int(sel.sum()),
        sel_full=int((sel & pairs.full).sum())))

    counts = np.zeros(ctx.num_cells, np.int32)
    # the host workers alone write `cells` and `counts` while they have work, each batch
    # to cells of its own (a tile's or a subtile's cells belong to one batch)
    pruned_count = np.bincount(pairs.tile[pruned], minlength=ctx.num_tiles).astype(np.int32)
    # every cell gets its tile's count of pruned full lights
    add_tile_counts(counts, np.broadcast_to(pruned_count[:, None],
                                            (ctx.num_tiles, ctx.tile ** 3)),
                    ctx.ntiles, ctx.tile, ctx.res)
    to_count = [CountPairs(pairs.light[m], pairs.tile[m], ctx.tile, front)
                for front in (True, False) for m in [count_only & (pairs.front == front)]]
    light, tl = pairs.light[sel], pairs.tile[sel]
    clock.tick("count-only")

    if light.size:
        surv, partial = classify_subtiles(ctx, light, tl, tau16, counts)
        to_count += partial
        clock.tick("classify", lambda: dict(subtiles=surv.nodes.size,
                                            survivors=surv.light.size,
                                            general=int(surv.general.sum())))
    else:
        surv = None
    # the count kernels, dispatched from a host worker while the main thread dispatches
    # the plane masks' kernels (from this thread they would hold those up)
    dispatched = ctx.host.submit(lambda: [dispatch_counts(ctx, p) for p in to_count])
    cells = cells_job.result()
    if surv is not None:
        _select(ctx, surv, dispatched, cells, counts)
    # the host workers are idle now: the main thread alone adds the counts
    for pending in dispatched.result():
        add_counts(ctx, pending, counts)
    clock.tick("select-count")
    return cells, counts


def _select(ctx: BuildContext, surv: Survivors, dispatched, cells, counts):
    """Stage 4 on the survivors; its sorts start once the count kernels are dispatched
    (`dispatched`), so that the host workers' sorts do not wait behind that job."""
    # the host's key pass runs the plane test itself; the key kernel reads it as masks
    on_host = keys_on_host(cells)
    masks = [] if on_host else plane_masks(ctx, surv)
    ctx.clock.tick("plane masks")
    batches = key_batches(ctx, surv, masks)
    dispatched.result()
    select_lists(ctx, batches, cells, counts, on_host)
    ctx.clock.tick("select")
