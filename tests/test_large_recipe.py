"""The large-scene fit recipe (`optim._recipe`): a weaker colour ridge on scenes of more
than 10,000 triangles, the Cornell recipe unchanged below."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import optim
import vlmfit
from vlmfit.cli import main

from ._cornell_walls import walls_setup


def test_large_scene_priors_gate_on_the_triangle_count():
    small = optim.large_scene_priors(None, optim.LARGE_FIT_TRIANGLES)
    assert small == optim.Priors()
    mine = optim.Priors(behind=2.0, ridge=0.5)
    assert optim.large_scene_priors(mine, 34) is mine
    big = optim.large_scene_priors(mine, optim.LARGE_FIT_TRIANGLES + 1)
    assert big.ridge == optim.LARGE_SCENE_RIDGE < optim.Priors().ridge
    assert big.behind == 2.0 and not big.ridge_gain
    default = optim.large_scene_priors(None, optim.LARGE_FIT_TRIANGLES + 1)
    assert default == optim.Priors(ridge=optim.LARGE_SCENE_RIDGE, ridge_gain=True)
    from vlmfit.commands.generate import LARGE_SCENE_TRIANGLES

    assert optim.LARGE_FIT_TRIANGLES == LARGE_SCENE_TRIANGLES


def test_weak_ridge_lets_the_colours_follow_the_references():
    """The data term is normalised to the relative L2 at the samples, so the Cornell
    ridge (0.01 per face and channel) holds the colours near a uniformly rescaled
    albedo; the large-scene ridge lets them reach the references' own colours (truth:
    the albedo times a random factor per face; 10 wall faces, one view)."""
    scene, start, views = walls_setup(12)
    views = views[:1]
    rng = np.random.default_rng(5)
    truth = np.asarray(start.colors) * rng.uniform(0.3, 1.7, (start.num_faces, 1))
    tvlm = dataclasses.replace(start, colors=truth.astype(np.float32))
    targets = [vlmfit.render_view(scene, tvlm, v.camera, v.lights,
                                  indirect_only=True).indirect for v in views]
    errs = {}
    for ridge in (optim.Priors().ridge, optim.LARGE_SCENE_RIDGE):
        prob = optim.FitProblem(
            scene, optim.Parameterisation(start, positions="frozen"),
            [optim.TrainingView(v.camera, v.lights, t) for v, t in zip(views, targets)],
            priors=optim.Priors(ridge=ridge, ridge_gain=True), pixels_per_view=64)
        y, _ = optim.fit_colors_linear(prob, prob.param.init())
        d, _ = prob.loss_terms(y, prob.args)
        errs[ridge] = float(np.sqrt(2 * d))  # relative L2 at the samples
    assert errs[optim.LARGE_SCENE_RIDGE] < 0.5 * errs[optim.Priors().ridge], errs


def _plane_scene(path, n=72):
    """A floor of `2 n^2` triangles (over 10,000 for n = 72) with an albedo, as OBJ."""
    xs = np.linspace(-1.0, 1.0, n + 1)
    with open(path, "w") as f:
        f.write("mtllib floor.mtl\nusemtl grey\n")
        for z in xs:
            for x in xs:
                f.write(f"v {x:.5f} 0 {z:.5f}\n")
        for i in range(n):
            for j in range(n):
                a = i * (n + 1) + j + 1
                f.write(f"f {a} {a + n + 1} {a + 1}\nf {a + 1} {a + n + 1} {a + n + 2}\n")
    with open(path.parent / "floor.mtl", "w") as f:
        f.write("newmtl grey\nKd 0.5 0.5 0.5\n")
    return 2 * n * n


@pytest.mark.parametrize("extra, ridge", [([], optim.LARGE_SCENE_RIDGE),
                                          (["--ridge", "0.2"], 0.2)])
def test_generate_cli_uses_the_recipe_on_a_large_scene(tmp_path, monkeypatch, extra, ridge):
    """`vlmfit generate` on a scene over 10,000 triangles fits with the large-scene
    ridge unless --ridge is given (the workflow itself is replaced by a recorder)."""
    tris = _plane_scene(tmp_path / "floor.obj")
    assert tris > optim.LARGE_FIT_TRIANGLES
    view = vlmfit.View(vlmfit.Camera((0.0, 1.0, -1.5), (0.0, 0.0, 0.0), (0, 1, 0),
                                     np.radians(60.0), 16, 16),
                       (vlmfit.PointLight((0.0, 0.8, 0.0), (1.0, 1.0, 1.0)),))
    vlmfit.save_views([view], str(tmp_path / "views.json"))
    seen = {}

    class Done(Exception):
        pass

    def record(scene, views, budget, out, settings, **kw):
        seen["settings"] = settings
        raise Done

    monkeypatch.setattr(optim, "run_generate", record)
    with pytest.raises(Done):
        main(["generate", "--scene", str(tmp_path / "floor.obj"), "--views",
              str(tmp_path / "views.json"), "--budget", "8", "--out", str(tmp_path / "o"),
              *extra])
    assert seen["settings"].priors.ridge == ridge
    assert seen["settings"].priors.ridge_gain


def test_fit_generalise_recipes_parse():
    from experiments.fit_generalise import Recipe, parse_recipe

    assert parse_recipe("default") == Recipe()
    r = parse_recipe("p2048,s0,r1e-4,spp1024,frozen,nogain")
    assert (r.pixels, r.steps, r.ridge, r.spp, r.positions, r.ridge_gain) == \
        (2048, 0, 1e-4, 1024, "frozen", False)
    with pytest.raises(ValueError, match="unknown recipe token"):
        parse_recipe("p256,x")
