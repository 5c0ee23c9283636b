"""Phase 2 shading: physics consistency, id exclusion, chunking, the grid path."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vlmfit

RHO_FLOOR = np.array([0.725, 0.71, 0.68])
RHO_WALL = np.array([0.63, 0.065, 0.05])
LIGHT_POS = np.array([0.5, 0.6, 0.4])
LIGHT_I = np.array([1.0, 0.8, 0.6])


def corner_scene():
    """A unit floor (y = 0, id 0, facing +y) and a unit wall (x = 0, id 1, facing +x)
    meeting at a right angle along the z axis; a point light in front of the wall."""
    floor = [[[0, 0, 0], [0, 0, 1], [1, 0, 1]], [[0, 0, 0], [1, 0, 1], [1, 0, 0]]]
    wall = [[[0, 0, 0], [0, 1, 0], [0, 1, 1]], [[0, 0, 0], [0, 1, 1], [0, 0, 1]]]
    tri = np.array(floor + wall, np.float32)
    albedo = np.array([RHO_FLOOR, RHO_FLOOR, RHO_WALL, RHO_WALL], np.float32)
    camera = vlmfit.Camera(eye=(2.0, 1.0, 0.5), target=(0.0, 0.3, 0.5), width=8, height=8)
    return vlmfit.Scene(triangles=tri, albedo=albedo, ids=np.array([0, 0, 1, 1], np.int32),
                        names=("floor", "wall"), camera=camera,
                        lights=(vlmfit.PointLight(LIGHT_POS, LIGHT_I),))


def floor_points():
    u, w = np.meshgrid([0.2, 0.5, 0.9], [0.3, 0.7], indexing="ij")
    pts = np.stack([u.ravel(), np.zeros(u.size), w.ravel()], 1)
    return pts, np.tile([0.0, 1.0, 0.0], (len(pts), 1))


def analytic_one_bounce(points, order=400, wall_radiance=None):
    """Float64 Gauss-Legendre quadrature over the wall of
    `rho_floor * (rho_wall E(q) / pi) * cos cos / (pi r^2)` (floor normal +y, wall +x);
    `wall_radiance (3,)`: a constant wall radiance instead of `rho_wall E(q) / pi`."""
    g, wts = np.polynomial.legendre.leggauss(order)
    y, z = (g + 1) / 2, (g + 1) / 2
    wy, wz = wts / 2, wts / 2
    Y, Z = np.meshgrid(y, z, indexing="ij")
    W = np.outer(wy, wz)
    q = np.stack([np.zeros_like(Y), Y, Z], -1)
    to_light = LIGHT_POS - q
    dist = np.linalg.norm(to_light, axis=-1)
    e = LIGHT_I[None, None, :] * (np.maximum(to_light[..., 0], 0) / dist ** 3)[..., None]
    radiance = RHO_WALL * e / math.pi
    if wall_radiance is not None:
        radiance = np.broadcast_to(np.asarray(wall_radiance, float), radiance.shape)
    out = []
    for x in points:
        d = q - x
        r2 = np.sum(d * d, -1)
        cos_x = d[..., 1] / np.sqrt(r2)  # receiver normal +y
        cos_q = -d[..., 0] / np.sqrt(r2)  # wall normal +x
        kernel = np.maximum(cos_x, 0) * np.maximum(cos_q, 0) / (math.pi * r2)
        out.append(RHO_FLOOR * np.einsum("ij,ijc->c", W * kernel, radiance))
    return np.array(out)


def test_reference_quadrature_self_check():
    """The test's own reference (not vlmfit): its quadrature is converged in the order."""
    pts, _ = floor_points()
    a, b = analytic_one_bounce(pts, 200), analytic_one_bounce(pts, 400)
    assert np.abs(a - b).max() <= 1e-10 * np.abs(b).max()


def _lambert_form_factor(x, n, polygon):
    """Point-to-polygon form factor by Lambert's contour formula, float64, for a polygon
    wholly above the receiver's horizon: `|sum_i theta_i n . unit(R_i x R_i+1)| / 2 pi`."""
    r = np.asarray(polygon, float) - x
    total = 0.0
    for a, b in zip(r, np.roll(r, -1, axis=0)):
        c = np.cross(a, b)
        theta = math.atan2(np.linalg.norm(c), np.dot(a, b))
        total += theta * np.dot(n, c) / np.linalg.norm(c)
    return abs(total) / (2 * math.pi)


def test_reference_kernel_matches_lambert():
    """The reference's kernel and weights against independent truth: with a constant
    wall radiance L its integral is `rho_floor * L * F`, F the closed-form form factor
    of the wall (Lambert's contour integral)."""
    pts, nrm = floor_points()
    wall = [[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1]]
    f = np.array([_lambert_form_factor(x, n, wall) for x, n in zip(pts, nrm)])
    got = analytic_one_bounce(pts, wall_radiance=(1.0, 1.0, 1.0))
    np.testing.assert_allclose(got, f[:, None] * RHO_FLOOR[None, :], rtol=1e-9)


def test_one_bounce_converges_to_analytic():
    scene = corner_scene()
    pts, nrm = floor_points()
    truth = analytic_one_bounce(pts)
    errors = []
    for k in range(6):
        vlm = vlmfit.vlm_from_scene(scene, subdivisions=k, offset=0.0, mask=scene.ids == 1)
        assert vlm.num_faces == 2 * 4 ** k
        radiance = vlmfit.vlm_radiance(vlm, scene.lights)  # albedo * E / pi at centroids
        got = np.asarray(vlmfit.shade_indirect(pts, nrm, np.tile(RHO_FLOOR, (len(pts), 1)),
                                               np.zeros(len(pts), np.int32), vlm, radiance),
                         np.float64)
        errors.append(np.abs(got - truth).max() / np.abs(truth).max())
    assert all(b < a for a, b in zip(errors[1:], errors[2:])), errors
    assert errors[-1] < 2e-4, errors  # 7.5e-5 at 2,048 faces (centroid rule, O(h^2))
    assert errors[-1] < errors[0] / 20, errors


def _dense_reference(points, normals, albedo, ids, vlm, radiance):
    f = np.asarray(vlmfit.form_factor(points, normals, vlm.triangles), np.float64)
    f = np.where(np.asarray(ids)[:, None] != np.asarray(vlm.ids)[None, :], f, 0.0)
    return np.asarray(albedo) * (f @ np.asarray(radiance, np.float64))


@pytest.fixture(scope="module")
def two_object_case():
    scene = corner_scene()
    vlm = vlmfit.vlm_from_scene(scene, subdivisions=2, offset=0.01)  # floor and wall faces
    radiance = vlmfit.vlm_radiance(vlm, scene.lights) + 0.05  # everything emits
    rng = np.random.default_rng(3)
    n = 57
    u, v, w = rng.uniform(0.05, 1, n), rng.uniform(0, 1, n), np.zeros(n)
    pts = np.concatenate([np.stack([u, w, v], 1), np.stack([w, u, v], 1)])
    nrm = np.concatenate([np.tile([0.0, 1.0, 0.0], (n, 1)), np.tile([1.0, 0.0, 0.0], (n, 1))])
    ids = np.concatenate([np.zeros(n, np.int32), np.ones(n, np.int32)])
    albedo = rng.uniform(0.2, 0.9, (2 * n, 3))
    return (pts.astype(np.float32), nrm.astype(np.float32), albedo.astype(np.float32), ids, vlm,
            radiance)


def test_id_exclusion(two_object_case):
    pts, nrm, albedo, ids, vlm, radiance = two_object_case
    got = np.asarray(vlmfit.shade_indirect(pts, nrm, albedo, ids, vlm, radiance))
    np.testing.assert_allclose(got, _dense_reference(pts, nrm, albedo, ids, vlm, radiance),
                               rtol=1e-5, atol=1e-7)
    # a receiver sees only the other object's faces: with its own id changed to a third
    # object it sees both, and the difference is exactly its own object's share
    other = np.asarray(vlmfit.shade_indirect(pts, nrm, albedo, np.full_like(ids, 7), vlm,
                                             radiance))
    own = np.where(np.asarray(vlm.ids)[None, :] == ids[:, None],
                   np.asarray(vlmfit.form_factor(pts, nrm, vlm.triangles)), 0.0)
    np.testing.assert_allclose(other - got, albedo * (own @ np.asarray(radiance)), rtol=1e-4,
                               atol=1e-6)
    assert np.all(got >= 0)
    # a VLM made of the receivers' own object only gives nothing
    wall_only = vlmfit.vlm_from_scene(corner_scene(), 1, 0.0, mask=np.array([0, 0, 1, 1], bool))
    zero = vlmfit.shade_indirect(pts[ids == 1], nrm[ids == 1], albedo[ids == 1], ids[ids == 1],
                                 wall_only, jnp.ones((wall_only.num_faces, 3)))
    assert np.all(np.asarray(zero) == 0)


def test_chunking_matches_one_chunk(two_object_case):
    pts, nrm, albedo, ids, vlm, radiance = two_object_case
    one = np.asarray(vlmfit.shade_indirect(pts, nrm, albedo, ids, vlm, radiance,
                                           chunk_size=len(pts)))
    for chunk in (1, 7, 50, 113):
        got = np.asarray(vlmfit.shade_indirect(pts, nrm, albedo, ids, vlm, radiance,
                                               chunk_size=chunk))
        np.testing.assert_allclose(got, one, rtol=1e-6, atol=1e-9)


def test_chunked_gradient_matches(two_object_case):
    pts, nrm, albedo, ids, vlm, radiance = two_object_case

    def loss(vertices, rad, chunk):
        v = vlmfit.VLM(vertices=vertices, faces=vlm.faces, colors=vlm.colors, ids=vlm.ids)
        return jnp.sum(vlmfit.shade_indirect(pts, nrm, albedo, ids, v, rad, chunk_size=chunk))

    g_one = jax.grad(loss, argnums=(0, 1))(vlm.vertices, radiance, len(pts))
    g_chunk = jax.grad(loss, argnums=(0, 1))(vlm.vertices, radiance, 16)
    for a, b in zip(g_one, g_chunk):
        assert np.all(np.isfinite(np.asarray(a)))
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-4,
                                   atol=1e-6 * float(np.abs(np.asarray(a)).max()))


class _AllFacesGrid:
    """A stand-in grid: every receiver's cell lists all faces, then sentinel slots."""

    def __init__(self, num_faces, extra=5):
        self.sentinel = num_faces
        self.capacity = num_faces + extra
        self._row = jnp.concatenate([jnp.arange(num_faces, dtype=jnp.int32),
                                     jnp.full((extra,), num_faces, jnp.int32)])[::-1]

    def query(self, points):
        return jnp.broadcast_to(self._row, (points.shape[0], self.capacity))


def test_grid_path_matches_dense(two_object_case):
    pts, nrm, albedo, ids, vlm, radiance = two_object_case
    dense = np.asarray(vlmfit.shade_indirect(pts, nrm, albedo, ids, vlm, radiance))
    grid = _AllFacesGrid(vlm.num_faces)
    for chunk in (None, 9):
        got = np.asarray(vlmfit.shade_indirect(pts, nrm, albedo, ids, vlm, radiance, grid=grid,
                                               chunk_size=chunk))
        np.testing.assert_allclose(got, dense, rtol=1e-5, atol=1e-8)


@pytest.mark.slow
def test_memory_bounded_for_a_large_image():
    """A 1280 x 720 image against 10,000 faces stays within a few hundred MB."""
    import resource

    rng = np.random.default_rng(0)
    n, t = 1280 * 720, 10_000
    tri = rng.uniform(-1, 1, (t, 3, 3)).astype(np.float32)
    vlm = vlmfit.VLM(vertices=tri.reshape(-1, 3), faces=np.arange(3 * t).reshape(t, 3),
                     colors=np.ones((t, 3)), ids=np.ones(t, np.int32))
    pts = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
    nrm = np.tile(np.array([0, 1, 0], np.float32), (n, 1))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    out = vlmfit.shade_indirect(pts, nrm, np.ones((n, 3)), np.zeros(n, np.int32), vlm,
                                jnp.ones((t, 3)))
    out.block_until_ready()
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert np.all(np.isfinite(np.asarray(out)))
    assert grown_mb < 1500, grown_mb
