"""Does the fit generalise to a new camera and light on a large scene? The training loss
and the held-out error of a 2,000-face generated VLM along the fit, per fit recipe
(receivers per view, what moves, the colour ridge, steps), on Sponza, Sibenik or
Conference with the `experiments/views/*_{train,heldout}.json` views.

Each row runs what `vlmfit generate` runs on a large scene (the generated start VLM,
the exact bounded colour stage, then the solver on positions and colours, `real`
model, `Priors()`) with one or more settings changed. Every
`--eval-every` steps (and after the colour stage, "step 0") the current VLM is rendered
at every pixel of the held-out view and scored against its 1,024-spp reference; the
training loss is recorded every step. `--validate` fits on the first three training
views only and scores the fourth as well (choose settings on it, not on the held-out
view). References are cached in `OUT/refs_SCENE_WxH.npz` (training 256 spp, seed 0;
held-out 1,024 spp, seed 1000, as the command renders them).

Writes `OUT/fit_generalise_SCENE.csv` (one row per recipe), `OUT/curve_SCENE.csv`
(one row per recipe and evaluated step) and `OUT/curve_SCENE.png` (held-out error and
training loss against step), atomically, and prints the table.

    python -m experiments.studies.fit_generalise --scene sponza [--rows default pixels2048 ...]
        [--size 96 54] [--budget 2000] [--eval-every 25] [--validate] [--oracle PIXELS]
        [--out DIR]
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
from ._gather import cached_references


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One fit setting: receivers per view, solver steps, what moves, the ridge weight
    (towards the albedo, or its least-squares multiple with `ridge_gain`), the solver, the
    training references' samples per pixel."""

    pixels: int = 256
    steps: int = 100
    positions: str = "free"
    ridge: float = 1e-2
    solver: str = "lbfgs"
    colors_linear: bool = True
    spp: int = 256
    ridge_gain: bool = False


def parse_recipe(spec: str) -> Recipe:
    """A recipe from comma-separated tokens changing :class:`Recipe`'s defaults (what
    `vlmfit generate` does today): `pN` pixels per view, `sN` steps, `rX` ridge, `sppN`
    training samples per pixel, `frozen` / `normal` positions, a solver name, `nolin`
    (no colour stage), `gain` (the ridge pulls towards the albedo's least-squares
    multiple, `Priors.ridge_gain`; `nogain` the albedo itself); `default`
    changes nothing. E.g. `p2048,r1e-3,spp1024`."""
    kw = {}
    for tok in spec.split(","):
        if tok == "default":
            continue
        if tok in ("frozen", "normal", "free"):
            kw["positions"] = tok
        elif tok in ("lbfgs", "bfgs", "adam", "gn-cg", "lm", "gn"):
            kw["solver"] = tok
        elif tok == "nolin":
            kw["colors_linear"] = False
        elif tok in ("gain", "nogain"):
            kw["ridge_gain"] = tok == "gain"
        elif tok.startswith("spp"):
            kw["spp"] = int(tok[3:])
        elif tok.startswith("p"):
            kw["pixels"] = int(tok[1:])
        elif tok.startswith("s"):
            kw["steps"] = int(tok[1:])
        elif tok.startswith("r"):
            kw["ridge"] = float(tok[1:])
        else:
            raise ValueError(f"unknown recipe token {tok!r} in {spec!r}")
    return Recipe(**kw)


def resized(views, size):
    import vlmfit

    if size is None:
        return list(views)
    w, h = size
    return [vlmfit.View(vlmfit.Camera(v.camera.eye, v.camera.target, v.camera.up,
                                      v.camera.fov_y, w, h), v.lights) for v in views]


def run_recipe(scene, start, train, tr, judged, judged_refs, recipe, eval_every, model):
    """Fit `start` to `train`/`tr` with `recipe`; returns `(curve rows, summary)`: the
    judged views' relative L2 every `eval_every` steps, the training loss every step."""
    import optim

    prob = optim.default_problem(scene, start, train, tr, positions=recipe.positions,
                                 pixels_per_view=recipe.pixels,
                                 priors=optim.Priors(ridge=recipe.ridge,
                                                     ridge_gain=recipe.ridge_gain),
                                 model=model)
    curve = []
    t_eval = [0.0]

    def judge(step, params, loss):
        t0 = time.perf_counter()
        vlm = prob.param.numpy_vlm(params)
        rows, _ = optim.evaluate_vlm(scene, vlm, judged, judged_refs, model=model)
        t_eval[0] += time.perf_counter() - t0
        curve.append({"step": step, "train_loss": loss,
                      **{f"judged_{k}": r["rel_l2"] for k, r in enumerate(rows)}})
        print(f"  step {step:>4}: loss {loss:.5g}, judged "
              + " ".join(f"{r['rel_l2']:.4f}" for r in rows), file=sys.stderr, flush=True)

    def callback(p):
        if p.step % eval_every == 0:
            judge(p.step, p.params, p.loss)

    t0 = time.perf_counter()
    rows0, _ = optim.evaluate_vlm(scene, start, judged, judged_refs, model=model)
    if recipe.steps == 0:
        res = optim.fit(prob, solver=recipe.solver, max_steps=0,
                        colors_linear=recipe.colors_linear)
    else:
        res = optim.fit(prob, solver=recipe.solver, max_steps=recipe.steps,
                        colors_linear=recipe.colors_linear, callback=callback)
    # after the colour stage (the loss before any solver step) and at the best params
    curve.insert(0, {"step": 0, "train_loss": res.losses[0]})
    judge(-1, res.params, res.best_loss)  # the fit's result (best parameters)
    final = curve.pop()
    wall = time.perf_counter() - t0 - t_eval[0]
    summary = {"unfitted": [r["rel_l2"] for r in rows0],
               "fitted": [final[f"judged_{k}"] for k in range(len(judged))],
               "fit_s": wall, "steps": res.steps, "status": res.status,
               "gain": float(np.median(np.asarray(prob.ridge_anchor)
                                       / np.maximum(np.asarray(start.colors), 1e-12))),
               "receivers": int(prob.data.target.shape[0]),
               "train_loss_start": res.losses[0], "train_loss_best": res.best_loss}
    return curve, summary


def plot(path, curves, labels, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import vlmfit

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for name, rows in curves.items():
        s = [r["step"] for r in rows if "judged_0" in r]
        for k, lab in enumerate(labels):
            ax[0].plot(s, [r[f"judged_{k}"] for r in rows if "judged_0" in r], "o-",
                       label=f"{name}: {lab}", ms=3)
        ax[1].semilogy([r["step"] for r in rows], [r["train_loss"] for r in rows],
                       label=name)
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("relative L2 (every pixel)")
    ax[0].set_title("judged views")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("training loss (0.5 |r|^2)")
    ax[1].set_title("training loss")
    ax[0].legend(fontsize=6)
    ax[1].legend(fontsize=6)
    fig.suptitle(title)
    fig.tight_layout()
    with vlmfit.internal.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", choices=list(SCENES), default="sponza")
    ap.add_argument("--rows", nargs="+", default=["default", "p2048"],
                    help="recipes (see parse_recipe), e.g. default p2048,r1e-3,spp1024")
    ap.add_argument("--budget", type=int, default=2000)
    ap.add_argument("--size", type=int, nargs=2, metavar=("W", "H"), default=None,
                    help="render every view at W x H (default: the files' 128 x 72)")
    ap.add_argument("--eval-every", type=int, default=25)
    ap.add_argument("--validate", action="store_true",
                    help="fit on training views 0-2, judge on view 3 and the held-out view")
    ap.add_argument("--oracle", type=int, metavar="PIXELS", default=0,
                    help="also fit the colours (positions frozen, ridge 1e-4) to the "
                         "held-out view's own reference at PIXELS receivers: the best any "
                         "colour fit of this start VLM could do there")
    ap.add_argument("--out", default="out/fit_generalise")
    args = ap.parse_args(argv)
    try:
        recipes = {r: parse_recipe(r) for r in args.rows}
    except ValueError as e:
        ap.error(str(e))

    import optim
    import vlmfit

    vlmfit.enable_compilation_cache()
    os.makedirs(args.out, exist_ok=True)
    scene = SCENES[args.scene].load()
    train = resized(SCENES[args.scene].load_views("train"),
                    args.size)
    held = resized(SCENES[args.scene].load_views("heldout"),
                   args.size)
    w, h = train[0].camera.width, train[0].camera.height
    def refs(kind, views, spp, seed):
        return cached_references(scene, views, spp, seed, os.path.join(
            args.out, f"refs_{args.scene}_{kind}_{w}x{h}_{spp}spp.npz"))[0]

    hd = refs("held", held, 1024, 1000)
    if args.validate:  # the validation view's reference: 1,024 spp, like a held-out one
        fit_views = train[:3]
        judged, labels = [train[3], held[0]], ["train view 3 (validation)", "held-out"]
        judged_refs = [refs("val", train, 1024, 2000)[3], hd[0]]
    else:
        fit_views = train
        judged, judged_refs, labels = held, hd, ["held-out"]
    model = vlmfit.REAL_SCENE_MODEL
    t0 = time.perf_counter()
    start = optim.generate_vlm(scene, fit_views, args.budget, offset=0.01)
    print(f"start VLM: {start.num_faces} faces in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)
    records, curves, curve_rows = [], {}, []
    tag = f"{args.scene}{'_validate' if args.validate else ''}"
    for name, rec in recipes.items():
        print(f"{name}: {rec}", file=sys.stderr, flush=True)
        fit_refs = refs("train", train, rec.spp, 0)[:len(fit_views)]
        curve, s = run_recipe(scene, start, fit_views, fit_refs, judged, judged_refs, rec,
                              args.eval_every, model)
        curves[name] = curve
        curve_rows += [{"row": name, **r} for r in curve]
        row = {"row": name, **dataclasses.asdict(rec), "receivers": s["receivers"],
               "steps_run": s["steps"], "status": s["status"], "fit_s": s["fit_s"],
               "gain": s["gain"],
               "train_loss_start": s["train_loss_start"],
               "train_loss_best": s["train_loss_best"], "load": os.getloadavg()[0]}
        for k, lab in enumerate(labels):
            row[f"{lab} unfitted"] = s["unfitted"][k]
            row[f"{lab} fitted"] = s["fitted"][k]
        records.append(row)
        print(f"{name}: " + ", ".join(f"{lab} {s['unfitted'][k]:.4f} -> {s['fitted'][k]:.4f}"
                                      for k, lab in enumerate(labels))
              + f" (gain {s['gain']:.3f}, fit {s['fit_s']:.0f} s, load {row['load']:.1f})",
              file=sys.stderr, flush=True)
        write_records(os.path.join(args.out, f"fit_generalise_{tag}.csv"), records)
        write_records(os.path.join(args.out, f"curve_{tag}.csv"), curve_rows)
        plot(os.path.join(args.out, f"curve_{tag}.png"), curves, labels,
             f"{args.scene}, {args.budget} faces, {w} x {h}")
    if args.oracle:
        prob = optim.default_problem(scene, start, held, hd, positions="frozen",
                                     pixels_per_view=args.oracle,
                                     priors=optim.Priors(ridge=1e-4, ridge_gain=True),
                                     model=model)
        y, _ = optim.fit_colors_linear(prob, prob.param.init())
        rows, _ = optim.evaluate_vlm(scene, prob.param.numpy_vlm(y), held, hd, model=model)
        print(f"oracle: colours fitted to the held-out view itself ({args.oracle} px): "
              f"held-out {rows[0]['rel_l2']:.4f}", file=sys.stderr, flush=True)
    print("| row | receivers | steps | " + " | ".join(f"{lab} unfitted -> fitted"
                                                      for lab in labels) + " | fit s |")
    print("|---|---|---|" + "---|" * len(labels) + "---|")
    for r in records:
        print(f"| {r['row']} | {r['receivers']} | {r['steps_run']} | "
              + " | ".join(f"{r[f'{lab} unfitted']:.3f} -> {r[f'{lab} fitted']:.3f}"
                           for lab in labels) + f" | {r['fit_s']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
