"""Generation at any budget (cross-object clustering) and its one-line input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

import optim
import vlmfit
from app.cli import main
from optim._cluster import face_features

SIZE = 12


@pytest.fixture(scope="module")
def scene():
    return vlmfit.load_scene("cornell", width=SIZE, height=SIZE)


@pytest.fixture(scope="module")
def views():
    return optim.cornell_views(SIZE)[0][:2]


def _areas(t):
    t = np.asarray(t, np.float64)
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def _tiles(rng):
    """Three objects: two unit squares side by side in z = 0 (ids 0, 1; 32 faces each)
    and a tilted square far away (id 2), random albedo."""
    sq = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]],
                  float)
    a = vlmfit.internal.subdivide_triangles(sq, 2)
    b = a + [1.0, 0.0, 0.0]
    c = a @ np.array([[1, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]]).T + [10.0, 0.0, 5.0]
    tri = np.concatenate([a, b, c])
    ids = np.repeat(np.arange(3), [len(a), len(b), len(c)]).astype(np.int32)
    alb = rng.uniform(0.2, 0.8, (len(tri), 3))
    return tri, ids, alb


@pytest.mark.parametrize("n", [1, 2, 3, 7, 50, 96])
def test_clusters_make_exactly_n_faces_keeping_area_and_power(n):
    """`n` clusters give `n` faces; total area and the area-weighted albedo (the power
    the faces emit per unit irradiance) are kept; a face of one object keeps its id,
    one of several gets MERGED_ID; all of n = T faces are kept as they are."""
    tri, ids, alb = _tiles(np.random.default_rng(n))
    area, feat = face_features(tri, alb)
    labels = optim.cluster_faces(area, feat, n)
    assert len(np.unique(labels)) == n and labels.max() == n - 1
    t2, i2, a2 = optim.merge_clusters(tri, ids, alb, labels)
    assert t2.shape == (n, 3, 3) and i2.shape == (n,) and a2.shape == (n, 3)
    np.testing.assert_allclose(_areas(t2).sum(), area.sum(), rtol=1e-9)
    np.testing.assert_allclose((_areas(t2)[:, None] * a2).sum(0),
                               (area[:, None] * alb).sum(0), rtol=1e-5)
    for k in range(n):
        src = np.unique(ids[labels == k])
        assert i2[k] == (src[0] if len(src) == 1 else optim.MERGED_ID)
    if n == len(tri):
        order = np.argsort(labels)
        np.testing.assert_array_equal(t2, tri[order])


def test_cluster_of_coplanar_faces_stays_in_their_plane_and_footprint():
    """The tilted square (one object) as one cluster: one face in its plane, facing its
    normal, centred on it, inside its bounding box grown by the triangle's reach."""
    tri, ids, alb = _tiles(np.random.default_rng(0))
    sel = ids == 2
    t, i, _ = optim.merge_clusters(tri[sel], ids[sel], alb[sel], np.zeros(sel.sum(), int))
    n = np.cross(tri[sel][0, 1] - tri[sel][0, 0], tri[sel][0, 2] - tri[sel][0, 0])
    n /= np.linalg.norm(n)
    d = (t[0] - tri[sel][0, 0]) @ n
    np.testing.assert_allclose(d, 0.0, atol=1e-9)
    fn = np.cross(t[0, 1] - t[0, 0], t[0, 2] - t[0, 0])
    assert fn @ n > 0 and i[0] == 2
    np.testing.assert_allclose(t[0].mean(0), tri[sel].mean((0, 1)), atol=1e-9)
    # the separate objects are split before anything inside one object
    area, feat = face_features(tri, alb)
    labels = optim.cluster_faces(area, feat, 2)
    assert len(np.unique(labels[sel])) == 1 and not np.any(np.isin(labels[sel],
                                                                   labels[~sel]))


def test_rotated_merged_triangle_covers_more_of_its_cluster_with_the_same_moments():
    """An L-shaped cluster (three unit squares in z = 0): of 8 rotations the chosen
    triangle holds more of the cluster's area inside it than the unrotated one, with the
    same centroid, area, plane and footprint covariance."""
    sq = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]],
                  float)
    cells = vlmfit.internal.subdivide_triangles(sq, 3)
    tri = np.concatenate([cells, cells + [1.0, 0.0, 0.0], cells + [0.0, 1.0, 0.0]])
    ids = np.zeros(len(tri), np.int32)
    alb = np.full((len(tri), 3), 0.5)
    lab = np.zeros(len(tri), int)
    (one,), _, _ = optim.merge_clusters(tri, ids, alb, lab, orientations=1)
    (rot,), _, _ = optim.merge_clusters(tri, ids, alb, lab)  # the default: 8

    def covered(t):
        c = tri.mean(1)[:, :2]
        q = t[:, :2]
        e = np.roll(q, -1, 0) - q
        side = e[None, :, 0] * (c[:, None, 1] - q[None, :, 1]) \
            - e[None, :, 1] * (c[:, None, 0] - q[None, :, 0])
        return float(_areas(tri)[np.all(side >= 0, 1) | np.all(side <= 0, 1)].sum())

    def moments(t):
        d = t[:, :2] - t[:, :2].mean(0)
        return t.mean(0), _areas(t[None])[0], (d.T @ d) / 12.0 * 2 * _areas(t[None])[0]

    assert covered(rot) > covered(one) + 0.05
    np.testing.assert_allclose(rot[:, 2], 0.0, atol=1e-12)
    for a, b in zip(moments(rot), moments(one)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("budget", [1, 2, 5, 13, 20, 30, 64])
def test_generate_returns_exactly_the_budget(scene, views, budget):
    """Exactly `budget` faces on the Cornell box, with either footprint rule (below the
    visible faces they are clustered: radiance-driven cells or decimation, then
    clustering across objects); valid ids, finite, and one face for budget 1 merges
    objects."""
    vlm = optim.generate_vlm(scene, views, budget, progress=False)
    assert vlm.num_faces == budget
    geo = optim.generate_vlm(scene, views, budget, footprints="geometry", progress=False)
    assert geo.num_faces == budget
    ids = np.asarray(vlm.ids)
    assert np.all((ids == optim.MERGED_ID) | ((ids >= 0) & (ids < len(scene.names))))
    assert np.all(np.isfinite(np.asarray(vlm.vertices)))
    if budget == 1:
        assert ids[0] == optim.MERGED_ID
    if budget >= 30:  # the old path: refinement keeps ids, no merged faces
        assert not np.any(ids == optim.MERGED_ID)


def test_merged_faces_shade_the_view(scene, views):
    """A merged face excludes no receiver: the 1-face VLM (behind the whole box's mean
    plane) gives a finite, non-zero indirect image."""
    vlm = optim.generate_vlm(scene, views, 1, progress=False)
    v = views[0]
    img = np.asarray(vlmfit.render_view(scene, vlm, v.camera, v.lights, indirect_only=True,
                                        model="seed").indirect)
    assert np.isfinite(img).all() and img.sum() > 0


def test_merged_id_round_trips(tmp_path, scene, views):
    vlm = optim.generate_vlm(scene, views, 3, progress=False)
    p = str(tmp_path / "v.ply")
    vlmfit.save_vlm(vlm, p)
    back = vlmfit.load_vlm(p).validate(p, len(scene.names))
    np.testing.assert_array_equal(np.asarray(back.ids), np.asarray(vlm.ids))


@pytest.mark.parametrize("budget", [0, -3, 2.5])
def test_budget_below_one_is_one_error_line(scene, views, budget):
    with pytest.raises(vlmfit.VlmfitError, match="budget") as e:
        optim.generate_vlm(scene, views, budget)
    assert "\n" not in str(e.value)


def test_unknown_footprint_rule_is_one_error_line(scene, views):
    with pytest.raises(vlmfit.VlmfitError, match="footprints") as e:
        optim.generate_vlm(scene, views, 10, footprints="nearest")
    assert "\n" not in str(e.value)


def test_views_without_lights_are_one_error_line(scene, views):
    dark = [vlmfit.View(v.camera, ()) for v in views]
    with pytest.raises(vlmfit.VlmfitError, match="light") as e:
        optim.generate_vlm(scene, dark, 10)
    assert "\n" not in str(e.value)


def _blind_view(views):
    """A camera far outside the box looking away from it."""
    lo = views[0]
    cam = vlmfit.Camera((0.3, 0.3, -50.0), (0.3, 0.3, -100.0), (0.0, 1.0, 0.0),
                        math.radians(40.0), SIZE, SIZE)
    return vlmfit.View(cam, lo.lights)


def test_view_that_sees_nothing_is_one_error_line(scene, views):
    with pytest.raises(vlmfit.VlmfitError, match="training view 1: the camera sees no") as e:
        optim.generate_vlm(scene, [views[0], _blind_view(views)], 10)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("case", ["budget", "lights", "blind"])
def test_cli_errors_before_rendering(tmp_path, views, case, capsys):
    """Through `vlmfit generate`: exit 2, one `error:` line, no output folder."""
    vs = {"budget": views, "lights": [vlmfit.View(v.camera, ()) for v in views],
          "blind": [_blind_view(views)]}[case]
    vlmfit.save_views(vs, str(tmp_path / "views.json"))
    out = tmp_path / "out"
    rc = main(["generate", "--views", str(tmp_path / "views.json"),
               "--budget", "0" if case == "budget" else "8", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err
    assert {"budget": "budget", "lights": "light", "blind": "sees no"}[case] in err
    assert not out.exists()


@pytest.mark.slow
def test_sponza_any_budget_is_exact():
    """Sponza (38 objects; per-object decimation alone gives 4,729-7,799 faces for any
    budget up to 8,000): exactly N faces for N from 1 to 8,000, valid ids, finite
    positive area."""
    from experiments.scenes import large_views

    from .conftest import scene_path

    scene = vlmfit.load_scene(scene_path("sponza-dabrovic", "sponza.obj"))
    train, _, _ = large_views("sponza", scene, 32, 18)
    for n in (1, 10, 100, 2000, 8000):
        vlm = optim.generate_vlm(scene, train, n, progress=False)
        assert vlm.num_faces == n, n
        ids = np.asarray(vlm.ids)
        assert np.all((ids == optim.MERGED_ID) | ((ids >= 0) & (ids < len(scene.names))))
        area = np.asarray(vlm.areas)
        assert np.all(np.isfinite(area)) and area.sum() > 0
