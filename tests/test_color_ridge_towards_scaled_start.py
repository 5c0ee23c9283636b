"""`Priors(ridge_gain=True)`: the colour ridge pulls towards the least-squares multiple of
the start colours, so a start that is uniformly too dark is rescaled, not held."""

from __future__ import annotations

import dataclasses

import numpy as np

import optim
import vlmfit

SIZE = 12


def _problem():
    scene = vlmfit.load_scene("cornell", width=SIZE, height=SIZE)
    vlm = vlmfit.cornell_vlm(scene)
    v = optim.cornell_views(SIZE)[0][0]
    target = vlmfit.render_view(scene, vlm, v.camera, v.lights, indirect_only=True).indirect
    dark = dataclasses.replace(vlm, colors=0.5 * vlm.colors)  # half the energy
    prob = optim.FitProblem(scene, optim.Parameterisation(dark, positions="frozen"),
                            [optim.TrainingView(v.camera, v.lights, target)],
                            pixels_per_view=64)
    return prob, np.asarray(vlm.colors)


def test_ridge_gain_rescales_a_uniformly_dark_start():
    prob, truth = _problem()
    for ridge_gain in (False, True):
        prob.priors = optim.Priors(ridge=1e3, ridge_gain=ridge_gain)
        y, info = optim.fit_colors_linear(prob, prob.param.init())
        got = np.asarray(prob.param.face_colors(y))
        if ridge_gain:
            assert abs(info["gain"] - 2.0) < 1e-3
            np.testing.assert_allclose(np.asarray(prob.ridge_anchor), truth, rtol=1e-3)
            np.testing.assert_allclose(got, truth, rtol=0.02, atol=1e-3)
        else:
            assert info["gain"] is None
            # the strong ridge holds the colours near the dark start
            np.testing.assert_allclose(got, 0.5 * truth, rtol=0.05, atol=1e-3)


def test_start_gain_is_the_least_squares_scale():
    rng = np.random.default_rng(0)
    a = rng.random((20, 3, 5))
    c0 = rng.random((5, 3))
    free = np.array([True, True, False, True, True])
    b = np.einsum("nct,tc->nc", a, np.where(free[:, None], 3.0 * c0, c0))
    assert abs(optim._colors.start_gain(a, b, c0, free) - 3.0) < 1e-9
    assert optim._colors.start_gain(np.zeros_like(a), b, c0, free) == 1.0
