"""A VLM file records the shading model it was generated, fitted or edited under, and
the commands and loaders shade with it unless told otherwise."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import optim
import vlmfit
from app.cli import main

CUSTOM = dataclasses.replace(vlmfit.LARGE_FACE_MODEL, phase1_spacing=0.3125,
                             occlusion_keep=0.9, occlusion_slack=0.1, occlusion_coarse=3)
MODELS = [vlmfit.SEED_MODEL, vlmfit.SHADOWED_MODEL, vlmfit.REAL_SCENE_MODEL,
          vlmfit.LARGE_FACE_MODEL, CUSTOM]


@pytest.fixture(scope="module")
def small():
    scene = vlmfit.load_scene("cornell", width=16, height=16)
    return scene, vlmfit.cornell_vlm(scene)


@pytest.mark.parametrize("ext", [".ply", ".glb", ".gltf"])
@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.name.split(",")[0])
def test_the_model_round_trips_exactly(tmp_path, small, ext, model):
    _, vlm = small
    path = str(tmp_path / f"v{ext}")
    vlmfit.save_vlm(vlm.with_model(model), path)
    back = vlmfit.load_vlm(path)
    assert back.model == model and back.model.to_dict() == model.to_dict()
    assert back.names == vlm.names
    np.testing.assert_array_equal(np.asarray(back.colors), np.asarray(vlm.colors))


@pytest.mark.parametrize("ext", [".ply", ".glb"])
def test_a_file_without_a_model_loads_with_none(tmp_path, small, ext):
    _, vlm = small
    path = str(tmp_path / f"v{ext}")
    vlmfit.save_vlm(vlm, path)
    assert vlmfit.load_vlm(path).model is None
    if ext == ".ply":
        with open(path, "rb") as fh:
            assert b"vlmfit_shading_model" not in fh.read()


def test_edits_keep_the_model(small):
    scene, vlm = small
    m = vlm.with_names(scene.names).with_model(vlmfit.REAL_SCENE_MODEL)
    assert m.with_colors(np.asarray(m.colors) * 2).model == vlmfit.REAL_SCENE_MODEL
    assert m.with_names(m.names).model == vlmfit.REAL_SCENE_MODEL
    assert vlmfit.edit_objects(m, ["red_wall"], 2.0, names=m.names).model == m.model


@pytest.mark.parametrize("text, words", [
    ("not json", "malformed shading model"),
    (json.dumps({**vlmfit.SEED_MODEL.to_dict(), "sparkle": 1}), "unknown ['sparkle']"),
    (json.dumps({"name": "seed", "quadrature": 1}), "missing"),
    (json.dumps({**vlmfit.SEED_MODEL.to_dict(), "quadrature": 99}), "quadrature"),
])
def test_a_bad_model_comment_is_one_line(tmp_path, small, text, words):
    _, vlm = small
    path = tmp_path / "bad.ply"
    vlmfit.save_vlm(vlm, str(path))
    comment = b"comment vlmfit_shading_model " + text.encode() + b"\n"
    data = path.read_bytes().replace(b"element vertex", comment + b"element vertex", 1)
    path.write_bytes(data)
    with pytest.raises(vlmfit.VlmfitError) as err:
        vlmfit.load_vlm(str(path))
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_vlm_model_must_be_a_shading_model(small):
    _, vlm = small
    with pytest.raises(vlmfit.VlmfitError, match="ShadingModel"):
        vlm.with_model("real")


def test_model_of_prefers_the_given_then_the_recorded_model(small):
    _, vlm = small
    assert vlmfit.model_of(vlm) == vlmfit.SEED_MODEL
    assert vlmfit.model_of(vlm, default="shadowed") == vlmfit.SHADOWED_MODEL
    rec = vlm.with_model(vlmfit.REAL_SCENE_MODEL)
    assert vlmfit.model_of(rec, default="shadowed") == vlmfit.REAL_SCENE_MODEL
    assert vlmfit.model_of(rec, "seed") == vlmfit.SEED_MODEL


def test_render_view_uses_the_recorded_model(small):
    scene, vlm = small
    rec = vlm.with_model(vlmfit.SHADOWED_MODEL)
    a = vlmfit.render_view(scene, rec, scene.camera, indirect_only=True).indirect
    b = vlmfit.render_view(scene, vlm, scene.camera, indirect_only=True,
                           model="shadowed").indirect
    c = vlmfit.render_view(scene, vlm, scene.camera, indirect_only=True).indirect  # seed
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c, rtol=1e-3)


def test_render_command_shades_with_the_files_model(tmp_path, capsys):
    """A file fitted under `seed` renders under `seed` by default (not render's old
    default, `shadowed`); `--model` overrides it with a note."""
    scene = vlmfit.load_scene("cornell", width=20, height=20)
    view = tmp_path / "view.json"
    vlmfit.save_views([vlmfit.scene_view(scene)], str(view))
    path = str(tmp_path / "seed.ply")
    vlmfit.save_vlm(vlmfit.cornell_vlm(scene).with_model(vlmfit.SEED_MODEL), path)
    out = str(tmp_path / "a.exr")
    assert main(["render", "--vlm", path, "--view", str(view), "--out", out,
                 "--indirect-only"]) == 0
    said = capsys.readouterr().out
    assert "shading model seed (recorded in" in said and "seed model" in said
    img = vlmfit.read_image(out)
    seed = vlmfit.render_view(scene, vlmfit.cornell_vlm(scene), scene.camera,
                              indirect_only=True, model="seed").indirect
    shadowed = vlmfit.render_view(scene, vlmfit.cornell_vlm(scene), scene.camera,
                                  indirect_only=True, model="shadowed").indirect
    np.testing.assert_allclose(img, seed, rtol=1e-5, atol=1e-7)
    assert not np.allclose(img, shadowed, rtol=1e-2)
    out2 = str(tmp_path / "b.exr")
    assert main(["render", "--vlm", path, "--view", str(view), "--out", out2,
                 "--indirect-only", "--model", "shadowed"]) == 0
    said = capsys.readouterr().out
    assert "--model shadowed differs from the model" in said and "(seed)" in said
    np.testing.assert_allclose(vlmfit.read_image(out2), shadowed, rtol=1e-5, atol=1e-7)


def test_a_file_without_a_model_says_which_default_it_gets(tmp_path, capsys):
    scene = vlmfit.load_scene("cornell", width=8, height=8)
    view = tmp_path / "view.json"
    vlmfit.save_views([vlmfit.scene_view(scene)], str(view))
    path = str(tmp_path / "old.ply")
    vlmfit.save_vlm(vlmfit.cornell_vlm(scene), path)
    assert main(["render", "--vlm", path, "--view", str(view), "--out",
                 str(tmp_path / "a.exr"), "--indirect-only"]) == 0
    assert "records no shading model; using the default shadowed" in capsys.readouterr().out


def test_fit_and_edit_write_the_model_they_used(tmp_path, capsys):
    size = 10
    train, _ = optim.cornell_views(size)
    views = str(tmp_path / "views.json")
    vlmfit.save_views(train[:1], views)
    scene = vlmfit.load_scene("cornell", width=size, height=size)
    start = str(tmp_path / "start.ply")
    vlmfit.save_vlm(vlmfit.cornell_vlm(scene).with_model(vlmfit.SEED_MODEL), start)
    out = tmp_path / "fit"
    assert main(["fit", "--vlm", start, "--views", views, "--colors-only", "--steps", "1",
                 "--pixels", "16", "--spp", "4", "--out", str(out)]) == 0
    assert "fit: shading model seed (recorded in" in capsys.readouterr().out
    for name in ("vlm.ply", "start.ply"):
        assert vlmfit.load_vlm(str(out / name)).model == vlmfit.SEED_MODEL, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["model"] == vlmfit.SEED_MODEL.to_dict()
    edited = str(tmp_path / "edited.glb")
    assert main(["edit", "--vlm", str(out / "vlm.ply"), "--object", "red_wall", "--gain", "2",
                 "--out", edited]) == 0
    assert vlmfit.load_vlm(edited).model == vlmfit.SEED_MODEL
    assert main(["edit", "--vlm", edited, "--model", "shadowed", "--out", edited]) == 0
    assert "differs from the model" in capsys.readouterr().out
    assert vlmfit.load_vlm(edited).model == vlmfit.SHADOWED_MODEL


def test_fit_problem_defaults_to_the_start_vlms_model(small):
    scene, vlm = small
    train, _ = optim.cornell_views(16)
    param = optim.Parameterisation(vlm.with_model(vlmfit.REAL_SCENE_MODEL), positions="frozen")
    ref = vlmfit.render_view(scene, vlm, train[0].camera, train[0].lights,
                             indirect_only=True).indirect
    prob = optim.FitProblem(scene, param, [optim.TrainingView(train[0].camera,
                                                              train[0].lights, ref)],
                            pixels_per_view=16)
    assert prob.model == vlmfit.REAL_SCENE_MODEL
