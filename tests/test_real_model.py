"""The shading model's real-scene options: phase-1 samples by face size, self-exclusion
by visibility instead of object id, and VLM faces split by size."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

import vlmfit
from vlmfit import Camera, PointLight, Scene, VlmfitError
from vlmfit._shading.model import REAL_SCENE_MODEL, SEED_MODEL, ShadingModel
from vlmfit._shading.shading import face_irradiance
from vlmfit._visibility.face_samples import (
    face_orders,
    lattice_barycentrics,
    lattice_cell,
    ragged_samples,
    sample_barycentrics,
)
from vlmfit._vlm.build import lattice_subdivide, vlm_from_scene


@pytest.mark.parametrize("order", [1, 2, 3, 8])
def test_general_lattice_is_the_capped_one(order):
    np.testing.assert_allclose(lattice_barycentrics(order), sample_barycentrics(order),
                               atol=1e-6)


@pytest.mark.parametrize("order", [1, 2, 5, 12])
def test_lattice_cell_finds_each_sample_and_nests(order):
    b = lattice_barycentrics(order)
    np.testing.assert_array_equal(lattice_cell(b[:, 0], b[:, 1], order), np.arange(order ** 2))
    fine = lattice_barycentrics(3 * order)  # each coarse cell holds 9 fine cells
    cells = lattice_cell(fine[:, 0], fine[:, 1], order)
    np.testing.assert_array_equal(np.bincount(cells, minlength=order ** 2), 9)


def test_ragged_samples_keep_faces_contiguous():
    face, bary = ragged_samples(np.array([2, 1, 3]))
    np.testing.assert_array_equal(face, [0] * 4 + [1] + [2] * 9)
    np.testing.assert_allclose(bary[5:], lattice_barycentrics(3))


def test_orders_grow_with_face_size():
    tri = np.array([[[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]],
                    [[0, 0, 0], [3.0, 0, 0], [0, 1.0, 0]]], np.float64)
    np.testing.assert_array_equal(face_orders(tri, 0.5), [1, 7])
    np.testing.assert_array_equal(face_orders(tri, 0.5, min_order=2, max_order=4), [2, 4])
    m = ShadingModel(phase1_spacing=0.5)
    np.testing.assert_array_equal(m.phase1_orders(tri), [1, 7])
    assert SEED_MODEL.phase1_orders(tri) is None


def test_bad_options_are_clear_errors():
    with pytest.raises(VlmfitError, match="exclusion"):
        ShadingModel(exclusion="name")
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(VlmfitError, match="phase1_spacing"):
            ShadingModel(phase1_spacing=bad)
    with pytest.raises(VlmfitError, match="spacing"):
        face_orders(np.zeros((1, 3, 3)), 0.0)


def test_ragged_phase1_with_equal_orders_is_the_lattice_rule():
    rng = np.random.default_rng(3)
    tri = jnp.asarray(rng.normal(size=(5, 3, 3)), jnp.float32)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = jnp.asarray(n / np.linalg.norm(n, axis=1, keepdims=True))
    light = (PointLight((0.3, 2.0, 0.1), (1.0, 1.0, 1.0)),)
    for m in (1, 3):
        a = face_irradiance(tri, n, light, quadrature=m)
        b = face_irradiance(tri, n, light, orders=np.full(5, m))
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-7)


def test_ragged_phase1_converges_on_a_large_face_near_a_light():
    """The mean irradiance over a face = I * solid angle / area; samples by size get it."""
    tri = np.array([[[0.0, 0.0, 0.0], [0.0, 4.0, 0.0], [4.0, 0.0, 0.0]]])
    light = PointLight((1.0, 1.0, -0.2), (1.0, 1.0, 1.0))
    r = tri[0] - np.asarray(light.position)
    ln = np.linalg.norm(r, axis=1)
    num = abs(np.dot(r[0], np.cross(r[1], r[2])))
    den = (ln.prod() + np.dot(r[0], r[1]) * ln[2] + np.dot(r[0], r[2]) * ln[1]
           + np.dot(r[1], r[2]) * ln[0])
    exact = 2.0 * math.atan2(num, den) / 8.0
    n = jnp.asarray([[0.0, 0.0, -1.0]])
    t = jnp.asarray(tri, jnp.float32)
    centroid = float(face_irradiance(t, n, (light,))[0, 0])
    orders = ShadingModel(phase1_spacing=0.1).phase1_orders(tri)
    by_size = float(face_irradiance(t, n, (light,), orders=orders)[0, 0])
    assert abs(centroid - exact) / exact > 0.3
    assert abs(by_size - exact) / exact < 0.02


def test_lattice_subdivide_keeps_area_orientation_and_centroids():
    tri = np.array([[[0, 0, 0], [2, 0, 0], [0, 3, 0.0]], [[0, 0, 1], [1, 0, 1], [0, 1, 1.0]]])
    ch, parent = lattice_subdivide(tri, [3, 1])
    np.testing.assert_array_equal(parent, [0] * 9 + [1])
    n0 = np.cross(tri[0, 1] - tri[0, 0], tri[0, 2] - tri[0, 0])
    nc = np.cross(ch[:, 1] - ch[:, 0], ch[:, 2] - ch[:, 0])
    assert np.all(nc[:9] @ n0 > 0)
    np.testing.assert_allclose(0.5 * np.linalg.norm(nc[:9], axis=1), 3.0 / 9)
    np.testing.assert_allclose(ch[:9].mean(1), lattice_barycentrics(3) @ tri[0])
    np.testing.assert_allclose(ch[9], np.roll(tri[1], 1, axis=0))  # (c, a, b): same face


def test_vlm_from_scene_splits_large_faces_only():
    s = vlmfit.load_scene("cornell")
    v = vlm_from_scene(s, max_edge=0.2)
    edges = np.linalg.norm(np.asarray(v.triangles) - np.roll(np.asarray(v.triangles), 1, 1),
                           axis=2).max(1)
    assert edges.max() <= 0.2 + 1e-5
    assert v.num_faces > s.num_triangles
    np.testing.assert_allclose(np.asarray(v.areas).sum(), s.areas.sum(), rtol=1e-4)


def _l_shape():
    """One object: a floor (y = 0, facing +y) and a wall (x = 0, facing +x), 1 m each."""
    floor = [[[0, 0, 0], [0, 0, 1], [1, 0, 1]], [[0, 0, 0], [1, 0, 1], [1, 0, 0]]]
    wall = [[[0, 0, 0], [0, 1, 0], [0, 1, 1]], [[0, 0, 0], [0, 1, 1], [0, 0, 1]]]
    tri = np.asarray(floor + wall, np.float32)
    cam = Camera((2.0, 1.5, 0.5), (0.2, 0.2, 0.5), (0, 1, 0), math.radians(60), 12, 12)
    light = PointLight((0.5, 0.3, 0.5), (1.0, 1.0, 1.0))
    return Scene(tri, np.full((4, 3), 0.6, np.float32), np.zeros(4, np.int32), ("l",), cam,
                 (light,))


def test_exclusion_by_visibility_lets_an_object_light_itself():
    """The id test drops all of a concave object's light on itself; by visibility the
    floor gets the wall's light (and the wall the floor's) and each receiver's own VLM
    face, behind it, gives nothing: the dense VLM then meets the one-bounce reference."""
    s = _l_shape()
    vlm = vlm_from_scene(s, max_edge=0.05)
    ref = vlmfit.render_reference(s, s.camera, spp=1024, seed=2)
    by_id = vlmfit.render_view(s, vlm, s.camera, indirect_only=True,
                               gbuffer=ref.gbuffer, model=ShadingModel(phase1_spacing=0.02))
    by_vis = vlmfit.render_view(s, vlm, s.camera, indirect_only=True, gbuffer=ref.gbuffer,
                                model=ShadingModel(phase1_spacing=0.02,
                                                   exclusion="visibility"))
    assert np.all(by_id.indirect == 0.0)
    err = np.linalg.norm(by_vis.indirect - ref.indirect) / np.linalg.norm(ref.indirect)
    assert err < 0.1, err


def test_real_scene_model_is_named_and_serialised():
    assert REAL_SCENE_MODEL.name == "real"
    d = REAL_SCENE_MODEL.to_dict()
    assert d["exclusion"] == "visibility" and d["phase1_spacing"] == 0.5
    assert "exclusion by visibility" in ShadingModel(exclusion="visibility").name


@pytest.mark.slow
def test_dense_vlm_meets_the_reference_on_sponza_with_the_real_scene_model():
    """Sponza, a small held-out view: the dense VLM (every face, split to 1 m, albedo
    colours, unfitted) under the real-scene model is within 0.10 of the one-bounce
    reference; the seed's model is not (above 0.25)."""
    import os

    path = vlmfit.scene_path("sponza-dabrovic", "sponza.obj")
    if not os.path.isfile(path):
        pytest.skip(f"Sponza is missing ({path})")
    s = vlmfit.load_scene(path)
    cam = Camera((11.0, 2.0, -0.5), (-6.0, 4.5, 0.5), (0, 1, 0), math.radians(60), 24, 14)
    light = (PointLight((0.0, 8.0, 0.0), s.lights[0].intensity),)
    ref = vlmfit.render_reference(s, cam, light, spp=1024, seed=5)
    vlm = vlm_from_scene(s, max_edge=1.0)

    def err(model):
        img = vlmfit.render_view(s, vlm, cam, light, gbuffer=ref.gbuffer, indirect_only=True,
                                 model=model).indirect
        return float(np.linalg.norm(img - ref.indirect) / np.linalg.norm(ref.indirect))

    real, seed = err(REAL_SCENE_MODEL), err(SEED_MODEL)
    assert real < 0.10, real
    assert seed > 0.25, seed


def test_point_triangle_distance_against_dense_sampling():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(40, 3, 3))
    p = rng.normal(size=3) * 0.5
    d = vlmfit.internal.point_triangle_distance(p, tri)
    w = lattice_barycentrics(40)  # 1,600 points on each triangle
    sampled = np.linalg.norm(np.einsum("sv,tvk->tsk", w, tri) - p, axis=2).min(1)
    assert np.all(d <= sampled + 1e-12)
    assert np.all(sampled - d < 0.05 * np.linalg.norm(tri - np.roll(tri, 1, 1), axis=2).max(1))
    flat = np.array([[[-1.0, 0, -1], [1, 0, -1], [0, 0, 1]]])
    np.testing.assert_allclose(vlmfit.internal.point_triangle_distance([0, 2.0, 0], flat), [2.0])
    np.testing.assert_allclose(vlmfit.internal.point_triangle_distance([0, 2.0, -3], flat),
                               [np.hypot(2, 2)])


def test_vlm_from_scene_splits_near_the_light_only():
    s = vlmfit.load_scene("cornell")
    light = s.lights[0]
    v = vlm_from_scene(s, max_edge=1.0, lights=[light], light_ratio=0.25)
    base = vlm_from_scene(s, max_edge=1.0)
    assert v.num_faces > base.num_faces
    tri = np.asarray(v.triangles, np.float64)
    edges = np.linalg.norm(tri - np.roll(tri, 1, 1), axis=2).max(1)
    d = vlmfit.internal.point_triangle_distance(light.position, tri)
    # a cell is no closer to the light than its parent face, so it obeys the ratio where
    # the lattice order is not capped (64: a parent's longest edge / 64)
    cap = np.linalg.norm(s.triangles - np.roll(s.triangles, 1, 1), axis=2).max() / 64
    assert np.all(edges <= np.maximum(0.25 * np.maximum(d, 0.01), cap) + 1e-6)
    assert (edges < 0.1).any()
    np.testing.assert_allclose(np.asarray(v.areas).sum(), s.areas.sum(), rtol=1e-4)
    far = PointLight((0.0, 1e4, 0.0), (1.0, 1.0, 1.0))
    assert vlm_from_scene(s, max_edge=1.0, lights=[far]).num_faces == base.num_faces
    with pytest.raises(VlmfitError, match="ratio"):
        vlm_from_scene(s, lights=[light], light_ratio=0.0)


def test_sampled_occlusion_of_the_experiment_matches_every_pair_s_ray():
    """real_scene_terms' full-resolution estimator: with every pair exact it is the
    dense model; with rays for sampled pairs only it stays close to it."""
    from experiments.studies._gather import dense_indirect, sampled_indirect

    s = vlmfit.load_scene("cornell", width=8, height=8)
    vlm = vlm_from_scene(s, max_edge=0.1)
    gb = vlmfit.render_gbuffer(s, s.camera)
    rad = vlmfit.vlm_face_radiance(s, vlm, s.lights)
    dense = dense_indirect(s, vlm, rad, gb)
    exact, _ = sampled_indirect(s, vlm, rad, gb, top=vlm.num_faces, tail=0)
    np.testing.assert_allclose(exact, dense, rtol=1e-4, atol=1e-7)
    approx, rays = sampled_indirect(s, vlm, rad, gb, top=0, tail=256)
    assert rays == 256 * gb.coverage.sum() and vlm.num_faces > 256
    err = np.linalg.norm(approx - dense) / np.linalg.norm(dense)
    assert 0 < err < 0.03
