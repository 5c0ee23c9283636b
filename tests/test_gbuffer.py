"""Ray-cast G-buffers against analytic ray-plane geometry: positions, camera-facing
normals, coverage, ids, camera conventions, k x k jittered supersampling."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from vlmfit import Camera, PointLight, Scene, render_gbuffer


def _quad(a, b, c, d):
    return np.array([[a, b, c], [a, c, d]], np.float32)


W, H = 20, 12
# camera at the origin looking down +z: right = forward x up = z x y = -x, up = +y
CAM = Camera((0, 0, 0), (0, 0, 1), (0, 1, 0), np.radians(50), W, H)
TAN_Y = np.tan(np.radians(50) / 2)
TAN_X = TAN_Y * W / H


def two_quads(flip_right=False):
    """Two quads in the plane z = 2: 'left' at x in (0.2, 1) (image left, since right is
    -x), 'right' at x in (-1, -0.2), both y in (-0.5, 0.7); the left one faces the camera,
    the right one faces away when `flip_right`."""
    left = _quad([1.0, -0.5, 2], [1.0, 0.7, 2], [0.2, 0.7, 2], [0.2, -0.5, 2])
    right = _quad([-0.2, -0.5, 2], [-0.2, 0.7, 2], [-1.0, 0.7, 2], [-1.0, -0.5, 2])
    if flip_right:
        right = right[:, [0, 2, 1]]
    tri = np.concatenate([left, right])
    albedo = np.array([[0.1, 0.2, 0.3]] * 2 + [[0.7, 0.6, 0.5]] * 2, np.float32)
    return Scene(tri, albedo, np.array([0, 0, 1, 1]), ("left", "right"), CAM,
                 (PointLight((0, 0, 0)),))


def analytic(jx=0.5, jy=0.5):
    """Per-pixel hit of the plane z = 2 through sub-pixel offset (jx, jy): world x, y and
    which quad (0 left, 1 right, -1 none), row-major (H, W)."""
    jj, ii = np.meshgrid(np.arange(W), np.arange(H))
    sx = (2.0 * (jj + jx) / W - 1.0) * TAN_X
    sy = (1.0 - 2.0 * (ii + jy) / H) * TAN_Y
    x = -sx * 2.0  # right = -x
    y = sy * 2.0
    inside_y = (y > -0.5) & (y < 0.7)
    which = np.where(inside_y & (x > 0.2) & (x < 1.0), 0,
                     np.where(inside_y & (x > -1.0) & (x < -0.2), 1, -1))
    return x, y, which


def test_camera_basis_conventions():
    fwd, right, up = CAM.basis()
    np.testing.assert_allclose(fwd, [0, 0, 1])
    np.testing.assert_allclose(right, np.cross(fwd, [0, 1, 0]))
    np.testing.assert_allclose(right, [-1, 0, 0])
    np.testing.assert_allclose(up, [0, 1, 0])
    o, d = CAM.rays()
    d = d.reshape(H, W, 3)
    assert d[0, W // 2, 1] > 0 and d[-1, W // 2, 1] < 0  # row 0 at the top
    assert np.dot(d[H // 2, -1], right) > 0 and np.dot(d[H // 2, 0], right) < 0
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, rtol=1e-12)


def test_positions_coverage_and_ids_match_ray_plane_intersection():
    s = two_quads()
    gb = render_gbuffer(s, CAM)
    assert (gb.height, gb.width, gb.spp) == (H, W, 1)
    x, y, which = analytic()
    ids = gb.ids.reshape(H, W)
    np.testing.assert_array_equal(ids, which)
    np.testing.assert_array_equal(gb.coverage.reshape(H, W), which >= 0)
    cov = which >= 0
    pos = gb.position.reshape(H, W, 3)
    np.testing.assert_allclose(pos[cov][:, 0], x[cov], atol=1e-5)
    np.testing.assert_allclose(pos[cov][:, 1], y[cov], atol=1e-5)
    np.testing.assert_allclose(pos[cov][:, 2], 2.0, atol=1e-5)
    # uncovered samples: id -1, prim -1, zeros
    assert np.all(gb.prim.reshape(H, W)[~cov] == -1)
    assert np.all(pos[~cov] == 0) and np.all(gb.normal.reshape(H, W, 3)[~cov] == 0)
    # albedo and ids come from the hit primitive
    np.testing.assert_array_equal(gb.albedo[gb.coverage], s.albedo[gb.prim[gb.coverage]])
    np.testing.assert_array_equal(gb.ids[gb.coverage], s.ids[gb.prim[gb.coverage]])
    # the left quad is in the left half of the image
    assert np.all(np.nonzero(ids == 0)[1] < W // 2) and np.all(np.nonzero(ids == 1)[1] >= W // 2)


@pytest.mark.parametrize("flip", [False, True])
def test_normals_are_unit_and_face_the_camera(flip):
    s = two_quads(flip_right=flip)
    gb = render_gbuffer(s, CAM, supersample=2)
    n = gb.normal[gb.coverage].astype(np.float64)
    p = gb.position[gb.coverage].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-6)
    assert np.all(np.einsum("ij,ij->i", n, CAM.eye - p) > 0)
    np.testing.assert_allclose(n, np.tile([0, 0, -1], (len(n), 1)), atol=1e-6)


def test_cornell_normals_face_the_camera():
    s = vlmfit.load_scene("cornell", width=24, height=24)
    gb = render_gbuffer(s, s.camera)
    p, n, _, _ = gb.covered()
    assert np.all(np.einsum("ij,ij->i", n, s.camera.eye - p) > 0)
    # the scene's fronts are what the camera sees: no normal was flipped
    np.testing.assert_allclose(n, s.normals[gb.prim[gb.coverage]], atol=1e-6)
    assert gb.coverage.mean() > 0.7  # the box fills most of the default view


def _pixel_coords(points):
    """Continuous (column, row) of world points in CAM's image."""
    d = points - CAM.eye
    fwd, right, up = CAM.basis()
    z = d @ fwd
    col = ((d @ right) / z / TAN_X + 1.0) / 2.0 * W
    row = (1.0 - (d @ up) / z / TAN_Y) / 2.0 * H
    return col, row


def test_supersamples_are_stratified_inside_their_pixel():
    s = vlmfit.Scene(_quad([5, -5, 2], [5, 5, 2], [-5, 5, 2], [-5, -5, 2]),
                     np.full((2, 3), 0.5, np.float32), np.zeros(2, int), ("wall",), CAM, ())
    k = 3
    gb = render_gbuffer(s, CAM, supersample=k, seed=4)
    assert gb.spp == k * k and gb.coverage.all()
    col, row = _pixel_coords(gb.position.astype(np.float64))
    col = col.reshape(H, W, k * k)
    row = row.reshape(H, W, k * k)
    jj, ii = np.meshgrid(np.arange(W), np.arange(H))
    np.testing.assert_array_equal(np.floor(col), np.repeat(jj[..., None], k * k, 2))
    np.testing.assert_array_equal(np.floor(row), np.repeat(ii[..., None], k * k, 2))
    # one sample in each of the k x k strata of every pixel
    sx = np.floor((col - jj[..., None]) * k).astype(int)
    sy = np.floor((row - ii[..., None]) * k).astype(int)
    strata = np.sort(sy * k + sx, axis=2)
    np.testing.assert_array_equal(strata, np.broadcast_to(np.arange(k * k), strata.shape))
    # jitter is seeded
    again = render_gbuffer(s, CAM, supersample=k, seed=4)
    other = render_gbuffer(s, CAM, supersample=k, seed=5)
    np.testing.assert_array_equal(again.position, gb.position)
    assert not np.array_equal(other.position, gb.position)


def test_resolve_averages_samples_and_coverage_is_fractional_at_edges():
    s = two_quads()
    k = 4
    gb = render_gbuffer(s, CAM, supersample=k, seed=1)
    vals = np.random.default_rng(0).random((len(gb.coverage), 2)).astype(np.float32)
    img = gb.resolve(vals)
    assert img.shape == (H, W, 2)
    want = np.where(gb.coverage[:, None], vals, 0).reshape(H, W, k * k, 2).mean(2)
    np.testing.assert_allclose(img, want, rtol=1e-6)
    cov = gb.pixel_coverage
    np.testing.assert_allclose(gb.resolve(np.ones((len(gb.coverage), 1)))[..., 0], cov)
    frac = (cov > 0) & (cov < 1)
    assert frac.any()  # edge pixels are partly covered
    # the fractional pixels are where the pixel-centre G-buffer's id changes nearby
    centre = render_gbuffer(s, CAM)
    assert np.all(centre.edge_mask(1)[frac])
    # interior pixels are fully covered and agree with the centre G-buffer's ids
    full = cov == 1
    np.testing.assert_array_equal((centre.ids.reshape(H, W) >= 0)[full], True)


def test_scatter_and_covered_round_trip():
    gb = render_gbuffer(two_quads(), CAM)
    p, n, a, i = gb.covered()
    assert len(p) == gb.coverage.sum()
    back = gb.scatter(a)
    np.testing.assert_array_equal(back[gb.coverage], a)
    assert np.all(back[~gb.coverage] == 0)


def test_edge_mask_marks_id_changes_and_border():
    gb = render_gbuffer(two_quads(), CAM)
    edge = gb.edge_mask(1)
    ids = gb.ids.reshape(H, W)
    assert edge[0].all() and edge[-1].all() and edge[:, 0].all() and edge[:, -1].all()
    assert np.all(edge[ids < 0])
    inner = ~edge
    assert inner.any()
    for i, j in zip(*np.nonzero(inner)):
        assert np.all(ids[i - 1:i + 2, j - 1:j + 2] == ids[i, j])


@pytest.mark.parametrize("k", [0, -1, 1.5, True])
def test_bad_supersample(k):
    with pytest.raises(vlmfit.VlmfitError, match="supersample"):
        render_gbuffer(two_quads(), CAM, supersample=k)
