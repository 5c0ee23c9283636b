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

from ._parity import allclose_excess, assert_parity, rel_l2

pytestmark = pytest.mark.gl

SIZE = 64


@pytest.fixture(scope="module")
def gl_context():
    from render import create_context

    try:
        ctx = create_context()
    except vlmfit.VlmfitError as exc:
        pytest.skip(f"no OpenGL 4.3 context: {exc}")
    yield ctx
    ctx.release()


@pytest.fixture
def ctx(gl_context):
    """The shared context, checked for GL errors before and after each test."""
    assert gl_context.error == "GL_NO_ERROR"
    yield gl_context
    assert gl_context.error == "GL_NO_ERROR"


@pytest.fixture
def parity_out(request, tmp_path):
    """Where failing parity checks write their images: `$VLMFIT_TEST_OUT/<test name>`,
    else the test's `tmp_path`."""
    root = os.environ.get("VLMFIT_TEST_OUT")
    if not root:
        return str(tmp_path)
    return os.path.join(root, request.node.name.replace("/", "_"))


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


@pytest.fixture(scope="module")
def cornell_setup():
    scene = vlmfit.load_scene("cornell", width=SIZE, height=SIZE)
    vlm = vlmfit.cornell_vlm(scene)
    view = vlmfit.scene_view(scene)
    res = vlmfit.render_view(scene, vlm, view.camera, view.lights)
    return scene, vlm, view, res


def _padded_bounds(scene):
    lo, hi = scene.bounds
    pad = 1e-3 * float((hi - lo).max()) + 1e-6
    return np.stack([lo - pad, hi + pad])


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
    """form_factor.glsl in a compute shader vs vlmfit.form_factor_pairs."""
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
    want = np.asarray(vlmfit.form_factor_pairs(p, nrm, tri))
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
    shape = (SIZE, SIZE, 3)
    ids = gb.ids.reshape(SIZE, SIZE)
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
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.float32
    assert_parity(parity_out, "indirect", img, res.indirect, keep,
                  rel_l2=(rel_l2(img, res.indirect, keep), 1e-4))


def test_indirect_parity_grid(ctx, cornell_setup, parity_out):
    from render import render_frame

    scene, vlm, view, res = cornell_setup
    grid = vlmfit.build_grid(vlm, resolution=(6, 6, 6), capacity=48, range=4.0,
                             bounds=_padded_bounds(scene))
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
    assert_parity(parity_out, "radiance_unshadowed", unshadowed[None], want[None],
                  allclose_excess=(allclose_excess(unshadowed, want, rtol=1e-5), 1e-7))
    want = res.radiance
    # shadow maps vs shadow rays: the same faces are lit except near shadow boundaries
    agree = np.all(np.isclose(shadowed, want, rtol=1e-4, atol=1e-6), axis=1)
    assert_parity(parity_out, "radiance_shadowed", shadowed[None], want[None],
                  faces_disagreeing=(1.0 - agree.mean(), 0.1),
                  rel_l2=(rel_l2(shadowed, want, np.ones(len(want), bool)), 0.05))


@pytest.fixture(scope="module")
def shadowed_setup(cornell_setup):
    """The JAX shadowed model (phase-1 quadrature 2, ray-traced indirect shadows),
    indirect only, on the seed setup's G-buffer."""
    scene, vlm, view, res = cornell_setup
    ref = vlmfit.render_view(scene, vlm, view.camera, view.lights, gbuffer=res.gbuffer,
                             indirect_only=True, model="shadowed")
    return scene, vlm, view, ref


def _robust_errors(img, ref, mask):
    """Relative L2 over `mask`, and the 99th percentile of the per-pixel max-channel
    error relative to the image's maximum."""
    err = np.abs(img - ref).max(-1)[mask] / np.abs(ref).max()
    return rel_l2(img, ref, mask), float(np.percentile(err, 99))


# measured on llvmpipe (Cornell box, 64^2): exact rays rel L2 1.4e-6, p99 1.4e-6;
# hemicubes (R = 128) rel L2 5.1e-3, p99 9.0e-3
SHADOWED_TOLERANCES = {"exact": (1e-5, 1e-5), "hemicube": (1e-2, 2e-2)}


@pytest.mark.parametrize("method", ["exact", "hemicube"])
def test_shadowed_indirect_parity_dense_and_grid(ctx, shadowed_setup, parity_out, method):
    """Indirect shadows in GL vs ray casting (vlmfit.vlm_occlusion), with the JAX model's
    phase 1 uploaded, on the Cornell box (60 faces x 4 samples, 64^2 pixels away from
    edges), dense and grid alike: relative L2 and the 99th-percentile pixel error (of
    the image maximum). `exact` casts the same rays on the GPU, so it matches to float32
    round-off; `hemicube` (distance maps) differs where a ray passes within about a
    texel of an occluder's silhouette, with tolerances well below the seed model's gap
    to the shadowed one (checked too)."""
    from render import render_frame

    l2_tol, p99_tol = SHADOWED_TOLERANCES[method]
    scene, vlm, view, ref = shadowed_setup
    keep = ~ref.gbuffer.edge_mask()
    img = render_frame(scene, vlm, view.camera, view.lights, indirect_only=True,
                       radiance=ref.radiance, ctx=ctx, model="shadowed",
                       vlm_shadow_method=method)
    l2, p99 = _robust_errors(img, ref.indirect, keep)
    print(f"shadowed indirect ({method}), dense: rel L2 {l2:.2e}, p99 {p99:.2e}")
    assert_parity(parity_out, f"shadowed_{method}", img, ref.indirect, keep,
                  rel_l2=(l2, l2_tol), p99=(p99, p99_tol))
    seed = render_frame(scene, vlm, view.camera, view.lights, indirect_only=True,
                        radiance=ref.radiance, ctx=ctx)
    assert rel_l2(seed, ref.indirect, keep) > 0.1  # the shadows matter here
    grid = vlmfit.build_grid(vlm, resolution=(6, 6, 6), capacity=48, range=4.0,
                             bounds=_padded_bounds(scene))
    ref_g = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                               gbuffer=ref.gbuffer, indirect_only=True, model="shadowed")
    img_g = render_frame(scene, vlm, view.camera, view.lights, grid=grid,
                         indirect_only=True, radiance=ref_g.radiance, ctx=ctx,
                         model="shadowed", vlm_shadow_method=method)
    l2, p99 = _robust_errors(img_g, ref_g.indirect, keep)
    print(f"shadowed indirect ({method}), grid: rel L2 {l2:.2e}, p99 {p99:.2e}")
    assert_parity(parity_out, f"shadowed_grid_{method}", img_g, ref_g.indirect, keep,
                  rel_l2=(l2, l2_tol), p99=(p99, p99_tol))


def test_exact_shadows_by_default_for_small_scenes(ctx, cornell_setup):
    """`auto` traces exact rays for a small scene (no hemicube pass, no atlas) and
    hemicubes beyond EXACT_MAX_TRIANGLES; an unknown method is a one-line error."""
    from render import Renderer
    from render._scene_rays import EXACT_MAX_TRIANGLES, resolve_method, scene_ray_rows

    scene, vlm, view, res = cornell_setup
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model="shadowed") as r:
        assert r.vlm_shadow_method == "exact"
        r.set_vlm(vlm, radiance=res.radiance)
        r.render(indirect_only=True, timings=True)
        assert "vlm_shadows" not in r.timings and r.vlm_shadow_bytes == 0
        assert not r.hemicubes_compiled
    assert resolve_method("auto", EXACT_MAX_TRIANGLES + 1) == "hemicube"
    with pytest.raises(vlmfit.VlmfitError, match="vlm_shadow_method must be one of") as exc:
        Renderer(scene, view.camera, view.lights, ctx=ctx, vlm_shadow_method="bvh")
    assert "\n" not in str(exc.value)
    # the BVH's boxes hold every triangle once, each inside its box
    rows, boxes, origin = scene_ray_rows(scene.triangles, scene.ids)
    v0 = rows.reshape(-1, 3, 4)[:, 0, :3]
    tri = np.stack([v0, v0 + rows.reshape(-1, 3, 4)[:, 1, :3],
                    v0 + rows.reshape(-1, 3, 4)[:, 2, :3]], 1)
    boxes = boxes.reshape(-1, 2, 4)
    counts = boxes[:, 1, 3].astype(int)
    firsts = boxes[:, 0, 3].astype(int)
    assert counts.sum() == len(scene.triangles)
    assert np.array_equal(np.sort(np.concatenate([np.arange(f, f + c)
                                                  for f, c in zip(firsts, counts)])),
                          np.arange(len(scene.triangles)))
    for (lo, hi), f, c in zip(boxes[:, :, :3], firsts, counts):
        pts = tri[f:f + c].reshape(-1, 3)
        assert np.all(pts >= lo) and np.all(pts <= hi)
    want = np.sort((np.asarray(scene.triangles, np.float64) - origin).reshape(-1, 9), 0)
    np.testing.assert_allclose(np.sort(tri.reshape(-1, 9), 0), want, atol=1e-6)


def test_gpu_phase1_quadrature_matches_jax(ctx, shadowed_setup, parity_out):
    """Phase 1 averaged over 4 samples per face on the GPU vs
    vlmfit.vlm_face_radiance(quadrature=2): exact without shadows; with shadow maps
    (vs shadow rays) most faces agree to 1e-4, the rest differ where a sample sits near
    a shadow boundary."""
    from render import Renderer

    scene, vlm, view, ref = shadowed_setup
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model="shadowed") as r:
        r.set_vlm(vlm)
        r.render(indirect_only=True, shadows=False)
        unshadowed = r.radiance()
        r.render(indirect_only=True, shadows=True)
        shadowed = r.radiance()
    want = np.asarray(vlmfit.vlm_face_radiance(scene, vlm, view.lights, shadows=False,
                                               quadrature=2))
    assert_parity(parity_out, "radiance_unshadowed", unshadowed[None], want[None],
                  allclose_excess=(allclose_excess(unshadowed, want, rtol=1e-5), 1e-7))
    want = ref.radiance
    agree = np.all(np.isclose(shadowed, want, rtol=1e-4, atol=1e-6), axis=1)
    assert_parity(parity_out, "radiance_shadowed", shadowed[None], want[None],
                  faces_disagreeing=(1.0 - agree.mean(), 0.1),
                  rel_l2=(rel_l2(shadowed, want, np.ones(len(want), bool)), 0.03))


def test_model_switch_memory_limit_and_release(ctx, cornell_setup):
    """The seed model runs no hemicube pass; set_model / set_vlm switch and re-render
    the hemicubes; the memory limit picks a smaller hemicube, then refuses in one line;
    every GL object is released."""
    from render import Renderer, hemicube_bytes, render_frame

    scene, vlm, view, res = cornell_setup
    seed = render_frame(scene, vlm, view.camera, view.lights, radiance=res.radiance, ctx=ctx)
    made, names = _count_objects(ctx)
    try:
        with Renderer(scene, view.camera, view.lights, ctx=ctx,
                      vlm_shadow_method="hemicube") as r:
            r.set_vlm(vlm, radiance=res.radiance)
            r.render(timings=True)
            assert "vlm_shadows" not in r.timings and not r.hemicubes_compiled
            np.testing.assert_array_equal(r.read(), seed)
            r.set_model("shadowed")
            r.set_radiance(res.radiance)
            r.render(timings=True)
            assert "vlm_shadows" in r.timings
            assert r.vlm_shadow_bytes == hemicube_bytes(vlm.num_faces, 4, 128)
            shadowed = r.read()
            ind = r.read("indirect")
            assert rel_l2(ind, r.read("combined") - r.read("direct"), ind.sum(-1) >= 0) < 1e-6
            assert np.abs(shadowed - seed).max() > 0.01
            r.render()  # cached hemicubes: same image
            np.testing.assert_array_equal(r.read(), shadowed)
            r.set_vlm(vlm, radiance=res.radiance)  # a new VLM upload re-renders them
            r.render(timings=True)
            assert "vlm_shadows" in r.timings
            np.testing.assert_array_equal(r.read(), shadowed)
            r.set_model("seed")
            r.set_radiance(res.radiance)
            r.render()
            np.testing.assert_array_equal(r.read(), seed)
        live = [o for o in made if not _released(o)]
        assert not live, f"{len(live)} GL objects not released: {live[:5]}"
    finally:
        for name in names:
            delattr(ctx, name)
    # a budget of the 64^2 hemicubes' bytes: 128^2 does not fit, 64^2 does
    budget = hemicube_bytes(vlm.num_faces, 4, 64)
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model="shadowed",
                  max_vlm_shadow_bytes=budget, vlm_shadow_method="hemicube") as r:
        r.set_vlm(vlm)
        assert r.hemi_size == 64
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model="shadowed",
                  max_vlm_shadow_bytes=budget // 8, vlm_shadow_method="hemicube") as r:
        with pytest.raises(vlmfit.VlmfitError, match="use the seed model") as exc:
            r.set_vlm(vlm)
        assert "\n" not in str(exc.value)


def test_display_wireframe_follows_each_upload(ctx, cornell_setup):
    """The wireframe overlay shows the VLM uploaded last, also when that VLM has the id
    of the one drawn before (a reloaded VLM can take a freed one's place in memory):
    simulated by one object whose vertices change between uploads."""
    from render import Display, Renderer

    scene, vlm, view, res = cornell_setup
    held = vlmfit.VLM(vlm.vertices, vlm.faces, vlm.colors, vlm.ids)
    bound = ctx.fbo if ctx.fbo is not None else ctx.detect_framebuffer(0)
    tex = ctx.texture((SIZE, SIZE), 4, dtype="f4")
    fbo = ctx.framebuffer([tex])
    displays = [Display(ctx), Display(ctx)]

    def wire(display, r):
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        display.draw_wireframe(r, fbo)
        return np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32).reshape(
            SIZE, SIZE, 4)[..., 3] > 0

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
        e = vlmfit.light_irradiance(lights[k], gb.position, gb.normal)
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
    from vlmfit.cli import main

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


def _count_objects(ctx):
    """Wrap the context's factories so that every GL object made is recorded."""
    made = []
    names = ("buffer", "texture", "depth_texture", "renderbuffer", "depth_renderbuffer",
             "framebuffer", "program", "compute_shader", "vertex_array", "sampler", "query")

    def wrap(name):
        orig = getattr(type(ctx), name)

        def factory(*args, **kwargs):
            obj = orig(ctx, *args, **kwargs)
            made.append(obj)
            return obj

        return factory

    for name in names:
        setattr(ctx, name, wrap(name))
    return made, names


def _released(obj):
    return type(obj.mglo).__name__ == "InvalidObject"


def test_no_leaks_over_100_renders(ctx, cornell_setup):
    from render import Renderer, render_frame

    scene, vlm, view, res = cornell_setup
    made, names = _count_objects(ctx)
    try:
        rss = []
        r = Renderer(scene, view.camera, view.lights, ctx=ctx, shadow_size=128)
        r.set_vlm(vlm)
        small = vlmfit.concat_vlms([vlm, vlm])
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
        live = [o for o in made if not _released(o)]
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
    from experiments.bench_render import bench_camera, make_sponza_vlm
    from render import Renderer

    scene = vlmfit.load_scene(SPONZA, width=96, height=54)
    vlm = make_sponza_vlm(scene, 200)
    grid = vlmfit.build_grid(vlm, resolution=(10, 10, 10), capacity=16, range=2.5,
                             bounds=_padded_bounds(scene))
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
RAGGED_MODEL = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, phase1_spacing=0.15,
                                   exclusion="visibility")


@pytest.mark.parametrize("model", [vlmfit.REAL_SCENE_MODEL, RAGGED_MODEL],
                         ids=["real", "ragged"])
def test_real_model_parity_exact(ctx, cornell_setup, parity_out, model):
    """The real-scene model in GL (exact rays, no id test, phase 1 of per-face sample
    orders computed by the renderer with the JAX model) vs the JAX model, dense and
    grid: the shadowed exact parity's tolerance (1e-5 relative L2 away from edges)."""
    from render import Renderer

    scene, vlm, view, res = cornell_setup
    orders = model.phase1_orders(vlm.triangles)
    assert model is vlmfit.REAL_SCENE_MODEL or len(np.unique(orders)) > 1
    keep = ~res.gbuffer.edge_mask()
    grid = vlmfit.build_grid(vlm, resolution=(6, 6, 6), capacity=48, range=4.0,
                             bounds=_padded_bounds(scene))
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model=model) as r:
        assert r.vlm_shadow_method == "exact"
        for name, g in (("dense", None), ("grid", grid)):
            ref = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=g,
                                     gbuffer=res.gbuffer, indirect_only=True, model=model)
            r.set_vlm(vlm, grid=g)  # phase 1 not uploaded: the renderer computes it
            r.render(indirect_only=True)
            np.testing.assert_allclose(r.radiance(), ref.radiance, rtol=1e-5, atol=1e-7)
            img = r.read("indirect")
            l2, p99 = _robust_errors(img, ref.indirect, keep)
            print(f"{model.name} indirect (exact), {name}: rel L2 {l2:.2e}, p99 {p99:.2e}")
            assert_parity(parity_out, f"real_{name}", img, ref.indirect, keep,
                          rel_l2=(l2, 1e-5), p99=(p99, 1e-5))
    if model is RAGGED_MODEL:  # the orders matter: centroid phase 1 is another image
        centroid = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True,
                                       exclusion="visibility")
        other = vlmfit.render_view(scene, vlm, view.camera, view.lights, gbuffer=res.gbuffer,
                                   indirect_only=True, model=centroid)
        assert rel_l2(other.indirect, ref.indirect, keep) > 1e-3


def test_exclusion_by_visibility_turns_the_id_test_off(ctx, cornell_setup, parity_out):
    """The Cornell box as one object (one id for every scene face and VLM face): with
    exclusion by id no receiver gets VLM light, by visibility the image is the real
    model's on the seven-object box. GL matches JAX for both."""
    import dataclasses

    from render import render_frame

    scene, vlm, view, res = cornell_setup
    room = dataclasses.replace(scene, ids=np.zeros(scene.num_triangles, np.int32),
                               names=("room",))
    one_id = vlmfit.VLM(vlm.vertices, vlm.faces, vlm.colors, np.zeros(vlm.num_faces))
    by_id = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, phase1_spacing=0.5,
                                exclusion="id")
    keep = ~res.gbuffer.edge_mask()
    imgs = {}
    for model in (by_id, vlmfit.REAL_SCENE_MODEL):
        ref = vlmfit.render_view(room, one_id, view.camera, view.lights, indirect_only=True,
                                 model=model)
        img = render_frame(room, one_id, view.camera, view.lights, indirect_only=True,
                           radiance=ref.radiance, ctx=ctx, model=model)
        if model is by_id:
            assert np.all(img[keep] == 0.0) and np.all(ref.indirect[keep] == 0.0)
        else:
            assert_parity(parity_out, "exclusion_visibility", img, ref.indirect, keep,
                          rel_l2=(rel_l2(img, ref.indirect, keep), 1e-5))
        imgs[model.exclusion] = img
    seven = vlmfit.render_view(scene, vlm, view.camera, view.lights, gbuffer=res.gbuffer,
                               indirect_only=True, model=vlmfit.REAL_SCENE_MODEL).indirect
    print(f"one object vs seven: rel L2 {rel_l2(imgs['visibility'], seven, keep):.2e}")
    assert rel_l2(imgs["visibility"], seven, keep) < 1e-5
