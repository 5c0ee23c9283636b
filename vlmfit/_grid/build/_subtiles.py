"""Stage 3 of the fast builder: the second pruning level, on subtiles.

For each tile (`S` even), the lights that survived its threshold are classified against
its 8 subtiles of `(S/2)^3` cells with the tile test and bounds (:func:`node_bounds`); a
subtile's threshold is the larger of the tile's `tau` and a value reached by the `lb` of
at least `capacity` of its full lights (bisection on the packed bits,
:func:`kth_bits`). Lights with `ub` below it are counted only (full ones per subtile,
here; partial ones by exact per-cell tests, :mod:`._counts`); the others, the
*survivors*, go to the selection. Odd tiles have no second level: their one "subtile" is
the tile itself.
"""

from __future__ import annotations

import collections
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._grid.build._context import BuildContext, node_grid, pow2, pow2_array
from vlmfit._grid.build._counts import CountPairs, node_cells
from vlmfit._grid.build._exact import split3
from vlmfit._grid.build._lights import gather
from vlmfit._grid.build._nodes import bound_fields, in_front, node_bounds, node_box, pack_bounds

# bisection steps of the subtile threshold (:func:`kth_bits`)
_ITERS = 8


@dataclasses.dataclass(frozen=True)
class Survivors:
    """The survivors of the subtile pruning, grouped by subtile.

    - `light`: `(N,)` int32, `n_surv[i]` lights of subtile `nodes[i]` after those of the
      subtiles before it, in light order within a subtile.
    - `general`: `(N,)` bool, the subtile crosses the light's plane (some of its cells may
      need :func:`plane_hit`); else the ball test decides every cell's test with the
      cheap terms.
    - `nodes`: `(B,)` linear index of the busy subtiles in the grid of subtiles.
    - `n_surv`: `(B,)` their numbers of survivors (>= 1).
    """

    light: np.ndarray
    general: np.ndarray
    nodes: np.ndarray
    n_surv: np.ndarray


def classify_subtiles(ctx: BuildContext, light, tl, tau16, counts):
    """Stage 3 on the (light, tile) pairs `light, tl` that survived the tile thresholds
    `tau16` (per tile, -1 for none): adds the counts of the full non-survivors to `counts`
    (on the host workers) and returns the :class:`Survivors` and the partial
    non-survivors as two :class:`CountPairs` (subtile in front of the light, the
    others)."""
    key = (tl.astype(np.int64) << 32) | light.astype(np.int64)
    key.sort()
    tl = (key >> 32).astype(np.int32)
    light = (key & 0xFFFFFFFF).astype(np.int32)
    del key
    m_t = np.bincount(tl, minlength=tau16.size)
    busy = np.nonzero(m_t > 0)[0]
    # each tile's row: its lights in light order (`light` is sorted by tile)
    seg_len, tau = m_t[busy], np.maximum(tau16[busy], 0)
    edge, child, t = ctx.tile, ctx.sub, ctx.num_lights
    ns = edge // child
    nsub = ns ** 3
    qloc = np.arange(nsub)
    geo = dict(ns=ns, ngrid=node_grid(ctx.res, edge),
               q=(qloc // (ns * ns), (qloc // ns) % ns, qloc % ns),
               sgrid=node_grid(ctx.res, child), res=ctx.res, sub=child)
    jobs = []
    widths = pow2_array(np.maximum(seg_len, 8))
    # the host workers classify each batch while the main thread dispatches the next
    for sel, lid, batch in _bucketed_rows(light, seg_len, widths, nsub, 1 << 20, t):
        nb = sel.size
        node_pad = np.zeros(lid.shape[0], np.int32)
        node_pad[:nb] = busy[sel]
        tau_pad = np.zeros(lid.shape[0], np.int32)
        tau_pad[:nb] = tau[sel]
        for i in range(0, nb, batch):
            word = _subtile_bounds_jit(ctx.lights, lid[i:i + batch], node_pad[i:i + batch],
                                       ctx.lo_dev, ctx.h_dev, ctx.res, edge, child,
                                       ctx.margin)
            out = _subtile_state_jit(word, tau_pad[i:i + batch], ctx.capacity, _ITERS)
            m = min(batch, nb - i)
            jobs.append(ctx.host.submit(_classify_host, out, lid[i:i + m], node_pad[i:i + m],
                                        counts, geo))
    parts = [f.result() for f in jobs]
    surv, general, nodes, n_surv = (np.concatenate([p[j] for p in parts]) for j in range(4))
    partial = [CountPairs(np.concatenate([p[4][j][0] for p in parts]),
                          np.concatenate([p[4][j][1] for p in parts]), child, front)
               for j, front in enumerate((True, False))]
    return Survivors(light=surv, general=general, nodes=nodes, n_surv=n_surv), partial


def kth_bits(b, mask, lo_b, k, iters):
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


def _subtile_bounds_impl(p, lights, tiles, lo, h, res, tile, sub, margin):
    """Second pruning level for a batch of tiles, first kernel. `lights (B, M)` padded
    with the null light (index T), `tiles (B,)` linear tile index. Classifies the tile's
    lights against its `(tile/sub)^3` subtiles (:func:`node_bounds`): words `(B, nsub,
    M)` of :func:`pack_bounds` (flag bit 31: full). One output, and a kernel of its own:
    XLA CPU splits a kernel with several outputs, or with an `optimization_barrier`,
    into loops over materialised intermediates, so the two kernels together cost less
    than one that does both."""
    _, nty, ntz = (-(-res[a] // tile) for a in range(3))
    ns = tile // sub
    nsub = ns ** 3
    qloc = jnp.arange(nsub, dtype=jnp.int32)
    qx, qy, qz = qloc // (ns * ns), (qloc // ns) % ns, qloc % ns
    t = tiles[:, None]
    tx, ty, tz = t // (nty * ntz), (t // ntz) % nty, t % ntz
    sijk = (tx * ns + qx, ty * ns + qy, tz * ns + qz)  # (B, nsub) in subtile units
    s_in = (sijk[0] * sub < res[0]) & (sijk[1] * sub < res[1]) & (sijk[2] * sub < res[2])
    blo, bhi = node_box(tuple(x[..., None] for x in sijk), lo, h, res, sub)
    c, n, big_r, w, area, r = gather(p, lights, lambda x: x[:, None, :])
    hit, full, lb, ub = node_bounds(c, n, big_r, w, area, r, blo, bhi, split3(h), margin)
    return pack_bounds(hit & s_in[..., None], lb, ub, full, in_front(c, n, big_r, blo, bhi,
                                                                      margin))


_subtile_bounds_jit = jax.jit(_subtile_bounds_impl, static_argnums=(5, 6, 7, 8))


def _subtile_state_impl(word, tau16, k, iters):
    """Second kernel: from the words of :func:`_subtile_bounds_impl` and `tau16 (B,)`,
    the bfloat16 bits of the tile's threshold (0: none), a subtile's threshold is the
    largest of `tau` and a value that at least `k` of its full lights' lower bounds
    reach (:func:`kth_bits`): no cell of the subtile keeps a light whose upper bound
    is below it. The thresholds work on the packed bfloat16 bits (lb rounded down, ub
    up, tau down), so bounds stay bounds: a light is dropped only where its true upper
    bound is below the threshold.

    Returns `state (B, nsub, M)` int8 (:data:`_STATE`), packed on the host: not in the
    subtile; a partial light that is not a survivor (counted by exact tests: the ball
    test alone where the subtile lies in front of the light); a full light that is not
    a survivor (counted in every cell); a survivor (upper bound >= the threshold) whose
    subtile crosses its plane (some cells may need :func:`plane_hit`:
    :func:`plane_masks`), or one whose keys need only the ball test (full, or the
    subtile in front)."""
    hit = word != 0
    lb16, ub16, full, front = bound_fields(word)
    thr = kth_bits(lb16, hit & full, jnp.broadcast_to(tau16[:, None], word.shape[:2]), k,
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
    # full lights that are not survivors: counted in every cell of the subtile
    cnt_full = np.count_nonzero(state == _STATE.full, axis=-1)[s_ok]
    if cnt_full.any():
        cell = node_cells(snode[s_ok], geo["res"], geo["sub"])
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


def _bucketed_rows(values, seg_len, widths, per_row, budget, null):
    """Rows of segments (consecutive in `values`, lengths `seg_len`), bucketed by their
    padded `widths`: yields per bucket the indices of its segments, their rows
    `(rows, width)` (null-padded, `rows` a multiple of `batch`) and `batch`, the rows per
    kernel call (a power of two with about `budget` entries of `per_row` each)."""
    order = np.argsort(widths, kind="stable")
    values, pos = regroup(values, seg_len, order)  # each bucket's segments contiguous
    w, n = widths[order], seg_len[order]
    edges = np.flatnonzero(np.diff(w)) + 1
    for r0, r1 in zip(np.r_[0, edges], np.r_[edges, w.size]):
        width, nb = int(w[r0]), int(r1 - r0)
        batch = min(pow2(max(1, budget // (per_row * width))), pow2(nb))
        rows = -(-nb // batch) * batch
        lid = pad_segments(values[pos[r0]:pos[r0] + n[r0:r1].sum()], n[r0:r1], width, null,
                            rows)
        yield order[r0:r1], lid, batch


def regroup(values, seg_len, order):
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


def pad_segments(values, seg_len, width, null, rows, dtype=np.int32):
    """`(rows, width)` rows (`rows >= seg_len.size`) whose first ones hold the consecutive
    segments of `values` (lengths `seg_len`, each <= width), null-padded."""
    out = np.full((rows, width), null, dtype)
    out[:seg_len.size][np.arange(width) < seg_len[:, None]] = values
    return out
