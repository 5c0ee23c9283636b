"""Unfitted generated VLMs of one budget on held-out views: which footprints help the
real VLM (not only the piecewise-constant bound of :mod:`experiments.studies.cluster_bound`).

For each footprint rule (`optim.generate_vlm(footprints=...)`, and radiance variants
with other geometric weights), the start VLM (albedo colours) is scored against the
one-bounce reference of each held-out view with each shading model.

    python -m experiments.studies.footprint_start --scene sponza-dabrovic/sponza.obj \\
        --train experiments/views/sponza_train.json \\
        --heldout experiments/views/sponza_heldout.json [--budget 2000] [--spp 1024]
        [--models seed real] [--size 96 54] [--out out/footprint_start]

Prints the table and writes `OUT/footprint_start.csv` (atomically).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from ..common import write_records

VARIANTS = {
    "geometry (decimate + cluster)": {"footprints": "geometry"},
    "radiance (default: geometry 0.3, midpoints 1)": {},
    "radiance, geometry 0.1, midpoints 0.5": {"geometry": 0.1, "midpoint_weight": 0.5},
    "radiance, geometry 0.1, midpoints 1": {"geometry": 0.1, "midpoint_weight": 1.0},
    "radiance, geometry 1, midpoints 1": {"geometry": 1.0, "midpoint_weight": 1.0},
    "radiance, geometry 3, midpoints 1": {"geometry": 3.0, "midpoint_weight": 1.0},
}


def start_vlm(scene, train, budget, **kw):
    """`optim.generate_vlm`, or for radiance-rule keyword variants the same steps with
    :func:`optim.radiance_footprints` given those keywords."""
    import numpy as np

    import optim

    if "footprints" in kw or not kw:
        return optim.generate_vlm(scene, train, budget, progress=False, **kw)
    keep = optim.visible_faces(scene, train)
    lights = tuple(lt for v in train for lt in v.lights)
    tri, ids, alb = (scene.triangles[keep].astype(np.float64), scene.ids[keep],
                     scene.albedo[keep])
    cells, parent, labels = optim.radiance_footprints(scene, tri, alb, lights, budget, **kw)
    t, i, a = optim.merge_clusters(cells, ids[parent], alb[parent], labels)
    return optim.start_from_faces(scene, t, i, a, lights, budget)


def main(argv=None):
    import vlmfit
    from optim import evaluate_vlm, render_references

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True, help="path under the scenes folder")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--train", required=True)
    p.add_argument("--heldout", required=True)
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--spp", type=int, default=1024)
    p.add_argument("--models", nargs="+", default=["seed", "real"])
    p.add_argument("--size", nargs=2, type=int, default=None)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--out", default="out/footprint_start")
    a = p.parse_args(argv)
    scene = vlmfit.load_scene(vlmfit.scene_path(*a.scene.split("/")), scale=a.scale)
    train = vlmfit.load_views(a.train)
    held = vlmfit.load_views(a.heldout)
    if a.size:
        held = [vlmfit.View(vlmfit.Camera(v.camera.eye, v.camera.target, v.camera.up,
                                          v.camera.fov_y, *a.size), v.lights) for v in held]
    refs, _ = render_references(scene, held, spp=a.spp, seed=1000)
    rows = []
    for name in a.variants:
        t0 = time.perf_counter()
        vlm = start_vlm(scene, train, a.budget, **VARIANTS[name])
        gen = time.perf_counter() - t0
        for m in a.models:
            res, _ = evaluate_vlm(scene, vlm, held, refs, model=m)
            for r in res:
                rows.append({"variant": name, "model": m, "view": r["view"],
                             "faces": vlm.num_faces, "rel_l2": r["rel_l2"],
                             "generation_s": gen})
                print(f"{name:34} {m:6} view {r['view']} {vlm.num_faces:6d} faces "
                      f"{r['rel_l2']:.3f} (generated in {gen:.1f} s)", file=sys.stderr,
                      flush=True)
    write_records(os.path.join(a.out, "footprint_start.csv"), rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
