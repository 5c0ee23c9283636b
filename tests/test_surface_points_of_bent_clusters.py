"""The surface-point lift's reach (vlmfit.internal.surface_reach): a merged VLM face through a
bent cluster has samples in front of, or far behind, the surface it stands for; within
the reach they take the nearest surface of their object, in front of them or behind
them facing the same way."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from vlmfit import Camera, PointLight, Scene, VlmfitError
from vlmfit.internal import SHADOW_EPS


def _scene():
    """A 2 m wall in the plane z = 0 facing -z (towards the light)."""
    tri = np.array([[[-1, -1, 0], [-1, 1, 0], [1, 1, 0]], [[-1, -1, 0], [1, 1, 0], [1, -1, 0]]],
                   np.float32)
    cam = Camera((0, 0, -2), (0, 0, 0), (0, 1, 0), np.radians(60), 8, 8)
    return Scene(tri, np.full((2, 3), 0.5, np.float32), np.zeros(2, np.int32), ("wall",), cam,
                 (PointLight((0.0, 0.0, -1.0), (1.0, 1.0, 1.0)),))


def _face(z, x0=0.0, flip=False):
    """One merged VLM face in the plane `z` near x = `x0`, facing -z (+z if `flip`)."""
    v = np.array([[x0 - 0.2, -0.2, z], [x0 - 0.2, 0.2, z], [x0 + 0.2, 0.0, z]], np.float32)
    f = np.array([[0, 2, 1] if flip else [0, 1, 2]], np.int32)
    return vlmfit.VLM(v, f, np.full((1, 3), 0.5, np.float32),
                      np.array([vlmfit.MERGED_ID], np.int32))


def _z(scene, vlm, reach, order=2):
    with vlmfit.internal.surface_reach(reach):
        return np.asarray(vlmfit.internal.surface_points(scene, vlm, order))[0, :, 2]


def test_a_sample_in_front_of_its_surface_takes_the_surface_behind_it():
    s = _scene()
    front = _face(-0.03)  # 3 cm in front of the wall: nothing in front of it
    np.testing.assert_allclose(_z(s, front, 0.0), -0.03 - SHADOW_EPS, atol=1e-6)
    np.testing.assert_allclose(_z(s, front, 0.05), -SHADOW_EPS, atol=1e-6)
    np.testing.assert_allclose(_z(s, front, 0.02), -0.03 - SHADOW_EPS, atol=1e-6)  # too far
    # over no surface (the wall ends at x = 1) the sample stays
    np.testing.assert_allclose(_z(s, _face(-0.03, x0=1.5), 0.05), -0.03 - SHADOW_EPS,
                               atol=1e-6)


def test_a_sample_far_behind_its_surface_reaches_it():
    s = _scene()
    deep = _face(0.2)  # 20 cm behind the wall: beyond max_offset = 5 cm
    np.testing.assert_allclose(_z(s, deep, 0.0), 0.2 - SHADOW_EPS, atol=1e-6)
    np.testing.assert_allclose(_z(s, deep, 0.5), -SHADOW_EPS, atol=1e-6)
    # phase 1 sees the light from the lifted samples only
    assert np.all(np.asarray(vlmfit.internal.vlm_light_visibility(s, deep, s.lights)) == 0.0)
    with vlmfit.internal.surface_reach(0.5):
        assert np.all(np.asarray(vlmfit.internal.vlm_light_visibility(s, deep, s.lights)) == 1.0)


def test_a_surface_facing_away_is_not_taken():
    s = _scene()
    away = _face(0.03, flip=True)  # behind the wall, facing +z: the wall is not its surface
    np.testing.assert_allclose(_z(s, away, 0.5, 1), 0.03 + SHADOW_EPS, atol=1e-6)


def test_samples_that_find_their_surface_in_front_do_not_move():
    s = _scene()
    near = _face(0.01)  # 1 cm behind the wall, as generated
    a, b = _z(s, near, 0.0, 3), _z(s, near, 0.5, 3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, -SHADOW_EPS, atol=1e-6)


def test_negative_reach_is_one_error_line():
    with pytest.raises(VlmfitError, match="reach"):
        with vlmfit.internal.surface_reach(-1.0):
            pass
