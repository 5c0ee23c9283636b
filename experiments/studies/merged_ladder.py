"""From the piecewise-constant bound to the generated start: where a merged VLM's error is.

`vlmfit generate` at budget `N` clusters the ≤ 1 m cells of the visible faces
(:func:`optim.radiance_footprints`) and makes one planar triangle per cluster
(:func:`optim.merge_clusters`). On a held-out view (its camera and light), for the
clusters generation makes from the training views, the rungs are:

- **L0 bound**: every cell re-emits its cluster's exact area-weighted mean radiance
  `albedo E / pi`, exact visibility, no exclusion (:mod:`experiments.studies.cluster_bound`).
- **L0m cells**: the cells themselves as VLM faces (`offset` behind the surface), each
  emitting its cluster's exact mean radiance, under the model's phase 2 (exact form
  factors, one indirect-shadow ray per sampled pair, no exclusion; the stratified pair
  sampling of :func:`experiments.studies._gather.sampled_indirect`, `--tail` pairs a
  pixel): the model's phase 2 on small faces.
- **L1 phase 1**: the same cells, each cluster re-emitting the model's phase 1 of its
  merged triangle (`albedo x E_v / pi`, the shading model's samples lifted onto the
  surface): the phase-1 error alone.
- **L2 geometry**: the merged triangles (offset behind the surface, as generated) under
  the shading model's phase 2 (exact form factors, its indirect shadows and exclusion),
  each emitting its cluster's exact mean radiance: the geometry's error (and the
  model's phase 2 on it). **L2o**: the same with the large-face occlusion options
  (:data:`LARGE_FACE`): how much of L2 is the occlusion of large faces.
- **L3 start**: the merged triangles with the model's phase 1 and albedo colours: the
  unfitted start of `vlmfit generate`.
- **L4 colours**: L3 after the exact bounded colour stage
  (:func:`optim.fit_colors_linear`, `Priors()` as `vlmfit generate`, 256 pixels per training
  view, training references at `--train-spp`), what the fit starts its steps from.

L0 and L1 are gathered (paired cosine rays, `--spp` per pixel, against the gathered
reference); L2-L4 shade every covered pixel with the model and are compared with the
same reference. `--variants` compare ways of making the clusters and triangles (the
planarity weight of :func:`optim.radiance_footprints`, the offset) and of lifting the
face samples onto the surface (`reach`: :func:`vlmfit.internal.surface_reach`, for phase 1 and
the indirect-shadow targets), each against the same reference and training references.

    python -m experiments.studies.merged_ladder --scene sponza [--budget 2000] [--size 96 54]
        [--spp 1024] [--model real] [--judge heldout|K] [--rungs ...]
        [--variants NAME=offset:0.01,planarity:0,reach:0 ...] [--out out/merged_ladder]

Views: `experiments/views/SCENE_train.json` (footprints, colour stage) and
`SCENE_heldout.json` (judged; `--judge K`: training view K instead, to choose a
variant without the held-out view). Writes `OUT/merged_ladder_SCENE_JUDGE.csv`
atomically and prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES
from ._clusters import (
    ClusterTable,
    bound_cell_labels,
    footprints,
    judged_setup,
    start_from_clusters,
)
from ._gather import (
    gather,
    log,
    metrics,
    sampled_indirect,
)

RUNGS = ("L0 bound", "L0m cells", "L1 phase 1", "L2 geometry", "L2o large-face occl.",
         "L3 start", "L4 colours")
# the diagnostic L2o rung's model: REAL_SCENE_MODEL with the large-face occlusion options
LARGE_FACE = {"occlusion_spacing": 1.0, "occlusion_weighting": "form_factor",
              "occlusion_slack": 0.5}


def _resized(view, size):
    import vlmfit

    c = view.camera
    return view if size is None else vlmfit.View(
        vlmfit.Camera(c.eye, c.target, c.up, c.fov_y, *size), view.lights)


def model_indirect(scene, vlm, gb, model, radiances):
    """Phase 2 of `model` for `vlm` on every covered sample of `gb`, once per radiance
    of `radiances` (`{name: (T, 3)}`, W/m^2/sr): `{name: (H, W, 3)}` float64. The
    indirect shadows are cast once (they do not depend on the radiance)."""
    import jax

    import vlmfit

    p, n, a, ids = gb.covered()
    if model.exclusion == "visibility":
        ids = np.full_like(ids, vlmfit.internal.no_shared_id(vlm.ids))
    occ = None
    if model.indirect_shadows:
        occ = vlmfit.vlm_occlusion(scene, vlm, p, n, **model.occlusion_kwargs(vlm.triangles))
    shade = jax.jit(vlmfit.shade_indirect, static_argnames=("chunk_size",))
    out = {}
    for name, rad in radiances.items():
        v = np.asarray(shade(p, n, a, ids, vlm, np.asarray(rad, np.float32),
                             occlusion=occ, chunk_size=1024))
        out[name] = gb.resolve(gb.scatter(v)).astype(np.float64)
    return out


def colour_stage(scene, start, train, targets, model):
    """The start with its colours from :func:`optim.fit_colors_linear` on the training
    views (`Priors()`, as `vlmfit generate`; 256 pixels a view): the VLM."""
    import optim

    prob = optim.default_problem(scene, start, train, targets, "free", 256,
                                 optim.Priors(), seed=0, model=model)
    y, _ = optim.fit_colors_linear(prob, prob.param.init())
    return prob.param.numpy_vlm(y)


def cell_vlm(scene, vis, cells, parent, offset):
    """The footprint cells as an unwelded VLM `offset` metres behind the surface."""
    import vlmfit

    c = np.asarray(cells, np.float64)
    nrm = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    v = (c - offset * nrm[:, None]).reshape(-1, 3).astype(np.float32)
    f = np.arange(len(v), dtype=np.int32).reshape(-1, 3)
    return vlmfit.VLM(v, f, scene.albedo[vis][parent], scene.ids[vis][parent])


def _model_rungs(scene, start, held, train, targets, gb, model, exact, rungs):
    """`(phase 1 (T, 3), phase 1 after the colour stage (T, 3), {rung: image})` of one
    start VLM on the judged view `held`."""
    import vlmfit

    def phase1(vlm):
        return np.asarray(vlmfit.vlm_face_radiance(
            scene, vlm, held.lights, True, model.quadrature,
            model.phase1_orders(vlm.triangles)), np.float64)

    p1 = phase1(start)
    col = phase1(colour_stage(scene, start, train, targets, model))
    imgs = model_indirect(scene, start, gb, model, {
        "L2 geometry": exact.mean_radiance, "L3 start": p1, "L4 colours": col})
    if "L2o large-face occl." in rungs:
        imgs["L2o large-face occl."] = model_indirect(
            scene, start, gb, dataclasses.replace(model, **LARGE_FACE),
            {"L2o": exact.mean_radiance})["L2o"]
    return p1, col, imgs


def run(key, budget, size, spp, model_name, variants, train_spp, tail, judge, rungs):
    """The ladder on judged view `judge` (`"heldout"` or the index of a training view)
    for each variant `{name: {"offset", "planarity", "reach"}}`: rows of the CSV."""
    import optim
    import vlmfit

    scene = SCENES[key].load()
    train = SCENES[key].load_views("train")
    held = (SCENES[key].load_views("heldout")[0]
            if judge == "heldout" else train[int(judge)])
    held = _resized(held, size)
    model = vlmfit.shading_model(model_name)
    gb, tables, _, (cells_t, face_of_cell, cell_area, _) = judged_setup(scene, held, key)
    rows = {"reference": ("ref", False, None)}
    t0 = time.perf_counter()
    targets, _ = optim.render_references(scene, train, spp=train_spp, seed=0)
    log(f"{key}: {len(train)} training references at {train_spp} spp in "
        f"{time.perf_counter() - t0:.1f} s")
    fps, gen_s, images = {}, {}, {}
    for name, var in variants.items():
        fkey = var["planarity"]
        if fkey not in fps:
            t0 = time.perf_counter()
            vis, cells, parent, labels = footprints(scene, train, budget,
                                                    planarity=var["planarity"])
            bl = bound_cell_labels(cells_t, vis, parent, labels)
            exact = ClusterTable(cells_t, face_of_cell, cell_area, scene.albedo, bl)
            fps[fkey] = (vis, cells, parent, labels, bl, exact, time.perf_counter() - t0)
            log(f"{key}: {int(labels.max()) + 1} clusters of {len(cells)} cells in "
                f"{fps[fkey][-1]:.1f} s (planarity {fkey:g})")
            tables[f"L0 bound/p{fkey:g}"] = exact
            rows[f"L0 bound/p{fkey:g}"] = (f"L0 bound/p{fkey:g}", False, None)
            if "L0m cells" in rungs:
                t0 = time.perf_counter()
                images[f"L0m cells/p{fkey:g}"], _ = sampled_indirect(
                    scene, cell_vlm(scene, vis, cells, parent, 0.01),
                    exact.mean_radiance[labels], gb, tail=tail)
                log(f"  cells under the model's phase 2 in {time.perf_counter() - t0:.1f} s")
        vis, cells, parent, labels, bl, exact, fp_s = fps[fkey]
        images[f"L0 bound/{name}"] = f"L0 bound/p{fkey:g}"
        images[f"L0m cells/{name}"] = images.get(f"L0m cells/p{fkey:g}")
        t0 = time.perf_counter()
        start = start_from_clusters(scene, train, vis, cells, parent, labels, var["offset"],
                          int(var["orient"]))
        gen_s[name] = fp_s + time.perf_counter() - t0
        with vlmfit.internal.surface_reach(var["reach"]):
            phase1, col, imgs = _model_rungs(scene, start, held, train, targets, gb, model,
                                             exact, rungs)
        tables[f"L1 phase 1/{name}"] = ClusterTable.from_radiance(
            cells_t, face_of_cell, cell_area, scene.albedo, bl, phase1)
        rows[f"L1 phase 1/{name}"] = (f"L1 phase 1/{name}", False, None)
        log(f"  {name}: start in {gen_s[name]:.1f} s, model rows in "
            f"{time.perf_counter() - t0 - gen_s[name] + fp_s:.1f} s")
        images.update({f"{k}/{name}": v for k, v in imgs.items()})
    gathered, noise, nrays = gather(scene, gb, held.lights, tables, rows, spp)
    ref = gathered["reference"]
    out = []
    for name, var in variants.items():
        for rung in rungs:
            img = images.get(f"{rung}/{name}")
            if isinstance(img, str):
                img = gathered[img]
            elif img is None:
                img = gathered[f"{rung}/{name}"]
            err, energy = metrics(img, ref)
            out.append({"scene": key, "judged": judge, "variant": name, "rung": rung,
                        "rel_l2": err, "energy": energy, "noise": noise["reference"],
                        "spp": nrays, "size": f"{held.camera.width}x{held.camera.height}",
                        "model": model_name, "budget": budget, "generation_s": gen_s[name],
                        **var})
    return out


def _variant(text):
    """`NAME=KEY:VALUE,...` with keys `offset` (metres), `planarity`
    (:func:`optim.radiance_footprints`), `reach` (metres, :func:`vlmfit.internal.surface_reach`
    for phase 1, the indirect shadows and the colour stage) and `orient`
    (:func:`optim.merge_clusters`' `orientations`)."""
    name, _, spec = text.rpartition("=")
    out = {"offset": 0.01, "planarity": 0.0, "reach": 0.0, "orient": 1}
    for item in filter(None, spec.split(",")):
        k, _, v = item.partition(":")
        if k not in out:
            raise argparse.ArgumentTypeError(f"unknown variant key {k!r}")
        out[k] = float(v)
    return (name or spec or "default"), out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="sponza", choices=sorted(SCENES))
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--size", nargs=2, type=int, default=(96, 54))
    p.add_argument("--spp", type=int, default=1024)
    p.add_argument("--train-spp", type=int, default=256)
    p.add_argument("--tail", type=int, default=2048, help="sampled pairs a pixel (L0m)")
    p.add_argument("--model", default="real", choices=("seed", "shadowed", "real"))
    p.add_argument("--variants", nargs="+", type=_variant, default=[_variant("default=")],
                   help="NAME=offset:0.01,planarity:0,reach:0 (any of the keys)")
    p.add_argument("--judge", default="heldout",
                   help="'heldout' or the index of a training view to judge on")
    p.add_argument("--rungs", nargs="+", default=list(RUNGS), choices=RUNGS)
    p.add_argument("--out", default="out/merged_ladder")
    a = p.parse_args(argv)
    rows = run(a.scene, a.budget, tuple(a.size), a.spp, a.model, dict(a.variants),
               a.train_spp, a.tail, a.judge, a.rungs)
    print(f"{'scene':10} {'variant':24} {'rung':12} {'rel L2':>7} {'energy':>6}")
    for r in rows:
        print(f"{r['scene']:10} {r['variant']:24} {r['rung']:12} {r['rel_l2']:7.3f} "
              f"{r['energy']:6.2f}")
    print(f"reference noise {rows[0]['noise']:.3f}")
    write_records(os.path.join(a.out, f"merged_ladder_{a.scene}_{a.judge}.csv"), rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
