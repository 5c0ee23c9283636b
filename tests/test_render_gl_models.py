"""The GL renderer's shading models against the JAX model: the shadowed model (exact rays
and hemicubes for the indirect shadows, GPU phase-1 quadrature, model switches and the
hemicube memory limit), the real-scene model (no id test, per-face phase-1 orders) and
the large-face model (per-face occlusion orders, form-factor weights, slack, keep, the
coarse pass).
Parity as in test_render_gl.py: relative L2 away from object edges, through
`assert_parity`, which writes the images of a failing check."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import vlmfit

from ._gl_helpers import assert_phase1_parity, count_objects, padded_bounds, released
from ._parity import assert_parity, rel_l2

pytestmark = pytest.mark.gl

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
                             bounds=padded_bounds(scene))
    ref_g = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                               gbuffer=ref.gbuffer, indirect_only=True, model="shadowed")
    img_g = render_frame(scene, vlm, view.camera, view.lights, grid=grid,
                         indirect_only=True, radiance=ref_g.radiance, ctx=ctx,
                         model="shadowed", vlm_shadow_method=method)
    l2, p99 = _robust_errors(img_g, ref_g.indirect, keep)
    print(f"shadowed indirect ({method}), grid: rel L2 {l2:.2e}, p99 {p99:.2e}")
    assert_parity(parity_out, f"shadowed_grid_{method}", img_g, ref_g.indirect, keep,
                  rel_l2=(l2, l2_tol), p99=(p99, p99_tol))


def test_exact_shadows_by_default(ctx, cornell_setup):
    """`auto` traces exact rays for any scene size (no hemicube pass, no atlas); the
    rows hold every scene triangle once, shifted by the origin; an unknown method is a
    one-line error."""
    from render import Renderer
    from render._scene_rays import resolve_method, scene_ray_rows

    scene, vlm, view, res = cornell_setup
    with Renderer(scene, view.camera, view.lights, ctx=ctx, model="shadowed") as r:
        assert r.vlm_shadow_method == "exact"
        r.set_vlm(vlm, radiance=res.radiance)
        r.render(indirect_only=True, timings=True)
        assert "vlm_shadows" not in r.timings and r.vlm_shadow_bytes == 0
        assert not r.hemicubes_compiled
    assert resolve_method("auto", 10 ** 6) == "exact"
    with pytest.raises(vlmfit.VlmfitError, match="vlm_shadow_method must be one of") as exc:
        Renderer(scene, view.camera, view.lights, ctx=ctx, vlm_shadow_method="bvh")
    assert "\n" not in str(exc.value)
    rows, nodes, origin, depth = scene_ray_rows(scene.triangles)
    r3 = rows.reshape(-1, 3, 4)
    tri = np.stack([r3[:, 0, :3], r3[:, 0, :3] + r3[:, 1, :3], r3[:, 0, :3] + r3[:, 2, :3]], 1)
    want = np.sort((np.asarray(scene.triangles, np.float64) - origin).reshape(-1, 9), 0)
    np.testing.assert_allclose(np.sort(tri.reshape(-1, 9), 0), want, atol=1e-6)
    assert scene_ray_rows(scene.triangles)[1] is nodes  # built once per scene


def _dusty_cornell(scene, count, rng):
    """The Cornell box with `count` small random triangles ("dust", an object of its
    own) floating inside: a scene whose BVH is many levels deep."""
    import dataclasses

    lo, hi = scene.bounds
    centres = rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), (count, 1, 3))
    dust = (centres + rng.normal(0.0, 0.012, (count, 3, 3))).astype(np.float32)
    return dataclasses.replace(
        scene, triangles=np.concatenate([scene.triangles, dust]),
        albedo=np.concatenate([scene.albedo, np.full((count, 3), 0.5, np.float32)]),
        ids=np.concatenate([scene.ids, np.full(count, len(scene.names), np.int32)]),
        names=scene.names + ("dust",))


def test_exact_shadows_through_a_deep_bvh(ctx, cornell_setup, parity_out):
    """4,000 dust triangles in the Cornell box (a BVH of depth >= 10): GL's exact rays
    against vlmfit.vlm_occlusion's (embree), shadowed and real models with a grid, to
    the small-scene tolerance; the dust's shadows change the image."""
    from render import Renderer

    scene, vlm, view, _ = cornell_setup
    dusty = _dusty_cornell(scene, 4000, np.random.default_rng(7))
    grid = vlmfit.build_grid(vlm, resolution=(6, 6, 6), capacity=48, range=4.0,
                             bounds=padded_bounds(scene))
    keep_shape = (view.camera.height, view.camera.width)
    for model in ("shadowed", vlmfit.REAL_SCENE_MODEL):
        m = vlmfit.shading_model(model)
        ref = vlmfit.render_view(dusty, vlm, view.camera, view.lights, grid=grid,
                                 indirect_only=True, model=m)
        with Renderer(dusty, view.camera, view.lights, ctx=ctx, model=m) as r:
            assert r._scene_rays.depth >= 10
            r.set_vlm(vlm, grid=grid, radiance=ref.radiance)
            r.render(indirect_only=True)
            img = r.read("indirect")
        # receivers on the box (the dust occludes only: its own pixels, small
        # intersecting triangles, differ in GL by 0.09 already in the seed model)
        keep = ~ref.gbuffer.edge_mask() & (ref.gbuffer.ids.reshape(keep_shape) < len(scene.names))
        l2, p99 = _robust_errors(img, ref.indirect, keep)
        print(f"{m.name} indirect, 4,000 dust triangles: rel L2 {l2:.2e}, p99 {p99:.2e}")
        assert_parity(parity_out, f"dust_{m.name}", img, ref.indirect, keep,
                      rel_l2=(l2, 2e-3), p99=(p99, 1e-5))
        clean = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                                   gbuffer=ref.gbuffer, indirect_only=True, model=m)
        assert rel_l2(clean.indirect, ref.indirect, keep) > 0.01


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
    assert_phase1_parity(parity_out, unshadowed, shadowed, want, ref.radiance, 0.03)


def test_model_switch_memory_limit_and_release(ctx, cornell_setup):
    """The seed model runs no hemicube pass; set_model / set_vlm switch and re-render
    the hemicubes; the memory limit picks a smaller hemicube, then refuses in one line;
    every GL object is released."""
    from render import Renderer, hemicube_bytes, render_frame

    scene, vlm, view, res = cornell_setup
    seed = render_frame(scene, vlm, view.camera, view.lights, radiance=res.radiance, ctx=ctx)
    made, names = count_objects(ctx)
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
        live = [o for o in made if not released(o)]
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
                             bounds=padded_bounds(scene))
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


# the large model at the Cornell box's scale: occlusion samples every 8 cm (orders 3 and
# 5 here: ragged, and every face of at least 2 x 4 samples, so the coarse pass runs on
# every full pair), rays stopping 2 cm short; keep 0.95, form-factor weights, coarse 4
CORNELL_LARGE_MODEL = dataclasses.replace(vlmfit.LARGE_FACE_MODEL, occlusion_spacing=0.08,
                                          occlusion_slack=0.02)
# measured on llvmpipe (64^2): keep 0.95, rel L2 1.7e-4 (one pixel, 3.2e-3 of the
# image's maximum, whose keep split falls within float32 round-off of 0.95 of its
# total), p99 2.3e-6; without keep rel L2 1.5e-6
LARGE_TOLERANCES = {"rel_l2": 2e-3, "p99": 1e-5}


@pytest.mark.parametrize("keep", [0.95, None], ids=["keep", "no_keep"])
def test_large_model_parity_exact(ctx, cornell_setup, parity_out, keep):
    """The large model's indirect shadows in GL (per-face occlusion orders, form-factor
    weights, slack, the keep split per receiver, the coarse pass, on exact rays) vs the
    JAX model (`render_view`: `vlm_occlusion` / `vlm_occlusion_pairs` with the model's
    `occlusion_kwargs`), dense and with a grid, to `LARGE_TOLERANCES`; the passes stay
    within llvmpipe's loop budget. The options are exercised: the orders are ragged, most
    receivers have tail pairs, and the JAX images without the coarse pass, without
    keep or with uniform weights are farther from GL's than the tolerance."""
    from render import Renderer
    from render._large_occlusion import loop_capped, slice_pairs
    from vlmfit._visibility.occlusion_pairs import pair_form_factors, split_pairs

    scene, vlm, view, res = cornell_setup
    model = dataclasses.replace(CORNELL_LARGE_MODEL, occlusion_keep=keep)
    orders = model.occlusion_orders(vlm.triangles)
    assert len(np.unique(orders)) > 1 and np.all(orders ** 2 >= 2 * model.occlusion_coarse)
    mask = ~res.gbuffer.edge_mask()
    grid = vlmfit.build_grid(vlm, resolution=(6, 6, 6), capacity=48, range=4.0,
                             bounds=padded_bounds(scene))

    def jax(m, g=None):
        return vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=g,
                                  gbuffer=res.gbuffer, indirect_only=True, model=m)

    with Renderer(scene, view.camera, view.lights, ctx=ctx, model=model) as r:
        assert r.vlm_shadow_method == "exact"
        r._count_loops = True
        for name, g in (("dense", None), ("grid", grid)):
            ref = jax(model, g)
            r.set_vlm(vlm, grid=g)  # phase 1: the JAX model's, computed by the renderer
            r.render(indirect_only=True)
            loops = r._loop_counts()
            assert max(loops.values()) < 20_000, loops
            img = r.read("indirect")
            l2, p99 = _robust_errors(img, ref.indirect, mask)
            print(f"large (keep {keep}) indirect, {name}: rel L2 {l2:.2e}, p99 {p99:.2e}, "
                  f"loops {loops}")
            assert_parity(parity_out, f"large_{name}", img, ref.indirect, mask,
                          rel_l2=(l2, LARGE_TOLERANCES["rel_l2"]),
                          p99=(p99, LARGE_TOLERANCES["p99"]))
            if name == "dense":
                dense = img
                # a driver without llvmpipe's loop cap draws every pair in one pass: the
                # same sum (on this small VLM one pass stays under the cap)
                assert loop_capped(ctx) == ("llvmpipe" in ctx.info["GL_RENDERER"].lower())
                r.slice_pairs = slice_pairs(r._max_samples, vlm.num_faces, capped=False)
                assert r.slice_pairs == vlm.num_faces
                r.render(indirect_only=True)
                np.testing.assert_allclose(r.read("indirect"), img, rtol=1e-5, atol=1e-7)
                r.slice_pairs = None
    if keep is not None:  # most receivers split their pairs (tail pairs: one ray each)
        p, n, _, _ = res.gbuffer.covered()
        faces = np.broadcast_to(np.arange(vlm.num_faces), (len(p), vlm.num_faces))
        w = pair_form_factors(p, n, vlm.triangles, faces, len(p)) \
            * np.asarray(ref.radiance).clip(min=0).sum(-1)
        _, n_full, n_pos = split_pairs(w, keep)
        assert np.mean(n_full < n_pos) > 0.5
    others = {"no coarse pass": dict(occlusion_coarse=None),
              "uniform weights": dict(occlusion_weighting="uniform")}
    if keep is not None:
        others["no keep"] = dict(occlusion_keep=None)
    for label, change in others.items():
        other = jax(dataclasses.replace(model, **change)).indirect
        l2, p99 = _robust_errors(dense, other, mask)
        print(f"GL (keep {keep}) vs JAX with {label}: rel L2 {l2:.2e}, p99 {p99:.2e}")
        assert p99 > 10 * LARGE_TOLERANCES["p99"], label


def test_large_model_refused_by_hemicubes_and_in_render_image(ctx, cornell_setup):
    """Hemicube indirect shadows refuse the large model in one line; `render_image`
    takes it with the gl backend (phase 1 uploaded from JAX) and matches the jax
    backend."""
    from render import Renderer, render_image

    scene, vlm, view, _ = cornell_setup
    with pytest.raises(vlmfit.VlmfitError, match="vlm_shadow_method 'exact'") as exc:
        Renderer(scene, view.camera, view.lights, ctx=ctx, model=CORNELL_LARGE_MODEL,
                 vlm_shadow_method="hemicube")
    assert "\n" not in str(exc.value)
    with Renderer(scene, view.camera, view.lights, ctx=ctx,
                  vlm_shadow_method="hemicube") as r:
        with pytest.raises(vlmfit.VlmfitError, match="large-face occlusion"):
            r.set_model("large")
    small = vlmfit.View(vlmfit.Camera(view.camera.eye, view.camera.target, view.camera.up,
                                      view.camera.fov_y, 32, 32), view.lights)
    gl, _ = render_image(scene, vlm, small, backend="gl", model=CORNELL_LARGE_MODEL,
                         indirect_only=True)
    want, _ = render_image(scene, vlm, small, backend="jax", model=CORNELL_LARGE_MODEL,
                           indirect_only=True)
    mask = ~vlmfit.render_gbuffer(scene, small.camera).edge_mask()
    assert want[mask].max() > 0
    assert rel_l2(gl, want, mask) <= LARGE_TOLERANCES["rel_l2"]
