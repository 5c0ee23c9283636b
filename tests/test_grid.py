"""Tests of the candidate grid's public behaviour: candidates against independent sampling,
truncation, arguments, queries (inside, outside, on the bounds, under jit), shading with a
grid, static + dynamic grids and the energy-loss measure. The builders' internals are in
test_grid_build.py."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vlmfit
from vlmfit._grid import build as gb

from ._grid_reference import qp_dist2


@pytest.fixture(scope="module")
def cornell():
    scene = vlmfit.load_scene("cornell")
    return scene, vlmfit.cornell_vlm(scene)


def _receivers(scene, n_per=3, seed=0):
    """Points on the scene's surfaces (random barycentric), lifted 1 mm off them."""
    rng = np.random.default_rng(seed)
    tri = scene.triangles
    u = rng.random((tri.shape[0], n_per, 2))
    u = np.where(u.sum(-1, keepdims=True) > 1, 1 - u, u)
    p = (tri[:, None, 0] + u[..., :1] * (tri[:, None, 1] - tri[:, None, 0])
         + u[..., 1:] * (tri[:, None, 2] - tri[:, None, 0]))
    nrm = np.repeat(scene.normals[:, None], n_per, 1)
    ids = np.repeat(scene.ids[:, None], n_per, 1)
    p = (p + 1e-3 * nrm).reshape(-1, 3).astype(np.float32)
    lo, hi = scene.bounds
    keep = np.all((p >= lo) & (p <= hi), axis=1)  # block bottoms lie below the floor
    return (p[keep], nrm.reshape(-1, 3)[keep].astype(np.float32),
            ids.reshape(-1)[keep].astype(np.int32), keep)


# ---------------------------------------------------------------------- exact test


def test_candidates_match_independent_sampling(cornell):
    """Candidate sets against an independent numpy test: a dense sample of each cell's
    points inside a face's half ball proves candidacy; a QP distance proves absence."""
    scene, vlm = cornell
    res = (4, 4, 4)
    g = vlmfit.build_grid(vlm, res, 64, 2.0, method="fast", bounds=scene.bounds, tile=2)
    pr = gb.light_params(vlm, 2.0)
    lo = scene.bounds[0].astype(np.float64)
    h = (scene.bounds[1] - scene.bounds[0]) / np.asarray(res)
    cells = np.asarray(g.cells)
    rng = np.random.default_rng(3)
    for cell in rng.choice(np.prod(res), 12, replace=False):
        ijk = np.array([cell // 16, (cell // 4) % 4, cell % 4])
        blo, bhi = lo + ijk * h, lo + (ijk + 1) * h
        got = set(cells[cell]) - {vlm.num_faces}
        for t in range(vlm.num_faces):
            d2 = qp_dist2(pr["c"][t].astype(np.float64), pr["n"][t].astype(np.float64),
                           blo, bhi)
            if d2 is None:
                assert t not in got
                continue
            d, big_r = np.sqrt(d2), pr["R"][t]
            if abs(d - big_r) > 1e-3 * big_r:
                assert (t in got) == (d < big_r), (cell, t)


def test_truncate_equals_smaller_build(cornell):
    scene, vlm = cornell
    big = vlmfit.build_grid(vlm, (5, 5, 5), 32, 2.5, bounds=scene.bounds)
    small = vlmfit.build_grid(vlm, (5, 5, 5), 6, 2.5, bounds=scene.bounds)
    t = big.truncate(6)
    np.testing.assert_array_equal(np.asarray(t.cells), np.asarray(small.cells))
    assert t.num_overflow == small.num_overflow


def test_bad_arguments(cornell):
    _, vlm = cornell
    with pytest.raises(vlmfit.VlmfitError):
        vlmfit.build_grid(vlm, (4, 4), 8)
    with pytest.raises(vlmfit.VlmfitError):
        vlmfit.build_grid(vlm, 4, 8, method="octree")
    with pytest.raises(vlmfit.VlmfitError):
        vlmfit.build_grid(vlm, 4, 0)


# ---------------------------------------------------------------------- query


def test_query_inside_outside_and_jit(cornell):
    scene, vlm = cornell
    g = vlmfit.build_grid(vlm, (4, 5, 6), 16, 2.5, bounds=scene.bounds)
    lo, hi = scene.bounds
    rng = np.random.default_rng(0)
    inside = (lo + rng.random((50, 3)) * (hi - lo)).astype(np.float32)
    outside = np.concatenate([inside[:10] + np.array([1.0, 0, 0], np.float32),
                              inside[:10] - np.array([0, 0, 2.0], np.float32),
                              np.full((1, 3), np.nan, np.float32)])
    q = jax.jit(lambda grid, p: grid.query(p))(g, jnp.asarray(np.concatenate([inside, outside])))
    q = np.asarray(q)
    assert q.shape == (71, 16) and q.dtype == np.int32
    assert np.all(q[50:] == vlm.num_faces)
    ijk = np.floor((inside - lo) / ((hi - lo) / np.array([4, 5, 6]))).astype(int)
    lin = (ijk[:, 0] * 5 + ijk[:, 1]) * 6 + ijk[:, 2]
    np.testing.assert_array_equal(q[:50], np.asarray(g.cells)[lin])
    assert g.sentinel == vlm.num_faces


def test_query_on_bounds_faces(cornell):
    """Points exactly on the bounds' faces (min and max), or a rounding error outside,
    get the edge cells' lists; points clearly outside get only sentinels."""
    scene, vlm = cornell
    res = (3, 4, 5)
    g = vlmfit.build_grid(vlm, res, 16, 2.5, bounds=scene.bounds)
    lo, hi = scene.bounds.astype(np.float32)
    rng = np.random.default_rng(4)
    pts, want = [], []
    for axis in range(3):
        for side, face in ((0, lo[axis]), (1, hi[axis])):
            p = (lo + rng.random((20, 3)) * (hi - lo)).astype(np.float32)
            p[:, axis] = face
            out = np.float32(np.inf if side else -np.inf)
            p[10:, axis] = np.nextafter(np.nextafter(face, out), out)  # 2 ulps outside
            pts.append(p)
            ijk = np.floor((p.astype(np.float64) - lo) / ((hi - lo) / np.array(res)))
            ijk = np.clip(ijk, 0, np.array(res) - 1).astype(int)
            ijk[:, axis] = (res[axis] - 1) if side else 0  # the edge cells
            want.append((ijk[:, 0] * res[1] + ijk[:, 1]) * res[2] + ijk[:, 2])
    corners = np.array([[hi[a] if (k >> a) & 1 else lo[a] for a in range(3)]
                        for k in range(8)], np.float32)
    pts.append(corners)
    want.append(np.array([(((k & 1) * (res[0] - 1)) * res[1] + ((k >> 1) & 1) * (res[1] - 1))
                          * res[2] + ((k >> 2) & 1) * (res[2] - 1) for k in range(8)]))
    pts, want = np.concatenate(pts), np.concatenate(want)
    np.testing.assert_array_equal(np.asarray(g.cell_index(jnp.asarray(pts))), want)
    q = np.asarray(jax.jit(lambda grid, p: grid.query(p))(g, jnp.asarray(pts)))
    np.testing.assert_array_equal(q, np.asarray(g.cells)[want])
    assert np.all(q[:, 0] != vlm.num_faces)  # the edge cells light them
    # beyond the tolerance: sentinels only
    far = corners + np.sign(corners - 0.5 * (lo + hi)) * 3e-4 * (hi - lo).max()
    assert np.all(np.asarray(g.query(jnp.asarray(far.astype(np.float32)))) == vlm.num_faces)


# ---------------------------------------------------------------------- shading


def test_grid_shading_equals_dense(cornell):
    scene, vlm = cornell
    p, nrm, ids, keep = _receivers(scene, 2)
    albedo = scene.albedo[np.repeat(np.arange(scene.num_triangles), 2)][keep]
    radiance = vlmfit.vlm_radiance(vlm, scene.lights)
    g = vlmfit.build_grid(vlm, (5, 5, 5), 64, 50.0, bounds=scene.bounds)
    assert g.num_overflow == 0
    dense = np.asarray(vlmfit.shade_indirect(p, nrm, albedo, ids, vlm, radiance))
    grid = np.asarray(vlmfit.shade_indirect(p, nrm, albedo, ids, vlm, radiance, grid=g))
    assert dense.max() > 0
    np.testing.assert_allclose(grid, dense, rtol=1e-5, atol=1e-7 * dense.max())


def test_static_dynamic_combined(cornell):
    scene, _ = cornell
    walls = np.isin(np.array(scene.names)[scene.ids],
                    ["floor", "ceiling", "back_wall", "red_wall", "green_wall"])
    static = vlmfit.vlm_from_scene(scene, 1, mask=walls)
    dyn0 = vlmfit.vlm_from_scene(scene, 0, mask=~walls)
    p, nrm, ids, keep = _receivers(scene, 1, seed=5)
    albedo = scene.albedo[keep]
    kw = dict(capacity=64, range=50.0, bounds=scene.bounds)
    g_static = vlmfit.build_grid(static, (4, 4, 4), **kw)
    combined = None
    for shift in (0.0, 0.05):
        dyn = vlmfit.VLM(np.asarray(dyn0.vertices) + np.array([shift, 0, -shift], np.float32),
                         dyn0.faces, dyn0.colors, dyn0.ids)
        g_dyn = vlmfit.build_grid(dyn, (4, 4, 4), **kw)  # only this one is rebuilt
        if combined is None:
            combined = vlmfit.internal.combine_grids(g_static, g_dyn)
        else:
            combined = combined.replace_part(1, g_dyn)
        both = vlmfit.internal.concat_vlms([static, dyn])
        assert combined.sentinel == both.num_faces
        assert combined.capacity == 128
        q = np.asarray(combined.query(jnp.asarray(p)))
        assert q.max() <= both.num_faces
        # the dynamic part indexes the combined VLM
        assert np.all((q[:, 64:] >= static.num_faces) | (q[:, 64:] == both.num_faces))
        rad = vlmfit.vlm_radiance(both, scene.lights)
        dense = np.asarray(vlmfit.shade_indirect(p, nrm, albedo, ids, both, rad))
        grid = np.asarray(vlmfit.shade_indirect(p, nrm, albedo, ids, both, rad, grid=combined))
        np.testing.assert_allclose(grid, dense, rtol=1e-5, atol=1e-7 * dense.max())
    assert combined.parts[0] is g_static


# ---------------------------------------------------------------------- accuracy


def test_loss_falls_with_range_and_suggest(cornell):
    scene, vlm = cornell
    p, nrm, _, _ = _receivers(scene, 1, seed=2)
    losses = []
    for r in (0.5, 1.0, 2.0, 4.0, 50.0):
        g = vlmfit.build_grid(vlm, (6, 6, 6), 64, r, bounds=scene.bounds)
        losses.append(vlmfit.grid_energy_loss(vlm, g, p, nrm).relative)
    assert all(b <= a + 1e-6 for a, b in zip(losses, losses[1:])), losses
    assert losses[0] > 0.05 and losses[-1] < 1e-5
    s = vlmfit.suggest_grid(vlm, p, nrm, tolerance=0.05, resolution=(6, 6, 6),
                            ranges=(1.0, 2.0, 4.0), capacities=(4, 16, 64),
                            bounds=scene.bounds)
    assert s.capacity is not None and s.loss <= 0.05
    assert len(s.curve) == 9
    under = [c for c in s.curve if c["loss"] <= 0.05]
    assert min((c["capacity"], c["range"]) for c in under) == (s.capacity, s.range)
    # the returned grid reproduces the loss
    again = vlmfit.grid_energy_loss(vlm, s.grid, p, nrm).relative
    assert abs(again - s.loss) < 1e-6


def test_rebuilt_grids_share_structure(cornell):
    """A dynamic grid rebuilt per frame keeps the pytree structure (no recompiles)."""
    scene, vlm = cornell
    a = vlmfit.build_grid(vlm, (4, 4, 4), 8, 1.5, bounds=scene.bounds)
    moved = vlmfit.VLM(np.asarray(vlm.vertices) + 0.01, vlm.faces, vlm.colors, vlm.ids)
    b = vlmfit.build_grid(moved, (4, 4, 4), 8, 1.5, bounds=scene.bounds)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)


def test_grid_for_another_vlm_is_rejected():
    scene = vlmfit.load_scene("cornell", width=8, height=8)
    vlm = vlmfit.cornell_vlm(scene)
    other = vlmfit.vlm_from_scene(scene)
    grid = vlmfit.build_grid(other, resolution=(4, 4, 4), capacity=8, range=4.0,
                             bounds=scene.bounds)
    p = np.full((2, 3), 0.3, np.float32)
    n = np.tile(np.float32([0, 1, 0]), (2, 1))
    rad = vlmfit.vlm_radiance(vlm, scene.lights)
    with pytest.raises(vlmfit.VlmfitError, match="rebuild"):
        vlmfit.shade_indirect(p, n, np.ones((2, 3)), np.zeros(2, np.int32), vlm, rad, grid=grid)


def test_energy_loss_counts_merged_faces(cornell):
    """With no receiver ids given nothing is excluded, also faces merged across objects
    (id -1, from generation): relabelling every face -1 leaves the
    losses as they were (the old default, -1 for every receiver, excluded them all)."""
    scene, vlm = cornell
    p, nrm, _, _ = _receivers(scene, 1, seed=2)
    g = vlmfit.build_grid(vlm, (6, 6, 6), 16, 2.0, bounds=scene.bounds)
    merged = vlmfit.VLM(vlm.vertices, vlm.faces, vlm.colors,
                        jnp.full_like(vlm.ids, -1))
    a = vlmfit.grid_energy_loss(vlm, g, p, nrm)
    b = vlmfit.grid_energy_loss(merged, g, p, nrm)
    assert 0 < a.relative < 1
    np.testing.assert_allclose(b.relative, a.relative, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(b.per_point, a.per_point, rtol=1e-5, atol=1e-6)


def test_fast_build_reports_progress(cornell):
    """The fast builder reports its stages and selection batches; the last call is
    (total, total); the seed builder reports one step."""
    scene, vlm = cornell
    calls = []
    g = vlmfit.build_grid(vlm, resolution=(12, 12, 12), capacity=8, bounds=scene.bounds,
                          tile=4, progress=lambda d, t: calls.append((d, t)))
    ref = vlmfit.build_grid(vlm, resolution=(12, 12, 12), capacity=8, bounds=scene.bounds,
                            tile=4)
    np.testing.assert_array_equal(np.asarray(g.cells), np.asarray(ref.cells))
    assert calls[0] == (0, 1) and calls[-1][0] == calls[-1][1] > 7  # stages + batches
    assert all(d2 >= d1 for (d1, _), (d2, _) in zip(calls[1:], calls[2:]))
    assert all(d <= t for d, t in calls)
    calls.clear()
    vlmfit.build_grid(vlm, resolution=(4, 4, 4), capacity=8, bounds=scene.bounds,
                      method="seed", progress=lambda d, t: calls.append((d, t)))
    assert calls == [(0, 1), (1, 1)]
