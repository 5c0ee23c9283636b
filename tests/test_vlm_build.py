"""vlm_from_scene's split by the lights' irradiance variation (variation_split)."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from vlmfit import Camera, DirectionalLight, PointLight, Scene, VlmfitError
from vlmfit._vlm.build import variation_split, vlm_from_scene

CAM = Camera((0.5, 2.0, -1.5), (0.5, 0.0, 0.5), (0, 1, 0), np.radians(60), 8, 8)
EDGE = 0.43  # x of the blocker's shadow edge on the floor


def _quad(a, b, c, d):
    return np.array([[a, b, c], [a, c, d]], np.float32)


def floor_scene(blocker: bool, light=None):
    """A 1 m floor (y = 0, facing up, x and z in [0, 1]); with `blocker`, a quad at
    y = 0.5 over x < EDGE (facing up) shades the floor there from the light straight
    down, so a hard shadow edge crosses the floor along x = EDGE."""
    floor = _quad([0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0])
    tri, ids = [floor], [0, 0]
    if blocker:
        tri.append(_quad([-1, 0.5, -1], [-1, 0.5, 2], [EDGE, 0.5, 2], [EDGE, 0.5, -1]))
        ids += [1, 1]
    light = DirectionalLight((0, -1, 0), (2.0, 2.0, 2.0)) if light is None else light
    tri = np.concatenate(tri)
    return Scene(tri, np.full((len(tri), 3), 0.5, np.float32), np.array(ids),
                 ("floor", "blocker"), CAM, (light,))


def _x_range(vlm):
    x = np.asarray(vlm.triangles)[..., 0]
    return x.min(1), x.max(1)


def _edges(vlm):
    tri = np.asarray(vlm.triangles, np.float64)
    return np.linalg.norm(tri - np.roll(tri, 1, 1), axis=2).max(1)


def test_a_uniformly_lit_face_is_not_split():
    s = floor_scene(blocker=False)
    base = vlm_from_scene(s, max_edge=0.25)
    v = vlm_from_scene(s, max_edge=0.25, lights=s.lights, light_ratio=1e3, variation=0.05)
    assert v.num_faces == base.num_faces
    np.testing.assert_array_equal(np.asarray(v.vertices), np.asarray(base.vertices))


def test_a_shadow_edge_across_a_face_splits_it_and_only_there():
    s = floor_scene(blocker=True)
    floor = s.ids == 0
    base = vlm_from_scene(s, max_edge=0.25, mask=floor)
    v = vlm_from_scene(s, max_edge=0.25, mask=floor, lights=s.lights, light_ratio=1e3,
                       variation=0.5, variation_levels=3)
    assert v.num_faces > base.num_faces
    np.testing.assert_allclose(np.asarray(v.areas).sum(), 1.0, rtol=1e-5)
    # every face keeps the floor's orientation (emits up) and offset (1 cm below)
    np.testing.assert_allclose(np.asarray(v.normals), np.tile([0, 1, 0], (v.num_faces, 1)),
                               atol=1e-5)
    np.testing.assert_allclose(np.asarray(v.triangles)[..., 1], -0.01, atol=1e-6)
    lo, hi = _x_range(v)
    coarse = _edges(base).max()
    far = (hi < EDGE - 0.26) | (lo > EDGE + 0.26)  # no cell of the 0.25 m split nearby
    assert far.any()
    np.testing.assert_allclose(_edges(v)[far], coarse, rtol=1e-5)  # left whole
    margin = 0.03 * _edges(v)  # the corner samples lie 1% inside (barycentric)
    across = (lo < EDGE - margin) & (hi > EDGE + margin)
    assert across.any()
    # the faces the edge still crosses were split the 3 allowed times
    assert _edges(v)[across].max() <= coarse / 8 * (1 + 1e-5)


def test_a_hot_spot_near_a_point_light_is_split_and_a_far_light_splits_nothing():
    near = floor_scene(False, PointLight((0.5, 0.1, 0.5), (1.0, 1.0, 1.0)))
    far = floor_scene(False, PointLight((0.5, 50.0, 0.5), (1.0, 1.0, 1.0)))
    base = vlm_from_scene(near, max_edge=0.25)
    assert vlm_from_scene(far, max_edge=0.25, lights=far.lights, light_ratio=1e3,
                          variation=1.0).num_faces == base.num_faces
    v = vlm_from_scene(near, max_edge=0.25, lights=near.lights, light_ratio=1e3,
                       variation=1.0, variation_levels=3)
    assert v.num_faces > base.num_faces
    d = vlmfit.internal.point_triangle_distance((0.5, 0.0, 0.5), np.asarray(v.triangles))
    assert _edges(v)[d < 0.05].max() < np.median(_edges(v)[d > 0.4])


def test_the_face_cap_is_honoured_and_spent_on_the_largest_variation():
    s = floor_scene(blocker=True)
    floor = s.ids == 0
    base = vlm_from_scene(s, max_edge=0.25, mask=floor)
    free = vlm_from_scene(s, max_edge=0.25, mask=floor, lights=s.lights, light_ratio=1e3,
                          variation=0.5)
    cap = base.num_faces + 10
    assert free.num_faces > cap
    v = vlm_from_scene(s, max_edge=0.25, mask=floor, lights=s.lights, light_ratio=1e3,
                       variation=0.5, max_faces=cap)
    assert base.num_faces < v.num_faces <= cap
    lo, hi = _x_range(v)
    small = _edges(v) < _edges(base).max() * (1 - 1e-5)
    assert np.all((lo[small] < EDGE + 0.26) & (hi[small] > EDGE - 0.26))
    assert vlm_from_scene(s, max_edge=0.25, mask=floor, lights=s.lights, light_ratio=1e3,
                          variation=0.5, max_faces=base.num_faces).num_faces == base.num_faces


def test_bad_input_is_a_one_line_error():
    s = floor_scene(blocker=True)
    tri = s.triangles.astype(np.float64)
    cases = [
        (lambda: vlm_from_scene(s, variation=0.5), "needs the lights"),
        (lambda: vlm_from_scene(s, lights=s.lights, variation=0.0), "positive"),
        (lambda: vlm_from_scene(s, lights=s.lights, variation=float("nan")), "positive"),
        (lambda: vlm_from_scene(s, lights=s.lights, variation=0.5, max_faces=0), "max_faces"),
        (lambda: vlm_from_scene(s, lights=s.lights, variation=0.5, max_faces=2.5),
         "max_faces"),
        (lambda: vlm_from_scene(s, max_edge=0.25, max_faces=3), "over max_faces"),
        (lambda: vlm_from_scene(s, lights=s.lights, variation=0.5, variation_levels=-1),
         "levels"),
        (lambda: vlm_from_scene(s, lights=s.lights, variation=0.5, variation_order=1),
         "order"),
        (lambda: variation_split(s, tri[:, :2], s.normals, s.lights, 0.5), "expected"),
        (lambda: variation_split(s, np.full_like(tri, np.nan), s.normals, s.lights, 0.5),
         "not finite"),
        (lambda: variation_split(s, tri, s.normals, (), 0.5), "no lights"),
    ]
    for call, match in cases:
        with pytest.raises(VlmfitError, match=match) as err:
            call()
        assert "\n" not in str(err.value)


def test_children_stay_contiguous_and_in_face_order():
    s = floor_scene(blocker=True)
    tri = s.triangles[s.ids == 0].astype(np.float64)
    out, parent = variation_split(s, tri, s.normals[s.ids == 0], s.lights, 0.5, levels=2)
    assert np.all(np.diff(parent) >= 0) and set(parent) == {0, 1}
    for f in (0, 1):  # the children tile their parent
        a = np.linalg.norm(np.cross(out[parent == f, 1] - out[parent == f, 0],
                                    out[parent == f, 2] - out[parent == f, 0]), axis=1)
        np.testing.assert_allclose(a.sum() / 2, 0.5, rtol=1e-9)


def test_real_scene_terms_builds_its_four_dense_vlms():
    from experiments.studies.real_scene_terms import FULL_VLMS, full_vlms

    s = floor_scene(blocker=True)
    built = {name: make() for name, make in full_vlms(s, s.lights, 0.25).items()}
    assert len(built) == len(FULL_VLMS)
    size, light, offset, variation = built.values()
    assert light.num_faces == offset.num_faces == size.num_faces  # the light is far
    assert variation.num_faces > offset.num_faces  # the blocker's shadow edge
    y = {k: np.asarray(v.triangles)[..., 1] for k, v in built.items()}
    floor = [k for k in built]
    np.testing.assert_allclose(y[floor[1]][np.asarray(light.ids) == 0], -0.01, atol=1e-6)
    np.testing.assert_allclose(y[floor[2]][np.asarray(offset.ids) == 0], -0.001, atol=1e-6)
