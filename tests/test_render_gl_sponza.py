"""The GL renderer on Sponza (66,450 triangles) and Sibenik (75,284) against the JAX model:
exact indirect shadows through the scene BVH for the shadowed and real models, with a
candidate grid, and for the large model on 2,000-face VLMs, dense and with a grid, at
96 x 54. Skipped without the scenes (`VLMFIT_SCENES`)."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit

from ._gl_helpers import padded_bounds
from ._parity import assert_parity, rel_l2
from .conftest import scene_path

pytestmark = [pytest.mark.gl, pytest.mark.slow]  # about 40 s (Sponza, JAX compiles)

W, H = 96, 54
# G-buffer points farther apart than this (metres) are different receivers (the
# rasteriser and the ray caster picked different triangles at a crease), not a shading
# difference: one pixel of the 5,184 here, 0.4 mm apart
SAME_RECEIVER = 1e-5


def same_receiver(gl_gbuffer, gbuffer, h, w):
    """`(H, W)` bool: pixels whose GL and ray-cast G-buffers hold the same receiver: the
    same point (to `SAME_RECEIVER` metres), normal and albedo. A pixel centre on the edge
    between two faces (a column's facets) can meet one face in the rasteriser and the
    other in embree: the same point with another normal, so other light."""
    pos = np.abs(gl_gbuffer["position"] - gbuffer.position.reshape(h, w, 3)).max(-1)
    n_gl, n = gl_gbuffer["normal"], gbuffer.normal.reshape(h, w, 3)
    empty = (np.abs(n_gl).max(-1) == 0) & (np.abs(n).max(-1) == 0)  # no surface in either
    nrm = (np.sum(n_gl * n, -1) > 1 - 1e-4) | empty
    alb = np.abs(gl_gbuffer["albedo"] - gbuffer.albedo.reshape(h, w, 3)).max(-1)
    return (pos <= SAME_RECEIVER) & nrm & (alb <= 1e-6)
# the goal is 2e-3; measured (llvmpipe): 3.0e-6 interior, 8.8e-6 / 9.5e-6 with edges
TOL = 1e-4


# the goal for every pixel whose receiver agrees, edges included (README)
GOAL = 2e-3


def _sponza(footprints):
    import optim
    from experiments.scenes import large_views

    scene = vlmfit.load_scene(scene_path("sponza-dabrovic", "sponza.obj"), width=W, height=H)
    train, _, _ = large_views("sponza", scene, 32, 18)
    vlm = optim.generate_vlm(scene, train, 500, footprints=footprints, progress=False)
    grid = vlmfit.build_grid(vlm, resolution=(8, 8, 8), capacity=32, range=8.0,
                             bounds=padded_bounds(scene))
    cam = train[0].camera
    view = vlmfit.View(vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, W, H),
                       train[0].lights)
    return scene, vlm, grid, view


@pytest.fixture(scope="module")
def sponza_setup():
    """Sponza at 96 x 54 from inside the atrium, a generated 500-face VLM (per-object
    decimation: `footprints="geometry"`) and an 8^3 grid of 32 candidates (every cell
    overflows: the candidates are the grid's)."""
    return _sponza("geometry")


@pytest.fixture(scope="module")
def sponza_radiance_setup():
    """The same with generation's default radiance footprints (planar cluster faces that
    can cross the receivers' horizons)."""
    return _sponza("radiance")


@pytest.fixture(scope="module")
def sibenik_setup():
    """Sibenik at 96 x 54 (the held-out view 0 of `experiments.scenes.SCENES`), a
    500-face VLM generated from its views 1 and 2, and an 8^3 grid of 32 candidates."""
    import optim
    from experiments.scenes import SCENES, make_views

    entry = SCENES["sibenik"]
    scene = vlmfit.load_scene(scene_path(*entry.parts), scale=entry.scale)
    views = make_views(scene, entry.cameras, W, H)
    vlm = optim.generate_vlm(scene, views[1:3], 500, progress=False)
    grid = vlmfit.build_grid(vlm, resolution=(8, 8, 8), capacity=32, range=8.0,
                             bounds=padded_bounds(scene))
    return scene, vlm, grid, views[0]


@pytest.mark.parametrize("model", ["shadowed", "real"])
def test_sponza_exact_shadows_parity_with_grid(ctx, sponza_setup, parity_out, model):
    """GL (exact rays through the BVH, the JAX model's phase 1 uploaded) vs
    `render_view(grid=...)`: relative L2 within `TOL` over interior pixels whose
    G-buffer points agree and over every pixel whose point agrees; far from the seed
    model's image (the shadows matter)."""
    _check_parity(ctx, "sponza", sponza_setup, parity_out, model)


@pytest.mark.parametrize("model", ["shadowed", "real"])
def test_sponza_radiance_footprints_parity_with_grid(ctx, sponza_radiance_setup, parity_out,
                                                     model):
    """The same with the default footprints: interior pixels to `TOL`; every pixel whose
    receiver agrees to the goal (measured, shadowed model: 4.1e-6 interior, 1.2e-3 with the
    edges; real model 3.9e-6 / 5.2e-6. The shadowed model excludes VLM faces by the
    receiver's object id, and at a crease the two renderers can pick triangles of
    different objects at the same point; the real model excludes by visibility)."""
    _check_parity(ctx, "sponza", sponza_radiance_setup, parity_out, model, edges_tol=GOAL)


@pytest.mark.parametrize("model", ["shadowed", "real"])
def test_sibenik_exact_shadows_parity_with_grid(ctx, sibenik_setup, parity_out, model):
    """The same on another scene and view."""
    _check_parity(ctx, "sibenik", sibenik_setup, parity_out, model)


def _check_parity(ctx, key, setup, parity_out, model, edges_tol=TOL):
    from render import Renderer

    scene, vlm, grid, view = setup
    m = vlmfit.shading_model(model)
    ref = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                             indirect_only=True, model=m)
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model=m) as r:
        assert r.vlm_shadow_method == "exact"
        r.set_vlm(vlm, grid=grid, radiance=ref.radiance)
        r.render(indirect_only=True, timings=True)
        assert "vlm_shadows" not in r.timings and r.vlm_shadow_bytes == 0
        img = r.read("indirect")
        gb = r.read_gbuffer()
        r.set_model("seed")
        r.set_radiance(ref.radiance)
        r.render(indirect_only=True)
        seed = r.read("indirect")
    same = same_receiver(gb, ref.gbuffer, H, W)
    keep = ~ref.gbuffer.edge_mask().reshape(H, W) & same
    assert keep.mean() > 0.4 and same.mean() > 0.99
    l2, l2_all = rel_l2(img, ref.indirect, keep), rel_l2(img, ref.indirect, same)
    print(f"{key} {m.name} (exact, grid): rel L2 {l2:.2e} over {keep.sum()} interior pixels, "
          f"{l2_all:.2e} over all {same.sum()} with the same receiver")
    assert_parity(parity_out, f"{key}_{m.name}", img, ref.indirect, keep,
                  rel_l2=(l2, TOL), rel_l2_edges_too=(l2_all, edges_tol))
    assert rel_l2(seed, ref.indirect, keep) > 0.05


def test_render_command_takes_a_sponza_vlm_with_its_grid(sponza_setup, tmp_path):
    """`vlmfit render --backend gl --model real --grid ...` on Sponza with a VLM file
    writes the image the jax backend writes (same grid options), to the parity above."""
    from app.cli import main

    scene, vlm, _, view = sponza_setup
    from vlmfit._reference.images import read_image

    vlm_path = vlmfit.save_vlm(vlm, str(tmp_path / "sponza.ply"))
    small = vlmfit.View(vlmfit.Camera(view.camera.eye, view.camera.target, view.camera.up,
                                      view.camera.fov_y, 48, 27), view.lights)
    views_path = vlmfit.save_views([small], str(tmp_path / "view.json"))
    imgs = {}
    for backend in ("gl", "jax"):
        out = str(tmp_path / f"{backend}.exr")
        assert main(["render", "--scene", scene.source, "--vlm", vlm_path, "--view",
                     views_path, "--out", out, "--backend", backend, "--model", "real",
                     "--indirect-only", "--grid", "8", "8", "8", "--capacity", "32",
                     "--range", "8"]) == 0
        imgs[backend] = read_image(out)
    keep = ~vlmfit.render_gbuffer(scene, small.camera).edge_mask()
    assert imgs["jax"][keep].max() > 0
    assert rel_l2(imgs["gl"], imgs["jax"], keep) <= TOL


# the goal for the large model's interior pixels; measured (llvmpipe, 96 x 54, these
# start VLMs): Sponza 2.7e-5 dense / 5.2e-6 grid, Sibenik 2.7e-5 / 7.3e-6 (the largest
# pixel error 2.1e-4 of the image's maximum); loops at most 11,109 of 65,535
LARGE_GOAL = 2e-3


@pytest.fixture(scope="module", params=["sponza", "sibenik"])
def large_setup(request):
    """A real level as `vlmfit generate` fits it: the scene loaded as the command loads
    it, a 2,000-face start VLM generated from the training views
    (`experiments/views/{key}_train.json`; the start VLM, not the fitted one: parity does
    not need a fit) and the held-out view's camera at 96 x 54 with its light."""
    import optim
    from experiments.scenes import SCENES

    key = request.param
    scene = vlmfit.load_scene(scene_path(*SCENES[key].parts))
    train = SCENES[key].load_views("train")
    held = SCENES[key].load_views("heldout")[0]
    vlm = optim.generate_vlm(scene, train, 2000, progress=False)
    cam = held.camera
    view = vlmfit.View(vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, W, H),
                       held.lights)
    return key, scene, vlm, view


@pytest.mark.parametrize("mode", ["dense", "grid"])
def test_large_model_parity_on_real_levels(ctx, large_setup, parity_out, mode):
    """The large model (`vlmfit.LARGE_FACE_MODEL`, what `vlmfit generate` fits real
    levels with) in GL vs `render_view`, indirect only: every face pair (dense, as the fit
    casts them) and an 8^3 grid of 64 candidates; relative L2 over interior pixels whose
    G-buffer points agree within `LARGE_GOAL`; the passes within llvmpipe's loop budget;
    far from the real model's image."""
    from render import Renderer

    key, scene, vlm, view = large_setup
    model = vlmfit.LARGE_FACE_MODEL
    grid = None if mode == "dense" else vlmfit.build_grid(
        vlm, resolution=(8, 8, 8), capacity=64, range=8.0, bounds=padded_bounds(scene))
    ref = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                             indirect_only=True, model=model)
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model=model) as r:
        r._count_loops = True
        r.set_vlm(vlm, grid=grid, radiance=ref.radiance)
        r.render(indirect_only=True)
        loops = r._loop_counts()
        img = r.read("indirect")
        gb = r.read_gbuffer()
    real = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                              gbuffer=ref.gbuffer, indirect_only=True, model="real")
    same = same_receiver(gb, ref.gbuffer, H, W)
    keep = ~ref.gbuffer.edge_mask().reshape(H, W) & same
    assert keep.mean() > 0.4 and same.mean() > 0.99
    l2 = rel_l2(img, ref.indirect, keep)
    err = np.abs(img - ref.indirect).max(-1)[keep] / np.abs(ref.indirect[keep]).max()
    print(f"{key} large ({mode}): rel L2 {l2:.2e}, max {err.max():.2e} (of the image's "
          f"maximum) over {keep.sum()} interior pixels; loops {loops}")
    assert max(loops.values()) < 30_000, loops
    assert_parity(parity_out, f"{key}_large_{mode}", img, ref.indirect, keep,
                  rel_l2=(l2, LARGE_GOAL))
    assert rel_l2(real.indirect, ref.indirect, keep) > 10 * LARGE_GOAL
