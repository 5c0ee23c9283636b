"""Indirect shadows of large VLM faces: occlusion samples that grow with the face
(`occlusion_spacing`) and form-factor weighted samples (`occlusion_weighting`), against
brute-force counts; the GL renderer refuses them; a fit casts them as rendered."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from vlmfit import Camera, PointLight, Scene, VlmfitError
from vlmfit._visibility.face_samples import lattice_barycentrics


def _quad(a, b, c, d):
    return np.array([[a, b, c], [a, c, d]], np.float32)


# A 4 m x 4 m VLM wall in the plane z = 0 emitting towards -z (two triangles split along
# the diagonal y = x), its real surface 1 cm in front, a receiver 2 m in front of its
# centre looking at it, and a blocker half-way (z = -1) over x < 0: the segment from the
# receiver (0, 0, -2) to (x, y, 0) crosses z = -1 at x / 2, so the left half of the wall
# is hidden. Triangle 0 (above the diagonal) is 3/4 hidden, triangle 1 1/4; the one ray
# to each centroid, (-2/3, 2/3) and (2/3, -2/3), says 0 and 1.
VLM_WALL = _quad([-2, -2, 0], [-2, 2, 0], [2, 2, 0], [2, -2, 0])
REAL_WALL = VLM_WALL - np.array([0, 0, 0.01], np.float32)
BLOCKER = _quad([-3, -3, -1], [-3, 3, -1], [0, 3, -1], [0, -3, -1])
RECEIVER = np.array([[0.0, 0.0, -2.0]])
UP_Z = np.array([[0.0, 0.0, 1.0]])
CAM = Camera((0, 0, -3), (0, 0, 0), (0, 1, 0), np.radians(60), 8, 8)
LIGHT = PointLight((0.0, 0.0, -1.5), (1.0, 1.0, 1.0))


def _scene(tris, ids):
    tri = np.concatenate(tris)
    return Scene(tri, np.full((len(tri), 3), 0.5, np.float32), np.asarray(ids),
                 ("wall", "blocker"), CAM, (LIGHT,))


@pytest.fixture(scope="module")
def half_hidden():
    scene = _scene([REAL_WALL, BLOCKER], [0, 0, 1, 1])
    vlm = vlmfit.VLM(VLM_WALL.reshape(-1, 3), np.arange(6).reshape(2, 3),
                     np.full((2, 3), 0.5), np.zeros(2))
    return scene, vlm


def _brute(tri, seen, order=120, weighted=False, receiver=RECEIVER[0], normal=UP_Z[0]):
    """Visible fraction of triangle `tri (3, 3)` over a fine lattice (`seen(points)`:
    bool), uniform or weighted by `cos_r cos_e / r^2`."""
    pts = lattice_barycentrics(order) @ np.asarray(tri, np.float64)
    n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    n /= np.linalg.norm(n)
    d = pts - receiver
    r = np.linalg.norm(d, axis=1)
    w = (np.maximum(d @ normal / r, 0) * np.maximum(-(d @ n) / r, 0) / r ** 2
         if weighted else np.ones(len(pts)))
    return float(np.sum(w * seen(pts)) / np.sum(w))


def test_one_ray_says_all_or_nothing_grown_samples_say_the_fraction(half_hidden):
    scene, vlm = half_hidden
    one = vlmfit.vlm_occlusion(scene, vlm, RECEIVER, UP_Z)[0]
    np.testing.assert_array_equal(one, [0.0, 1.0])
    tri = np.asarray(vlm.triangles, np.float64)
    for weighting in ("uniform", "form_factor"):
        model = vlmfit.ShadingModel(indirect_shadows=True, occlusion_spacing=0.5,
                                    occlusion_weighting=weighting)
        kw = model.occlusion_kwargs(vlm.triangles)
        np.testing.assert_array_equal(kw["orders"], [8, 8])  # 5.7 m edges: the cap
        got = vlmfit.vlm_occlusion(scene, vlm, RECEIVER, UP_Z, **kw)[0]
        want = [_brute(t, lambda p: p[:, 0] > 0, weighted=weighting == "form_factor")
                for t in tri]
        assert abs(want[0] - 0.25) < 0.01 and abs(want[1] - 0.75) < 0.01
        np.testing.assert_allclose(got, want, atol=0.04)
        # the candidate-pair version agrees (a sentinel slot gets 0)
        pairs = vlmfit.vlm_occlusion_pairs(scene, vlm, RECEIVER, UP_Z, [[1, 2, 0]], **kw)
        np.testing.assert_allclose(pairs[0], [got[1], 0.0, got[0]], atol=1e-6)


def test_slack_ignores_geometry_near_the_face(half_hidden):
    """Rays stop `slack` short of the face: the blocker 1 m in front of the face shadows
    it with a slack of 0.5 m, not with 1.2 m (the rays then end before reaching it)."""
    scene, vlm = half_hidden
    one = vlmfit.vlm_occlusion(scene, vlm, RECEIVER, UP_Z)[0]
    np.testing.assert_array_equal(vlmfit.vlm_occlusion(scene, vlm, RECEIVER, UP_Z,
                                                       slack=0.5)[0], one)
    np.testing.assert_array_equal(vlmfit.vlm_occlusion(scene, vlm, RECEIVER, UP_Z,
                                                       slack=1.2)[0], [1.0, 1.0])
    with pytest.raises(VlmfitError, match="slack"):
        vlmfit.vlm_occlusion(scene, vlm, RECEIVER, UP_Z, slack=-1.0)
    with pytest.raises(VlmfitError, match="occlusion_slack"):
        vlmfit.ShadingModel(occlusion_slack=float("nan"))


def test_form_factor_weights_ignore_the_part_below_the_receivers_horizon():
    """A VLM wall reaching 2 m below a floor: a floor receiver's rays to the samples
    under the floor are blocked by the floor itself, though the clipped form factor has
    no such part; uniform samples count them as shadow, weighted samples do not."""
    floor = _quad([-5, 0, -5], [-5, 0, 5], [5, 0, 5], [5, 0, -5])  # normal +y
    scene = _scene([floor], [1, 1])
    wall = _quad([-2, -2, 0], [-2, 2, 0], [2, 2, 0], [2, -2, 0])
    vlm = vlmfit.VLM(wall.reshape(-1, 3), np.arange(6).reshape(2, 3), np.full((2, 3), 0.5),
                     np.zeros(2))
    p, n = np.array([[0.0, 0.0, -1.0]]), np.array([[0.0, 1.0, 0.0]])
    orders = np.array([8, 8])
    uni = vlmfit.vlm_occlusion(scene, vlm, p, n, orders=orders)[0]
    ff = vlmfit.vlm_occlusion(scene, vlm, p, n, orders=orders, weighting="form_factor")[0]
    tri = np.asarray(vlm.triangles, np.float64)
    want_uni = [_brute(t, lambda q: q[:, 1] > 0, receiver=p[0], normal=n[0]) for t in tri]
    np.testing.assert_allclose(uni, want_uni, atol=0.04)
    assert uni.max() < 0.8
    np.testing.assert_allclose(ff, 1.0, atol=1e-6)


def test_ragged_lattice_of_one_order_is_the_fixed_lattice():
    """`orders` all equal to the quadrature gives the old estimator (up to a grazing ray
    or two on the Cornell walls, where rounding decides)."""
    scene = vlmfit.load_scene("cornell", width=12, height=12)
    vlm = vlmfit.cornell_vlm(scene)
    gb = vlmfit.render_gbuffer(scene, scene.camera)
    p, n, _, _ = gb.covered()
    for q in (1, 2):
        old = vlmfit.vlm_occlusion(scene, vlm, p, n, q)
        new = vlmfit.vlm_occlusion(scene, vlm, p, n, q, orders=np.full(vlm.num_faces, q),
                                   ray_budget=1 << 12)
        assert np.mean(old != new) < 1e-3
        assert np.abs(old - new).mean() < 1e-3


def test_options_are_validated_and_default_models_unchanged():
    with pytest.raises(VlmfitError, match="occlusion_spacing"):
        vlmfit.ShadingModel(occlusion_spacing=-1.0)
    with pytest.raises(VlmfitError, match="occlusion_weighting"):
        vlmfit.ShadingModel(occlusion_weighting="solid")
    for m in (vlmfit.SEED_MODEL, vlmfit.SHADOWED_MODEL, vlmfit.REAL_SCENE_MODEL):
        kw = m.occlusion_kwargs(np.zeros((1, 3, 3)))
        assert kw["orders"] is None and kw["weighting"] == "uniform" and kw["slack"] == 0
        assert not m.large_face_occlusion
    big = vlmfit.ShadingModel(indirect_shadows=True, occlusion_spacing=1.0)
    assert big.large_face_occlusion and "occlusion spacing 1 m" in big.name
    assert big.to_dict()["occlusion_spacing"] == 1.0


def test_gl_renderer_takes_large_face_occlusion_on_exact_rays_only():
    """The GL renderer's exact rays take the large-face options
    (tests/test_render_gl_models.py: parity); its hemicubes refuse them in one line."""
    from render._renderer import _gl_model

    big = vlmfit.ShadingModel(indirect_shadows=True, occlusion_weighting="form_factor")
    assert _gl_model(big) == big and _gl_model("large") == vlmfit.LARGE_FACE_MODEL
    with pytest.raises(VlmfitError, match="hemicube") as exc:
        _gl_model(big, "hemicube")
    assert "\n" not in str(exc.value)
    assert _gl_model("real", "hemicube") == vlmfit.REAL_SCENE_MODEL


def test_fit_casts_the_models_occlusion():
    """A fit's fixed occlusion input is the model's estimator (its gradients are those of
    any fixed occlusion, tested with the shadowed model)."""
    import optim

    scene = vlmfit.load_scene("cornell", width=12, height=12)
    vlm = vlmfit.cornell_vlm(scene)
    model = vlmfit.ShadingModel(indirect_shadows=True, occlusion_spacing=0.1,
                                occlusion_weighting="form_factor", exclusion="visibility")
    v = optim.cornell_views(12)[0][0]
    prob = optim.FitProblem(scene, optim.Parameterisation(vlm, positions="frozen"),
                            [optim.TrainingView(v.camera, v.lights, np.ones((12, 12, 3)))],
                            pixels_per_view=24, model=model)
    rec = prob.data.receivers
    p, n = np.asarray(rec.points), np.asarray(rec.normals)
    want = vlmfit.vlm_occlusion(scene, vlm, p, n, **model.occlusion_kwargs(vlm.triangles))
    np.testing.assert_array_equal(np.asarray(prob.occlusion), want)
    assert np.any(want != vlmfit.vlm_occlusion(scene, vlm, p, n))
