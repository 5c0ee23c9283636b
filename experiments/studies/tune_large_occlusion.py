"""Tune the large-face occlusion model on the training views only: the generated
2,000-face VLM (unfitted, albedo colours) of each scene rendered on its 4 training views
(`experiments/views/{scene}_train.json`, cameras at half size by default) against 256-spp
references, for variants of `occlusion_spacing`, `occlusion_slack` and the weighting.

Nothing here sees a held-out camera or light. Per variant and scene: the mean over the
training views of the relative L2 and of the relative L2 after the best single scale per
view (the shape of the light, apart from the energy that the fit's colour stage sets).
Writes `OUT/tune_large_occlusion.csv` (atomically) and a table.

    python -m experiments.studies.tune_large_occlusion [--scenes sponza sibenik] [--keep 0.95]
        [--scale 0.5] [--out out/tune_large_occlusion]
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
from .occlusion_keep import large_model

# name -> (spacing m, slack m, weighting)
VARIANTS = {
    "spacing 1, slack 0.5, ff": (1.0, 0.5, "form_factor"),
    "spacing 1, slack 0, ff": (1.0, 0.0, "form_factor"),
    "spacing 1, slack 0.25, ff": (1.0, 0.25, "form_factor"),
    "spacing 1, slack 1, ff": (1.0, 1.0, "form_factor"),
    "spacing 0.5, slack 0.5, ff": (0.5, 0.5, "form_factor"),
    "spacing 2, slack 0.5, ff": (2.0, 0.5, "form_factor"),
    "spacing 1, slack 0.5, uniform": (1.0, 0.5, "uniform"),
}


def scaled_views(views, scale):
    import vlmfit

    out = []
    for v in views:
        c = v.camera
        cam = vlmfit.Camera(c.eye, c.target, c.up, c.fov_y, max(1, round(c.width * scale)),
                            max(1, round(c.height * scale)))
        out.append(dataclasses.replace(v, camera=cam))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["sponza", "sibenik"],
                    choices=sorted(SCENES))
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), help=", ".join(VARIANTS))
    ap.add_argument("--keep", type=float, default=0.95)
    ap.add_argument("--scale", type=float, default=0.5, help="camera size factor")
    ap.add_argument("--budget", type=int, default=2000)
    ap.add_argument("--out", default="out/tune_large_occlusion")
    args = ap.parse_args(argv)

    import optim
    import vlmfit

    vlmfit.enable_compilation_cache()
    os.makedirs(args.out, exist_ok=True)
    records = []
    for name in args.scenes:
        scene = SCENES[name].load()
        train = SCENES[name].load_views("train")
        start = optim.generate_vlm(scene, train, args.budget)  # from the full-size views
        small = scaled_views(train, args.scale)
        refs, _ = optim.render_references(scene, small, spp=256, seed=0)
        gbs = [vlmfit.render_gbuffer(scene, v.camera) for v in small]
        for var in args.variants:
            spacing, slack, weighting = VARIANTS[var]
            model = large_model(args.keep, spacing, slack, weighting)
            t0 = time.perf_counter()
            rel, shape = [], []
            for v, gb, ref in zip(small, gbs, refs):
                img = vlmfit.render_view(scene, start, v.camera, v.lights, gbuffer=gb,
                                         indirect_only=True, model=model).indirect
                r = np.asarray(ref, np.float64).ravel()
                x = np.asarray(img, np.float64).ravel()
                s = float(x @ r / max(x @ x, 1e-30))
                rel.append(optim.relative_l2(img, ref))
                shape.append(float(np.linalg.norm(s * x - r) / max(np.linalg.norm(r), 1e-30)))
            rec = {"scene": name, "variant": var, "train_mean_rel_l2": float(np.mean(rel)),
                   "train_worst_rel_l2": float(np.max(rel)),
                   "train_mean_scaled_rel_l2": float(np.mean(shape)),
                   "seconds": time.perf_counter() - t0, "load": os.getloadavg()[0]}
            records.append(rec)
            print(f"{name} {var}: mean {rec['train_mean_rel_l2']:.4f}, worst "
                  f"{rec['train_worst_rel_l2']:.4f}, scaled {rec['train_mean_scaled_rel_l2']:.4f}"
                  f" ({rec['seconds']:.0f} s, load {rec['load']:.1f})", file=sys.stderr,
                  flush=True)
            write_records(os.path.join(args.out, "tune_large_occlusion.csv"), records)
    print("| scene | variant | training mean | worst | mean after best scale |")
    print("|---|---|---|---|---|")
    for r in records:
        print(f"| {r['scene']} | {r['variant']} | {r['train_mean_rel_l2']:.3f} | "
              f"{r['train_worst_rel_l2']:.3f} | {r['train_mean_scaled_rel_l2']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
