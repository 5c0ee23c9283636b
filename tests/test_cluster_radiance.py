"""Radiance-driven footprints (optim._footprint, optim.radiance_clusters) on small
synthetic scenes: exact counts, small faces where the light varies, anticipated lights."""

from __future__ import annotations

import numpy as np
import pytest

import optim
import vlmfit
from optim._cluster import face_features
from optim._footprint import cell_radiance, footprint_cells

SIDE = 8.0  # metres: the floor's side


def _floor_scene():
    """An 8 m x 8 m floor (two triangles, facing +y, albedo 0.5) as a scene."""
    s = SIDE
    tri = np.array([[[0, 0, 0], [0, 0, s], [s, 0, s]], [[0, 0, 0], [s, 0, s], [s, 0, 0]]],
                   np.float32)
    cam = vlmfit.Camera((s / 2, 6.0, -6.0), (s / 2, 0.0, s / 2), (0, 1, 0), 1.0, 16, 16)
    return vlmfit.Scene(tri, np.full((2, 3), 0.5, np.float32), np.zeros(2, np.int32),
                        ("floor",), cam, ())


def _light(x, z, h=0.5):
    return vlmfit.PointLight((x, h, z), (10.0, 10.0, 10.0))


def _near(cells, labels, point, radius):
    """Clusters whose area-weighted centroid lies within `radius` of `point` (x, z)."""
    area, _ = face_features(cells, np.ones((len(cells), 3)))
    n = labels.max() + 1
    w = np.bincount(labels, area, n)
    c = np.stack([np.bincount(labels, area * cells.mean(1)[:, k], n) for k in (0, 2)], 1)
    c /= w[:, None]
    return int((np.linalg.norm(c - np.asarray(point), axis=1) < radius).sum())


@pytest.mark.parametrize("n", [1, 2, 7, 64, 1058])
def test_radiance_clusters_give_exactly_n_nonempty_clusters(n):
    scene = _floor_scene()
    cells, parent = footprint_cells(scene.triangles, 0.5)
    assert len(cells) == 1058 and np.all(np.bincount(parent) == 529)
    rad = cell_radiance(scene, cells, np.full((len(cells), 3), 0.5), (_light(1.0, 1.0),))
    area, feat = face_features(cells, np.full((len(cells), 3), 0.5))
    labels = optim.radiance_clusters(area, feat, rad, n)
    assert labels.shape == (len(cells),)
    assert np.array_equal(np.unique(labels), np.arange(n))
    # an all-dark radiance (no light) still splits by geometry alone
    dark = optim.radiance_clusters(area, feat, np.zeros_like(rad), n)
    assert np.array_equal(np.unique(dark), np.arange(n))


def test_clusters_crowd_under_the_light_unlike_geometry_alone():
    """A light 0.5 m over one corner: the radiance rule puts at least twice as many of its
    64 clusters within 2 m of the light's foot as position-normal-albedo clustering."""
    scene = _floor_scene()
    light = _light(1.0, 1.0)
    cells, _, labels = optim.radiance_footprints(scene, scene.triangles, scene.albedo,
                                                 (light,), 64, cell_size=0.5)
    area, feat = face_features(cells, np.full((len(cells), 3), 0.5))
    uniform = optim.cluster_faces(area, feat, 64)
    assert labels.max() + 1 == 64
    near_rule = _near(cells, labels, (1.0, 1.0), 2.0)
    near_uniform = _near(cells, uniform, (1.0, 1.0), 2.0)
    assert near_rule >= 2 * max(near_uniform, 1), (near_rule, near_uniform)


def test_anticipated_lights_refine_between_the_training_lights():
    """Two lights over opposite corners: with their midpoint anticipated, more clusters
    lie within 1.5 m of the floor's centre than with the training lights alone."""
    scene = _floor_scene()
    lights = (_light(0.5, 0.5), _light(SIDE - 0.5, SIDE - 0.5))
    assert len(optim.anticipated_lights(lights)) == 3
    mid = optim.anticipated_lights(lights)[2]
    np.testing.assert_allclose(np.asarray(mid.position), [SIDE / 2, 0.5, SIDE / 2])
    counts = {}
    for anticipate in (False, True):
        cells, _, labels = optim.radiance_footprints(scene, scene.triangles, scene.albedo,
                                                     lights, 64, cell_size=0.5,
                                                     anticipate=anticipate)
        counts[anticipate] = _near(cells, labels, (SIDE / 2, SIDE / 2), 1.5)
    assert counts[True] > counts[False] + 2, counts


def test_anticipated_lights_skip_directional_ones():
    d = vlmfit.DirectionalLight((0.0, -1.0, 0.0), (1.0, 1.0, 1.0))
    out = optim.anticipated_lights((_light(0, 0), d, _light(2, 0), _light(0, 2)))
    assert len(out) == 4 + 3 and out[1] is d


def test_generation_on_a_subdivided_floor_is_exact_and_keeps_area():
    """Generation from the floor split into 128 faces down to fewer faces goes through the
    radiance footprints: exactly the budget, the floor's area, every face facing up, and
    more faces near the light than far from it."""
    base = _floor_scene()
    tri = vlmfit.internal.subdivide_triangles(base.triangles, 3)
    scene = vlmfit.Scene(tri, np.full((len(tri), 3), 0.5, np.float32),
                         np.zeros(len(tri), np.int32), ("floor",), base.camera, ())
    view = vlmfit.View(scene.camera, (_light(1.0, 1.0),))
    for n in (1, 17, 100):
        vlm = optim.generate_vlm(scene, [view], n, progress=False)
        assert vlm.num_faces == n
        t = np.asarray(vlm.vertices, np.float64)[np.asarray(vlm.faces)]
        cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        np.testing.assert_allclose(area.sum(), SIDE ** 2, rtol=1e-4)
        assert np.all(cr[:, 1] / (2 * area) > 0.999)
    c = t.mean(1)[:, [0, 2]]
    near = np.linalg.norm(c - [1.0, 1.0], axis=1) < 2.0
    far = np.linalg.norm(c - [SIDE - 1.0, SIDE - 1.0], axis=1) < 2.0
    assert near.sum() > 2 * far.sum(), (near.sum(), far.sum())


def test_a_light_of_weight_zero_chooses_nothing():
    """Weights scale each light's share: weight 0 gives the clusters of the other light
    alone; 'max' combines by the largest light; bad weights and combine are refused."""
    scene = _floor_scene()
    cells, _ = footprint_cells(scene.triangles, 0.5)
    alb = np.full((len(cells), 3), 0.5)
    rad = cell_radiance(scene, cells, alb, (_light(1.0, 1.0), _light(7.0, 7.0)))
    area, feat = face_features(cells, alb)
    alone = optim.radiance_clusters(area, feat, rad[:, :1], 40)
    zero = optim.radiance_clusters(area, feat, rad, 40, weights=[1.0, 0.0])
    both = optim.radiance_clusters(area, feat, rad, 40)
    np.testing.assert_array_equal(alone, zero)
    assert not np.array_equal(alone, both)
    assert len(np.unique(optim.radiance_clusters(area, feat, rad, 40, combine="max"))) == 40
    with pytest.raises(ValueError, match="weights"):
        optim.radiance_clusters(area, feat, rad, 40, weights=[1.0])
    with pytest.raises(ValueError, match="combine"):
        optim.radiance_clusters(area, feat, rad, 40, combine="mean")


def _two_level_cells(step=0.3):
    """1 m x 1 m cells (two triangles each) of a 6 m x 6 m floor whose cells lie at
    height 0 or `step` in a checkerboard of 2 m squares: `(cells, level (C,) bool)`."""
    cells, level = [], []
    for i in range(6):
        for j in range(6):
            up = (i // 2 + j // 2) % 2 == 1
            y = step if up else 0.0
            a, b, c, d = ((i, y, j), (i, y, j + 1), (i + 1, y, j + 1), (i + 1, y, j))
            cells += [(a, b, c), (a, c, d)]
            level += [up, up]
    return np.asarray(cells, np.float64), np.asarray(level)


def test_planarity_keeps_each_cluster_in_one_plane():
    """Constant radiance over a floor of two levels 0.3 m apart: with the planarity term
    every one of 8 clusters lies in one level (the one triangle per cluster then lies in
    its surface); without it (position spread alone) some cluster spans both levels."""
    cells, level = _two_level_cells()
    area, feat = face_features(cells, np.full((len(cells), 3), 0.5))
    rad = np.ones((len(cells), 1))

    def mixed(labels):
        return sum(len(np.unique(level[labels == k])) > 1 for k in np.unique(labels))

    flat = optim.radiance_clusters(area, feat, rad, 8, planarity=0.0)
    planar = optim.radiance_clusters(area, feat, rad, 8, planarity=300.0)
    assert np.array_equal(np.unique(planar), np.arange(8))
    assert mixed(flat) > 0
    assert mixed(planar) == 0


def _facing_walls(gap=5.0):
    """Two 4 m x 3 m walls facing each other `gap` metres apart (z = 0 facing +z, z =
    `gap` facing -z), in 0.5 m cells: `(cells (C, 3, 3), side (C,) bool: the far wall)`."""
    cells, side = [], []
    for far in (False, True):
        z = gap if far else 0.0
        for i in range(8):
            for j in range(6):
                a, b = (0.5 * i, 0.5 * j, z), (0.5 * i + 0.5, 0.5 * j, z)
                c, d = (0.5 * i + 0.5, 0.5 * j + 0.5, z), (0.5 * i, 0.5 * j + 0.5, z)
                quad = [(a, b, c), (a, c, d)]
                cells += [t[::-1] for t in quad] if far else quad
                side += [far, far]
    return np.asarray(cells, np.float64), np.asarray(side)


def test_gap_split_keeps_clusters_on_one_side_of_a_gap():
    """Two walls 5 m apart under a light midway, radiance alone (no geometric spread):
    the plain rule groups cells of equal radiance on both walls into one cluster (whose
    one triangle would bridge the gap in mid-air); with the cells' centroids and
    `max_gap` 2 m no cluster of 16 spans both walls, still exactly 16 clusters."""
    cells, side = _facing_walls()
    area, feat = face_features(cells, np.full((len(cells), 3), 0.5))
    cen = cells.mean(1)
    # the radiance of a light midway between the walls: symmetric, equal on both sides
    d = np.linalg.norm(cen - [2.0, 1.5, 2.5], axis=1)
    rad = (2.5 / d ** 3)[:, None]

    def straddling(labels):
        return sum(len(np.unique(side[labels == k])) > 1 for k in np.unique(labels))

    plain = optim.radiance_clusters(area, feat, rad, 16, geometry=0.0)
    split = optim.radiance_clusters(area, feat, rad, 16, geometry=0.0, positions=cen,
                                    max_gap=2.0)
    assert straddling(plain) > 0
    assert straddling(split) == 0
    assert np.array_equal(np.unique(split), np.arange(16))
    # a gap narrower than max_gap is left to the radiance rule
    wide = optim.radiance_clusters(area, feat, rad, 16, geometry=0.0, positions=cen,
                                   max_gap=6.0)
    np.testing.assert_array_equal(wide, plain)
    with pytest.raises(ValueError, match="positions"):
        optim.radiance_clusters(area, feat, rad, 16, positions=cen[:, :2])


def test_widest_gap_finds_the_gap_on_any_principal_axis():
    """Points on two parallel 10 m lines 3 m apart (the lines' direction is the principal
    axis): the widest gap is the 3 m between the lines, the low side one line."""
    from optim._cluster import widest_gap

    x = np.linspace(0.0, 10.0, 41)
    pts = np.concatenate([np.stack([x, 0 * x, 0 * x], 1), np.stack([x, 0 * x + 3.0, 0 * x], 1)])
    gap, left = widest_gap(pts, np.ones(len(pts)))
    assert gap == pytest.approx(3.0)
    assert left.sum() == 41 and len(np.unique(pts[left, 1])) == 1
    gap, left = widest_gap(pts[:1], np.ones(1))
    assert gap == 0.0 and not left.any()



def test_footprints_hand_the_cells_centroids_to_the_gap_split(monkeypatch):
    """`radiance_footprints` passes the cells' centroids (metres) and `MAX_GAP` to
    `radiance_clusters` by default, its own `max_gap` when given."""
    import optim._cluster as cluster

    seen = []
    real = cluster.radiance_clusters

    def spy(*args, **kw):
        seen.append((kw["positions"], kw["max_gap"]))
        return real(*args, **kw)

    monkeypatch.setattr(cluster, "radiance_clusters", spy)
    scene = _floor_scene()
    for gap in (None, 0.7):
        cells, _, labels = optim.radiance_footprints(scene, scene.triangles, scene.albedo,
                                                     (_light(1.0, 1.0),), 9, cell_size=2.0,
                                                     max_gap=gap)
        pos, used = seen[-1]
        np.testing.assert_allclose(pos, cells.mean(1))
        assert used == (cluster.MAX_GAP if gap is None else gap)
        assert len(np.unique(labels)) == 9
