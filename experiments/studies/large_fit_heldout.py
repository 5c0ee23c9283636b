"""Does a fit of a large-face VLM generalise to a held-out camera and light? Sponza at a
budget of 2,000 faces, the 4 training views of `experiments/views/sponza_train.json`,
judged on `sponza_heldout.json`, for several shading models and fit settings.

Each row runs what `vlmfit generate --budget 2000` runs (:func:`optim.generate`: the
generated VLM, the exact bounded colour stage, then L-BFGS on positions and colours)
with one setting changed, and reports the held-out relative L2 before and after the fit
and the worst training view's. The references are the command's (training 256 spp,
held-out 1,024 spp, the views' own 128 x 72) and are rendered once and kept in
`OUT/references.npz`. Writes `OUT/large_fit_heldout.csv` (atomically) and a table.

    python -m experiments.studies.large_fit_heldout [--rows seed real ...] [--steps 100]
        [--budget 2000] [--out out/large_fit_heldout]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES


def rows():
    """name -> (model, optim.generate keyword arguments)."""
    import optim
    import vlmfit

    big = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, phase1_spacing=0.5,
                              exclusion="visibility", occlusion_spacing=1.0,
                              occlusion_weighting="form_factor")
    unocc = vlmfit.ShadingModel(phase1_spacing=0.5, exclusion="visibility")
    slack = vlmfit.ShadingModel(quadrature=1, indirect_shadows=True, phase1_spacing=0.5,
                                exclusion="visibility", occlusion_spacing=1.0,
                                occlusion_weighting="form_factor", occlusion_slack=0.5)
    return {
        "seed": ("seed", {}),
        "real": ("real", {}),
        "real, occlusion 1 m form-factor": (big, {}),
        "phase 1 0.5 m, visibility, no occlusion": (unocc, {}),
        "seed, ridge 1": ("seed", {"priors": optim.Priors(ridge=1.0)}),
        "seed, ridge 0.1": ("seed", {"priors": optim.Priors(ridge=0.1)}),
        "seed, colours only": ("seed", {"positions": "frozen"}),
        "seed, no fit (colour stage only)": ("seed", {"max_steps": 0}),
        "seed, ridge towards gain x albedo": ("seed", {"priors": optim.Priors(ridge_gain=True)}),
        "real, ridge towards gain x albedo": ("real", {"priors": optim.Priors(ridge_gain=True)}),
        "real, ridge 1 towards gain x albedo": ("real", {"priors": optim.Priors(
            ridge=1.0, ridge_gain=True)}),
        "real, ridge 10 towards gain x albedo": ("real", {"priors": optim.Priors(
            ridge=10.0, ridge_gain=True)}),
        "real, ridge 100 towards gain x albedo": ("real", {"priors": optim.Priors(
            ridge=100.0, ridge_gain=True)}),
        "real, occlusion 1 m ff slack 0.5 m, ridge towards gain x albedo": (
            slack, {"priors": optim.Priors(ridge_gain=True)}),
        "real, colours only, ridge towards gain x albedo": (
            "real", {"priors": optim.Priors(ridge_gain=True), "positions": "frozen"}),
        # the large-face model with occlusion_keep (vlmfit.LARGE_FACE_MODEL)
        "large, ridge towards gain x albedo": (
            "large", {"priors": optim.Priors(ridge_gain=True)}),
        "large, colour stage only, ridge towards gain x albedo": (
            "large", {"priors": optim.Priors(ridge_gain=True), "max_steps": 0}),
        "large, colours only, ridge towards gain x albedo": (
            "large", {"priors": optim.Priors(ridge_gain=True), "positions": "frozen"}),
        "large, 1024 pixels per view, ridge towards gain x albedo": (
            "large", {"priors": optim.Priors(ridge_gain=True), "pixels_per_view": 1024}),
    }


def references(scene, train, held, path):
    import optim

    if os.path.exists(path):
        z = np.load(path)
        return list(z["train"]), list(z["held"])
    t0 = time.perf_counter()
    tr, _ = optim.render_references(scene, train, spp=256, seed=0)
    hd, _ = optim.render_references(scene, held, spp=1024, seed=1000)
    import vlmfit

    with vlmfit.internal.atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, train=np.stack(tr), held=np.stack(hd))
    print(f"references {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return tr, hd


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    table = rows()
    ap.add_argument("--rows", nargs="+", default=list(table), help=", ".join(table))
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--budget", type=int, default=2000)
    ap.add_argument("--no-train-eval", action="store_true",
                    help="skip scoring the training views (every pixel of 4 views)")
    ap.add_argument("--out", default="out/large_fit_heldout")
    args = ap.parse_args(argv)

    import optim
    import vlmfit

    vlmfit.enable_compilation_cache()
    os.makedirs(args.out, exist_ok=True)
    scene = SCENES["sponza"].load()
    train = SCENES["sponza"].load_views("train")
    held = SCENES["sponza"].load_views("heldout")
    tr, hd = references(scene, train, held, os.path.join(args.out, "references.npz"))
    records = []
    for name in args.rows:
        model, kw = table[name]
        kw = {"max_steps": args.steps, "solver": "lbfgs", **kw}
        t0 = time.perf_counter()
        res = optim.generate(scene, train, args.budget, targets=tr, heldout_views=held,
                             heldout_refs=hd, model=model, **kw)
        sec = time.perf_counter() - t0
        nan = [{"rel_l2": float("nan")}]
        tr_start, tr_fit = (nan, nan) if args.no_train_eval else (
            optim.evaluate_vlm(scene, res.start, train, tr, model=model)[0],
            optim.evaluate_vlm(scene, res.vlm, train, tr, model=model)[0])
        rec = {"row": name, "model": vlmfit.shading_model(model).name,
               "heldout_start": res.heldout_start[0]["rel_l2"],
               "heldout_fit": res.heldout_fit[0]["rel_l2"],
               "train_worst_start": max(r["rel_l2"] for r in tr_start),
               "train_worst_fit": max(r["rel_l2"] for r in tr_fit),
               "train_mean_fit": float(np.mean([r["rel_l2"] for r in tr_fit])),
               "seconds": sec, "load": os.getloadavg()[0]}
        records.append(rec)
        print(f"{name}: held-out {rec['heldout_start']:.3f} -> {rec['heldout_fit']:.3f}, "
              f"worst training {rec['train_worst_start']:.3f} -> {rec['train_worst_fit']:.3f}"
              f" ({sec:.0f} s, load {rec['load']:.1f})", file=sys.stderr, flush=True)
        write_records(os.path.join(args.out, "large_fit_heldout.csv"), records)
    print("| row | held-out start | held-out fit | worst training start | fit | s |")
    print("|---|---|---|---|---|---|")
    for r in records:
        print(f"| {r['row']} | {r['heldout_start']:.3f} | {r['heldout_fit']:.3f} | "
              f"{r['train_worst_start']:.3f} | {r['train_worst_fit']:.3f} | "
              f"{r['seconds']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
