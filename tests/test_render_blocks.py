"""Renders in blocks (vlmfit._shading.render_memory): a render cut into blocks of receivers x faces
(phase 2 and its indirect shadows) and of faces (phase 1) equals the whole one, under
every shading model, with and without a grid; a render that cannot be cut to fit the
budget is refused before any work."""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

import app
import vlmfit
from vlmfit import VlmfitError
from vlmfit._shading.render_memory import (
    RENDER_MEMORY_CAP,
    face_slice,
    plan_blocks,
    render_memory_budget,
)

MODELS = ("seed", "shadowed", "real", "large")
# chunked against whole: max |difference| over the whole image's max (the goal is 1e-6;
# measured on the Cornell box: 0 to 2.2e-8, on the reduced Sponza: see below)
TOL = 1e-6
SMALL = 64 << 10  # a budget that splits the Cornell box's 60 faces and 1,024 pixels


def _rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))


@pytest.fixture(scope="module")
def cornell():
    scene = vlmfit.load_scene("cornell")
    vlm = vlmfit.cornell_vlm(scene)
    cam = scene.camera
    cam = vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, 32, 32)
    grid = vlmfit.build_grid(vlm, resolution=(4, 4, 4), capacity=16, bounds=scene.bounds)
    return scene, vlm, cam, grid


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("with_grid", [False, True])
def test_blocked_render_equals_whole_on_cornell(cornell, model, with_grid):
    scene, vlm, cam, grid = cornell
    g = grid if with_grid else None
    whole = vlmfit.render_view(scene, vlm, cam, model=model, grid=g)
    assert whole.blocks.count == 1
    for budget in (SMALL, 1 << 20):
        part = vlmfit.render_view(scene, vlm, cam, model=model, grid=g, budget=budget)
        b = part.blocks
        assert b.row_blocks > 1, b
        if not with_grid and model != "large" and budget == SMALL:
            assert b.column_blocks > 1, b  # faces split too
        if model == "large" or with_grid:
            assert b.columns == b.width  # a receiver's pairs stay together
        assert _rel(part.combined, whole.combined) <= TOL
        assert _rel(part.indirect, whole.indirect) <= TOL
        np.testing.assert_allclose(part.radiance, whole.radiance, rtol=1e-6, atol=0)


@pytest.mark.parametrize("model", ["shadowed", "large"])
def test_blocked_render_over_a_mesh_equals_whole(cornell, model):
    scene, vlm, cam, grid = cornell
    mesh = vlmfit.receiver_mesh()
    whole = vlmfit.render_view(scene, vlm, cam, model=model, indirect_only=True)
    for g in (None, grid):
        ref = whole if g is None else vlmfit.render_view(scene, vlm, cam, model=model,
                                                         indirect_only=True, grid=g)
        part = vlmfit.render_view(scene, vlm, cam, model=model, indirect_only=True, grid=g,
                                  mesh=mesh, budget=SMALL)
        assert part.blocks.count > 1
        assert _rel(part.indirect, ref.indirect) <= TOL


@pytest.mark.parametrize("quadrature, spacing", [(1, None), (2, None), (1, 0.5)])
def test_phase1_in_blocks_of_faces_equals_whole(cornell, quadrature, spacing):
    scene, vlm, _, _ = cornell
    model = vlmfit.ShadingModel(quadrature=quadrature, phase1_spacing=spacing)
    orders = model.phase1_orders(vlm.triangles)
    lights = tuple(scene.lights)
    vis = vlmfit.internal.vlm_light_visibility(scene, vlm, lights, quadrature=quadrature,
                                               orders=orders, face_block=vlm.num_faces)
    vis7 = vlmfit.internal.vlm_light_visibility(scene, vlm, lights, quadrature=quadrature,
                                       orders=orders, face_block=7)
    np.testing.assert_array_equal(vis7, vis)
    rad = vlmfit.vlm_face_radiance(scene, vlm, lights, True, quadrature, orders,
                                   face_block=vlm.num_faces)
    rad7 = vlmfit.vlm_face_radiance(scene, vlm, lights, True, quadrature, orders, face_block=7)
    np.testing.assert_allclose(np.asarray(rad7), np.asarray(rad), rtol=1e-6, atol=0)


def test_occlusion_over_a_face_range_is_those_columns(cornell):
    scene, vlm, cam, _ = cornell
    gb = vlmfit.render_gbuffer(scene, cam)
    p, n, _, _ = gb.covered()
    p, n = p[::7], n[::7]
    for kw in ({"quadrature": 2}, {"orders": np.full(vlm.num_faces, 2),
                                   "weighting": "form_factor", "slack": 0.01}):
        whole = vlmfit.vlm_occlusion(scene, vlm, p, n, **kw)
        samples = vlmfit.internal.occlusion_samples(scene, vlm, **kw)
        cols = vlmfit.vlm_occlusion(scene, vlm, p, n, face_range=(13, 41), samples=samples,
                                    ray_budget=500, **kw)
        np.testing.assert_array_equal(cols, whole[:, 13:41])
    with pytest.raises(VlmfitError, match="face_range"):
        vlmfit.vlm_occlusion(scene, vlm, p, n, keep=0.9, face_range=(0, 5))


def test_face_slice_keeps_the_faces(cornell):
    _, vlm, _, _ = cornell
    sub = face_slice(vlm, 5, 12)
    np.testing.assert_array_equal(np.asarray(sub.triangles), np.asarray(vlm.triangles)[5:12])
    np.testing.assert_array_equal(np.asarray(sub.ids), np.asarray(vlm.ids)[5:12])


def test_plan_splits_faces_only_when_rows_do_not_fit():
    b = plan_blocks(5000, 2000, budget=1 << 30)
    assert b.count == 1 and b.columns == 2000
    b = plan_blocks(5000, 400_000, budget=1 << 30)
    assert b.columns == 400_000 and b.row_blocks > 1
    assert b.rows * b.columns * 16 <= 1 << 29
    b = plan_blocks(5107, 597_570, budget=1 << 30)  # the dense Sponza VLM at 96 x 54
    assert (b.column_blocks, b.columns, b.rows, b.row_blocks) == (2, 298_785, 112, 46)
    for n, t, budget in ((5000, 600_000, 1 << 24), (100, 1000, 1 << 12), (7, 50, 1 << 10)):
        b = plan_blocks(n, t, budget=budget)
        assert b.rows * b.columns * 16 <= budget // 2
        assert b.rows >= min(n, 64) // 2  # faces split before receivers get few
        r1, c1 = b.row_ranges()[-1][1], b.column_ranges()[-1][1]
        assert r1 == n and c1 == t
        # equal blocks: padding the last to the others' size adds less than one row
        # (face) per block
        assert b.row_blocks * b.rows - n < b.row_blocks
        assert b.column_blocks * b.columns - t < b.column_blocks
    b = plan_blocks(5000, 600_000, capacity=32, budget=1 << 20)
    assert b.columns == b.width == 32 and b.row_ranges()[-1][1] == 5000


def test_refused_before_any_work_when_one_row_does_not_fit(cornell, monkeypatch):
    scene, vlm, cam, grid = cornell

    def no_work(*a, **k):
        raise AssertionError("the render started")

    monkeypatch.setattr("vlmfit._shading.render.render_gbuffer", no_work)
    for model, g in (("seed", grid), ("large", None)):
        with pytest.raises(VlmfitError, match="cannot be cut small enough") as e:
            vlmfit.render_view(scene, vlm, cam, model=model, grid=g, budget=1000)
        assert "\n" not in str(e.value)
    with pytest.raises(VlmfitError, match="VLMFIT_RENDER_MEMORY"):
        vlmfit.render_blocks(vlm, cam, "large", budget=1000)
    with pytest.raises(VlmfitError, match="16 grid slots"):  # before the grid is built
        vlmfit.render_blocks(vlm, cam, "seed", capacity=16, budget=1000)
    # the seed's dense render splits down to single pairs: a small budget still renders
    assert vlmfit.render_blocks(vlm, cam, "seed", budget=1000).count > 1


def test_budget_from_the_environment(monkeypatch):
    monkeypatch.setenv("VLMFIT_RENDER_MEMORY", "3M")
    assert render_memory_budget() == 3 << 20
    monkeypatch.setenv("VLMFIT_RENDER_MEMORY", "lots")
    with pytest.raises(VlmfitError, match="VLMFIT_RENDER_MEMORY"):
        render_memory_budget()
    monkeypatch.delenv("VLMFIT_RENDER_MEMORY")
    monkeypatch.setenv("VLMFIT_MEMORY_LIMIT", "1G")
    assert render_memory_budget() == (1 << 30) // 4
    monkeypatch.delenv("VLMFIT_MEMORY_LIMIT")
    assert 0 < render_memory_budget() <= RENDER_MEMORY_CAP


def test_evaluation_in_blocks_equals_whole_and_is_checked_first(cornell, monkeypatch):
    import optim

    scene, vlm, cam, _ = cornell
    views = [vlmfit.View(cam, tuple(scene.lights))] * 2
    refs = [np.ones((32, 32, 3), np.float32)] * 2
    rows, imgs = optim.evaluate_vlm(scene, vlm, views, refs, model="shadowed")
    monkeypatch.setenv("VLMFIT_RENDER_MEMORY", str(SMALL))
    rows2, imgs2 = optim.evaluate_vlm(scene, vlm, views, refs, model="shadowed")
    for a, b in zip(imgs2, imgs):
        assert _rel(a, b) <= TOL
    assert abs(rows2[0]["rel_l2"] - rows[0]["rel_l2"]) < 1e-6
    monkeypatch.setenv("VLMFIT_RENDER_MEMORY", "1000")
    monkeypatch.setattr("vlmfit._shading.render.render_gbuffer", lambda *a, **k: 1 / 0)
    with pytest.raises(VlmfitError, match="cannot be cut small enough"):
        optim.evaluate_vlm(scene, vlm, views, refs, model="large")
    # `vlmfit evaluate`'s workflow checks before rendering its references
    monkeypatch.setattr("app._workflows.render_references", lambda *a, **k: 1 / 0)
    with pytest.raises(VlmfitError, match="cannot be cut small enough"):
        app.run_evaluate(scene, vlm, views, spp=4, model="large")


SPONZA = vlmfit.scene_path("sponza-dabrovic", "sponza.obj")


@pytest.fixture(scope="module")
def sponza_reduced():
    """Sponza seen from the held-out view at 24 x 14, a VLM of every 12th scene face
    (split to 2 m): a real scene small enough to render many times."""
    if not os.path.isfile(SPONZA):
        pytest.skip(f"Sponza is missing ({SPONZA})")
    scene = vlmfit.load_scene(SPONZA)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    view = vlmfit.load_views(os.path.join(root, "experiments/views/sponza_heldout.json"))[0]
    cam = view.camera
    cam = vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, 24, 14)
    mask = np.arange(scene.num_triangles) % 12 == 0
    vlm = vlmfit.vlm_from_scene(scene, max_edge=2.0, mask=mask, offset=0.01)
    return scene, vlm, vlmfit.View(cam, tuple(view.lights))


@pytest.mark.parametrize("model", ["real", "large"])
def test_blocked_render_equals_whole_on_reduced_sponza(sponza_reduced, model):
    scene, vlm, view = sponza_reduced
    gb = vlmfit.render_gbuffer(scene, view.camera)
    whole = vlmfit.render_view(scene, vlm, view.camera, view.lights, model=model, gbuffer=gb)
    assert whole.blocks.count == 1
    budget = 1 << 20 if model == "real" else 1 << 22
    part = vlmfit.render_view(scene, vlm, view.camera, view.lights, model=model, gbuffer=gb,
                              budget=budget)
    assert part.blocks.count > 1, part.blocks
    if model == "real":
        assert part.blocks.column_blocks > 1
    assert _rel(part.combined, whole.combined) <= TOL
    assert _rel(part.indirect, whole.indirect) <= TOL


@pytest.mark.slow
def test_a_large_render_stays_within_its_memory_bound(tmp_path):
    """A dense Cornell VLM (13,640 faces: every face split to 2.5 cm) at 128 x 128 with the
    real-scene model's indirect shadows: 223 M receiver-face pairs, whose occlusion matrix
    alone is 0.8 GiB (held three times over before blocks: 2.71 GiB peak resident).
    Rendered in a child process with a 256 MiB budget, its peak resident memory
    (`RUSAGE_CHILDREN`) stays under 1 GiB (measured: 0.56 GiB in 25 blocks; 0.89 GiB in 7
    under the default 1 GiB budget)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sys.path.insert(0, root)
    from experiments.bench.render_memory import measure

    scene = vlmfit.load_scene("cornell")
    vlm = vlmfit.vlm_from_scene(scene, max_edge=0.025)
    path = vlmfit.save_vlm(vlm, str(tmp_path / "dense.ply"))
    rep = measure(["--scene", "cornell", "--vlm", path, "--size", "128", "128",
                   "--model", "real"], root=root, budget=256 << 20)
    assert rep["rc"] == 0, rep
    assert rep["blocks"] > 1
    assert rep["peak_bytes"] < 2**30, rep
