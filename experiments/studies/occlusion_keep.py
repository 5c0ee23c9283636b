"""What the large-face occlusion model costs on every pixel, and what `occlusion_keep`
saves: the generated 2,000-face Sponza VLM (4 training views of
`experiments/views/sponza_train.json`) rendered on the held-out camera + light (128 x 72,
every pixel, no grid) with the large-face model, every pair against kept pairs.

Per row: rays cast (phase 1 and occlusion; the row `off` casts phase 1's alone), the
render's seconds, the image's relative L2 against the every-pair
image (what the sparsification costs in accuracy) and against the 1,024-spp reference
(cached in `OUT/heldout_ref.npz`). Writes `OUT/occlusion_keep.csv` (atomically).

    python -m experiments.studies.occlusion_keep [--scene sponza] [--keeps 1 0.99 0.95 0.9]
        [--coarse 0 4] [--budget 2000] [--out out/occlusion_keep] [--recompute]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES


def large_model(keep, spacing=1.0, slack=0.5, weighting="form_factor", coarse=None):
    import vlmfit

    return vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, phase1_spacing=0.5,
                               exclusion="visibility", occlusion_spacing=spacing,
                               occlusion_weighting=weighting, occlusion_slack=slack,
                               occlusion_keep=keep, occlusion_coarse=coarse)


def setup(name, budget, out):
    """`(scene, train views, held-out views, start VLM, held-out references)`."""
    import optim
    import vlmfit

    scene = SCENES[name].load()
    train = SCENES[name].load_views("train")
    held = SCENES[name].load_views("heldout")
    path = os.path.join(out, f"{name}_heldout_ref.npz")
    if os.path.exists(path):
        refs = list(np.load(path)["held"])
    else:
        refs, _ = optim.render_references(scene, held, spp=1024, seed=1000)
        with vlmfit.internal.atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, held=np.stack(refs))
    start = optim.generate_vlm(scene, train, budget)
    return scene, train, held, start, refs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="sponza", choices=sorted(SCENES))
    ap.add_argument("--keeps", type=float, nargs="+", default=[1.0, 0.99, 0.95, 0.9])
    ap.add_argument("--budget", type=int, default=2000)
    ap.add_argument("--tag", default="run", help="CSV name suffix")
    ap.add_argument("--coarse", type=int, nargs="+", default=[0],
                    help="occlusion_coarse values for the kept rows (0: none)")
    ap.add_argument("--out", default="out/occlusion_keep")
    ap.add_argument("--recompute", action="store_true",
                    help="render the every-pair image again (else OUT's cached one)")
    args = ap.parse_args(argv)

    import optim
    import vlmfit

    vlmfit.enable_compilation_cache()
    os.makedirs(args.out, exist_ok=True)
    scene, _, held, start, refs = setup(args.scene, args.budget, args.out)
    counter = vlmfit.internal.count_rays(scene)
    view, ref = held[0], refs[0]
    gb = vlmfit.render_gbuffer(scene, view.camera)
    rows, every = [], None
    rows_todo = ["off", None] + [(k, c) for k in args.keeps for c in args.coarse]
    for keep in rows_todo:
        coarse = None
        if isinstance(keep, tuple):
            keep, coarse = keep[0], keep[1] or None
        model = large_model(None if keep == "off" else keep, coarse=coarse)
        if keep == "off":  # phase 1's rays alone
            model = dataclasses.replace(model, indirect_shadows=False)
        cached = os.path.join(args.out, f"{args.scene}_every_pair.npz")
        if keep is None and os.path.exists(cached) and not args.recompute:
            every = np.load(cached)["image"]  # rays and seconds: the earlier run's CSV
            continue
        counter.reset()
        t0 = time.perf_counter()
        image = vlmfit.render_view(scene, start, view.camera, view.lights, gbuffer=gb,
                                   indirect_only=True, model=model).indirect
        sec = time.perf_counter() - t0
        rays = counter.rays
        if keep is None:
            every = image
            with vlmfit.internal.atomic_path(cached) as tmp, open(tmp, "wb") as f:
                np.savez(f, image=image)
        rec = {"scene": args.scene, "keep": "every pair" if keep is None else keep,
               "coarse": coarse or "",
               "rays": rays, "render_s": sec,
               "vs_every_pair": float("nan") if every is None else optim.relative_l2(image,
                                                                                   every),
               "vs_reference": optim.relative_l2(image, ref),
               "load": os.getloadavg()[0]}
        rows.append(rec)
        print(f"keep {rec['keep']} coarse {coarse}: {rays / 1e6:.1f} M rays, {sec:.1f} s, "
              f"vs every pair {rec['vs_every_pair']:.4f}, vs reference {rec['vs_reference']:.4f} "
              f"(load {rec['load']:.1f})", file=sys.stderr, flush=True)
        write_records(os.path.join(args.out, f"{args.scene}_occlusion_keep_{args.tag}.csv"),
                      rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
