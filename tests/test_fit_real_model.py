"""The fitter and the real-scene model: exclusion by visibility is fitted as rendered;
phase-1 samples by face size, which the fitter does not have, are refused in one line
(by the library and by every command that fits, before any reference is rendered)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import optim
import vlmfit

SIZE = 16


@pytest.fixture(scope="module")
def room():
    """The Cornell box as one object, with a VLM of one id: exclusion by id leaves no
    VLM light at all, exclusion by visibility all of it."""
    scene = vlmfit.load_scene("cornell", width=SIZE, height=SIZE)
    room = dataclasses.replace(scene, ids=np.zeros(scene.num_triangles, np.int32),
                               names=("room",))
    vlm = vlmfit.cornell_vlm(scene)
    return room, vlmfit.VLM(vlm.vertices, vlm.faces, vlm.colors, np.zeros(vlm.num_faces))


@pytest.mark.parametrize("exclusion", ["id", "visibility"])
def test_fit_problem_images_follow_the_exclusion(room, exclusion):
    """`FitProblem.images` at its pixel samples equals vlmfit.render_view under the same
    model, for both exclusions (which differ here: zero light by id)."""
    scene, vlm = room
    model = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, exclusion=exclusion)
    train, _ = optim.cornell_views(SIZE)
    views = train[:2]
    refs = [vlmfit.render_view(scene, vlm, v.camera, v.lights, indirect_only=True,
                               model=model).indirect for v in views]
    tv = [optim.TrainingView(v.camera, v.lights, r + 1e-3) for v, r in zip(views, refs)]
    prob = optim.FitProblem(scene, optim.Parameterisation(vlm, positions="frozen"), tv,
                            pixels_per_view=64, model=model)
    img = np.asarray(prob.images(prob.param.init(), prob.args))
    for (a, b), idx, ref in zip(prob.segments, prob.pixel_index, refs):
        np.testing.assert_allclose(img[a:b], ref.reshape(-1, 3)[idx], rtol=1e-4, atol=1e-6)
    if exclusion == "id":
        assert np.all(img == 0.0)
    else:
        assert img.max() > 0.0


def test_phase1_spacing_is_refused_by_the_fitter(room):
    scene, vlm = room
    with pytest.raises(vlmfit.VlmfitError, match="phase1_spacing"):
        optim.check_fit_model("real")
    assert optim.check_fit_model("shadowed") is vlmfit.SHADOWED_MODEL
    train, _ = optim.cornell_views(SIZE)
    tv = [optim.TrainingView(train[0].camera, train[0].lights,
                             np.ones((SIZE, SIZE, 3), np.float32))]
    with pytest.raises(vlmfit.VlmfitError, match="not in the fitter"):
        optim.FitProblem(scene, optim.Parameterisation(vlm), tv, model="real")


@pytest.mark.parametrize("command", ["fit", "generate", "demo"])
def test_commands_that_fit_refuse_the_real_model_at_once(tmp_path, capsys, command):
    """One error line, before any scene, view or reference is loaded (the paths here do
    not exist)."""
    from vlmfit.cli import main

    extra = {"fit": ["--vlm", "nope.ply", "--views", "nope.json", "--out", str(tmp_path)],
             "generate": ["--views", "nope.json", "--budget", "8", "--out", str(tmp_path)],
             "demo": ["--out", str(tmp_path)]}[command]
    assert main([command, "--model", "real", *extra]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "phase1_spacing" in err[0], err
