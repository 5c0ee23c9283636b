"""The shadowed shading model: the face-sample lattice, phase-1 quadrature (against the
analytic solid angle), indirect shadows (against the geometry of an occluder), and the
model on the Cornell box against the one-bounce reference."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

import vlmfit
from vlmfit import Camera, PointLight, Scene, VlmfitError
from vlmfit._visibility.face_samples import sample_barycentrics


@pytest.mark.parametrize("order", [1, 2, 3, 5, 8])
def test_lattice_samples_are_sub_triangle_centroids(order):
    b = sample_barycentrics(order)
    assert b.shape == (order * order, 3)
    np.testing.assert_allclose(b.sum(1), 1.0, atol=1e-6)
    assert np.all(b > 0)  # strictly inside
    # equal weights integrate linear functions exactly: the mean is the centroid
    np.testing.assert_allclose(b.mean(0), [1 / 3, 1 / 3, 1 / 3], atol=1e-6)
    # and they are distinct points
    assert len({tuple(np.round(x, 6)) for x in b}) == order * order
    if order == 1:
        np.testing.assert_allclose(b[0], [1 / 3, 1 / 3, 1 / 3])


def test_lattice_integrates_quadratics_better_with_order():
    """The mean of u^2 over the triangle is 1/6; the lattice error falls like h^2."""
    errs = [abs(float(np.mean(sample_barycentrics(m)[:, 0] ** 2)) - 1 / 6) for m in (1, 2, 4, 8)]
    assert errs[0] > 0.05
    for a, b in zip(errs, errs[1:]):
        assert 3.0 < a / b < 5.0  # second order: halving h divides the error by ~4


def test_bad_order_is_a_clear_error():
    for bad in (0, 9, 2.5):
        with pytest.raises(VlmfitError, match="quadrature"):
            sample_barycentrics(bad)
    with pytest.raises(VlmfitError, match="quadrature"):
        vlmfit.ShadingModel(quadrature=0)
    with pytest.raises(VlmfitError, match="unknown shading model"):
        vlmfit.shading_model("phong")


def _solid_angle(o, tri):
    """Van Oosterom-Strackee solid angle of triangle `tri (3, 3)` seen from `o`."""
    r = tri - o
    n = np.linalg.norm(r, axis=1)
    num = np.dot(r[0], np.cross(r[1], r[2]))
    den = (n[0] * n[1] * n[2] + np.dot(r[0], r[1]) * n[2] + np.dot(r[0], r[2]) * n[1]
           + np.dot(r[1], r[2]) * n[0])
    return abs(2.0 * math.atan2(num, den))


def test_phase1_quadrature_converges_to_the_exact_mean_irradiance():
    """A point light 5 cm in front of a 0.5 m triangle: the mean irradiance over the face
    is exactly I * solid angle / area. The centroid is far off; the lattice converges."""
    tri = np.array([[[0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.5, 0.0, 0.0]]], np.float64)
    # emitting side (b - a) x (c - a) = -z; light on that side
    light = PointLight((0.12, 0.1, -0.05), (1.0, 1.0, 1.0))
    area = 0.125
    exact = 1.0 * _solid_angle(np.array(light.position), tri[0]) / area
    n = jnp.asarray([[0.0, 0.0, -1.0]], jnp.float32)
    errs = []
    for m in (1, 2, 4, 8):
        e = float(vlmfit.internal.face_irradiance(jnp.asarray(tri, jnp.float32), n, (light,),
                                         quadrature=m)[0, 0])
        errs.append(abs(e - exact) / exact)
    assert errs[0] > 0.3
    assert errs[-1] < 0.02
    assert errs[-1] < min(errs[:-1]) / 5, errs


def test_per_sample_visibility_weights_the_samples():
    tri = jnp.asarray([[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]], jnp.float32)
    n = jnp.asarray([[0.0, 0.0, -1.0]], jnp.float32)
    light = vlmfit.DirectionalLight((0.0, 0.0, 1.0), (2.0, 2.0, 2.0))
    vis = jnp.asarray([[[1.0], [0.0], [1.0], [0.0]]])  # 2 of 4 samples lit
    e = vlmfit.internal.face_irradiance(tri, n, (light,), vis, quadrature=2)
    np.testing.assert_allclose(np.asarray(e), 1.0, rtol=1e-6)
    with pytest.raises(VlmfitError, match="visibility has shape"):
        vlmfit.internal.face_irradiance(tri, n, (light,), vis[:, :3], quadrature=2)


def _quad(a, b, c, d):
    return np.array([[a, b, c], [a, c, d]], np.float32)


def _occluder_scene(with_blocker=True):
    """An emitting wall in the plane z = 0 facing -z, a receiver floor patch in the plane
    z = -1 facing +z, and optionally a blocker in z = -0.5 covering x < 0."""
    wall = _quad([-1, -1, 0], [-1, 1, 0], [1, 1, 0], [1, -1, 0])
    floor = _quad([-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1])
    blocker = _quad([-3, -3, -0.5], [-3, 3, -0.5], [0, 3, -0.5], [0, -3, -0.5])
    parts = [wall, floor] + ([blocker] if with_blocker else [])
    tri = np.concatenate(parts)
    ids = np.repeat(np.arange(len(parts)), 2)
    cam = Camera((0, 0, -3), (0, 0, 0), (0, 1, 0), np.radians(60), 8, 8)
    return Scene(tri, np.full((len(tri), 3), 0.5, np.float32), ids,
                 ("wall", "floor", "blocker")[:len(parts)], cam, ())


def test_indirect_shadows_follow_the_occluder_geometry():
    s = _occluder_scene()
    vlm = vlmfit.vlm_from_scene(s, subdivisions=2, offset=0.01, mask=s.ids == 0)
    # receivers on the floor facing the wall (+z)
    pts = np.array([[0.0, 0.0, -1.0], [0.9, 0.0, -1.0], [-0.9, 0.0, -1.0]])
    nrm = np.tile([0.0, 0.0, 1.0], (3, 1))
    occ = vlmfit.vlm_occlusion(s, vlm, pts, nrm, quadrature=3)
    assert occ.shape == (3, vlm.num_faces)
    q = np.asarray(vlmfit.internal.surface_points(s, vlm, 3))  # (T, 9, 3) on the wall, z = -1e-4
    np.testing.assert_allclose(q[..., 2], -1e-4, atol=1e-6)
    # exact: the segment from receiver p to sample q crosses z = -0.5 at (p + q) / 2;
    # the blocker covers x < 0 there
    for k, p in enumerate(pts + 1e-4 * nrm):
        mid_x = 0.5 * (p[0] + q[..., 0])
        want = (mid_x >= 0).mean(axis=1)
        np.testing.assert_allclose(occ[k], want, atol=1e-6)
    assert occ[1].mean() > occ[0].mean() > occ[2].mean()
    # without the blocker nothing is occluded
    s2 = _occluder_scene(with_blocker=False)
    np.testing.assert_array_equal(vlmfit.vlm_occlusion(s2, vlm, pts, nrm, quadrature=3), 1.0)


def test_receiver_behind_a_face_gets_one_and_shading_ignores_it():
    s = _occluder_scene()
    vlm = vlmfit.vlm_from_scene(s, subdivisions=0, offset=0.01, mask=s.ids == 0)
    pts = np.array([[0.0, 0.0, 1.0]])  # behind the wall (z > 0), no light reaches it
    occ = vlmfit.vlm_occlusion(s, vlm, pts, np.array([[0.0, 0.0, -1.0]]))
    np.testing.assert_array_equal(occ, 1.0)


def test_shade_indirect_multiplies_occlusion_dense_and_grid():
    s = _occluder_scene()
    vlm = vlmfit.vlm_from_scene(s, subdivisions=1, offset=0.01, mask=s.ids == 0)
    rng = np.random.default_rng(0)
    pts = np.stack([rng.uniform(-0.9, 0.9, 40), rng.uniform(-0.9, 0.9, 40),
                    np.full(40, -1.0)], 1).astype(np.float32)
    nrm = np.tile(np.float32([0, 0, 1]), (40, 1))
    alb = np.full((40, 3), 0.5, np.float32)
    ids = np.ones(40, np.int32)
    rad = jnp.ones((vlm.num_faces, 3), jnp.float32)
    occ = vlmfit.vlm_occlusion(s, vlm, pts, nrm, quadrature=2)
    ff = np.asarray(vlmfit.form_factor(pts, nrm, vlm.triangles))
    want = 0.5 * (ff * occ).sum(1)
    got = np.asarray(vlmfit.shade_indirect(pts, nrm, alb, ids, vlm, rad, occlusion=occ))
    np.testing.assert_allclose(got[:, 0], want, rtol=1e-5, atol=1e-7)
    grid = vlmfit.build_grid(vlm, (2, 2, 2), capacity=vlm.num_faces, range=50.0,
                             bounds=np.array([[-1.1, -1.1, -1.1], [1.1, 1.1, 0.1]]))
    got_g = np.asarray(vlmfit.shade_indirect(pts, nrm, alb, ids, vlm, rad, grid=grid,
                                             occlusion=occ))
    np.testing.assert_allclose(got_g, got, rtol=1e-5, atol=1e-7)
    with pytest.raises(VlmfitError, match="occlusion has shape"):
        vlmfit.shade_indirect(pts, nrm, alb, ids, vlm, rad, occlusion=occ[:, :2])


def test_shadowed_model_beats_the_seed_model_on_the_cornell_box():
    """Against the project's one-bounce reference (held-out camera), a subdivided scene
    VLM: the seed's model misses the blocks' shadows of the ceiling's hot spot, the
    shadowed one does not (measured: 0.22 -> 0.08 at 48 px, 2,176 faces)."""
    import optim

    size = 32
    scene = vlmfit.load_scene("cornell", width=size, height=size)
    _, held = optim.cornell_views(size)
    v = held[0]
    ref = vlmfit.render_reference(scene, v.camera, v.lights, spp=1024, seed=5)
    vlm = vlmfit.vlm_from_scene(scene, 3, 0.01)
    err = {}
    for name in ("seed", "shadowed"):
        img = vlmfit.render_view(scene, vlm, v.camera, v.lights, indirect_only=True,
                                 model=name).indirect
        err[name] = optim.relative_l2(img, ref.indirect)
    noise = float(np.linalg.norm(np.nan_to_num(ref.stderr)) / np.linalg.norm(ref.indirect))
    # the reference's own Monte Carlo error adds in quadrature
    model_err = {k: math.sqrt(max(e * e - noise * noise, 0.0)) for k, e in err.items()}
    assert noise < 0.05
    assert model_err["seed"] > 0.18
    assert model_err["shadowed"] < 0.1
    assert err["shadowed"] < 0.5 * err["seed"]


def test_every_named_model_is_found_by_its_name_and_round_trips():
    """`MODELS` ("seed", "shadowed", "real", "large"): each model's `name` is its key,
    `shading_model(name)` gives it back, and `to_dict` carries every field (a summary's
    record rebuilds the model); an unknown name lists them."""
    from vlmfit._shading.model import MODELS

    assert set(MODELS) == {"seed", "shadowed", "real", "large"}
    assert vlmfit.shading_model("real") is vlmfit.REAL_SCENE_MODEL
    for name, model in MODELS.items():
        assert model.name == name and vlmfit.shading_model(name) is model
        d = model.to_dict()
        assert d["name"] == name
        assert vlmfit.ShadingModel(**{k: v for k, v in d.items() if k != "name"}) == model
    with pytest.raises(VlmfitError, match="seed, shadowed, real"):
        vlmfit.shading_model("nope")


def test_exclusion_by_visibility_keeps_merged_faces():
    """Merged VLM faces carry id -1, which no scene receiver has: exclusion by id removes
    none of their light, and neither may exclusion by visibility (whose receivers get an
    id that no VLM face has)."""
    scene = vlmfit.load_scene("cornell", width=24, height=24)
    vlm = vlmfit.cornell_vlm(scene)
    merged = vlmfit.VLM(vlm.vertices, vlm.faces, vlm.colors, np.full(vlm.num_faces, -1))
    images = {}
    for exclusion in ("id", "visibility"):
        model = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, exclusion=exclusion)
        images[exclusion] = vlmfit.render_view(scene, merged, scene.camera,
                                               indirect_only=True, model=model).indirect
    assert images["id"].max() > 0
    np.testing.assert_array_equal(images["visibility"], images["id"])
