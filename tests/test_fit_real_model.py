"""The fitter and the real-scene model: exclusion by visibility and phase-1 samples by
face size (per-face orders, fixed between refreshes) are fitted as rendered, with the
structured JVP; `vlmfit fit` / `generate --model real` run."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import optim
import vlmfit
from optim._model import RaggedPhase1, Receivers, vlm_indirect, vlm_indirect_plain

SIZE = 16
# phase-1 orders 2 and 3 on the Cornell VLM (the real model's 0.5 m gives 1 everywhere)
RAGGED = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, phase1_spacing=0.15,
                             exclusion="visibility")


@pytest.fixture(scope="module")
def cornell():
    scene = vlmfit.load_scene("cornell", width=SIZE, height=SIZE)
    return scene, vlmfit.cornell_vlm(scene)


@pytest.fixture(scope="module")
def room(cornell):
    """The Cornell box as one object, with a VLM of one id: exclusion by id leaves no
    VLM light at all, exclusion by visibility all of it."""
    scene, vlm = cornell
    room = dataclasses.replace(scene, ids=np.zeros(scene.num_triangles, np.int32),
                               names=("room",))
    return room, vlmfit.VLM(vlm.vertices, vlm.faces, vlm.colors, np.zeros(vlm.num_faces))


def _problem_vs_render(scene, vlm, model, grid=None):
    """`FitProblem.images` at its pixel samples, and vlmfit.render_view's there."""
    train, _ = optim.cornell_views(SIZE)
    views = train[:2]
    refs = [vlmfit.render_view(scene, vlm, v.camera, v.lights, indirect_only=True,
                               model=model, grid=grid).indirect for v in views]
    tv = [optim.TrainingView(v.camera, v.lights, r + 1e-3) for v, r in zip(views, refs)]
    builder = None if grid is None else (lambda _vlm: grid)
    prob = optim.FitProblem(scene, optim.Parameterisation(vlm, positions="frozen"), tv,
                            pixels_per_view=64, model=model, grid_builder=builder)
    img = np.asarray(prob.images(prob.param.init(), prob.args))
    want = np.concatenate([r.reshape(-1, 3)[idx] for r, idx in zip(refs, prob.pixel_index)])
    return img, want, prob


@pytest.mark.parametrize("exclusion", ["id", "visibility"])
def test_fit_problem_images_follow_the_exclusion(room, exclusion):
    """Both exclusions as rendered (they differ here: zero light by id)."""
    scene, vlm = room
    model = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, exclusion=exclusion)
    img, want, _ = _problem_vs_render(scene, vlm, model)
    np.testing.assert_allclose(img, want, rtol=1e-4, atol=1e-6)
    assert np.all(img == 0.0) if exclusion == "id" else img.max() > 0.0


@pytest.mark.parametrize("model", [vlmfit.REAL_SCENE_MODEL, RAGGED], ids=["real", "ragged"])
def test_fit_problem_images_with_phase1_by_face_size(cornell, model):
    """Per-face phase-1 orders (RaggedPhase1 in the fixed inputs) as rendered, dense
    and with a grid; the colour design matrix gives the same image."""
    scene, vlm = cornell
    img, want, prob = _problem_vs_render(scene, vlm, model)
    assert all(isinstance(v, RaggedPhase1) for v in prob.visibility)
    np.testing.assert_allclose(img, want, rtol=1e-4, atol=1e-6)
    a, _ = prob.color_design(prob.param.init())
    w = np.asarray(prob.data.sqrt_weight)
    lin = np.einsum("nct,tc->nc", a, np.asarray(vlm.colors))
    np.testing.assert_allclose(lin, w * img, rtol=1e-4, atol=1e-7)
    grid = vlmfit.build_grid(vlm, resolution=(4, 4, 4), capacity=40, range=4.0)
    img_g, want_g, _ = _problem_vs_render(scene, vlm, model, grid)
    np.testing.assert_allclose(img_g, want_g, rtol=1e-4, atol=1e-6)


def test_structured_jvp_with_ragged_phase1_matches_autodiff(cornell):
    scene, vlm = cornell
    view = vlmfit.scene_view(scene)
    gb = vlmfit.render_gbuffer(scene, view.camera)
    p, n, a, i = gb.covered()
    rec = Receivers(jnp.asarray(p), jnp.asarray(n), jnp.asarray(a), jnp.asarray(i))
    orders = RAGGED.phase1_orders(vlm.triangles)
    lit = vlmfit.internal.vlm_light_visibility(scene, vlm, view.lights, orders=orders)
    vis = (RaggedPhase1.of(orders, lit, len(view.lights)),)
    args = (vlm.faces, vlm.ids, rec, (tuple(view.lights),), vis, None, ((0, len(p)),), 1)
    key_v, key_c = jax.random.split(jax.random.PRNGKey(3))
    dv = 0.01 * jax.random.normal(key_v, vlm.vertices.shape)
    dc = 0.1 * jax.random.normal(key_c, vlm.colors.shape)

    def f(fn):
        return lambda v, c: fn(v, c, *args)

    out, tan = jax.jvp(f(vlm_indirect), (vlm.vertices, vlm.colors), (dv, dc))
    out_ref, tan_ref = jax.jvp(f(vlm_indirect_plain), (vlm.vertices, vlm.colors), (dv, dc))
    np.testing.assert_allclose(out, out_ref, rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(tan, tan_ref, rtol=1e-3, atol=1e-6 * float(jnp.abs(tan_ref).max()))
    assert float(jnp.abs(tan_ref).max()) > 0


@pytest.mark.slow
def test_fit_and_generate_run_with_the_real_model(tmp_path, capsys):
    """A short smoke of both commands with `--model real` on a tiny Cornell setup; the
    summaries record the model."""
    from app.cli import main

    train, held = optim.cornell_views(12)
    views, heldout = str(tmp_path / "views.json"), str(tmp_path / "held.json")
    vlmfit.save_views(train[:2], views)
    vlmfit.save_views(held[1:2], heldout)
    gen = tmp_path / "gen"
    assert main(["generate", "--views", views, "--budget", "24", "--heldout", heldout,
                 "--spp", "16", "--steps", "2", "--pixels", "48", "--model", "real",
                 "--out", str(gen)]) == 0
    s = json.loads((gen / "summary.json").read_text())
    assert np.isfinite(s["heldout"][0]["fit_rel_l2"])
    fit = tmp_path / "fit"
    assert main(["fit", "--vlm", str(gen / "vlm.ply"), "--views", views, "--spp", "16",
                 "--steps", "2", "--pixels", "48", "--model", "real", "--out",
                 str(fit)]) == 0
    s = json.loads((fit / "summary.json").read_text())
    assert s["model"]["name"] == "real" and s["model"]["exclusion"] == "visibility"
    assert "fit:" in capsys.readouterr().out


SPONZA = vlmfit.scene_path("sponza-dabrovic", "sponza.obj")
SPONZA_HELDOUT = 0.35
SPONZA_FIT_SLACK = 0.05


def _reduced_views(path, out, width, height):
    views = [vlmfit.View(dataclasses.replace(v.camera, width=width, height=height), v.lights)
             for v in vlmfit.load_views(path)]
    vlmfit.save_views(views, str(out))
    return str(out)


@pytest.mark.slow
def test_sponza_generate_fits_a_thousand_faces_within_memory(tmp_path, capsys):
    """Sponza, reduced (the 4 training views of `experiments/views/sponza_train.json` at
    64 x 36 px, 128 spp; 1,000 faces; 40 steps; the default model for a large scene):
    `vlmfit generate` runs L-BFGS and the sparse colour stage, writes the VLM, and the
    held-out camera + light stays within the measured range. Measured: this reduced run
    0.220 unfitted, 0.222 fitted (the large model, clusters split at gaps, the ridge towards
    the albedo; 0.223 / 0.266 with the ridge towards its least-squares multiple and no gap
    split; 0.431 / 0.459 with the seed model and geometry footprints, which SPONZA_HELDOUT
    rejects); the full run (128 x 72, 2,000 faces, 100 steps) 0.148 and 0.148 against a
    1,024-spp reference.
    The issue's goal is 0.15, so the bounds guard against regressions: at most
    SPONZA_HELDOUT, and at most SPONZA_FIT_SLACK above the unfitted start."""
    import os

    from app.cli import main

    if not os.path.isfile(SPONZA):
        pytest.skip(f"Sponza is missing ({SPONZA})")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    train = _reduced_views(os.path.join(root, "experiments/views/sponza_train.json"),
                           tmp_path / "train.json", 64, 36)
    held = _reduced_views(os.path.join(root, "experiments/views/sponza_heldout.json"),
                          tmp_path / "held.json", 64, 36)
    out = tmp_path / "out"
    rc = main(["generate", "--scene", SPONZA, "--views", train, "--heldout", held,
               "--budget", "1000", "--spp", "128", "--steps", "40", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["faces"] == 1000 and s["fit"]["solvers"][0] == "lbfgs"
    assert vlmfit.load_vlm(str(out / "vlm.ply")).num_faces == 1000
    h = s["heldout"][0]
    assert h["fit_rel_l2"] <= h["start_rel_l2"] + SPONZA_FIT_SLACK
    assert h["fit_rel_l2"] <= SPONZA_HELDOUT
    print(f"sponza reduced: held-out {h['start_rel_l2']:.3f} -> {h['fit_rel_l2']:.3f}")
    assert s["memory_estimate_bytes"] > 0 and s["model"]["name"] == "large"
