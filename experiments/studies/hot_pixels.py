"""Where a dense VLM's worst pixels come from on a real-scene view.

For one view of :mod:`experiments.studies.real_scene_terms`: the gather reference (4,096 rays per
pixel), the gather bound (exact-phase-1 means of the VLM cells) and the project's model
(`REAL_SCENE_MODEL`, dense VLM split to 1 m and near the light, sampled occlusion) on
every pixel; then, on the `--hot` pixels of largest squared model error:

- the reference again with `--hot-spp` rays per pixel and another seed (are the hot
  pixels reference noise?);
- per scene face seen from those pixels: its share of the reference's and the bound's
  gathered light, its VLM cells, and how much the shadowed irradiance varies across it
  (range over mean of an order-`--probe` lattice of samples on the real surface).

Writes `OUT/hot_SCENE_viewV.npz` (images) and prints the tables.

    python -m experiments.studies.hot_pixels --scene sponza --view 1 [--hot 10] [--hot-spp 65536]
        [--variation 0.5] [--out out/hot_pixels]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time

import numpy as np

from ..scenes import SCENES, make_views
from ._gather import (
    EXACT_SPACING,
    MAX_ORDER,
    FaceSamples,
    Phase1Table,
    barycentric,
    gather,
    irradiance,
    log,
    metrics,
    sampled_indirect,
)
from .real_scene_terms import FF_MAX_EDGE, LIGHT_RATIO


def pixel_gbuffer(gb, pix):
    """The G-buffer of pixels `pix (K,)` (flat indices), as a `1 x K` view."""
    take = (np.asarray(pix)[:, None] * gb.spp + np.arange(gb.spp)[None, :]).reshape(-1)
    return dataclasses.replace(gb, position=gb.position[take], normal=gb.normal[take],
                               albedo=gb.albedo[take], ids=gb.ids[take],
                               coverage=gb.coverage[take], prim=gb.prim[take], height=1,
                               width=len(pix))


def face_breakdown(scene, gb, lights, table, spp, seed=3):
    """Per scene face hit from the (covered) samples of `gb`: `{face: [ref, bound]}`
    summed gathered radiance (albedo of the hit x E / pi, over all pixels, / spp)."""
    from vlmfit.internal import (
        SHADOW_EPS,
        cosine_directions,
        hemisphere_uniforms,
        shadow_ray_visibility,
    )

    cov = np.flatnonzero(gb.coverage)
    tri = scene.triangles.astype(np.float64)
    snrm = scene.normals.astype(np.float64)
    alb = scene.albedo.astype(np.float64)
    acc = {}
    for s in cov:
        p = gb.position[s].astype(np.float64)
        nrm = gb.normal[s].astype(np.float64)
        u1, u2 = hemisphere_uniforms(seed, np.array([s]), spp, "lattice", 4)
        d = cosine_directions(nrm[None], u1, u2).reshape(-1, 3).astype(np.float64)
        o = np.repeat((p + SHADOW_EPS * nrm)[None], len(d), 0)
        t, prim = scene.ray_caster.intersect(o, d)
        safe = np.maximum(prim, 0)
        front = (prim >= 0) & (np.einsum("ij,ij->i", snrm[safe], d) < 0)
        f = prim[front]
        hp = o[front] + t[front, None] * d[front]
        vis = shadow_ray_visibility(scene.ray_caster, hp + SHADOW_EPS * snrm[f], lights)
        ref = alb[f] * irradiance(lights, hp, snrm[f], vis) / math.pi
        u, v = barycentric(tri[f], hp)
        bnd = alb[f] * table.lookup(f, u, v) / math.pi
        r_lum, b_lum = ref.sum(1) / spp, bnd.sum(1) / spp
        for face in np.unique(f):
            m = f == face
            a = acc.setdefault(int(face), [0.0, 0.0, 0])
            a[0] += float(r_lum[m].sum())
            a[1] += float(b_lum[m].sum())
            a[2] += int(m.sum())
    return acc


def irradiance_variation(scene, lights, faces, order):
    """`(range / mean, mean, min, max)` of the shadowed irradiance (luminance) over the
    order-`order` lattice of each of `faces` on the real surface."""
    sub = FaceSamplesSubset(scene, lights, faces, order)
    out = {}
    for k, face in enumerate(faces):
        e = sub.e[k]
        mean = e.mean()
        out[int(face)] = ((e.max() - e.min()) / max(mean, 1e-30), mean, e.min(), e.max())
    return out


class FaceSamplesSubset:
    """Shadowed irradiance luminance `e (K, order^2)` on the lattice of faces `faces`."""

    def __init__(self, scene, lights, faces, order):
        from vlmfit.internal import SHADOW_EPS, lattice_barycentrics, shadow_ray_visibility

        b = lattice_barycentrics(int(order))
        tri = scene.triangles[faces].astype(np.float64)
        pts = np.einsum("sv,tvk->tsk", b, tri).reshape(-1, 3)
        nrm = np.repeat(scene.normals[faces].astype(np.float64), len(b), 0)
        vis = shadow_ray_visibility(scene.ray_caster, pts + SHADOW_EPS * nrm, lights)
        self.e = irradiance(lights, pts, nrm, vis).astype(np.float64).sum(1).reshape(
            len(faces), len(b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="sponza", choices=list(SCENES))
    ap.add_argument("--view", type=int, default=1)
    ap.add_argument("--spp", type=int, default=4096)
    ap.add_argument("--size", type=int, nargs=2, default=(96, 54))
    ap.add_argument("--hot", type=int, default=10)
    ap.add_argument("--hot-spp", type=int, default=65536)
    ap.add_argument("--probe", type=int, default=16)
    ap.add_argument("--ratio", type=float, default=LIGHT_RATIO)
    ap.add_argument("--tail", type=int, default=2048)
    ap.add_argument("--no-ff", action="store_true", help="rank pixels by the bound's error")
    ap.add_argument("--variation", type=float, nargs="*", default=[],
                    help="also the model with faces split by irradiance variation "
                         "(vlm_from_scene(variation=)) at these thresholds (0: none)")
    ap.add_argument("--max-faces", type=int, default=None)
    ap.add_argument("--levels", type=int, nargs="+", default=[4])
    ap.add_argument("--offset", type=float, nargs="+", default=[0.01],
                    help="VLM offsets behind the surface (metres) of the variation rows")
    ap.add_argument("--out", default="out/hot_pixels")
    args = ap.parse_args(argv)
    import vlmfit
    from vlmfit import REAL_SCENE_MODEL, render_gbuffer, vlm_face_radiance, vlm_from_scene
    from vlmfit.internal import face_orders, light_orders

    os.makedirs(args.out, exist_ok=True)
    spec = SCENES[args.scene].cameras
    scene = SCENES[args.scene].load()
    held = make_views(scene, spec, *args.size)[args.view]
    lights = held.lights
    gb = render_gbuffer(scene, held.camera)
    tri = scene.triangles
    sub = np.maximum(face_orders(tri, FF_MAX_EDGE, 1, MAX_ORDER),
                     light_orders(tri, lights, args.ratio, MAX_ORDER))
    exact = np.maximum(face_orders(tri, EXACT_SPACING, 1, MAX_ORDER), 2 * sub)
    t0 = time.perf_counter()
    table = Phase1Table(FaceSamples(scene, lights, exact), sub)
    log(f"phase-1 table: {time.perf_counter() - t0:.1f} s")
    imgs, noise, n = gather(scene, gb, lights, {"bound": table}, {
        "reference": ("ref", False, None), "bound": ("bound", False, None)}, args.spp)
    ref, bound = imgs["reference"], imgs["bound"]
    log(f"reference noise {noise['reference']:.4f}; bound {metrics(bound, ref)[0]:.3f}")
    model = None
    if not args.no_ff:
        vlm = vlm_from_scene(scene, max_edge=FF_MAX_EDGE, lights=lights,
                             light_ratio=args.ratio)
        t0 = time.perf_counter()
        rad = vlm_face_radiance(scene, vlm, lights, True, 1,
                                REAL_SCENE_MODEL.phase1_orders(vlm.triangles))
        model, _ = sampled_indirect(scene, vlm, rad, gb, 0, args.tail)
        log(f"model ({vlm.num_faces} faces): {metrics(model, ref)[0]:.3f} in "
            f"{time.perf_counter() - t0:.1f} s")
    judged = bound if model is None else model
    err2 = ((judged - ref) ** 2).sum(-1).reshape(-1)
    hot = np.argsort(-err2)[:args.hot]
    share = err2[hot].sum() / err2.sum()
    print(f"\n{args.scene} view {args.view}: {'model' if model is not None else 'bound'} "
          f"{metrics(judged, ref)[0]:.3f}, bound {metrics(bound, ref)[0]:.3f}, reference "
          f"noise {noise['reference']:.4f}; {args.hot} hottest pixels hold {share:.0%} of "
          f"the squared error; without them: "
          f"{math.sqrt(max(err2.sum() - err2[hot].sum(), 0) / (ref ** 2).sum()):.3f}")
    hg = pixel_gbuffer(gb, hot)
    hi, hnoise, hn = gather(scene, hg, lights, {"bound": table}, {
        "reference": ("ref", False, None), "bound": ("bound", False, None)}, args.hot_spp,
        seed=11)
    lum = lambda x: x.reshape(-1, 3).sum(1)  # noqa: E731
    print(f"| pixel (row, col) | ref {n} | ref {hn} (seed 11) | bound | bound {hn} | model |")
    print("|---|---|---|---|---|---|")
    for k, px in enumerate(hot):
        r, c = divmod(int(px), gb.width)
        print(f"| {r}, {c} | {lum(ref)[px]:.4g} | {lum(hi['reference'])[k]:.4g} | "
              f"{lum(bound)[px]:.4g} | {lum(hi['bound'])[k]:.4g} | "
              f"{'' if model is None else f'{lum(model)[px]:.4g}'} |")
    acc = face_breakdown(scene, hg, lights, table, min(args.hot_spp, 16384))
    faces = sorted(acc, key=lambda f: -abs(acc[f][1] - acc[f][0]))[:12]
    var = irradiance_variation(scene, lights, np.array(faces), args.probe)
    pos = np.asarray(lights[0].position, np.float64)
    from vlmfit.internal import point_triangle_distance

    dist = point_triangle_distance(pos, tri[faces].astype(np.float64))
    edges = np.linalg.norm(tri[faces] - np.roll(tri[faces], 1, axis=1), axis=2).max(1)
    print(f"\nscene faces seen from the hot pixels, by |bound - reference| (summed over the "
          f"{args.hot} pixels):")
    print("| face | object | ref | bound | hits | longest edge m | light dist m | cells | "
          f"E range/mean (order {args.probe}) | E min / mean / max |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for k, f in enumerate(faces):
        rv, bv, hits = acc[f]
        vr, mean, lo, hi_ = var[f]
        print(f"| {f} | {scene.names[scene.ids[f]]} | {rv:.4g} | {bv:.4g} | {hits} | "
              f"{edges[k]:.2f} | {dist[k]:.2f} | {sub[f] ** 2} | {vr:.2f} | "
              f"{lo:.3g} / {mean:.3g} / {hi_:.3g} |")
    import itertools

    combos = dict.fromkeys((th, levels if th > 0 else 0, offset) for th, levels, offset
                           in itertools.product(args.variation, args.levels, args.offset))
    for th, levels, offset in combos:
        t0 = time.perf_counter()
        kw = {} if th <= 0 else dict(variation=th, max_faces=args.max_faces,
                                     variation_levels=levels)
        vlm = vlm_from_scene(scene, offset=offset, max_edge=FF_MAX_EDGE, lights=lights,
                             light_ratio=args.ratio, **kw)
        t_build = time.perf_counter() - t0
        rad = vlm_face_radiance(scene, vlm, lights, True, 1,
                                REAL_SCENE_MODEL.phase1_orders(vlm.triangles))
        img, _ = sampled_indirect(scene, vlm, rad, gb, 0, args.tail)
        sec = time.perf_counter() - t0
        e2 = ((img - ref) ** 2).sum(-1).reshape(-1)
        worst = np.argsort(-e2)[:3]
        print(f"variation {th:g} (levels {levels}, cap {args.max_faces}, offset {offset:g}): "
              f"{vlm.num_faces} faces (built in {t_build:.1f} s), model "
              f"{metrics(img, ref)[0]:.3f} (energy {metrics(img, ref)[1]:.3f}) in {sec:.1f} s; "
              f"hot pixels " + ", ".join(f"{divmod(int(p), gb.width)}: {lum(img)[p]:.4g}"
                                         for p in hot[:4])
              + "; worst now " + ", ".join(f"{divmod(int(p), gb.width)}: {e2[p] / e2.sum():.0%}"
                                           for p in worst), flush=True)
    path = os.path.join(args.out, f"hot_{args.scene}_view{args.view}.npz")
    with vlmfit.internal.atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, reference=ref, bound=bound,
                     model=np.zeros_like(ref) if model is None else model, hot=hot)


if __name__ == "__main__":
    main()
