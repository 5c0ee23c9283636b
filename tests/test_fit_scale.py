"""Fits that scale: L-BFGS in place of dense BFGS, the sparse bounded colour stage, and
the memory preflight (small Cornell problems and synthetic systems, so each test takes
seconds)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp

import optim
import vlmfit
from app.cli import main
from optim import _colors, _memory, _solvers

from ._cornell_walls import walls_setup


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


def _problem(scene, start, views, targets, positions="frozen", **kw):
    param = optim.Parameterisation(start, positions=positions)
    tv = [optim.TrainingView(v.camera, v.lights, t) for v, t in zip(views, targets)]
    kw.setdefault("priors", optim.Priors(ridge=0.0))
    return optim.FitProblem(scene, param, tv, pixels_per_view=96, **kw)


def _truth_problem(scene, start, views, positions="frozen", **kw):
    rng = np.random.default_rng(3)
    colors = (np.asarray(start.colors) * rng.uniform(0.6, 1.4, start.colors.shape))
    truth = vlmfit.VLM(start.vertices, start.faces, colors.astype(np.float32), start.ids)
    targets = [vlmfit.render_view(scene, truth, v.camera, v.lights,
                                  indirect_only=True).indirect for v in views]
    return _problem(scene, start, views, targets, positions, **kw)


# -- solvers ---------------------------------------------------------------------------
def test_scalable_solver_replaces_bfgs_above_the_limit():
    lim = _solvers.BFGS_MAX_PARAMS
    assert optim.scalable_solver("bfgs", lim) == "bfgs"
    assert optim.scalable_solver("bfgs", lim + 1) == "lbfgs"
    assert optim.scalable_solver("lm", 10 * lim) == "lm"
    assert "lbfgs" in optim.SOLVERS
    from app.commands.fit import SOLVERS

    assert tuple(SOLVERS) == tuple(optim.SOLVERS)


def test_bfgs_above_the_limit_runs_lbfgs_and_fits(scene, start, views, monkeypatch):
    """With the limit lowered below this problem's size, a `bfgs` fit runs L-BFGS, which
    brings the loss of a colour fit down by orders of magnitude."""
    prob = _truth_problem(scene, start, views)
    monkeypatch.setattr(_solvers, "BFGS_MAX_PARAMS", 10)
    res = optim.fit(prob, "bfgs", max_steps=25, tol=1e-9, fallback=None)
    assert res.ok, res.message
    assert res.solvers == ["lbfgs"]
    assert res.best_loss < 1e-2 * res.start_loss


# -- the colour stage ----------------------------------------------------------------------
def test_sparse_bounded_solve_matches_bvls():
    """Trust-region reflective with LSMR on the sparse system reaches BVLS's exact
    bounded optimum (same objective to 1e-6, same active set), with priors."""
    rng = np.random.default_rng(0)
    n, t = 300, 120
    a = rng.uniform(0, 1, (n, t)) * (rng.uniform(0, 1, (n, t)) < 0.3)
    x_true = rng.uniform(-0.5, 1.0, t)  # some want to be negative: the bound is active
    b = a @ x_true + 0.01 * rng.normal(size=n)
    free = np.ones(t, bool)
    free[:5] = False
    c0 = rng.uniform(0.2, 0.8, t)
    pairs = np.stack([np.arange(t - 1), np.arange(1, t)], 1)
    m, rhs = _colors.color_system(a, b, c0, free, pairs, ridge=1e-3, smooth=1e-3)
    assert sp.issparse(m) and m.shape == (n + free.sum() + len(pairs), free.sum())
    exact = _colors.solve_bounded(m, rhs)  # <= BVLS_MAX_FACES columns: BVLS
    it = _colors.lsq_linear(m, rhs, bounds=(0, np.inf), method="trf", lsq_solver="lsmr",
                            tol=1e-10, max_iter=200)
    assert np.all(it.x >= 0)
    f_exact = np.sum((m @ exact.x - rhs) ** 2)
    f_it = np.sum((m @ np.clip(it.x, 0, None) - rhs) ** 2)
    assert abs(f_it - f_exact) <= 1e-6 * f_exact
    assert (exact.x < 1e-8).sum() > 5
    np.testing.assert_allclose(np.clip(it.x, 0, None), exact.x, atol=1e-3)


def test_colour_stage_above_the_bvls_limit_recovers_colours(scene, start, views,
                                                           monkeypatch):
    prob = _truth_problem(scene, start, views)
    monkeypatch.setattr(_colors, "BVLS_MAX_FACES", 0)
    y, info = optim.fit_colors_linear(prob, prob.param.init())
    assert info["method"] == "trf-lsmr"
    d, _ = prob.loss_terms(y, prob.args)
    assert float(d) < 1e-6
    assert np.all(np.asarray(prob.param.face_colors(y)) >= 0)


# -- memory preflight ----------------------------------------------------------------------
def _xla_bytes(scene, start, views, transform):
    """`(problem, params, P, bytes)`: XLA's compiled memory (temporaries, arguments and
    outputs) of `transform(problem)` on a shadowed-model problem with free positions."""
    prob = _truth_problem(scene, start, views, positions="free", model="shadowed")
    y = {k: jnp.asarray(v) for k, v in prob.param.init().items()}
    ma = jax.jit(transform(prob)).lower(y, prob.args).compile().memory_analysis()
    if ma is None:
        pytest.skip("this backend gives no memory analysis")
    used = ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes
    return prob, y, sum(int(v.size) for v in y.values()), used


def test_estimate_bounds_xla_memory_of_a_step(scene, start, views):
    """The per-pair constant covers what XLA allocates for the loss and its gradient
    (its compiled memory analysis), on a shadowed-model problem."""
    prob, y, p, used = _xla_bytes(scene, start, views, lambda pr: jax.value_and_grad(pr.loss))
    est = optim.fit_memory_estimate(prob, "lbfgs", p, 3 * int(prob.data.target.shape[0]))
    assert est.pairs_bytes >= used
    assert est.pairs_bytes <= 4 * used  # and not absurdly pessimistic


def test_estimate_bounds_xla_memory_of_a_dense_jacobian(scene, start, views):
    """LM and dense GN build the residuals' Jacobian with all tangents at once: the
    estimate covers XLA's memory for `jax.jacfwd(residuals)` and is not absurd."""
    prob, y, p, used = _xla_bytes(scene, start, views, lambda pr: jax.jacfwd(pr.residuals))
    r = int(jax.eval_shape(prob.residuals, y, prob.args).shape[0])
    lm = optim.fit_memory_estimate(prob, "lm", p, r)
    assert lm.pairs_bytes + lm.solver_bytes >= used
    assert lm.pairs_bytes + lm.solver_bytes <= 4 * used
    # the matrix-free solvers do not pay for it
    assert optim.fit_memory_estimate(prob, "lbfgs", p, r).solver_bytes < used / 10


def test_preflight_refuses_a_dense_jacobian_too_large():
    """The size of the Sponza LM fit that the kernel killed (500 faces, 3 x 256 pixels,
    about 6,000 parameters): refused in one line, L-BFGS accepted."""
    est = optim.estimate_fit_bytes(768, 500, 6000, 2304 + 6000, "lm")
    with pytest.raises(vlmfit.VlmfitError) as e:
        optim.check_memory(est, available=16 * 2**30)
    assert "\n" not in str(e.value) and "lbfgs" in str(e.value)
    ok = optim.estimate_fit_bytes(768, 500, 6000, 2304 + 6000, "lbfgs")
    assert optim.check_memory(ok, available=16 * 2**30) is ok


def test_solver_state_sizes():
    p = 24_000
    assert _memory.solver_bytes("bfgs", p, 3000) >= 4 * p * p
    assert _memory.solver_bytes("lbfgs", p, 3000) < 4 * 64 * p


def test_preflight_refuses_with_one_line_naming_the_size():
    est = optim.estimate_fit_bytes(4096, 20_000, 240_000, 12_288, "bfgs")
    with pytest.raises(vlmfit.VlmfitError) as e:
        optim.check_memory(est, available=8 * 2**30)
    msg = str(e.value)
    assert "\n" not in msg and "GiB" in msg and "solver state" in msg and "lbfgs" in msg
    ok = optim.estimate_fit_bytes(1024, 2000, 24_000, 3072, "lbfgs")
    assert optim.check_memory(ok, available=8 * 2**30) is ok
    assert ok.total < 2 * 2**30


def test_fit_refuses_before_the_first_step(scene, start, views, monkeypatch):
    prob = _truth_problem(scene, start, views)
    monkeypatch.setenv("VLMFIT_MEMORY_LIMIT", "64M")
    with pytest.raises(vlmfit.VlmfitError, match="available"):
        optim.fit(prob, "bfgs", max_steps=1)


def test_generate_cli_refuses_before_rendering(tmp_path, views, monkeypatch, capsys):
    vlmfit.save_views(views, str(tmp_path / "views.json"))
    monkeypatch.setenv("VLMFIT_MEMORY_LIMIT", "100M")
    out = tmp_path / "out"
    rc = main(["generate", "--views", str(tmp_path / "views.json"), "--budget", "8",
               "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "GiB" in err
    assert not (out / "vlm.ply").exists()


def test_generate_picks_the_model_by_scene_size():
    from app.commands import _common

    assert optim.model_for_scene(34) is optim.DEFAULT_MODEL is vlmfit.SHADOWED_MODEL
    big = optim.model_for_scene(optim.LARGE_SCENE_TRIANGLES + 1)
    assert big is optim.LARGE_SCENE_MODEL is vlmfit.LARGE_FACE_MODEL
    # the command line's copies for its help text
    assert _common.LARGE_SCENE_TRIANGLES == optim.LARGE_SCENE_TRIANGLES
    assert _common.LARGE_SCENE_MODEL == optim.LARGE_SCENE_MODEL.name
