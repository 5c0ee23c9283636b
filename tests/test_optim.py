"""Tests of optim: parameterisation, model Jacobian, priors, solvers and failure modes.

Targets are rendered by the VLM model itself (so the truth is known exactly), on a
small Cornell-box setup (16 x 16 pixels, walls-only VLM) to keep compilation short."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import optim
import vlmfit
from optim._model import Receivers, vlm_indirect, vlm_indirect_plain
from optim._priors import (
    area_residuals,
    behind_residuals,
    normal_residuals,
    real_surface_planes,
    smoothness_residuals,
)

from ._cornell_walls import SIZE, walls_setup


@pytest.fixture(scope="module")
def setup():
    return walls_setup()


@pytest.fixture(scope="module")
def scene(setup):
    return setup[0]


@pytest.fixture(scope="module")
def start(setup):
    return setup[1]


@pytest.fixture(scope="module")
def views(setup):
    return setup[2]


def model_images(scene, vlm, views):
    return [vlmfit.render_view(scene, vlm, v.camera, v.lights, indirect_only=True).indirect
            for v in views]


def make_problem(scene, start, views, targets, positions="frozen", weights=None, **kw):
    param = optim.Parameterisation(start, positions=positions)
    weights = weights or [None] * len(views)
    tv = [optim.TrainingView(v.camera, v.lights, t, w) for v, t, w in
          zip(views, targets, weights)]
    kw.setdefault("pixels_per_view", 96)
    kw.setdefault("priors", optim.Priors(ridge=0.0))
    return optim.FitProblem(scene, param, tv, **kw)


# -- parameterisation ---------------------------------------------------------------------
def test_softplus_colours_nonnegative_and_identity(start):
    param = optim.Parameterisation(start, positions="free")
    p = param.init()
    np.testing.assert_allclose(np.asarray(param.face_colors(p)), np.asarray(start.colors),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(param.vertices(p)), np.asarray(start.vertices))
    p["colors"] = jnp.full_like(p["colors"], -80.0)
    c = np.asarray(param.face_colors(p))
    assert np.all(c >= 0) and np.all(np.isfinite(c))
    assert np.all(np.asarray(optim.softplus(jnp.linspace(-100, 100, 101))) >= 0)


def test_normal_mode_moves_along_vertex_normals(start):
    param = optim.Parameterisation(start, positions="normal", position_scale=1.0)
    p = param.init()
    p["positions"] = jnp.full_like(p["positions"], 0.02)
    d = np.asarray(param.vertices(p)) - np.asarray(start.vertices)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 0.02, rtol=1e-5)
    np.testing.assert_allclose(d / 0.02, param._vertex_normals, atol=1e-5)


def test_frozen_objects_stay_fixed(start):
    param = optim.Parameterisation(start, positions="free", frozen_objects=(3,))
    p = param.init()
    p = {k: v + 1.0 for k, v in p.items()}
    ids = np.asarray(start.ids)
    verts = np.asarray(start.faces)[ids == 3].ravel()
    np.testing.assert_array_equal(np.asarray(param.vertices(p))[verts],
                                  np.asarray(start.vertices)[verts])
    np.testing.assert_array_equal(np.asarray(param.face_colors(p))[ids == 3],
                                  np.asarray(start.colors)[ids == 3])
    assert not np.allclose(np.asarray(param.face_colors(p))[ids != 3],
                           np.asarray(start.colors)[ids != 3])


# -- the model ----------------------------------------------------------------------------
def _check_structured_jvp(start, args, seed):
    """The structured JVP equals plain autodiff (values and tangents); returns the image
    samples `(N, 3)`."""
    rng = np.random.default_rng(seed)
    tv = jnp.asarray(rng.normal(size=start.vertices.shape), jnp.float32)
    tc = jnp.asarray(rng.normal(size=start.colors.shape), jnp.float32)
    y1, j1 = jax.jvp(lambda v, c: vlm_indirect(v, c, *args), (start.vertices, start.colors),
                     (tv, tc))
    y2, j2 = jax.jvp(lambda v, c: vlm_indirect_plain(v, c, *args),
                     (start.vertices, start.colors), (tv, tc))
    np.testing.assert_allclose(np.asarray(y1), np.asarray(y2), rtol=1e-6, atol=1e-8)
    assert float(jnp.linalg.norm(j1 - j2) / jnp.linalg.norm(j2)) < 1e-4
    return np.asarray(y1)


def _receivers(gb):
    p, n, a, i = gb.covered()
    return p, n, Receivers(jnp.asarray(p), jnp.asarray(n), jnp.asarray(a), jnp.asarray(i))


def test_structured_jvp_shadowed_model_matches_autodiff(scene, start, views):
    """Quadrature 2 (per-sample phase-1 visibility) and indirect shadows: the structured
    JVP equals plain autodiff, and the image equals vlmfit.render_view's."""
    model = vlmfit.SHADOWED_MODEL
    gb = vlmfit.render_gbuffer(scene, views[0].camera)
    p, n, rec = _receivers(gb)
    lights = views[0].lights
    vis = (jnp.asarray(vlmfit.internal.vlm_light_visibility(scene, start, lights, quadrature=2)),)
    assert vis[0].shape == (start.num_faces, 4, len(lights))
    occ = jnp.asarray(vlmfit.vlm_occlusion(scene, start, p, n, quadrature=2))
    np.testing.assert_array_equal(np.asarray(occ) * 4, np.round(np.asarray(occ) * 4))
    assert float(occ.min()) >= 0.0 and float(occ.mean()) < 1.0  # the blocks shadow some
    args = (start.faces, start.ids, rec, (lights,), vis, occ, ((0, len(p)),), 2)
    img = gb.resolve(gb.scatter(_check_structured_jvp(start, args, seed=1)))
    ref = vlmfit.render_view(scene, start, views[0].camera, lights, indirect_only=True,
                             model=model).indirect
    np.testing.assert_allclose(img, ref, rtol=1e-4, atol=1e-6)
    # and it differs from the seed's model (the shadows matter here)
    seed = model_images(scene, start, views[:1])[0]
    assert optim.relative_l2(seed, ref) > 0.02


def test_structured_jvp_matches_autodiff(scene, start, views):
    gb = vlmfit.render_gbuffer(scene, views[0].camera)
    p, _, rec = _receivers(gb)
    vis = (jnp.asarray(vlmfit.internal.vlm_light_visibility(scene, start, views[0].lights)),)
    args = (start.faces, start.ids, rec, (views[0].lights,), vis, None, ((0, len(p)),))
    # the image agrees with vlmfit.render_view
    img = gb.resolve(gb.scatter(_check_structured_jvp(start, args, seed=0)))
    ref = model_images(scene, start, views[:1])[0]
    np.testing.assert_allclose(img, ref, rtol=1e-4, atol=1e-6)


# -- priors -------------------------------------------------------------------------------
def test_prior_behind_surface(scene, start):
    pp, pn, found = (jnp.asarray(x) for x in real_surface_planes(scene, start))
    assert bool(np.all(np.asarray(found)))
    tri = start.triangles
    assert float(jnp.max(behind_residuals(tri, pp, pn, found))) == 0.0  # 1 cm behind
    moved = tri + 0.03 * start.normals[:, None, :]  # 2 cm in front
    r = np.asarray(behind_residuals(moved, pp, pn, found))
    np.testing.assert_allclose(r, 2.0, rtol=1e-3)  # 2 cm / 1 cm
    deeper = tri - 0.03 * start.normals[:, None, :]
    assert float(jnp.max(behind_residuals(deeper, pp, pn, found))) == 0.0


def test_prior_area_and_normal(start):
    tri = start.triangles
    c = start.centroids[:, None, :]
    a0, n0 = start.areas, start.normals
    assert float(jnp.max(area_residuals(tri, a0))) < 1e-5
    shrunk = c + 0.5 * (tri - c)  # area x 0.25
    np.testing.assert_allclose(np.asarray(area_residuals(shrunk, a0)), 0.75, rtol=1e-4)
    grown = c + 2.0 * (tri - c)
    assert float(jnp.max(area_residuals(grown, a0))) == 0.0
    assert float(jnp.max(jnp.abs(normal_residuals(tri, n0)))) < 1e-5
    flipped = tri[:, ::-1]
    np.testing.assert_allclose(np.asarray(normal_residuals(flipped, n0)), 2.0, rtol=1e-5)


def test_prior_smoothness_and_ridge(scene, start, views):
    pairs = jnp.asarray(optim._priors.face_neighbours(np.asarray(start.faces),
                                                        np.asarray(start.ids)))
    assert pairs.shape[0] >= 4  # wall quads: the two triangles share the diagonal (the
    # non-planar red wall's two triangles move apart when offset along their normals)
    same = jnp.ones((start.num_faces, 3))
    assert float(jnp.max(jnp.abs(smoothness_residuals(same, pairs)))) == 0.0
    # with a strong smoothness prior, the fitted quads' two triangles agree
    targets = model_images(scene, start, views)
    targets = [t * np.linspace(0.5, 1.5, SIZE)[None, :, None].astype(np.float32)
               for t in targets]
    for w, expect_close in ((0.0, False), (1e3, True)):
        prob = make_problem(scene, start, views, targets, priors=optim.Priors(smooth=w,
                                                                              ridge=0.0))
        y, _ = optim.fit_colors_linear(prob, prob.param.init())
        c = np.asarray(prob.param.face_colors(y))
        d = np.abs(c[np.asarray(pairs)[:, 0]] - c[np.asarray(pairs)[:, 1]]).max()
        assert (d < 1e-2) == expect_close
    # a strong ridge keeps the start colours
    prob = make_problem(scene, start, views, targets, priors=optim.Priors(ridge=1e4))
    y, _ = optim.fit_colors_linear(prob, prob.param.init())
    np.testing.assert_allclose(np.asarray(prob.param.face_colors(y)),
                               np.asarray(start.colors), atol=2e-3)


# -- synthetic recovery ----------------------------------------------------------------------
def perturbed_colors(start, seed=1):
    rng = np.random.default_rng(seed)
    return (np.asarray(start.colors) * rng.uniform(0.6, 1.4, start.colors.shape)
            ).astype(np.float32)


def influential(prob):
    """`(T, 3)` bool: colours that change the training images (a face whose centroid is
    shadowed from every training light emits nothing, so its colour is free)."""
    a, _ = prob.color_design(prob.param.init())
    norm = np.linalg.norm(a, axis=0).T  # (T, 3)
    return norm > 1e-3 * norm.max()


def test_linear_colour_stage_recovers_colours(scene, start, views):
    truth = vlmfit.VLM(start.vertices, start.faces, perturbed_colors(start), start.ids)
    prob = make_problem(scene, start, views, model_images(scene, truth, views))
    y, _ = optim.fit_colors_linear(prob, prob.param.init())
    d, _ = prob.loss_terms(y, prob.args)
    assert float(d) < 1e-8
    m = influential(prob)
    assert m.sum() >= 15
    np.testing.assert_allclose(np.asarray(prob.param.face_colors(y))[m],
                               np.asarray(truth.colors)[m], rtol=2e-2, atol=2e-3)


def test_lm_recovers_colours(scene, start, views):
    truth = vlmfit.VLM(start.vertices, start.faces, perturbed_colors(start), start.ids)
    prob = make_problem(scene, start, views, model_images(scene, truth, views))
    res = optim.fit(prob, "lm", max_steps=30, tol=1e-7)
    assert res.ok, res.message
    assert res.best_loss < 1e-3 * res.start_loss
    m = influential(prob)
    np.testing.assert_allclose(np.asarray(res.vlm.colors)[m], np.asarray(truth.colors)[m],
                               rtol=5e-2, atol=5e-3)
    # colours only: positions frozen exactly
    np.testing.assert_array_equal(np.asarray(res.vlm.vertices), np.asarray(start.vertices))


@pytest.mark.slow
def test_lm_recovers_positions(scene, start, views):
    param = optim.Parameterisation(start, positions="normal")
    rng = np.random.default_rng(3)
    p = param.init()
    p["positions"] = jnp.asarray(rng.uniform(-0.3, 0.1, p["positions"].shape), jnp.float32)
    truth = param.numpy_vlm(p)  # up to 1.5 cm along the normals (mostly behind)
    prob = make_problem(scene, start, views, model_images(scene, truth, views),
                        positions="normal", priors=optim.Priors(behind=0.0, area=0.0,
                                                                normal=0.0, ridge=0.0))
    res = optim.fit(prob, "lm", max_steps=25, tol=1e-8)
    assert res.ok, res.message
    assert res.best_loss < 1e-2 * res.start_loss


# -- failure modes --------------------------------------------------------------------------
def test_nan_target_rejected(scene, start, views):
    targets = model_images(scene, start, views)
    targets[1] = targets[1].copy()
    targets[1][3, 5, 1] = np.nan
    with pytest.raises(vlmfit.VlmfitError, match=r"view 1: 1 non-finite pixels .*row 3"):
        make_problem(scene, start, views, targets)
    # a NaN outside the mask is fine
    w = np.ones((SIZE, SIZE), np.float32)
    w[3, 5] = 0
    make_problem(scene, start, views, targets, weights=[None, w])


class _NaNAfter:
    """Wrap a problem so its residuals turn NaN once colours rise past a threshold."""

    def __init__(self, prob, limit):
        self.__dict__.update(prob.__dict__)
        self._prob, self._limit = prob, limit

    def __getattr__(self, name):
        return getattr(self._prob, name)

    def residuals(self, params, args):
        r = self._prob.residuals(params, args)
        bad = jnp.max(params["colors"]) > self._limit
        return jnp.where(bad, jnp.nan, r)

    def loss(self, params, args):
        r = self.residuals(params, args)
        return 0.5 * jnp.sum(r * r)


def test_too_large_step_reports_nonfinite_and_keeps_best(scene, start, views, tmp_path):
    targets = [2.0 * t for t in model_images(scene, start, views)]
    base = make_problem(scene, start, views, targets)
    limit = float(np.max(np.asarray(base.param.init()["colors"]))) + 0.5
    prob = _NaNAfter(base, limit)
    path = str(tmp_path / "vlm.ply")
    res = optim.fit(prob, "adam", max_steps=20, learning_rate=5.0, fallback=None,
                    vlm_path=path)
    assert res.status == "nonfinite"
    assert "non-finite" in res.message and "adam" in res.message
    assert np.isfinite(res.best_loss) and res.best_loss <= res.start_loss
    vlmfit.load_vlm(path).validate(path)


@pytest.mark.slow
def test_failed_solver_falls_back_to_adam(scene, start, views):
    targets = [2.0 * t for t in model_images(scene, start, views)]
    base = make_problem(scene, start, views, targets)
    limit = float(np.max(np.asarray(base.param.init()["colors"]))) + 0.5
    prob = _NaNAfter(base, limit)
    # Gauss-Newton (full steps, no line search) jumps into the NaN region; the fit falls
    # back to Adam (which fails the same way at this step size): both are reported
    res = optim.fit(prob, "gn", max_steps=20, fallback="adam", learning_rate=5.0)
    assert res.fell_back and res.solvers == ["gn", "adam"]
    assert "gn:" in res.message and "adam:" in res.message
    # the fitted VLM is the best one before the NaNs: finite, valid, and its loss finite
    assert np.all(np.isfinite(np.asarray(res.vlm.vertices)))
    assert np.all(np.isfinite(np.asarray(res.vlm.colors)))
    res.vlm.validate("fallback fit")
    assert np.isfinite(res.best_loss) and res.best_loss <= res.start_loss


def test_triangle_crossing_receiver_horizon(scene, start, views):
    # tilt the floor's VLM quad so that it pierces the floor (and back wall receivers'
    # horizons): values and gradients stay finite and the fit runs
    param = optim.Parameterisation(start, positions="free", position_scale=1.0)
    p = param.init()
    ids = np.asarray(start.ids)
    floor_verts = np.unique(np.asarray(start.faces)[ids == 0])
    v = np.asarray(start.vertices)
    far = floor_verts[v[floor_verts, 2] > 0.3]
    d = np.zeros_like(v)
    d[far, 1] = 0.15  # the back edge 15 cm up: crosses the floor plane
    p["positions"] = jnp.asarray(d)
    crossing = param.numpy_vlm(p)
    targets = model_images(scene, start, views)
    prob = make_problem(scene, crossing, views, targets, positions="free")
    y = prob.param.init()
    g = jax.grad(prob.loss)(y, prob.args)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g.values())
    res = optim.fit(prob, "lm", max_steps=5)
    assert res.ok and np.isfinite(res.best_loss) and res.best_loss < res.start_loss
    res.vlm.validate()


def test_unreachable_target_converges_to_best_fit(scene, start, views):
    # a negative target: no VLM (colours >= 0) can make it; the best fit is black
    targets = [-np.ones((SIZE, SIZE, 3), np.float32) for _ in views]
    prob = make_problem(scene, start, views, targets)
    res = optim.fit(prob, "lm", max_steps=10, tol=1e-6, colors_linear=True)
    assert res.ok, res.message
    # the residual is reported: 0.5 * (relative L2 of a black image = 1)^2
    assert np.isfinite(res.best_loss) and abs(res.best_loss - 0.5) < 1e-3
    assert float(np.max(np.asarray(res.vlm.colors))) < 1e-3


# -- checkpoints and interrupts ----------------------------------------------------------------
def test_checkpoint_and_resume(scene, start, views, tmp_path):
    truth = vlmfit.VLM(start.vertices, start.faces, perturbed_colors(start), start.ids)
    prob = make_problem(scene, start, views, model_images(scene, truth, views))
    ck = str(tmp_path / "ck.npz")
    r1 = optim.fit(prob, "adam", max_steps=4, checkpoint_path=ck, checkpoint_every=2,
                   learning_rate=0.05, tol=1e-12)
    params, meta = optim.load_checkpoint(ck)
    assert meta["step"] == 4 and len(meta["losses"]) == 5
    np.testing.assert_array_equal(params["colors"], np.asarray(r1.params["colors"]))
    r2 = optim.fit(prob, "adam", max_steps=7, checkpoint_path=ck, resume=True,
                   learning_rate=0.05, tol=1e-12)
    assert r2.steps == 7 and len(r2.losses) == 8
    assert r2.losses[:5] == r1.losses and r2.best_loss <= r1.best_loss


def test_interrupt_leaves_checkpoint_and_vlm(scene, start, views, tmp_path):
    truth = vlmfit.VLM(start.vertices, start.faces, perturbed_colors(start), start.ids)
    prob = make_problem(scene, start, views, model_images(scene, truth, views))
    ck, path = str(tmp_path / "ck.npz"), str(tmp_path / "vlm.ply")

    def stop(p):
        if p.step == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        optim.fit(prob, "lm", max_steps=20, checkpoint_path=ck, checkpoint_every=100,
                  callback=stop, vlm_path=path)
    params, meta = optim.load_checkpoint(ck)
    assert meta["step"] == 3
    vlm = vlmfit.load_vlm(path).validate(path)
    assert vlm.num_faces == start.num_faces
    np.testing.assert_allclose(np.asarray(vlm.colors),
                               np.asarray(prob.param.face_colors(params)), rtol=1e-6)
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # no temp files


# -- artist-target requests -----------------------------------------------------------------
def test_stronger_red_bleed_on_floor(scene, start, views):
    targets = model_images(scene, start, views)
    painted = []
    for v, t in zip(views, targets):
        gb = vlmfit.render_gbuffer(scene, v.camera)
        floor = (gb.ids.reshape(SIZE, SIZE) == scene.names.index("floor"))
        t = t.copy()
        t[floor, 0] *= 1.5
        painted.append(t)
    prob = make_problem(scene, start, views, painted, priors=optim.Priors(ridge=1e-4))
    res = optim.fit(prob, "lm", max_steps=15, colors_linear=True)
    red = np.asarray(start.ids) == scene.names.index("red_wall")
    before = np.asarray(start.colors)[red, 0]
    after = np.asarray(res.vlm.colors)[red, 0]
    m = influential(prob)[red, 0]
    assert m.any() and np.all(after[m] > 1.1 * before[m]) and np.all(after >= before - 1e-6)


def test_mask_region_only(scene, start, views):
    targets = model_images(scene, start, views)
    w = np.zeros((SIZE, SIZE), np.float32)
    w[:, : SIZE // 2] = 1.0
    other = [t.copy() for t in targets]
    for t in other:
        t[:, SIZE // 2:] *= 5.0  # changes outside the mask must not matter
    fits = []
    for tg in (targets, other):
        prob = make_problem(scene, start, views, tg, weights=[w, w])
        fits.append(optim.fit(prob, "lm", max_steps=5))
    np.testing.assert_array_equal(np.asarray(fits[0].vlm.colors), np.asarray(fits[1].vlm.colors))


def test_colours_only_freezes_positions_exactly(scene, start, views):
    targets = [1.3 * t for t in model_images(scene, start, views)]
    prob = make_problem(scene, start, views, targets, positions="frozen")
    assert set(prob.param.init()) == {"colors"}
    res = optim.fit(prob, "bfgs", max_steps=5)
    np.testing.assert_array_equal(np.asarray(res.vlm.vertices), np.asarray(start.vertices))
    assert res.best_loss < res.start_loss


# -- generation ---------------------------------------------------------------------------------
def test_generate_variation_refines_the_hot_spot(scene):
    """With the variation priority, the ceiling face under the default light (4.9 cm
    below the ceiling: a hot spot) ends up smaller than with area-only refinement, and
    the refinement's cached priorities give the same mesh as re-evaluating every face."""
    from optim import _generate

    views = [optim.cornell_views(SIZE)[0][0]]
    light = np.asarray(views[0].lights[0].position, np.float64)
    ceiling = scene.names.index("ceiling")

    def hot_face_area(vlm):
        tri = np.asarray(vlm.triangles, np.float64)
        ids = np.asarray(vlm.ids)
        # the ceiling face whose (x, z) footprint contains the light's (x, z)
        for t in tri[ids == ceiling]:
            a, b, c = (t[:, [0, 2]] - light[[0, 2]])
            def cross2(u, v):
                return u[0] * v[1] - u[1] * v[0]

            cr = [cross2(b - a, -a), cross2(c - b, -b), cross2(a - c, -c)]
            if all(x >= 0 for x in cr) or all(x <= 0 for x in cr):
                return 0.5 * np.linalg.norm(np.cross(t[1] - t[0], t[2] - t[0]))
        raise AssertionError("no ceiling face above the light")

    plain = optim.generate_vlm(scene, views, 48, variation=0.0)
    hot = optim.generate_vlm(scene, views, 48, variation=1.0)
    assert hot_face_area(hot) < 0.5 * hot_face_area(plain)
    # the cached refinement equals a direct evaluation of the priority on every face
    tri = scene.triangles[optim.visible_faces(scene, views)].astype(np.float64)
    e, mean_e = _generate._face_irradiance_samples(tri, views[0].lights)
    assert e.shape == (len(tri), 3 + 9) and np.all(e >= 0)
    np.testing.assert_allclose(mean_e, e[:, 3:].mean(1))


def test_generate_reaches_budget_and_carries_ids(scene, views):
    vlm = optim.generate_vlm(scene, views, 40)
    assert vlm.num_faces == 40
    vis = optim.visible_faces(scene, views)
    assert set(np.unique(np.asarray(vlm.ids))) == set(np.unique(scene.ids[vis]))
    for i in np.unique(np.asarray(vlm.ids)):  # albedo carried per object
        got = np.asarray(vlm.colors)[np.asarray(vlm.ids) == i]
        np.testing.assert_allclose(got, np.broadcast_to(scene.albedo[scene.ids == i][0],
                                                        got.shape), rtol=1e-6)
    # behind the surface
    pp, pn, found = real_surface_planes(scene, vlm)
    s = np.einsum("tkj,tj->tk", np.asarray(vlm.triangles) - pp[:, None], pn)
    assert np.all(s[found] < 0)


def test_decimate_reduces_per_object():
    """Four planar objects of areas 1, 2, 0.25 and 0.01 m^2 (128, 128, 128 and 2 faces):
    each gets its area's share of the budget (at least 2; one already below that is kept
    as is), stays in its own plane and footprint with its id, and gets the area-weighted
    mean albedo of its faces."""
    square = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]],
                      float)
    objects = [vlmfit.internal.subdivide_triangles(square, 3),
               vlmfit.internal.subdivide_triangles(square * [2, 1, 1] + [0, 0, 1], 3),
               vlmfit.internal.subdivide_triangles(square * 0.5 + [0, 0, 2], 3),
               square * 0.1 + [0, 0, 3]]
    tri = np.concatenate(objects)
    ids = np.repeat(np.arange(4), [len(o) for o in objects]).astype(np.int32)
    alb = np.random.default_rng(3).uniform(0.1, 0.9, (len(tri), 3)).astype(np.float32)

    def areas(t):
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)

    area = np.array([1.0, 2.0, 0.25, 0.01])
    for budget in (40, 100):
        t2, i2, a2 = optim._generate.decimate(tri, ids, alb, budget)
        want = np.maximum(2, np.floor(budget * area / area.sum()))
        for o in range(4):
            sel = i2 == o
            n = int(sel.sum())
            assert abs(n - want[o]) <= max(1, 0.1 * want[o]), (budget, o, n, want[o])
            np.testing.assert_allclose(t2[sel][..., 2], o, atol=1e-6)
            src = ids == o
            lo, hi = tri[src].min((0, 1)), tri[src].max((0, 1))
            assert np.all(t2[sel] >= lo - 1e-6) and np.all(t2[sel] <= hi + 1e-6)
            mean = np.average(alb[src], axis=0, weights=areas(tri[src]))
            np.testing.assert_allclose(a2[sel], np.tile(mean, (n, 1)), rtol=1e-5)
        assert len(t2) < len(tri) and sum(i2 == 3) == 2


# -- grid and budget search -----------------------------------------------------------------
def test_fit_with_grid_rebuilds_outside_the_gradient(scene, start, views):
    builds = []

    def builder(vlm):
        builds.append(vlm.num_faces)
        return vlmfit.build_grid(vlm, resolution=4, capacity=start.num_faces, range=4.0,
                                 bounds=scene.bounds)

    truth = vlmfit.VLM(start.vertices, start.faces, perturbed_colors(start), start.ids)
    targets = model_images(scene, truth, views)
    prob = make_problem(scene, start, views, targets, grid_builder=builder, grid_every=2)
    y = prob.param.init()
    # the residual uses the grid: it matches vlmfit.render_view with the same grid
    imgs = np.asarray(prob.images(y, prob.args))
    for k, v in enumerate(views):
        ref = vlmfit.render_view(scene, start, v.camera, v.lights, grid=prob.grid,
                                 indirect_only=True).indirect.reshape(-1, 3)
        a, b = prob.segments[k]
        np.testing.assert_allclose(imgs[a:b], ref[prob.pixel_index[k]], rtol=1e-4,
                                   atol=1e-7)
    n0 = len(builds)
    res = optim.fit(prob, "adam", max_steps=4, learning_rate=0.05, tol=1e-12)
    assert res.ok and len(builds) >= n0 + 2  # rebuilt every 2 steps


@pytest.mark.slow
def test_search_budget_walks_until_tolerance(scene, views):
    targets = [np.asarray(t) for t in model_images(scene, optim.generate_vlm(scene, views, 30),
                                                    views)]
    best, curve = optim.search_budget(scene, views, views[:1], tolerance=10.0,
                                      budgets=(30, 40), targets=targets,
                                      heldout_refs=targets[:1], max_steps=1,
                                      pixels_per_view=32)
    assert best is not None and [r["budget"] for r in curve] == [30]
    best, curve = optim.search_budget(scene, views, views[:1], tolerance=0.0,
                                      budgets=(30, 40), targets=targets,
                                      heldout_refs=targets[:1], max_steps=1,
                                      pixels_per_view=32)
    assert best is None and [r["budget"] for r in curve] == [30, 40]
    assert all(np.isfinite(r["heldout_rel_l2"]) for r in curve)


def test_too_large_step_diverges_with_clear_report(scene, start, views, tmp_path):
    targets = [1.5 * t for t in model_images(scene, start, views)]
    prob = make_problem(scene, start, views, targets, positions="free")
    path = str(tmp_path / "vlm.ply")
    res = optim.fit(prob, "adam", max_steps=10, learning_rate=50.0, fallback=None,
                    vlm_path=path)
    assert res.status == "failed" and "diverged at step" in res.message
    assert res.best_loss == res.start_loss  # the start was the best: it is kept
    v = vlmfit.load_vlm(path).validate(path)
    np.testing.assert_allclose(np.asarray(v.vertices), np.asarray(start.vertices), atol=1e-6)
