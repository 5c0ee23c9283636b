import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vlmfit
from vlmfit import DirectionalLight, PointLight, SpotLight, VlmfitError


def test_point_light_inverse_square_and_cosine():
    light = PointLight([0, 2, 0], [1.0, 2.0, 3.0])
    p = np.array([[0, 0, 0], [1, 0, 0]], np.float32)
    n = np.array([[0, 1, 0], [0, 1, 0]], np.float32)
    e = np.asarray(vlmfit.internal.light_irradiance(light, p, n))
    np.testing.assert_allclose(e[0], np.array([1, 2, 3]) / 4, rtol=1e-6)
    d2 = 5.0
    np.testing.assert_allclose(e[1], np.array([1, 2, 3]) * (2 / math.sqrt(d2)) / d2, rtol=1e-6)
    # facing away -> zero
    assert np.all(np.asarray(vlmfit.internal.light_irradiance(light, p[:1], -n[:1])) == 0)


def test_spot_light_cone():
    spot = SpotLight([0, 1, 0], [0, -1, 0], [1, 1, 1], math.radians(10), math.radians(20))
    n = np.array([[0, 1, 0]], np.float32)

    def e_at(angle_deg):
        x = math.tan(math.radians(angle_deg))
        p = np.array([[x, 0, 0]], np.float32)
        return float(vlmfit.internal.light_irradiance(spot, p, n)[0, 0])

    inside = e_at(5)
    ref = PointLight([0, 1, 0], [1, 1, 1])
    full = float(vlmfit.internal.light_irradiance(ref, np.array([[math.tan(math.radians(5)), 0, 0]],
                                                       np.float32), n)[0, 0])
    assert inside == pytest.approx(full, rel=1e-6)
    assert e_at(25) == 0.0
    assert 0 < e_at(15) < full


def test_directional_light():
    d = DirectionalLight([0, -1, -1], [2, 2, 2])
    n = np.array([[0, 1, 0], [0, -1, 0]], np.float32)
    e = np.asarray(vlmfit.internal.light_irradiance(d, np.zeros((2, 3), np.float32), n))
    np.testing.assert_allclose(e[0], 2 / math.sqrt(2), rtol=1e-6)
    assert np.all(e[1] == 0)


def test_visibility_multiplies_each_light():
    lights = [PointLight([0, 1, 0], [1, 1, 1]), PointLight([0, 2, 0], [1, 1, 1])]
    p = np.zeros((1, 3), np.float32)
    n = np.array([[0, 1, 0]], np.float32)
    e = np.asarray(vlmfit.internal.lights_irradiance(lights, p, n,
                                                     visibility=np.array([[0.0, 1.0]])))
    np.testing.assert_allclose(e[0], 0.25, rtol=1e-6)


def test_phase1_radiance_is_colour_times_e_over_pi():
    vlm = vlmfit.VLM(vertices=[[0, 0, 0], [1, 0, 0], [0, 0, -1]], faces=[[0, 1, 2]],
                     colors=[[0.5, 1.0, 3.0]], ids=[0])
    assert np.asarray(vlm.normals)[0, 1] == pytest.approx(1.0)
    light = PointLight([1 / 3, 1.0, -1 / 3], [1, 1, 1])
    rad = np.asarray(vlmfit.vlm_radiance(vlm, [light]))
    np.testing.assert_allclose(rad[0], np.array([0.5, 1.0, 3.0]) / math.pi, rtol=1e-5)


def test_gradients_finite_at_the_light():
    light = PointLight([0, 0, 0], [1, 1, 1])
    up = jnp.array([[0, 1.0, 0]])
    g = jax.grad(lambda p: jnp.sum(vlmfit.internal.light_irradiance(light, p, up)))(
        jnp.zeros((1, 3)))
    assert np.all(np.isfinite(g))


@pytest.mark.parametrize("make", [lambda: PointLight([0, 0, 0], [-1, 1, 1]),
                                  lambda: DirectionalLight([0, 0, 0]),
                                  lambda: SpotLight([0, 0, 0], [0, 1, 0], [1, 1, 1], 0.5, 0.2),
                                  lambda: PointLight([0, np.nan, 0])])
def test_bad_lights(make):
    with pytest.raises(VlmfitError):
        make()
