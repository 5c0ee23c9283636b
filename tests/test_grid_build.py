"""The grid builders' internals: the exact candidate test, the fast tiled builder's
stages against the seed builder (bit-identical lists and counts), the host sort and the
benchmarks' seed kernel. The grid's public behaviour is in test_grid.py."""

from __future__ import annotations

import concurrent.futures
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vlmfit
from vlmfit._grid import build as gb
from vlmfit._grid.build import (
    _context,
    _counts,
    _exact,
    _host_sort,
    _lights,
    _nodes,
    _rows_native,
    _seed,
    _subtiles,
    _tiles,
)

from ._grid_reference import qp_dist2
from .conftest import scene_path


@pytest.fixture(scope="module")
def cornell():
    scene = vlmfit.load_scene("cornell")
    return scene, vlmfit.cornell_vlm(scene)


def test_halfball_box_matches_qp_and_sampling():
    rng = np.random.default_rng(1)
    m = 300
    c = rng.normal(size=(m, 3))
    n = rng.normal(size=(m, 3))
    n[: m // 6, 1:] = 0.0  # axis-aligned normals too
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lo = rng.normal(size=(m, 3)) * 1.2
    hi = lo + rng.uniform(0.05, 1.5, size=(m, 3))
    big_r = rng.uniform(0.2, 2.5, size=m)
    f32 = lambda x: tuple(jnp.asarray(x[:, a], jnp.float32) for a in range(3))  # noqa: E731
    hit, _ = _exact.halfball_box(f32(c), f32(n), jnp.asarray(big_r, jnp.float32), f32(lo), f32(hi))
    hit = np.asarray(hit)
    # Monte Carlo: a sampled point of the box inside the half ball proves a hit
    s = rng.random((m, 4000, 3))
    x = lo[:, None] + s * (hi - lo)[:, None]
    u = x - c[:, None]
    inside = ((u ** 2).sum(-1) <= big_r[:, None] ** 2) & ((u * n[:, None]).sum(-1) >= 0)
    mc_hit = inside.any(1)
    assert not np.any(mc_hit & ~hit), "sampling found a point the exact test missed"
    checked = 0
    for i in range(m):
        d2 = qp_dist2(c[i], n[i], lo[i], hi[i])
        if d2 is None:
            assert not hit[i]
            checked += 1
            continue
        d = np.sqrt(d2)
        if abs(d - big_r[i]) < 1e-3 * big_r[i]:
            continue  # too close to call in float32
        assert hit[i] == (d < big_r[i]), (i, d, big_r[i])
        checked += 1
    assert checked > 280 and 50 < hit.sum() < m - 50
    # the pairwise AND of sphere-box and halfspace-box tests is not exact: some cases
    # pass both but miss the half ball, and the exact test rejects them
    p = np.clip(c, lo, hi)
    sphere_box = ((p - c) ** 2).sum(1) <= big_r ** 2
    corners = np.stack([np.where([(k >> a) & 1 for a in range(3)], hi, lo) for k in range(8)], 1)
    half_box = (((corners - c[:, None]) * n[:, None]).sum(-1) >= 0).any(1)
    assert np.any(sphere_box & half_box & ~hit)


def test_box_in_ball_shortcut_agrees_with_plane_search():
    """Case 4: a box that lies wholly in the ball and crosses the plane, with its closest
    point behind it, meets the half ball; `plane_hit` (the search of case 5, which the
    shortcut replaces there) finds a point within `R` in every such case; and the
    shortcut decides cases the cheaper terms do not."""
    rng = np.random.default_rng(7)
    m = 20000
    c = rng.normal(size=(m, 3))
    n = rng.normal(size=(m, 3))
    n[: m // 6, 1:] = 0.0
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lo = c + rng.normal(size=(m, 3)) * 0.6
    hi = lo + rng.uniform(0.05, 1.0, size=(m, 3))
    big_r = rng.uniform(0.5, 3.0, size=m)
    f32 = lambda x: tuple(jnp.asarray(x[:, a], jnp.float32) for a in range(3))  # noqa: E731
    args = f32(c), f32(n), jnp.asarray(big_r, jnp.float32), f32(lo), f32(hi)
    ball, front, _, _, zmax = (np.asarray(x) for x in _exact.cell_terms(*args))
    in_ball = np.asarray(_exact.box_in_ball(args[0], args[2], args[3], args[4]))
    case4 = ball & ~front & (zmax >= 0) & in_ball
    assert case4.sum() > 500
    assert np.asarray(_exact.plane_hit(*args))[case4].all()
    # float64 check of "wholly in the ball": the farthest corner
    far = np.maximum(c - lo, hi - c)
    assert ((far ** 2).sum(1) <= big_r ** 2 * (1 + 1e-5))[in_ball].all()
    hit, _ = _exact.halfball_box(*args)
    assert np.asarray(hit)[case4].all()


# ---------------------------------------------------------------------- builders


@pytest.mark.parametrize("res,cap,rng_", [((6, 7, 5), 64, 2.5), ((7, 5, 6), 5, 1.5)])
def test_builders_identical(cornell, res, cap, rng_, caplog):
    scene, vlm = cornell
    with caplog.at_level(logging.WARNING, logger="vlmfit._grid.grid"):
        gs = vlmfit.build_grid(vlm, res, cap, rng_, method="seed", bounds=scene.bounds)
        gf = vlmfit.build_grid(vlm, res, cap, rng_, method="fast", bounds=scene.bounds, tile=2)
    a, b = np.asarray(gs.cells), np.asarray(gf.cells)
    assert a.shape == (np.prod(res), cap)
    # set equality per cell, and (stronger) same priority order
    for i in range(a.shape[0]):
        assert set(a[i]) == set(b[i])
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.asarray(gs.counts), np.asarray(gf.counts))
    assert gs.num_overflow == gf.num_overflow and gs.max_count == gf.max_count
    assert gs.total_candidates == gf.total_candidates > 0
    assert gs.memory_bytes == np.prod(res) * cap * 4
    counts = np.asarray(gs.counts)
    filled = (a != vlm.num_faces).sum(1)
    np.testing.assert_array_equal(filled, np.minimum(counts, cap))
    if cap >= counts.max():
        assert gs.num_overflow == 0
    else:
        assert gs.num_overflow == int((counts > cap).sum()) > 0
        assert "more than" in caplog.text  # never dropped silently
    # each row: distinct faces
    for row in a:
        real = row[row != vlm.num_faces]
        assert len(set(real)) == len(real)


def test_fast_lists_aligned_with_empty_value(cornell):
    """The fast builder writes `empty` into unused slots (as the seed builder does) and
    returns 64-byte aligned lists (what lets `jax.device_put` take them without a copy)."""
    scene, vlm = cornell
    res = (9, 7, 8)
    params = gb.light_params(vlm, 1.5)
    lo = np.asarray(scene.bounds[0], np.float32)
    h = ((np.asarray(scene.bounds[1]) - lo) / np.asarray(res, np.float32)).astype(np.float32)
    a, na = gb.build_fast(params, lo, h, res, 64, tile=4)
    b, nb = gb.build_fast(params, lo, h, res, 64, tile=4, empty=vlm.num_faces)
    s, ns = gb.build_seed(params, lo, h, res, 64, empty=vlm.num_faces)
    assert (a < 0).any() and b.ctypes.data % 64 == 0
    np.testing.assert_array_equal(b, np.where(a < 0, vlm.num_faces, a))
    np.testing.assert_array_equal(b, s)
    np.testing.assert_array_equal(na, nb)
    np.testing.assert_array_equal(na, ns)


@pytest.mark.parametrize("res,cap,rng_,tile,dup", [
    ((9, 7, 8), 6, 3.0, 4, False),    # subtiles of 2^3 cells, overflow
    ((11, 9, 10), 7, 2.0, 8, False),  # subtiles of 4^3 cells (the default from 95^3)
    ((13, 11, 12), 6, 2.5, 6, False),  # subtiles of 3^3 cells (the default 70^3-94^3)
    ((9, 7, 8), 3, 1.5, 3, False),    # odd tile: no subtile level
    ((8, 8, 8), 5, 2.5, 4, True),     # every face twice: exact ties in every list
    ((6, 7, 5), 128, 2.5, 4, False),  # capacity above every count: no overflow
])
def test_builders_identical_subtiles(cornell, res, cap, rng_, tile, dup):
    """The fast builder's second pruning level (subtiles) and host-side sort keep the
    seed's lists: same order, same tie-break (lower face index), same counts."""
    scene, vlm = cornell
    if dup:
        vlm = vlmfit.internal.concat_vlms([vlm, vlm])
    gs = vlmfit.build_grid(vlm, res, cap, rng_, method="seed", bounds=scene.bounds)
    gf = vlmfit.build_grid(vlm, res, cap, rng_, method="fast", bounds=scene.bounds, tile=tile)
    np.testing.assert_array_equal(np.asarray(gs.cells), np.asarray(gf.cells))
    np.testing.assert_array_equal(np.asarray(gs.counts), np.asarray(gf.counts))
    counts = np.asarray(gs.counts)
    assert (gs.num_overflow > 0) == (cap < counts.max())
    if dup:  # a face and its copy have the same key: the copy (higher index) comes later
        cells = np.asarray(gs.cells)
        t = vlm.num_faces // 2
        for row in cells[counts > cap]:
            real = row[row != vlm.num_faces]
            for a in real[real >= t]:
                assert a - t in real and np.nonzero(real == a - t)[0][0] < np.nonzero(
                    real == a)[0][0]


@pytest.mark.parametrize("res,cap,rng_,tile", [((9, 7, 8), 6, 3.0, 4), ((11, 9, 10), 7, 2.0, 8)])
def test_builders_identical_without_native(cornell, res, cap, rng_, tile, monkeypatch):
    """Without the compiled row passes (`VLMFIT_NATIVE=0`: the key kernel on the device
    and numpy's row passes) the fast builder keeps the seed's lists and counts too."""
    monkeypatch.setenv("VLMFIT_NATIVE", "0")
    assert not _rows_native.available()
    scene, vlm = cornell
    gs = vlmfit.build_grid(vlm, res, cap, rng_, method="seed", bounds=scene.bounds)
    gf = vlmfit.build_grid(vlm, res, cap, rng_, method="fast", bounds=scene.bounds, tile=tile)
    np.testing.assert_array_equal(np.asarray(gs.cells), np.asarray(gf.cells))
    np.testing.assert_array_equal(np.asarray(gs.counts), np.asarray(gf.counts))
    assert gs.num_overflow > 0


def test_wide_subtiles_get_calls_of_their_own(cornell, monkeypatch):
    """Where a key kernel call of whole batches of subtiles would pass the entry budget
    (the widest subtiles, e.g. one with many times the survivors of the others), the
    calls hold fewer subtiles, the last one no padding subtiles beyond a power of two;
    the lists and counts stay the seed's."""
    from vlmfit._grid.build import _fast, _select

    scene, vlm = cornell
    res, cap = (11, 9, 10), 6  # 150 subtiles of 8 cells (tile 4)
    budget = 8 * 8 * 100
    monkeypatch.setattr(_select, "_ENTRIES_PER_CALL", budget)
    seen = []

    def spy(*args):
        seen.append(_select.key_batches(*args))
        return seen[-1]

    monkeypatch.setattr(_fast, "key_batches", spy)
    gs = vlmfit.build_grid(vlm, res, cap, 3.0, method="seed", bounds=scene.bounds)
    gf = vlmfit.build_grid(vlm, res, cap, 3.0, method="fast", bounds=scene.bounds, tile=4)
    np.testing.assert_array_equal(np.asarray(gs.cells), np.asarray(gf.cells))
    np.testing.assert_array_equal(np.asarray(gs.counts), np.asarray(gf.counts))
    (kb,) = seen
    rows = [r[2] for r in kb.runs]
    assert min(rows) < max(rows) and all(r[2] * 8 * r[3] <= budget or r[2] == 1
                                         for r in kb.runs)
    s0, s1, last, _ = kb.runs[-1]
    pad = -(-(s1 - s0) // last) * last - (s1 - s0)
    assert 2 * pad < max(last, 2)  # padding subtiles: under half the last call
    assert s1 == kb.nodes.size == int(np.count_nonzero(kb.n_surv))


def test_key_kernel_buffers_are_reused_within_a_run(cornell, monkeypatch):
    """With many key kernel calls per run (few subtiles per call, a short lookahead),
    the calls write into the buffers they are given (donated), mostly ones that earlier
    calls of their run handed back, not a fresh one each; the lists and counts stay the
    seed's. (The key kernel runs where the compiled row passes do not:
    `VLMFIT_NATIVE=0`.)"""
    from vlmfit._grid.build import _select

    monkeypatch.setenv("VLMFIT_NATIVE", "0")
    scene, vlm = cornell
    res, cap = (11, 9, 10), 6
    monkeypatch.setattr(_select, "_ROWS_PER_CALL", 16)  # 2 subtiles of 8 cells per call
    monkeypatch.setattr(_select, "_LOOKAHEAD", 2)
    fresh, calls = [], []
    empty_out, kernel = _select._empty_out, _select._select_rows_jit

    def counting_empty(*args):
        fresh.append(args)
        return empty_out(*args)

    def counting_kernel(*args):
        before = args[6].unsafe_buffer_pointer()
        hi = kernel(*args)
        calls.append((before, hi.unsafe_buffer_pointer()))
        return hi

    monkeypatch.setattr(_select, "_empty_out", counting_empty)
    monkeypatch.setattr(_select, "_select_rows_jit", counting_kernel)
    gs = vlmfit.build_grid(vlm, res, cap, 3.0, method="seed", bounds=scene.bounds)
    gf = vlmfit.build_grid(vlm, res, cap, 3.0, method="fast", bounds=scene.bounds, tile=4)
    np.testing.assert_array_equal(np.asarray(gs.cells), np.asarray(gf.cells))
    np.testing.assert_array_equal(np.asarray(gs.counts), np.asarray(gf.counts))
    assert len(calls) >= 20 and len(fresh) <= len(calls) // 2
    # every call wrote its keys into the buffer it was given
    assert all(before == after for before, after in calls)


def test_in_front_ball_test_shortcut_is_exact(cornell):
    """Tiles flagged wholly in front of a light's plane are counted with the ball test
    alone; on those pairs it gives the exact test's per-cell hits. On the other partial
    pairs it does not (so the flag is what makes it exact). Cornell: walls on the grid's
    cell faces, the adversarial case for the margin."""
    scene, vlm = cornell
    res, tile, rng_ = (9, 7, 8), 4, 3.0
    params = gb.light_params(vlm, rng_)
    lo = np.asarray(scene.bounds[0], np.float32)
    h = ((np.asarray(scene.bounds[1]) - lo) / np.asarray(res, np.float32)).astype(np.float32)
    margin = float(_nodes.MARGIN_REL * np.max(h))
    jpn = _lights.device_params(params)
    lo_j, h_j = jnp.asarray(lo), jnp.asarray(h)
    t0, ext = _tiles.tile_plan(params, lo, h, res, tile, margin)
    per = ext.prod(axis=1)
    starts = np.concatenate([[0], np.cumsum(per)[:-1]]).astype(np.int32)
    pl = np.repeat(np.arange(vlm.num_faces, dtype=np.int32), per)
    tl, word = (np.asarray(x) for x in _tiles._tile_pairs_jit(
        jpn, tuple(jnp.asarray(t0[:, a], jnp.int32) for a in range(3)),
        tuple(jnp.asarray(ext[:, a], jnp.int32) for a in range(3)), jnp.asarray(starts),
        jnp.asarray(pl), np.int32(0), np.int32(pl.size), lo_j, h_j, res, tile, margin))
    num_tiles = int(np.prod([-(-r // tile) for r in res]))
    _, _, full, front = _nodes.unpack_bounds(word)
    partial = (word != 0) & ~full

    def counts(mask, front):
        acc = jnp.zeros((num_tiles, tile ** 3), jnp.int32)
        if front:  # the shortcut: the ball test alone
            return np.asarray(_counts._pair_counts_jit(jpn, pl[mask], tl[mask], acc, lo_j, h_j,
                                                  res, tile))
        ijk, inside = _counts._pair_cells(jnp.asarray(tl[mask]), res, tile)
        blo, bhi = _exact.cell_boxes(ijk, _exact.split3(lo_j), _exact.split3(h_j))
        c, n, big_r, _, _, _ = _lights.gather(jpn, jnp.asarray(pl[mask]), lambda x: x[:, None])
        hit, _ = _exact.halfball_box(c, n, big_r, blo, bhi)
        return np.asarray(acc.at[tl[mask]].add((hit & inside).astype(jnp.int32)))

    flagged = partial & front
    assert flagged.sum() > 20
    np.testing.assert_array_equal(counts(flagged, True), counts(flagged, False))
    other = partial & ~front
    assert (counts(other, True) > counts(other, False)).any()


def test_plane_test_only_where_needed(cornell):
    """The fast builder's counts of pairs that cross their light's plane: the cheap
    part of the test on every cell and `plane_hit` on the cells that need it give the
    exact test's per-cell hits; some cells do need it (the plane test changes their
    outcome), and some are decided by the in-ball shortcut."""
    scene, vlm = cornell
    res, edge, rng_ = (9, 7, 8), 3, 3.0
    params = gb.light_params(vlm, rng_)
    lo = np.asarray(scene.bounds[0], np.float32)
    h = ((np.asarray(scene.bounds[1]) - lo) / np.asarray(res, np.float32)).astype(np.float32)
    jpn = _lights.device_params(params)
    lo_j, h_j = jnp.asarray(lo), jnp.asarray(h)
    ngrid = tuple(-(-r // edge) for r in res)
    num = int(np.prod(ngrid))
    # every (light, node) pair
    pl = np.repeat(np.arange(vlm.num_faces, dtype=np.int32), num)
    pt = np.tile(np.arange(num, dtype=np.int32), vlm.num_faces)
    counts = np.zeros(int(np.prod(res)), np.int32)

    with concurrent.futures.ThreadPoolExecutor(2) as host:
        ctx = gb.BuildContext.create(params, lo, h, res, 64, edge, host, -1)
        pending = _counts.dispatch_counts(ctx, _counts.CountPairs(pl, pt, edge, False),
                                          chunk=1 << 9)
        assert len(pending.states) > 1  # several chunks
        _counts.add_counts(ctx, pending, counts)
    cell = np.arange(counts.size)
    ijk = tuple(jnp.asarray(x[None, :]) for x in _seed.cell_ijk(cell, res))
    blo, bhi = _exact.cell_boxes(ijk, _exact.split3(lo_j), _exact.split3(h_j))
    c, n, big_r, _, _, _ = _lights.gather(jpn, jnp.arange(vlm.num_faces), lambda x: x[:, None])
    hit, _ = _exact.halfball_box(c, n, big_r, blo, bhi)
    np.testing.assert_array_equal(counts, np.asarray(hit).sum(0))
    ball, front, _, _, zmax = _exact.cell_terms(c, n, big_r, blo, bhi)
    in_ball = _exact.box_in_ball(c, big_r, blo, bhi)
    cross = np.asarray(ball & ~front & (zmax >= 0))
    need = cross & ~np.asarray(in_ball)
    assert need.sum() > 20 and (cross & ~need).sum() > 20
    cheap = np.asarray(ball & (front | ((zmax >= 0) & in_ball)))
    assert (np.asarray(hit) != cheap)[need].any()


def test_packed_bounds_stay_bounds():
    """`pack_bounds` rounds lb down and ub up to bfloat16 (relative error < 2^-7), keeps
    both flags, and gives 0 exactly for misses; `unpack_bounds` inverts it."""
    rng = np.random.default_rng(3)
    n = 20000
    lb = (rng.random(n) * 10.0 ** rng.integers(-30, 10, n)).astype(np.float32)
    ub = (lb * (1 + rng.random(n) * 4) + 1e-30).astype(np.float32)
    lb[:50] = 0.0  # lb may be exactly 0; ub > 0 for every hit
    hit, fa, fb = (rng.random(n) < p for p in (0.8, 0.5, 0.5))
    word = np.asarray(_nodes.pack_bounds(*(jnp.asarray(x) for x in (hit, lb, ub, fa, fb))))
    assert ((word == 0) == ~hit).all()
    lq, uq, qa, qb = _nodes.unpack_bounds(word[hit])
    assert (lq <= lb[hit]).all() and (uq >= ub[hit]).all()
    assert (lq >= lb[hit] * (1 - 2.0 ** -7)).all() and (uq <= ub[hit] * (1 + 2.0 ** -7)).all()
    assert (qa == fa[hit]).all() and (qb == fb[hit]).all()


def test_exact_test_products_are_rounded_alone():
    """XLA CPU fuses a product and the addition that uses it into one multiply-add where
    they share a loop, so the same expression could round differently from kernel to
    kernel (a light just outside a cell's ball could be counted by one kernel and not
    by the seed's). The exact test's sums of products round each product first, as
    numpy's float32 arithmetic does, in any kernel."""
    rng = np.random.default_rng(11)
    u = tuple(rng.normal(size=4096).astype(np.float32) for _ in range(3))
    v = tuple(rng.normal(size=4096).astype(np.float32) for _ in range(3))
    want = (u[0] * v[0] + u[1] * v[1]) + u[2] * v[2]  # numpy: each product rounded
    got = np.asarray(jax.jit(_exact.dot)(u, v))
    np.testing.assert_array_equal(got, want)
    # the unguarded sum does fuse where the CPU has FMA (else the test above proves
    # nothing there)
    plain = np.asarray(jax.jit(lambda a, b: a[0] * b[0] + a[1] * b[1] + a[2] * b[2])(u, v))
    if jax.default_backend() == "cpu" and _cpu_has_fma():
        assert (plain != want).any()


def _cpu_has_fma():
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " fma" in line for line in f)
    except OSError:
        return False


@pytest.mark.parametrize("partial_from", [None, 8])
def test_host_sort_matches_top_k(partial_from, monkeypatch):
    """The packed uint64 row sort gives `lax.top_k`'s order (key descending, lower index
    first on ties), non-candidates (-1) last, and each row's number of candidates; also
    where rows are partitioned before their first `k` words are sorted (rows longer than
    `PARTIAL_FROM`, lowered here so that these rows of 37 words take that path)."""
    if partial_from is not None:
        monkeypatch.setattr(_host_sort, "PARTIAL_FROM", partial_from)
    rng = np.random.default_rng(7)
    key = rng.choice(np.float32([-1.0, 0.0, 0.25, 0.5, 1.0, 3.0]), size=(40, 37))
    key = np.where(rng.random(key.shape) < 0.3, rng.random(key.shape), key).astype(np.float32)
    # rows with no candidate and rows of candidates only
    key[0] = -1.0
    key[1] = np.abs(key[1]) + 0.5
    light = np.broadcast_to(np.arange(37, dtype=np.int32), key.shape)
    hi = np.asarray(_host_sort.sort_hi(jnp.asarray(key)))
    for k in (1, 5, 16, 37, 40):
        got, cnt = _host_sort.take_sorted(hi, light, k)
        np.testing.assert_array_equal(cnt, (key >= 0).sum(1))
        kk = min(k, 37)
        val, idx = jax.lax.top_k(jnp.asarray(key), kk)
        want = np.where(np.asarray(val) >= 0, np.asarray(idx), -1)
        np.testing.assert_array_equal(got[:, :kk], want)
        assert np.all(got[:, kk:] == -1)
        got_e, _ = _host_sort.take_sorted(hi, light, k, empty=99)
        np.testing.assert_array_equal(got_e, np.where(got < 0, 99, got))


def test_sorted_counts_bisection_matches_a_pass():
    """The candidates of sorted rows, found by bisection, equal a count over the words,
    for widths around powers of two and rows of no, some or only candidates."""
    rng = np.random.default_rng(5)
    for width in (1, 2, 3, 7, 8, 9, 64, 255, 256, 257, 300):
        key = np.where(rng.random((50, width)) < rng.random((50, 1)),
                       rng.random((50, width)), -1.0).astype(np.float32)
        key[0], key[1] = -1.0, 0.5
        hi = np.asarray(_host_sort.sort_hi(jnp.asarray(key)))
        light = np.broadcast_to(np.arange(width, dtype=np.int32), hi.shape)
        _, cnt = _host_sort.sort_rows(hi, light)
        np.testing.assert_array_equal(cnt, (key >= 0).sum(1))


def _seed_key_words(lights, lid, nodes, lo, h, res, sub):
    """The seed builder's exact keys (:func:`._exact.cell_keys`, plane test included) of
    the cells of subtiles `nodes` against lights `lid (m, W)`, as sort words `(m, sub^3,
    W)` (:func:`._host_sort.sort_hi`): the reference of the host's key pass. Also where
    the exact test needs :func:`._exact.plane_hit`, and its value."""
    sy, sz = (-(-res[a] // sub) for a in (1, 2))
    loc = np.arange(sub ** 3)
    off = (loc // (sub * sub), (loc // sub) % sub, loc % sub)
    base = (nodes // (sy * sz), (nodes // sz) % sy, nodes % sz)
    ijk = tuple((base[a][:, None] * sub + off[a][None]).astype(np.int32) for a in range(3))
    inside = (ijk[0] < res[0]) & (ijk[1] < res[1]) & (ijk[2] < res[2])

    @jax.jit
    def words(lights, lid, ijk, inside, lo, h):
        blo, bhi = _exact.cell_boxes(tuple(x[..., None] for x in ijk), _exact.split3(lo),
                                     _exact.split3(h))
        args = _lights.gather(lights, lid, lambda x: x[:, None, :])
        key = _exact.cell_keys(*args, blo, bhi)
        c, n, big_r = args[:3]
        ball, front, _, _, zmax = _exact.cell_terms(c, n, big_r, blo, bhi)
        need = (ball & ~front & (zmax >= 0) & ~_exact.box_in_ball(c, big_r, blo, bhi)
                & inside[..., None])
        return (_host_sort.sort_hi(jnp.where(inside[..., None], key, -1.0)), need,
                _exact.plane_hit(c, n, big_r, blo, bhi))

    out = words(lights, lid, ijk, inside, jnp.asarray(lo), jnp.asarray(h))
    return tuple(np.asarray(x) for x in out)


@pytest.mark.parametrize("sub", [2, 3, 4])
def test_host_key_words_are_the_seed_builders(sub):
    """The compiled key pass (:func:`._rows_native.key_words`) gives the seed builder's
    sort words bit for bit (joined with the lights: `hi << 32 | light`) and its
    candidates per row, its plane test included: on lights whose
    centres, radii and normals sit on the cells' grid (zero components, boxes touching
    the ball or the plane exactly, equal keys), null-padded columns, subtiles reaching
    past the grid, subnormal normal components, areas and weights (flushed to zero, as
    XLA CPU does), and a narrower call after a wider one on the same thread, its lights a
    slice of wider rows (as the builder passes them)."""
    if not _rows_native.available():
        pytest.skip("no C++ compiler: the compiled row passes are not built")
    rng = np.random.default_rng(sub)
    res, t = (2 * sub + 1, 2 * sub, 2 * sub - 1), 300
    lo = np.float32([-0.3, 0.1, 0.25])
    h = np.float32([0.125, 0.1, 0.2])
    q = rng.integers(-2, 4 * np.array(res) + 2, (t, 3))  # quarter-cell grid points
    c = (lo + q * h / 4).astype(np.float32)
    n = rng.integers(-1, 2, (t, 3)).astype(np.float32)
    n[(n == 0).all(1), 2] = 1.0
    n = np.where(rng.random((t, 1)) < 0.5, n / np.linalg.norm(n, axis=1, keepdims=True),
                 rng.normal(size=(t, 3)))
    n = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)
    params = dict(c=c, n=n, R=(rng.integers(0, 6 * sub, t) * h[0] / 2).astype(np.float32),
                  r=(rng.integers(0, 4, t) * h[0] / 4).astype(np.float32),
                  A=rng.choice(np.float32([0.0, 1e-3, 0.02]), t),
                  w=rng.choice(np.float32([0.0, 0.5, 1.0]), t))
    params["R"][::17] = -1.0  # never candidates
    tiny = np.float32(1e-39)  # subnormal
    params["n"][5::23, 0] = np.where(params["n"][5::23, 0] < 0, -tiny, tiny)
    params["w"][7::19] *= np.float32(1e-37)  # keys near or below the smallest normal
    params["A"][9::29] = tiny
    lights = _lights.device_params(params)
    table = _rows_native.KeyTable(lights)
    sgrid = tuple(-(-r // sub) for r in res)
    nodes = np.arange(int(np.prod(sgrid)), dtype=np.int32)  # the last ones reach past
    m, q3 = nodes.size, sub ** 3
    wide = np.sort(rng.choice(t, (m, 45)), axis=1).astype(np.int32)
    wide[:, -5:] = t  # null padding
    for width in (45, 37):
        lid = wide[:, :width]  # row stride 45 either way
        hi, need, plane = _seed_key_words(lights, np.ascontiguousarray(lid), nodes, lo, h,
                                          res, sub)
        want = (hi.astype(np.uint64) << np.uint64(32)) | lid[:, None, :].astype(np.uint64)
        words = np.empty((m * q3, width), np.uint64)
        counts = np.empty(m * q3, np.int32)
        _rows_native.key_words(table, lid, nodes, lo, h, res, sub, words, counts)
        np.testing.assert_array_equal(words, want.reshape(m * q3, width))
        np.testing.assert_array_equal(counts, (hi != _host_sort.INVALID).sum(-1).reshape(-1))
    # the configurations are there: candidates and not, equal keys, zero keys, and
    # entries that the plane test decides both ways
    keys = hi[hi != _host_sort.INVALID]
    assert 0.1 < keys.size / hi.size < 0.9 and np.unique(keys).size < keys.size / 2
    assert (keys == np.uint32(0x7FFFFFFF)).any()
    assert need.sum() > 20 and 0 < plane[need].mean() < 1


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("partial_from", [None, 16])
def test_finish_rows_writes_lists_and_counts_in_place(partial_from, native, monkeypatch):
    """The selection's host side writes each cell's `take_sorted` list into the grid's
    fresh (all-empty) lists and adds its count: rows with fewer candidates than the
    capacity keep empty slots, widths below the capacity too, cells past the grid's far
    faces are skipped, and a scratch buffer reused across batches of other shapes
    changes nothing; also with partitioned rows (`PARTIAL_FROM` lowered). numpy's row
    passes (:func:`._host_sort.finish_rows`, the path of the device key kernel) and the
    compiled ones (the sort and writes of :func:`._host_sort.finish_keys`) alike."""
    import types

    if native and not _rows_native.available():
        pytest.skip("no C++ compiler: the compiled row passes are not built")
    if partial_from is not None:
        monkeypatch.setattr(_host_sort, "PARTIAL_FROM", partial_from)

    rng = np.random.default_rng(11)
    res, sub, empty = (6, 5, 7), 4, 999
    sgrid = tuple(-(-r // sub) for r in res)
    scratch = _context.SortScratch()
    for cap, width, nodes in ((5, 9, [0, 3, 5]), (16, 9, [1, 2]), (4, 40, [6, 7, 4, 0])):
        ctx = types.SimpleNamespace(res=res, sub=sub, capacity=cap, empty=empty,
                                    scratch=scratch)
        nodes = np.asarray(nodes, np.int32)
        m = nodes.size
        key = rng.choice(np.float32([-1.0, 0.5, 2.0]), size=(m, sub ** 3, width + 3))
        key = np.where(rng.random(key.shape) < 0.5, rng.random(key.shape), key)
        key[0, :7] = -1.0  # rows with no candidate
        key[..., width:] = -1.0  # padding columns past the batch's lights
        hi = np.asarray(_host_sort.sort_hi(jnp.asarray(key.astype(np.float32))))
        lid = np.sort(rng.choice(500, size=(m, width), replace=True), axis=1).astype(np.int32)
        cells = np.full((int(np.prod(res)), cap), empty, np.int32)
        counts = rng.integers(0, 3, int(np.prod(res))).astype(np.int32)
        want_cells, want_counts = cells.copy(), counts.copy()
        idx, cnt = _host_sort.take_sorted(hi[:, :, :width], lid[:, None, :], cap, empty)
        cell = _counts.node_cells(nodes, res, sub)
        ok = cell >= 0
        assert not ok.all() and sgrid == (2, 2, 2)
        want_cells[cell[ok]] = idx[ok]
        want_counts[cell[ok]] += cnt[ok]
        # the lights as the builder passes them: the used columns of wider rows
        lid_wide = np.pad(lid, ((0, 0), (0, 5)), constant_values=-7)
        if native:  # the words as the key pass leaves them, then its sort and writes
            words = ((hi[:, :, :width].astype(np.uint64) << np.uint64(32))
                     | lid[:, None, :].astype(np.uint64))
            words = words.reshape(-1, width).copy()
            _host_sort.sort_words(words, min(cap, width))
            _rows_native.write_lists(words, min(cap, width), cell.reshape(-1).astype(np.int64),
                                     cnt.reshape(-1).astype(np.int32), cells, counts)
        else:
            _host_sort.finish_rows(ctx, cells, counts, hi, lid_wide[:, :width], nodes)
        np.testing.assert_array_equal(cells, want_cells)
        np.testing.assert_array_equal(counts, want_counts)


def test_tile_counts_through_strided_view():
    """`_add_tile_counts` adds per-tile-cell counts to the grid's cells, tiles past the
    grid's far faces cropped, as the tile cell index does."""
    rng = np.random.default_rng(4)
    for res, tile in (((9, 7, 8), 3), ((10, 10, 10), 4), ((8, 8, 8), 8), ((5, 3, 2), 4)):
        nt = tuple(-(-r // tile) for r in res)
        acc = rng.integers(0, 50, (int(np.prod(nt)), tile ** 3)).astype(np.int32)
        want = rng.integers(0, 5, int(np.prod(res))).astype(np.int32)
        got = want.copy()
        cell = _counts.tile_cell_index(np.arange(acc.shape[0]), nt, tile, res)
        np.add.at(want, cell[cell >= 0], acc[cell >= 0])
        _counts.add_tile_counts(got, acc, nt, tile, res)
        np.testing.assert_array_equal(got, want)


def test_kth_bits_threshold_is_valid():
    """The bisection threshold is at least `tau0` and, where it exceeds `tau0`, at least
    `k` masked lower bounds reach it (so it never prunes a light a cell keeps)."""
    rng = np.random.default_rng(8)
    lb = (10.0 ** rng.uniform(-6, 1, size=(64, 50))).astype(np.float32)
    mask = rng.random(lb.shape) < 0.6
    tau0 = np.where(rng.random(64) < 0.5, 0.0, 10.0 ** rng.uniform(-6, 0, 64)).astype(np.float32)
    for k in (1, 8, 30):
        # on the order-preserving int32 bits of the (non-negative) floats
        tb = _subtiles.kth_bits(jnp.asarray(lb.view(np.int32)), jnp.asarray(mask),
                          jnp.asarray(tau0.view(np.int32)), k, 12)
        t = np.asarray(tb).view(np.float32)
        assert np.all(t >= tau0)
        reach = ((lb >= t[:, None]) & mask).sum(1)
        assert np.all((reach >= k) | (t == tau0))
        kth = -np.sort(-np.where(mask, lb, -np.inf), axis=1)[:, k - 1]
        good = np.isfinite(kth) & (kth > tau0)
        assert np.all(t[good] <= kth[good])
        assert np.all(t[good] >= 0.95 * kth[good])  # 12 bisection steps: within 1/16 octave


@pytest.mark.slow
@pytest.mark.parametrize("res,tile", [((12, 10, 9), 3), ((24, 12, 12), 4), ((24, 18, 12), 6),
                                      ((24, 16, 20), 8)])
def test_builders_identical_real_geometry(res, tile):
    """Sponza decimated to 3,000 faces: both builders agree under heavy overflow, with
    one pruning level (odd tile) and with subtiles (even tile)."""
    from experiments.bench.grid import make_vlm

    scene = vlmfit.load_scene(scene_path("sponza-dabrovic", "sponza.obj"))
    vlm = make_vlm(scene, 3000)
    kw = dict(capacity=16, range=2.5, bounds=scene.bounds)
    gs = vlmfit.build_grid(vlm, res, method="seed", **kw)
    gf = vlmfit.build_grid(vlm, res, method="fast", tile=tile, **kw)
    np.testing.assert_array_equal(np.asarray(gs.cells), np.asarray(gf.cells))
    np.testing.assert_array_equal(np.asarray(gs.counts), np.asarray(gf.counts))
    assert gs.num_overflow > 0


def test_seed_grid_kernel_is_the_seed_builder_on_its_first_cells(cornell):
    """The benchmarks' seed kernel on a subset of cells gives the seed builder's lists
    and counts for those cells (so extrapolating its time measures the real builder)."""
    scene, vlm = cornell
    res, cap, rng = (20, 20, 20), 8, 2.5
    grid = vlmfit.build_grid(vlm, res, cap, rng, "seed", scene.bounds)
    run, cells, setup = vlmfit.internal.seed_grid_kernel(vlm, res, cap, rng, scene.bounds,
                                         max_pairs=1)  # one chunk of cells
    assert 0 < cells < 20 ** 3 and setup > 0
    lists, counts = run()
    ref_lists = np.asarray(grid.cells).reshape(-1, cap)[:cells]
    ref_counts = np.asarray(grid.counts).reshape(-1)[:cells]
    np.testing.assert_array_equal(counts[:cells], ref_counts)
    k = min(cap, vlm.num_faces)
    ref, got = ref_lists[:, :k], lists[:cells, :k]
    filled = (ref >= 0) & (ref < vlm.num_faces)  # the grid's empty slots hold a sentinel
    np.testing.assert_array_equal(got >= 0, filled)
    np.testing.assert_array_equal(got[filled], ref[filled])
    run_all, all_cells, _ = vlmfit.internal.seed_grid_kernel(vlm, res, cap, rng, scene.bounds)
    assert all_cells == 20 ** 3
    np.testing.assert_array_equal(run_all()[1][:all_cells], np.asarray(grid.counts).reshape(-1))
