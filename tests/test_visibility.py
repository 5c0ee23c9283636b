"""Shadow rays: a VLM behind its own lit wall is lit, a VLM face behind an occluder is not
(checked against the analytic shadow of a rectangle), receivers, directional lights."""

from __future__ import annotations

import numpy as np

import vlmfit
from vlmfit import Camera, DirectionalLight, PointLight, Scene


def _quad(a, b, c, d):
    return np.array([[a, b, c], [a, c, d]], np.float32)


# A wall in the plane z = 0 facing -z (towards the light at z = -1), and a square
# occluder |x|, |y| < 0.2 in the plane z = -0.5 (half-way to the light).
WALL = _quad([-1, -1, 0], [-1, 1, 0], [1, 1, 0], [1, -1, 0])
OCCLUDER = _quad([-0.2, -0.2, -0.5], [-0.2, 0.2, -0.5], [0.2, 0.2, -0.5], [0.2, -0.2, -0.5])
LIGHT = PointLight((0.0, 0.0, -1.0), (1.0, 1.0, 1.0))
CAM = Camera((0, 0, -2), (0, 0, 0), (0, 1, 0), np.radians(60), 16, 16)


def scene(with_occluder=True):
    tri = np.concatenate([WALL, OCCLUDER]) if with_occluder else WALL
    n = len(tri)
    ids = np.array([0, 0, 1, 1][:n])
    return Scene(tri, np.full((n, 3), 0.5, np.float32), ids, ("wall", "occluder"), CAM,
                 (LIGHT,))


def test_normals_face_the_light():
    s = scene()
    assert np.allclose(s.normals[:2], [0, 0, -1])


def test_vlm_one_cm_behind_lit_wall_is_not_shadowed_by_it():
    s = scene(with_occluder=False)
    vlm = vlmfit.vlm_from_scene(s, subdivisions=2, offset=0.01)
    assert np.allclose(np.asarray(vlm.centroids)[:, 2], 0.01, atol=1e-6)  # behind the wall
    vis = vlmfit.internal.vlm_light_visibility(s, vlm, s.lights)
    assert vis.shape == (vlm.num_faces, 1)
    assert np.all(vis == 1.0)
    # the naive shadow ray from the VLM centroid would hit the wall it stands for
    naive = vlmfit.light_visibility(s, vlm.centroids, vlm.normals, s.lights)
    assert np.all(naive == 0.0)
    # the shadow rays start on the real surface, just in front of it
    start = vlmfit._visibility.visibility.vlm_surface_points(s, vlm)
    np.testing.assert_allclose(start[:, 2], -vlmfit._visibility.visibility.SHADOW_EPS, atol=1e-6)


def test_vlm_face_behind_an_occluder_is_shadowed():
    s = scene()
    vlm = vlmfit.vlm_from_scene(s, subdivisions=3, offset=0.01, mask=s.object_mask("wall"))
    vis = vlmfit.internal.vlm_light_visibility(s, vlm, s.lights)[:, 0]
    c = np.asarray(vlm.centroids)
    # analytic: the segment from (x, y, 0) to the light (0, 0, -1) crosses z = -0.5 at
    # (x / 2, y / 2): shadowed iff |x| < 0.4 and |y| < 0.4
    shadowed = (np.abs(c[:, 0]) < 0.4) & (np.abs(c[:, 1]) < 0.4)
    assert shadowed.sum() >= 4 and (~shadowed).sum() >= 4
    np.testing.assert_array_equal(vis, np.where(shadowed, 0.0, 1.0))
    # phase 1 then gives the shadowed faces no radiance
    rad = np.asarray(vlmfit.vlm_face_radiance(s, vlm, s.lights))
    assert np.all(rad[shadowed] == 0) and np.all(rad[~shadowed] > 0)


def test_vlm_too_far_behind_or_of_another_object_falls_back_to_its_centroid():
    s = scene(with_occluder=False)
    far = vlmfit.vlm_from_scene(s, offset=0.3)  # beyond max_offset = 5 cm and LIFT_REACH
    assert np.all(vlmfit.internal.vlm_light_visibility(s, far, s.lights) == 0.0)
    assert np.all(vlmfit.internal.vlm_light_visibility(s, far, s.lights, max_offset=0.4) == 1.0)
    near = vlmfit.vlm_from_scene(s, offset=0.01)
    other = vlmfit.VLM(near.vertices, near.faces, near.colors, near.ids + 1)
    assert np.all(vlmfit.internal.vlm_light_visibility(s, other, s.lights) == 0.0)


def test_receivers_in_the_occluders_shadow():
    s = scene()
    xs = np.array([0.0, 0.3, 0.39, 0.41, 0.7, -0.5])
    pts = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], 1)
    nrm = np.tile([0.0, 0.0, -1.0], (len(xs), 1))
    vis = vlmfit.light_visibility(s, pts, nrm, s.lights)[:, 0]
    np.testing.assert_array_equal(vis, (np.abs(xs) >= 0.4).astype(np.float32))


def test_directional_light_shadow():
    s = scene()
    sun = DirectionalLight((0.0, 0.0, 1.0), (1.0, 1.0, 1.0))  # travels +z onto the wall
    pts = np.array([[0.0, 0.0, 0.0], [0.15, -0.15, 0.0], [0.25, 0.0, 0.0]])
    nrm = np.tile([0.0, 0.0, -1.0], (3, 1))
    vis = vlmfit.light_visibility(s, pts, nrm, [sun, LIGHT])
    np.testing.assert_array_equal(vis[:, 0], [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(vis[:, 1], [0.0, 0.0, 0.0])


def test_cornell_vlm_shadows_come_from_the_blocks():
    s = vlmfit.load_scene("cornell")
    vlm = vlmfit.cornell_vlm(s)  # 1 cm behind every surface
    vis = vlmfit.internal.vlm_light_visibility(s, vlm, s.lights)[:, 0]
    names = np.array(s.names)[np.asarray(vlm.ids)]
    assert np.all(vis[names == "ceiling"] == 1.0)
    # every shadowed face that faces the light is shadowed by a block, never by its own
    # surface: the first thing on the way from its real surface point to the light is a
    # block (faces turned away from the light see their own block, and get no light anyway)
    start = vlmfit._visibility.visibility.vlm_surface_points(s, vlm)
    light = np.asarray(s.lights[0].position, np.float64)
    d = light - start
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", d, np.asarray(vlm.normals)) > 0
    assert vis[facing].mean() > 0.8
    _, prim = s.ray_caster.intersect(start, d)
    hit_names = np.array(s.names)[s.ids[np.maximum(prim, 0)]]
    dark = (vis == 0) & facing
    assert dark.any()
    # a floor face under a block finds the block's bottom (coplanar with the floor) first
    # and keeps its centroid: that floor is covered, so dark is right; look from above
    c = np.asarray(vlm.centroids, np.float64)
    fallback = np.abs(start - (c + 0.01 * np.asarray(vlm.normals))).max(1) > 1e-3
    assert np.all(names[fallback] == "floor")
    top = np.column_stack([c[:, 0], np.full(len(c), 0.4), c[:, 2]])  # under the ceiling
    _, prim_down = s.ray_caster.intersect(top, np.tile([0.0, -1.0, 0.0], (len(c), 1)))
    under = np.isin(np.array(s.names)[s.ids[prim_down]], ["short_block", "tall_block"])
    assert np.all(under[fallback])
    dark &= ~fallback
    assert np.all(np.isin(hit_names[dark], ["short_block", "tall_block"]))
    assert np.all(hit_names[dark] != names[dark])


def test_occlusion_for_candidate_pairs_matches_the_dense_occlusion():
    """N x K rays for a grid's candidates give the dense (N, T) values at those slots,
    sentinels get 0, and shading with either is the same image."""
    import jax.numpy as jnp

    from vlmfit._visibility.visibility import vlm_occlusion_pairs

    s = vlmfit.load_scene("cornell", width=12, height=12)
    vlm = vlmfit.cornell_vlm(s)
    gb = vlmfit.render_gbuffer(s, s.camera)
    p, n, a, i = gb.covered()
    grid = vlmfit.build_grid(vlm, resolution=(4, 4, 4), capacity=12, range=2.0,
                             bounds=np.asarray(s.bounds, np.float32) + [[-1e-3], [1e-3]])
    idx = np.asarray(grid.query(p))
    dense = vlmfit.vlm_occlusion(s, vlm, p, n, quadrature=2)
    # plus a column of sentinels (empty slots)
    slots = np.concatenate([idx, np.full((len(idx), 1), vlm.num_faces)], 1)
    pairs = vlm_occlusion_pairs(s, vlm, p, n, slots, quadrature=2, ray_budget=500)
    assert pairs.shape == slots.shape
    ok = slots < vlm.num_faces
    assert (~ok).any() and ok.any()
    np.testing.assert_array_equal(pairs[ok], dense[np.nonzero(ok)[0], slots[ok]])
    assert np.all(pairs[~ok] == 0)
    assert 0 < (pairs[ok] < 1).mean() < 1  # some pairs are shadowed, some are not
    pairs = pairs[:, :-1]
    rad = vlmfit.vlm_face_radiance(s, vlm, s.lights, quadrature=2)  # the shadowed model's
    by_dense = vlmfit.shade_indirect(p, n, a, i, vlm, rad, grid=grid, occlusion=dense)
    by_pairs = vlmfit.shade_indirect(p, n, a, i, vlm, rad, grid=grid,
                                     occlusion=jnp.asarray(pairs), occlusion_slots=True)
    np.testing.assert_allclose(np.asarray(by_pairs), np.asarray(by_dense), rtol=1e-5,
                               atol=1e-9)
    # render_view with a grid and the shadowed model casts only the candidates' rays
    r = vlmfit.render_view(s, vlm, s.camera, grid=grid, gbuffer=gb, indirect_only=True,
                           model="shadowed")
    np.testing.assert_allclose(r.indirect, gb.resolve(gb.scatter(np.asarray(by_dense))),
                               rtol=1e-5, atol=1e-9)


def test_slot_occlusion_when_the_capacity_equals_the_face_count():
    """A grid whose capacity equals the VLM's face count: per-slot occlusion (said so
    with `occlusion_slots`) and per-face occlusion give the same image, though both are
    (N, T) arrays."""
    import jax.numpy as jnp

    s = vlmfit.load_scene("cornell", width=10, height=10)
    vlm = vlmfit.cornell_vlm(s)
    p, n, a, i = vlmfit.render_gbuffer(s, s.camera).covered()
    t = vlm.num_faces
    grid = vlmfit.build_grid(vlm, resolution=(3, 3, 3), capacity=t, range=2.0,
                             bounds=np.asarray(s.bounds, np.float32) + [[-1e-3], [1e-3]])
    dense = vlmfit.vlm_occlusion(s, vlm, p, n)
    slots = vlmfit.vlm_occlusion_pairs(s, vlm, p, n, np.asarray(grid.query(p)))
    assert slots.shape == dense.shape and not np.array_equal(slots, dense)
    rad = vlmfit.vlm_face_radiance(s, vlm, s.lights)
    by_face = vlmfit.shade_indirect(p, n, a, i, vlm, rad, grid=grid, occlusion=dense)
    by_slot = vlmfit.shade_indirect(p, n, a, i, vlm, rad, grid=grid,
                                    occlusion=jnp.asarray(slots), occlusion_slots=True)
    np.testing.assert_allclose(np.asarray(by_slot), np.asarray(by_face), rtol=1e-5,
                               atol=1e-9)


def test_occlusion_reports_progress_in_receivers():
    s = vlmfit.load_scene("cornell", width=6, height=6)
    vlm = vlmfit.cornell_vlm(s)
    p, n, _, _ = vlmfit.render_gbuffer(s, s.camera).covered()
    calls = []
    occ = vlmfit.vlm_occlusion(s, vlm, p, n, ray_budget=5 * vlm.num_faces,
                               progress=lambda d, t: calls.append((d, t)))
    assert occ.shape == (len(p), vlm.num_faces)
    assert len(calls) == -(-len(p) // 5) > 2
    assert calls[-1] == (len(p), len(p))
    assert all(d2 > d1 for (d1, _), (d2, _) in zip(calls, calls[1:]))
