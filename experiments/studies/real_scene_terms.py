"""Where a dense VLM's error comes from on real scenes, term by term.

A *dense* VLM copies every scene face (albedo colours, unfitted). With exact visibility
and the exact mean irradiance of every face, it differs from the one-bounce reference
only by its piecewise-constant radiance: that is the **bound**. Each other row degrades
one ingredient of that perfect model and reports what it adds.

Two estimators, both over the same G-buffer (pixel centres) of a held-out view:

- **gather rows** (`mc:`): cosine-distributed hemisphere rays from each receiver, the
  same rays for every row (paired, so the rows' differences carry little noise); a ray
  that hits the front of scene face `f` brings back the radiance that the row's model
  gives `f`: the reference's `albedo(y) E(y) / pi` at the hit point (shadow rays), or a
  VLM face's constant `albedo_f E_f / pi` for a phase-1 rule (`centroid`, the shadowed
  model's 2x2 lattice, samples that grow with the face, or a dense 0.1 m lattice =
  "exact"), with the id exclusion (hits on the receiver's own object bring nothing) or
  only the faces that the training views see or light (the "copy"). Visibility is exact
  here: these rows isolate phase 1, exclusion, missing faces and the piecewise-constant
  bound.
- **form-factor rows** (`ff:`): the project's model (`vlmfit.shade_indirect` over a
  dense VLM 1 cm behind the surface, exact clipped form factors, `REAL_SCENE_MODEL`'s
  phase 1 and indirect shadows) on **every pixel**, for the VLM split to 1 m, the same
  split further near the view's lights (`vlm_from_scene(lights=, light_ratio=)`), that
  VLM 1 mm instead of 1 cm behind the surface, and that one also split where the lights'
  shadowed irradiance varies across a face (`vlm_from_scene(variation=1.0,
  variation_levels=3)`: shadow edges; chosen on Sponza's view 1, `--full-vlms` picks).
  Every pair's form factor is exact; the indirect-shadow rays are cast for `--tail`
  pairs per pixel drawn in proportion to each pair's unoccluded contribution
  (stratified; unbiased; `sampled_indirect`), not for all N x T pairs (60-250 s per
  configuration at every 4th pixel). `--check-stride N` scores that sampling against
  every pair's ray on every N-th pixel. `--stride N` adds the older rows of every model
  variant with every pair's ray on every N-th pixel.

Error = relative L2 of the indirect image; energy = the image's indirect energy over
the reference's; added = the row's squared error minus the bound's (in units of the
reference's squared norm); share = added over the sum of the bound's squared error and
every single-term row's added error of that estimator.

Views: per scene five cameras with a point light each (`scenes.SCENES`), chosen by looking at
their direct-light G-buffers only (they see the lit interior). Views 0-2 are where the
model's choices were made (view 0 of the first tables; Sponza's view 1, a light 0.57 m
from a wall, chose the light split, the variation split and the 1 mm offset); views 3
and 4 were added afterwards and tuned nothing. The "copy" is what views 0-2 see
(`optim.visible_faces`), less the judged view. Outputs: `OUT/terms.csv` (all rows),
`OUT/terms_SCENE_viewV.csv` and `OUT/terms_SCENE_viewV.png` (every row's image), written
atomically.

    python -m experiments.studies.real_scene_terms [--scenes sponza sibenik conference]
        [--views 3 4] [--spp 4096] [--size 96 54] [--ratio 0.25] [--tail 2048]
        [--check-stride 6] [--stride 4] [--no-full] [--reference-only]
        [--full-vlms size light offset variation] [--variation 1.0] [--levels 4]
        [--offset 0.001] [--cap-ratio 1.3] [--out out/real_scene_terms]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES, make_views
from ._gather import (
    EXACT_SPACING,
    MAX_ORDER,
    FaceSamples,
    Phase1Table,
    dense_indirect,
    gather,
    log,
    metrics,
    occlusion_chunks,
    sampled_indirect,
    strided,
)

# view 0 of a scene's cameras (experiments.scenes) is the held-out view the table judges,
# views 1 and 2 are the "training" views whose seen or lit faces make the copy (and where
# spacings were chosen).
AREA_SPACING = 0.5  # the samples-grow-with-the-face rule under test
SUB_SPACING = (2.0, 1.0, 0.5)  # VLM face sizes of the subdivided bounds
FF_MAX_EDGE = 1.0  # the subdivided dense VLM of the form-factor rows
LIGHT_RATIOS = (0.5, 0.25, 0.125)  # cell size / distance to the light of the light splits
LIGHT_RATIO = 0.25  # the full-resolution rows' light split (+3-11% faces; 0.125: about 2x)
# the split by irradiance variation (vlm_from_scene(variation=)) and the offset behind the
# surface that goes with it; chosen on Sponza's view 1 only
VARIATION = 1.0
VARIATION_LEVELS = 3
NEAR_OFFSET = 0.001  # metres (vlm_from_scene's default: 0.01)
FULL_VLMS = ("size", "light", "offset", "variation")  # the full-resolution rows' VLMs
TRAIN_VIEWS = (0, 1, 2)  # the views whose seen faces make the copy; 3 and 4: held out


def run_ff(key, scene, gb, lights, stride, imgs, ref):
    """The form-factor rows (module docstring) on every `stride`-th pixel."""
    import jax

    from vlmfit import REAL_SCENE_MODEL, shade_indirect, vlm_face_radiance, vlm_from_scene
    from vlmfit.internal import no_shared_id

    sg, sl = strided(gb, stride)
    p, n, a, ids = sg.covered()
    none = np.full_like(ids, no_shared_id(ids))  # an id no VLM face has: nothing excluded
    shade = jax.jit(shade_indirect)
    ref_s = ref[sl]
    rows = []
    vlms = {"every face": vlm_from_scene(scene),
            f"every face, split to {FF_MAX_EDGE:g} m": vlm_from_scene(scene,
                                                                      max_edge=FF_MAX_EDGE)}
    spacing = REAL_SCENE_MODEL.phase1_spacing

    def add(term, img, sec):
        err, energy = metrics(img, ref_s)
        rows.append({"scene": key, "estimator": f"ff (every {stride}th px)", "term": term,
                     "rel_l2": err, "energy": energy, "added": float("nan"),
                     "share": float("nan"), "seconds": sec})
        up = np.kron(img, np.ones((stride, stride, 1)))[:ref.shape[0], :ref.shape[1]]
        imgs["ff: " + term] = np.pad(up, ((0, ref.shape[0] - up.shape[0]),
                                          (0, ref.shape[1] - up.shape[1]), (0, 0)), "edge")
        log(f"  ff {term}: {err:.3f} (energy {energy:.3f}), {sec:.1f} s")

    bound = imgs[f"bound, VLM faces subdivided to {FF_MAX_EDGE:g} m"][sl]
    e_b, en_b = metrics(bound, ref_s)
    rows.append({"scene": key, "estimator": f"ff (every {stride}th px)",
                 "term": f"gather bound, faces split to {FF_MAX_EDGE:g} m, these pixels",
                 "rel_l2": e_b, "energy": en_b, "added": float("nan"), "share": float("nan"),
                 "seconds": float("nan")})
    for vname, vlm in vlms.items():
        t0 = time.perf_counter()
        orders = REAL_SCENE_MODEL.phase1_orders(vlm.triangles)
        rad = {"centroid": vlm_face_radiance(scene, vlm, lights, True, 1),
               "by size": vlm_face_radiance(scene, vlm, lights, True, 1, orders)}
        t1 = time.perf_counter()
        occ = occlusion_chunks(scene, vlm, p, n)
        t_occ = time.perf_counter() - t1
        log(f"  {vname}: {vlm.num_faces} faces, phase 1 {t1 - t0:.1f} s, occlusion "
            f"{t_occ:.1f} s")

        def img(r, rid, o):
            t0 = time.perf_counter()
            v = np.asarray(shade(p, n, a, rid, vlm, r, occlusion=o))
            full = np.zeros((len(sg.coverage), 3), np.float32)
            full[sg.coverage] = v
            return full.reshape(sg.height, sg.width, 3).astype(np.float64), \
                time.perf_counter() - t0

        cases = [("centroid", ids, None, "seed model"),
                 ("centroid", ids, occ, "centroid, id exclusion, occlusion (shadowed q1)"),
                 ("centroid", none, occ, "centroid, no id exclusion, occlusion"),
                 ("by size", ids, occ, f"phase 1 by size {spacing:g} m, id exclusion, "
                                       "occlusion"),
                 ("by size", none, None, f"phase 1 by size {spacing:g} m, no exclusion, "
                                         "no occlusion"),
                 ("by size", none, occ, f"real model: phase 1 by size {spacing:g} m, "
                                        "exclusion by visibility, occlusion")]
        for rk, rid, o, term in cases:
            im, sec = img(rad[rk], rid, o)
            add(f"{vname} ({vlm.num_faces}): {term}", im,
                sec + (t_occ if o is not None else 0.0))
        del occ
    return rows


def full_vlms(scene, lights, ratio, which=FULL_VLMS, variation=VARIATION,
              levels=VARIATION_LEVELS, offset=NEAR_OFFSET, cap_ratio=None):
    """The dense VLMs of the full-resolution rows, `{name: (build, seconds)}` with
    `build()` making the VLM; `which` picks among `"size"` (split to `FF_MAX_EDGE` m),
    `"light"` (also near the view's lights, `ratio`), `"offset"` (that, `offset` metres
    behind the surface instead of 1 cm) and `"variation"` (that, also split where the
    lights' shadowed irradiance varies: `vlm_from_scene(variation=, variation_levels=)`,
    at most `cap_ratio` times the faces of `"offset"` when given)."""
    from vlmfit import vlm_from_scene

    light = dict(max_edge=FF_MAX_EDGE, lights=lights, light_ratio=ratio)
    spec = {
        "size": (f"split to {FF_MAX_EDGE:g} m", dict(max_edge=FF_MAX_EDGE)),
        "light": (f"split to {FF_MAX_EDGE:g} m and near the light (ratio {ratio:g})", light),
        "offset": (f"split to {FF_MAX_EDGE:g} m and near the light (ratio {ratio:g}), "
                   f"{offset * 1000:g} mm behind", dict(light, offset=offset)),
        "variation": (f"split to {FF_MAX_EDGE:g} m, near the light (ratio {ratio:g}) and by "
                      f"irradiance variation ({variation:g}, {levels} levels), "
                      f"{offset * 1000:g} mm behind",
                      dict(light, offset=offset, variation=variation,
                           variation_levels=levels)),
    }
    if cap_ratio is not None:
        name, kw = spec["variation"]
        spec["variation"] = (f"{name}, at most {cap_ratio:g}x the faces",
                             dict(kw, max_faces=lambda: int(cap_ratio * vlm_from_scene(
                                 scene, **spec["offset"][1]).num_faces)))

    def build(kw):
        kw = {k: v() if callable(v) else v for k, v in kw.items()}
        return vlm_from_scene(scene, **kw)

    return {spec[k][0]: (lambda kw=spec[k][1]: build(kw)) for k in which}


def run_full(key, scene, gb, lights, imgs, ref, ratio, check_stride, top, tail,
             which=FULL_VLMS, variation=VARIATION, levels=VARIATION_LEVELS,
             offset=NEAR_OFFSET, cap_ratio=None):
    """The full-resolution form-factor rows: the dense VLMs of :func:`full_vlms`,
    `REAL_SCENE_MODEL`, scored on every pixel with :func:`sampled_indirect`;
    `check_stride > 0` also scores the sampling itself against every pair's ray on
    every `check_stride`-th pixel. A row's seconds include building its VLM."""
    from vlmfit import REAL_SCENE_MODEL, vlm_face_radiance

    est = f"ff (every pixel, {top} + {tail} sampled occlusion rays)"
    rows = []
    for vname, build in full_vlms(scene, lights, ratio, which, variation, levels,
                                  offset, cap_ratio).items():
        t0 = time.perf_counter()
        vlm = build()
        t_build = time.perf_counter() - t0
        rad = vlm_face_radiance(scene, vlm, lights, True, 1,
                                REAL_SCENE_MODEL.phase1_orders(vlm.triangles))
        img, rays = sampled_indirect(scene, vlm, rad, gb, top, tail)
        sec = time.perf_counter() - t0
        err, energy = metrics(img, ref)
        term = f"{vname} ({vlm.num_faces} faces), REAL_SCENE_MODEL"
        rows.append({"scene": key, "estimator": est, "term": term, "rel_l2": err,
                     "energy": energy, "added": float("nan"), "share": float("nan"),
                     "seconds": sec})
        imgs["ff: " + term] = img
        log(f"  {term}: {err:.3f} (energy {energy:.3f}), {rays} rays, {sec:.1f} s (VLM built "
            f"in {t_build:.1f} s)")
        if check_stride:
            sg, sl = strided(gb, check_stride)
            t0 = time.perf_counter()
            dense = dense_indirect(scene, vlm, rad, sg)
            sec = time.perf_counter() - t0
            samp, _ = sampled_indirect(scene, vlm, rad, sg, top, tail)
            for what, im in (("every pair's ray", dense), ("sampled pairs", samp)):
                e, en = metrics(im, ref[sl])
                rows.append({"scene": key, "estimator": f"ff (every {check_stride}th px)",
                             "term": f"{vname}: {what}", "rel_l2": e, "energy": en,
                             "added": float("nan"), "share": float("nan"), "seconds": sec})
            e, en = metrics(samp, dense)
            rows.append({"scene": key, "estimator": f"ff (every {check_stride}th px)",
                         "term": f"{vname}: sampled pairs against every pair's ray",
                         "rel_l2": e, "energy": en, "added": float("nan"),
                         "share": float("nan"), "seconds": float("nan")})
            log(f"  check every {check_stride}th px: sampled vs every ray {e:.4f} (energy "
                f"{en:.4f}); dense {sec:.1f} s")
    return rows


BOUND = "bound: exact phase 1, exact visibility, no exclusion"


def run_scene(key, spp, size, stride, full, out_dir, views=(0,), ratio=0.25,
              check_stride=0, top=0, tail=2048, full_opts=None, reference_only=False):
    """Every row for each of `views` of scene `key`: `[(view, table, extra)]`.
    `full_opts`: keywords of :func:`run_full` (`which`, `variation`, `levels`, `offset`);
    `reference_only`: the gather computes the reference alone (no gather rows)."""

    spec = SCENES[key].cameras
    t0 = time.perf_counter()
    scene = SCENES[key].load()
    log(f"{key}: {scene.num_triangles} faces, {len(scene.names)} objects, loaded in "
        f"{time.perf_counter() - t0:.1f} s")
    out = []
    for view in views:
        table, extra = run_view(key, scene, spec, view, spp, size, stride, full, out_dir,
                                ratio, check_stride, top, tail, full_opts or {},
                                reference_only)
        out.append((view, table, extra))
    return out


def run_view(key, scene, spec, view, spp, size, stride, full, out_dir, ratio, check_stride,
             top, tail, full_opts, reference_only):
    import optim
    from vlmfit import render_gbuffer

    views = make_views(scene, spec, *size)
    held = views[view]
    train = [v for i, v in enumerate(views) if i in TRAIN_VIEWS and i != view]
    lights = held.lights
    gb = render_gbuffer(scene, held.camera)
    copy = optim.visible_faces(scene, train)
    if reference_only:
        t0 = time.perf_counter()
        imgs, noise, n = gather(scene, gb, lights, {}, {"reference": ("ref", False, None)},
                                spp)
        log(f"{key} view {view}: reference ({n} rays per pixel) in "
            f"{time.perf_counter() - t0:.1f} s; noise {noise['reference']:.4f}")
        table = []
    else:
        imgs, noise, n, table = gather_rows(key, scene, gb, lights, view, copy, spp)
    ref = imgs["reference"]
    extra = {"noise": noise["reference"], "faces": scene.num_triangles, "view": view,
             "copy": int(copy.sum()), "spp": n}
    print_table(table, extra)
    more = []
    if stride:
        more += run_ff(key, scene, gb, lights, stride, imgs, ref)
    if full:
        more += run_full(key, scene, gb, lights, imgs, ref, ratio, check_stride, top, tail,
                         **full_opts)
    table += [{"view": view, **r} for r in more]
    write_records(os.path.join(out_dir, f"terms_{key}_view{view}.csv"), table)
    # the ff rows are scored on their own pixels (their images are upsampled for show)
    scores = {("ff: " + r["term"] if r["estimator"] != "gather" else r["term"]):
              (r["rel_l2"], r["energy"]) for r in table}
    save_images(out_dir, f"{key}_view{view}", imgs, scores)
    return table, extra


def gather_rows(key, scene, gb, lights, view, copy, spp):
    """The gather rows of one view: `(images, noise, rays per pixel, table rows)`."""
    from vlmfit.internal import face_orders, light_orders

    tri = scene.triangles
    one = np.ones(scene.num_triangles, np.int64)
    subs = {f"sub{h:g}": face_orders(tri, h, 1, MAX_ORDER) for h in SUB_SPACING}
    base = face_orders(tri, FF_MAX_EDGE, 1, MAX_ORDER)
    for r in LIGHT_RATIOS:
        subs[f"light{r:g}"] = np.maximum(base, light_orders(tri, lights, r, MAX_ORDER))
    # the "exact" face means: 0.2 m apart, and at least 4 samples in every sub-face cell
    exact = np.maximum(face_orders(tri, EXACT_SPACING, 1, MAX_ORDER),
                       2 * np.max(np.stack(list(subs.values())), 0))
    t0 = time.perf_counter()
    fine = FaceSamples(scene, lights, exact)
    tables = {"centroid": Phase1Table(FaceSamples(scene, lights, one), one),
              "q2": Phase1Table(FaceSamples(scene, lights, 2 * one), one),
              "area": Phase1Table(FaceSamples(scene, lights,
                                              face_orders(tri, AREA_SPACING, 1, 32)), one),
              "exact": Phase1Table(fine, one)}
    for name, sub in subs.items():
        tables[name] = Phase1Table(fine, sub)
    log(f"{key} view {view}: phase-1 tables in {time.perf_counter() - t0:.1f} s (exact: "
        f"{len(fine.face)} samples; sub-faces "
        + ", ".join(f"{name}: {int((sub ** 2).sum())}" for name, sub in subs.items()) + ")")
    rows = {"reference": ("ref", False, None), BOUND: ("exact", False, None)}
    for h in SUB_SPACING:
        rows[f"bound, VLM faces subdivided to {h:g} m"] = (f"sub{h:g}", False, None)
    for r in LIGHT_RATIOS:
        rows[f"bound, VLM faces subdivided to {FF_MAX_EDGE:g} m and near the light "
             f"(ratio {r:g}, {int((subs[f'light{r:g}'] ** 2).sum())} faces)"] = \
            (f"light{r:g}", False, None)
    rows.update({
        "phase 1 at the centroid": ("centroid", False, None),
        "phase 1 on the 2x2 lattice (shadowed model)": ("q2", False, None),
        f"phase 1 by face size ({AREA_SPACING:g} m)": ("area", False, None),
        "self-exclusion by object id": ("exact", True, None),
        "faces missing from the copy (training views)": ("exact", False, copy),
        "seed model's phase 1 + id exclusion": ("centroid", True, None),
        "shadowed model's phase 1 + id exclusion + copy": ("q2", True, copy),
    })
    t0 = time.perf_counter()
    imgs, noise, n = gather(scene, gb, lights, tables, rows, spp)
    log(f"{key} view {view}: gather ({n} rays per pixel, {len(rows)} rows) in "
        f"{time.perf_counter() - t0:.1f} s; reference noise {noise['reference']:.4f}")
    ref = imgs["reference"]
    table = []
    e_bound, _ = metrics(imgs[BOUND], ref)
    single = [r for r in rows if r != "reference" and not r.startswith("bound")
              and "+" not in r]
    added = {r: metrics(imgs[r], ref)[0] ** 2 - e_bound ** 2 for r in rows if r != "reference"}
    denom = e_bound ** 2 + sum(max(added[r], 0.0) for r in single)
    for r in rows:
        if r == "reference":
            continue
        err, energy = metrics(imgs[r], ref)
        share = float("nan")
        if r == BOUND:
            share = e_bound ** 2 / denom
        elif r in single:
            share = added[r] / denom
        table.append({"scene": key, "view": view, "estimator": "gather", "term": r,
                      "rel_l2": err, "energy": energy, "added": added[r], "share": share,
                      "seconds": float("nan")})
    return imgs, noise, n, table


def save_images(out_dir, key, imgs, scores):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vlmfit import tonemap
    from vlmfit.internal import atomic_path

    names = list(imgs)
    cols = 4
    rws = -(-len(names) // cols)
    fig, axes = plt.subplots(rws, cols, figsize=(4 * cols, 2.5 * rws))
    scale = float(np.quantile(imgs["reference"], 0.99)) or 1.0
    for ax, name in zip(np.ravel(axes), names):
        ax.imshow(tonemap(imgs[name], exposure=1.0 / scale))
        err, energy = scores.get(name, (0.0, 1.0))
        ax.set_title(f"{name[:48]}\n{err:.3f} (energy {energy:.2f})", fontsize=7)
    for ax in np.ravel(axes):
        ax.axis("off")
    fig.tight_layout()
    path = os.path.join(out_dir, f"terms_{key}.png")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def print_table(rows, extra):
    if not rows:
        return
    key = rows[0]["scene"]
    print(f"\n{key} view {extra['view']}: {extra['faces']} faces (copy {extra['copy']}), "
          f"reference {extra['spp']} rays/px, noise {extra['noise']:.4f}")
    print(f"| {'term':64s} | rel L2 | energy | added  | share |")
    print(f"|{'-' * 66}|--------|--------|--------|-------|")
    for r in rows:
        share = "" if math.isnan(r["share"]) else f"{r['share']:.2f}"
        print(f"| {r['estimator'][:6] + ' ' + r['term']:64.64s} | {r['rel_l2']:.3f}  | "
              f"{r['energy']:.3f}  | {r['added']:+.3f} | {share:5s} |")
    sys.stdout.flush()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--spp", type=int, default=4096)
    ap.add_argument("--size", type=int, nargs=2, default=(96, 54))
    ap.add_argument("--views", type=int, nargs="+", default=[3, 4], choices=range(5),
                    help="views to judge (3, 4: held out, untuned; 0-2: where choices "
                         "were made)")
    ap.add_argument("--stride", type=int, default=0,
                    help="also the every-stride-th-pixel ff rows of every model variant")
    ap.add_argument("--no-full", action="store_true", help="no full-resolution ff rows")
    ap.add_argument("--ratio", type=float, default=LIGHT_RATIO,
                    help="light split of the full-resolution rows (vlm_from_scene)")
    ap.add_argument("--top", type=int, default=0,
                    help="occlusion rays for each pixel's largest pairs")
    ap.add_argument("--tail", type=int, default=2048,
                    help="occlusion rays per pixel for pairs sampled by contribution")
    ap.add_argument("--check-stride", type=int, default=0,
                    help="score the sampled occlusion against every pair's ray on every "
                         "N-th pixel")
    ap.add_argument("--full-vlms", nargs="+", default=list(FULL_VLMS), choices=FULL_VLMS,
                    help="the dense VLMs of the full-resolution rows (full_vlms)")
    ap.add_argument("--variation", type=float, default=VARIATION,
                    help="irradiance range over mean above which the 'variation' VLM "
                         "splits a face")
    ap.add_argument("--levels", type=int, default=VARIATION_LEVELS,
                    help="how often the 'variation' VLM may split a face again")
    ap.add_argument("--offset", type=float, default=NEAR_OFFSET,
                    help="metres behind the surface of the 'offset' and 'variation' VLMs")
    ap.add_argument("--cap-ratio", type=float, default=None,
                    help="the 'variation' VLM gets at most this many times the faces of "
                         "the 'offset' one (vlm_from_scene(max_faces=))")
    ap.add_argument("--reference-only", action="store_true",
                    help="no gather rows: the gather computes the reference alone")
    ap.add_argument("--out", default="out/real_scene_terms")
    args = ap.parse_args(argv)
    full_opts = dict(which=tuple(args.full_vlms), variation=args.variation,
                     levels=args.levels, offset=args.offset, cap_ratio=args.cap_ratio)
    os.makedirs(args.out, exist_ok=True)
    all_rows = []
    for key in args.scenes:
        for _, rows, extra in run_scene(key, args.spp, tuple(args.size), args.stride,
                                        not args.no_full, args.out, args.views, args.ratio,
                                        args.check_stride, args.top, args.tail, full_opts,
                                        args.reference_only):
            print_table([r for r in rows if r["estimator"] != "gather"], extra)
            all_rows += rows
            write_records(os.path.join(args.out, "terms.csv"), all_rows)


if __name__ == "__main__":
    main()
