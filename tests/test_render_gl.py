"""The moderngl renderer against the JAX model (independent truth: ray-cast G-buffer,
jnp form factors, embree shadow rays).

Parity is measured as relative L2 `|gl - jax| / |jax|` over pixels away from object
edges (`GBuffer.edge_mask`: both renderers sample pixel centres, but rasterisation and
ray casting may pick different faces right at an edge). Direct light uses shadow maps
in GL and shadow rays in JAX: they agree only away from shadow boundaries, so that test
masks pixels within 2 pixels of a change of ray-traced visibility and uses a looser
tolerance.

Every GL-vs-JAX comparison goes through `assert_parity` (tests/_parity.py): on failure
it writes the GL image, the JAX image and their difference (EXR, and PNG at the
reference's exposure) into the test's `parity_out` folder (`$VLMFIT_TEST_OUT/<test>` if
set, else pytest's `tmp_path`) and names the folder in the assertion message.
"""

from __future__ import annotations

import os
import resource

import numpy as np
import pytest

import vlmfit

from ._gl_helpers import assert_phase1_parity, count_objects, padded_bounds, released
from ._parity import allclose_excess, assert_parity, rel_l2
from .conftest import GL_SIZE

pytestmark = pytest.mark.gl


def test_parity_failure_writes_images(tmp_path):
    """The helper itself: a failing check writes the three images and names them."""
    ref = np.ones((4, 5, 3), np.float32)
    gl = ref.copy()
    gl[1, 2] = (2.0, np.nan, 1.0)
    assert_parity(str(tmp_path / "pass"), "same", ref, ref, l2=(0.0, 0.0))
    assert not (tmp_path / "pass").exists()
    out = str(tmp_path / "fail")
    with pytest.raises(AssertionError, match=r"broken: l2 nan > 0\.1.* in .*fail") as exc:
        assert_parity(out, "broken", gl, ref, np.ones((4, 5), bool),
                      l2=(rel_l2(gl, ref, np.ones((4, 5), bool)), 0.1), within=(0.0, 1.0))
    assert "within" not in str(exc.value)  # only the failed checks are named
    for label in ("gl", "jax", "error"):
        for ext in ("exr", "png"):
            assert os.path.isfile(os.path.join(out, f"broken_{label}.{ext}"))
    err = vlmfit.read_image(os.path.join(out, "broken_error.exr"))
    assert err[1, 2, 0] == 1.0 and err[1, 2, 1] > 1e38 and err[0, 0].max() == 0.0


def test_context_error_names_what_to_install():
    from render import create_context

    with pytest.raises(vlmfit.VlmfitError, match="apt-get install"):
        create_context(backend="no-such-backend")


def test_include_preprocessor_expands_once():
    from render import _shaders

    src = _shaders.source("lighting.glsl", "FRAGMENT_SHADER")
    assert src.count("float vlm_form_factor(") == 1
    assert "#include" not in src
    assert src.startswith("#version 430")
    for name in ("lighting.glsl", "display.glsl"):  # one full-screen vertex shader
        vert = _shaders.source(name, "VERTEX_SHADER")
        assert vert.count("gl_VertexID << 1") == 1 and "#include" not in vert


def test_form_factor_kernel_matches_jax(ctx, rng, parity_out):
    """form_factor.glsl in a compute shader vs vlmfit.internal.form_factor_pairs."""
    from render import _shaders

    n = 4096
    p = rng.normal(size=(n, 3)).astype(np.float32)
    nrm = rng.normal(size=(n, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    tri = rng.normal(size=(n, 3, 3)).astype(np.float32)
    tri[:64, 2] = tri[:64, 1]  # zero-area faces
    p[64:128] = tri[64:128, 0]  # receivers on a vertex
    p[128:192] = tri[128:192].mean(1) + 1e-3 * rng.normal(size=(64, 3))  # near the plane
    data = np.zeros((n, 5, 4), np.float32)
    data[:, 0, :3], data[:, 1, :3], data[:, 2:, :3] = p, nrm, tri
    src = """#version 430
layout(local_size_x = 64) in;
#include "form_factor.glsl"
layout(std430, binding = 0) readonly buffer In { vec4 d[]; };
layout(std430, binding = 1) writeonly buffer Out { float o[]; };
void main() {
    uint i = gl_GlobalInvocationID.x;
    o[i] = vlm_form_factor(d[5 * i].xyz, d[5 * i + 1].xyz, d[5 * i + 2].xyz,
                           d[5 * i + 3].xyz, d[5 * i + 4].xyz);
}"""
    src = src.replace('#include "form_factor.glsl"', _shaders.preprocess("form_factor.glsl"))
    prog = ctx.compute_shader(src)
    b_in, b_out = ctx.buffer(data.tobytes()), ctx.buffer(reserve=4 * n)
    try:
        b_in.bind_to_storage_buffer(0)
        b_out.bind_to_storage_buffer(1)
        prog.run(n // 64)
        got = np.frombuffer(b_out.read(), np.float32)
    finally:
        for obj in (prog, b_in, b_out):
            obj.release()
    want = np.asarray(vlmfit.internal.form_factor_pairs(p, nrm, tri))
    assert_parity(parity_out, "form_factor", got.reshape(64, 64), want.reshape(64, 64),
                  non_finite=(int((~np.isfinite(got)).sum()), 0),
                  allclose_excess=(allclose_excess(got, want), 2e-6),
                  zero_area=(float(np.abs(got[:64]).max()), 0.0))


def test_gbuffer_matches_ray_cast(ctx, cornell_setup, parity_out):
    from render import Renderer

    scene, vlm, view, res = cornell_setup
    gb = res.gbuffer
    keep = ~gb.edge_mask()
    with Renderer(scene, view.camera, view.lights, ctx=ctx) as r:
        r.set_vlm(vlm, radiance=res.radiance)
        r.render(indirect_only=True)
        g = r.read_gbuffer()
    shape = (GL_SIZE, GL_SIZE, 3)
    ids = gb.ids.reshape(GL_SIZE, GL_SIZE)
    assert_parity(parity_out, "ids", g["ids"].astype(np.float32), ids.astype(np.float32),
                  keep, mismatched=(int((g["ids"] != ids)[keep].sum()), 0))
    for name, tol in (("position", 2e-6), ("normal", 1e-6), ("albedo", 1e-7)):
        want = getattr(gb, name).reshape(shape)
        assert_parity(parity_out, name, g[name], want, keep,
                      allclose_excess=(allclose_excess(g[name][keep], want[keep]), tol))


def test_indirect_parity_dense(ctx, cornell_setup, parity_out):
    from render import render_frame

    scene, vlm, view, res = cornell_setup
    keep = ~res.gbuffer.edge_mask()
    img = render_frame(scene, vlm, view.camera, view.lights, indirect_only=True,
                       radiance=res.radiance, ctx=ctx)
    assert img.shape == (GL_SIZE, GL_SIZE, 3) and img.dtype == np.float32
    assert_parity(parity_out, "indirect", img, res.indirect, keep,
                  rel_l2=(rel_l2(img, res.indirect, keep), 1e-4))


def test_indirect_parity_grid(ctx, cornell_setup, parity_out):
    from render import render_frame

    scene, vlm, view, res = cornell_setup
    grid = vlmfit.build_grid(vlm, resolution=(6, 6, 6), capacity=48, range=4.0,
                             bounds=padded_bounds(scene))
    ref = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                             gbuffer=res.gbuffer, indirect_only=True)
    keep = ~res.gbuffer.edge_mask()
    img = render_frame(scene, vlm, view.camera, view.lights, grid=grid, indirect_only=True,
                       radiance=ref.radiance, ctx=ctx)
    assert_parity(parity_out, "indirect_grid", img, ref.indirect, keep,
                  rel_l2=(rel_l2(img, ref.indirect, keep), 1e-4))
    # and the grid really restricts the sum: a 1-slot grid gives a different image
    small = render_frame(scene, vlm, view.camera, view.lights, grid=grid.truncate(1),
                         indirect_only=True, radiance=ref.radiance, ctx=ctx)
    assert rel_l2(small, ref.indirect, keep) > 1e-2


def test_gpu_phase1_matches_jax(ctx, cornell_setup, parity_out):
    from render import Renderer

    scene, vlm, view, res = cornell_setup
    with Renderer(scene, view.camera, view.lights, ctx=ctx) as r:
        r.set_vlm(vlm)  # phase 1 on the GPU
        r.render(indirect_only=True, shadows=False)
        unshadowed = r.radiance()
        r.render(indirect_only=True, shadows=True)
        shadowed = r.radiance()
    want = np.asarray(vlmfit.vlm_face_radiance(scene, vlm, view.lights, shadows=False))
    assert_phase1_parity(parity_out, unshadowed, shadowed, want, res.radiance, 0.05)


def test_display_wireframe_follows_each_upload(ctx, cornell_setup):
    """The wireframe overlay shows the VLM uploaded last, also when that VLM has the id
    of the one drawn before (a reloaded VLM can take a freed one's place in memory):
    simulated by one object whose vertices change between uploads."""
    from render import Display, Renderer

    scene, vlm, view, res = cornell_setup
    held = vlmfit.VLM(vlm.vertices, vlm.faces, vlm.colors, vlm.ids)
    bound = ctx.fbo if ctx.fbo is not None else ctx.detect_framebuffer(0)
    tex = ctx.texture((GL_SIZE, GL_SIZE), 4, dtype="f4")
    fbo = ctx.framebuffer([tex])
    displays = [Display(ctx), Display(ctx)]

    def wire(display, r):
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        display.draw_wireframe(r, fbo)
        return np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(
            GL_SIZE, GL_SIZE, 4)[..., 3] > 0

    try:
        with Renderer(scene, view.camera, view.lights, ctx=ctx) as r:
            r.set_vlm(held, radiance=res.radiance)
            r.render()
            first = wire(displays[0], r)
            # another VLM at the same id: what an id-keyed cache cannot tell apart
            object.__setattr__(held, "vertices", np.asarray(vlm.vertices) + [0.05, 0, 0])
            r.set_vlm(held, radiance=res.radiance)
            r.render()
            got = wire(displays[0], r)
            want = wire(displays[1], r)  # a fresh cache
    finally:
        bound.use()  # not our framebuffer, which is released now
        for obj in displays + [fbo, tex]:
            obj.release()
    assert first.sum() > 50 and (want != first).any()
    np.testing.assert_array_equal(got, want)


def _shadow_boundary(scene, gb, lights, radius=2):
    """`(H, W)` bool: pixels within `radius` of a change of any light's visibility."""
    vis = np.ones((len(gb.coverage), len(lights)), np.float32)
    p, n, _, _ = gb.covered()
    vis[gb.coverage] = vlmfit.light_visibility(scene, p, n, lights)
    vis = vis.reshape(gb.height, gb.width, -1)
    out = np.zeros((gb.height, gb.width), bool)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            sh = np.roll(np.roll(vis, dy, 0), dx, 1)
            out |= np.any(sh != vis, axis=-1)
    return out


def test_direct_parity_all_light_types(ctx, cornell_setup, parity_out):
    """Point, spot and directional lights: exact without shadows; with shadow maps,
    relative L2 <= 2e-3 away from shadow boundaries (shadow rays vs shadow maps)."""
    from render import Renderer

    scene, vlm, view, _ = cornell_setup
    # the box spans [0, 0.556] x [0, 0.549] x [0, 0.559] m, open towards -z
    lights = (
        vlmfit.PointLight((0.15, 0.45, 0.2), (0.06, 0.05, 0.04)),
        vlmfit.SpotLight((0.4, 0.5, 0.1), (-0.3, -1.0, 0.4), (0.2, 0.2, 0.15),
                         np.radians(15), np.radians(35)),
        vlmfit.DirectionalLight((0.3, -0.4, 1.0), (0.5, 0.6, 0.7)),
        # wider than 75 degrees: a cube of 6 shadow tiles, like a point light
        vlmfit.SpotLight((0.45, 0.3, 0.45), (-1.0, -0.2, -0.6), (0.05, 0.06, 0.08),
                         np.radians(60), np.radians(85)),
    )
    gb = vlmfit.render_gbuffer(scene, view.camera)
    keep = ~gb.edge_mask()
    with Renderer(scene, view.camera, lights, ctx=ctx) as r:
        r.set_vlm(vlm)
        r.render(shadows=False)
        free = r.read("direct")
        r.render(shadows=True)
        shadowed = r.read("direct")
    ref_free = vlmfit.render_view(scene, vlm, view.camera, lights, shadows=False, gbuffer=gb)
    assert_parity(parity_out, "direct_unshadowed", free, ref_free.direct, keep,
                  rel_l2=(rel_l2(free, ref_free.direct, keep), 1e-5))
    ref = vlmfit.render_view(scene, vlm, view.camera, lights, shadows=True, gbuffer=gb)
    for k in range(len(lights)):  # every light lights something
        e = vlmfit.internal.light_irradiance(lights[k], gb.position, gb.normal)
        assert float(np.asarray(e).max()) > 0
    interior = keep & ~_shadow_boundary(scene, gb, lights)
    assert interior.mean() > 0.3
    err = rel_l2(shadowed, ref.direct, interior)
    print(f"direct with shadow maps: rel L2 {err:.2e} on {interior.mean():.0%} of pixels")
    assert_parity(parity_out, "direct_shadowed", shadowed, ref.direct, interior,
                  rel_l2=(err, 2e-3))


def test_no_lights_and_light_updates(ctx, cornell_setup):
    """No real lights: black; then lights set on the same renderer match a fresh one."""
    from render import Renderer, render_frame

    scene, vlm, view, res = cornell_setup
    with Renderer(scene, view.camera, (), ctx=ctx) as r:
        r.set_vlm(vlm)
        r.render()
        assert np.all(r.read() == 0.0)
        r.set_lights(view.lights)
        r.render()
        again = r.read()
    fresh = render_frame(scene, vlm, view.camera, view.lights, ctx=ctx)
    np.testing.assert_array_equal(again, fresh)


def test_cli_backends_agree(tmp_path, cornell_setup, parity_out, capsys):
    """`vlmfit render --backend gl` vs `--backend jax`, indirect only, dense and grid."""
    from app.cli import main

    scene, _, view, _ = cornell_setup
    cam = vlmfit.Camera(view.camera.eye, view.camera.target, view.camera.up,
                        view.camera.fov_y, 48, 40)
    view_path = str(tmp_path / "view.json")
    vlmfit.save_views([vlmfit.View(cam, view.lights)], view_path)
    keep = ~vlmfit.render_gbuffer(scene, cam).edge_mask()
    runs = ((["--model", "seed"], 1e-4),
            (["--model", "seed", "--grid", "4", "4", "4", "--capacity", "40"], 1e-4),
            ([], 1e-4),  # the default, shadowed: exact rays in a small scene ("auto")
            (["--model", "real"], 1e-4),  # phase 1 by face size, no id test
            (["--model", "real", "--grid", "4", "4", "4", "--capacity", "40"], 1e-4),
            (["--vlm-shadows", "hemicube"], 1e-2),  # hemicubes vs shadow rays (5)
            (["--model", "real", "--vlm-shadows", "hemicube"], 1e-2))
    gl = {}
    for k, (extra, tol) in enumerate(runs):
        imgs = {}
        for backend in ("gl", "jax"):
            out = str(tmp_path / f"{backend}.exr")
            assert main(["render", "--view", view_path, "--out", out, "--indirect-only",
                         "--backend", backend] + extra) == 0
            imgs[backend] = vlmfit.read_image(out)
        assert_parity(parity_out, f"cli_{k}", imgs["gl"], imgs["jax"], keep,
                      rel_l2=(rel_l2(imgs["gl"], imgs["jax"], keep), tol))
        gl[k] = imgs["gl"]
    # --vlm-shadows reaches the renderer: hemicubes give another (close) image
    assert rel_l2(gl[5], gl[2], keep) > 1e-4
    # the GPU phase 1 has no per-face orders: --gl-phase1 with the real model is refused
    assert main(["render", "--view", view_path, "--out", str(tmp_path / "p1.exr"),
                 "--backend", "gl", "--gl-phase1", "--model", "real"]) == 2
    assert "--gl-phase1" in capsys.readouterr().err


def test_no_leaks_over_100_renders(ctx, cornell_setup):
    from render import Renderer, render_frame

    scene, vlm, view, res = cornell_setup
    made, names = count_objects(ctx)
    try:
        rss = []
        r = Renderer(scene, view.camera, view.lights, ctx=ctx, shadow_size=128)
        r.set_vlm(vlm)
        small = vlmfit.internal.concat_vlms([vlm, vlm])
        for k in range(100):
            cam = vlmfit.Camera(view.camera.eye, view.camera.target, view.camera.up,
                                view.camera.fov_y, 8 + k % 3, 8)
            r.set_camera(cam)  # re-allocates the targets when the size changes
            if k % 10 == 0:
                r.set_vlm(small if k % 20 else vlm)  # grows / reuses the SSBOs
                r.set_lights(view.lights[: 1 + k % 2] if view.lights else ())
            r.render()
            r.read("combined")
            if k in (10, 99):
                rss.append(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
        r.release()
        for _ in range(3):
            render_frame(scene, vlm, view.camera, view.lights, radiance=res.radiance, ctx=ctx)
        live = [o for o in made if not released(o)]
        assert not live, f"{len(live)} GL objects not released: {live[:5]}"
        assert rss[1] - rss[0] < 64 * 1024, f"max RSS grew by {(rss[1] - rss[0]) / 1024} MB"
    finally:
        for name in names:
            delattr(ctx, name)


SPONZA = vlmfit.scene_path("sponza-dabrovic", "sponza.obj")


@pytest.mark.skipif(not os.path.isfile(SPONZA),
                    reason=f"scene not found: {SPONZA} (set VLMFIT_SCENES)")
@pytest.mark.slow
def test_large_scene_renders(ctx, parity_out):
    """Sponza with a decimated VLM and a grid renders without GL errors, finite values."""
    from experiments.bench.render import make_sponza_vlm
    from experiments.scenes import bench_camera
    from render import Renderer

    scene = vlmfit.load_scene(SPONZA, width=96, height=54)
    vlm = make_sponza_vlm(scene, 200)
    grid = vlmfit.build_grid(vlm, resolution=(10, 10, 10), capacity=16, range=2.5,
                             bounds=padded_bounds(scene))
    cam = bench_camera(96, 54)  # inside the atrium
    with Renderer(scene, cam, scene.lights, ctx=ctx) as r:
        r.set_vlm(vlm, grid=grid)
        r.render()
        img = r.read("indirect")
        assert np.all(np.isfinite(img)) and img.max() > 0
        gb = r.read_gbuffer()
    ref = vlmfit.render_gbuffer(scene, cam)
    keep = ~ref.edge_mask()
    ids = ref.ids.reshape(54, 96)
    # rasterised visibility agrees with ray casting away from object edges
    agree = gb["ids"][keep] == ids[keep]
    assert_parity(parity_out, "ids", gb["ids"].astype(np.float32), ids.astype(np.float32),
                  keep, mismatched=(1.0 - agree.mean(), 0.01))


# the real-scene model, and one with finer phase-1 spacing: ragged per-face orders (2 and
# 3) on the Cornell box, whose faces are all order 1 at the real model's 0.5 m
