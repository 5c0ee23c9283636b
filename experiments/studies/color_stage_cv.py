"""What the exact colour stage can do for a new camera and light, judged on training views
held back and on the held-out view, and where the held-out error sits.

Input: an output folder of `vlmfit generate` on Sponza, Sibenik or Conference with the
`experiments/views/SCENE_{train,heldout}.json` views (its `start.ply` and `target_K.exr`,
the 256-spp training references). For fixed geometry the VLM image is linear in the face
colours, so one design matrix over **every pixel** of the training views and of the
held-out view (the `large` model, :meth:`optim.FitProblem.color_design`; cached in
`OUT/design_SCENE.npz`) gives every variant's image without rendering again. Each variant
solves the bounded colour problem (:func:`optim.fit_colors_linear`'s system, colours >= 0)
on 256 random pixels a training view and is scored by relative L2 over every pixel of

- the held-out view (1,024-spp reference, seed 1000, as the command renders it), and
- each training view left out of its own solve (leave-one-view-out: fit on the other
  three, score the fourth against its 256-spp reference): the judge to choose on.

Variants: `pixels` `noedge` (what the fit sampled: pixels next to an object-id change
excluded) or `all`; `weighting` `global` (the fit's data term: one normalisation over all
views) or `start` (each view divided by its target norm times its start error, so a view
the start misses badly does not dominate); `ridge` the pull towards the anchor (`inf`:
the anchor itself); `gain` whether the anchor is the least-squares multiple of the start
colours (`optim.Priors.ridge_gain`) or the start colours.

Also prints where the start's held-out error sits: its share in pixels next to an
object-id change, in the largest pixels, and near the held-out light.

    python -m experiments.studies.color_stage_cv --scene sponza --folder DIR [--out DIR]
        [--ridges 1e-3 1e-2 inf] [--weightings global start] [--pixels noedge all]

Writes `OUT/color_stage_cv_SCENE.csv` atomically and prints the table.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES
from ._gather import cached_references


def build_design(scene, train, held, folder, held_ref, path):
    """`dict(a (N, 3, T), b (N, 3), seg (V + 1, 2), c0 (T, 3), free (T,), pairs, edge (N,))`
    over every covered pixel of the training views and the held-out view (last segment),
    cached at `path`."""
    import optim
    import vlmfit
    from optim import FitProblem, TrainingView

    if os.path.exists(path):
        return dict(np.load(path))
    start = vlmfit.load_vlm(os.path.join(folder, "start.ply"))
    targets = [vlmfit.read_image(os.path.join(folder, f"target_{k}.exr"))
               for k in range(len(train))]
    views = list(train) + list(held)
    t0 = time.perf_counter()
    prob = FitProblem(scene, optim.Parameterisation(start, positions="frozen"),
                      [TrainingView(v.camera, v.lights, t)
                       for v, t in zip(views, targets + list(held_ref))],
                      pixels_per_view=10 ** 7, exclude_edges=False,
                      model=vlmfit.LARGE_FACE_MODEL)
    a, b = prob.color_design(prob.param.init())
    edge = np.concatenate([gb.edge_mask().ravel()[i]
                           for gb, i in zip(prob.gbuffers, prob.pixel_index)])
    d = {"a": a.astype(np.float32), "b": b, "seg": np.asarray(prob.segments),
         "c0": np.asarray(start.colors, np.float64), "free": np.asarray(prob.param._face_free),
         "pairs": np.asarray(prob._pairs), "edge": edge}
    with vlmfit.internal.atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **d)
    print(f"design {a.shape} in {time.perf_counter() - t0:.0f} s", file=sys.stderr,
          flush=True)
    return d


class ColourStage:
    """The bounded colour problem on row subsets of a cached design."""

    def __init__(self, d, pixels_per_view: int = 256, seed: int = 0):
        self.a, self.b = d["a"], d["b"]
        self.seg, self.c0 = d["seg"], np.asarray(d["c0"], np.float64)
        self.free, self.pairs, self.edge = d["free"], d["pairs"], d["edge"]
        self.nv = len(self.seg) - 1
        rng = np.random.default_rng(seed)
        self.subsets = {}
        for mode in ("noedge", "all"):
            subs = []
            for a, b in self.seg[:self.nv]:
                rows = np.arange(a, b)
                if mode == "noedge":
                    rows = rows[~self.edge[a:b]]
                subs.append(np.sort(rng.choice(rows, min(pixels_per_view, len(rows)),
                                               replace=False)))
            self.subsets[mode] = subs

    def error(self, colors, v: int, rows=None) -> float:
        """Relative L2 of view `v` (every pixel, or `rows`) with `colors (T, 3)`."""
        a, b = self.seg[v]
        rows = np.arange(a, b) if rows is None else rows
        p = np.einsum("nct,tc->nc", self.a[rows], colors)
        return float(np.linalg.norm(p - self.b[rows]) / np.linalg.norm(self.b[rows]))

    def solve(self, views, pixels: str, weighting: str, ridge: float, gain: bool):
        """Colours `(T, 3)` fitted on training `views` (their sampled rows)."""
        from optim import bounded_colors, start_gain

        rows = [self.subsets[pixels][v] for v in views]
        if weighting == "global":
            s = [1.0] * len(rows)
        else:  # each view by its target norm times its start error
            s = [1.0 / (np.linalg.norm(self.b[r]) * self.error(self.c0, v, r))
                 for v, r in zip(views, rows)]
        a = np.concatenate([self.a[r] * si for r, si in zip(rows, s)]).astype(np.float64)
        b = np.concatenate([self.b[r] * si for r, si in zip(rows, s)])
        k = 1.0 / np.linalg.norm(b)  # the fit's normalisation: data term = relative L2^2
        a *= k
        b *= k
        anchor = self.c0 * (start_gain(a, b, self.c0, self.free) if gain else 1.0)
        out = anchor.copy()
        if np.isfinite(ridge):
            out[self.free] = bounded_colors(a, b, anchor, self.free, self.pairs, ridge, 0.0)[0]
        return out


def error_sites(scene, held, d):
    """Where the start's held-out squared error sits: lines of text."""
    import vlmfit

    a, b = d["seg"][-1]
    p = np.einsum("nct,tc->nc", d["a"][a:b], np.asarray(d["c0"], np.float64))
    e2 = ((p - d["b"][a:b]) ** 2).sum(-1)
    t2 = (d["b"][a:b] ** 2).sum(-1)
    edge = d["edge"][a:b]
    out = [f"held-out start {np.sqrt(e2.sum() / t2.sum()):.4f} over {len(e2)} pixels; "
           f"{edge.mean() * 100:.0f} % of them next to an object-id change hold "
           f"{e2[edge].sum() / e2.sum() * 100:.0f} % of the squared error (the others "
           f"alone: {np.sqrt(e2[~edge].sum() / t2[~edge].sum()):.4f})"]
    s = np.sort(e2)[::-1]
    out.append("largest pixels' share of the squared error: " + ", ".join(
        f"{k}: {s[:k].sum() / s.sum() * 100:.0f} %" for k in (10, 50, 200)))
    gb = vlmfit.render_gbuffer(scene, held[0].camera)
    lp = np.asarray(held[0].lights[0].position)
    dist = np.linalg.norm(gb.position.reshape(-1, 3) - lp, axis=1)
    # the design's rows are the covered pixels in raster order
    dist = dist[gb.coverage.reshape(-1)]
    for r in (2.0, 4.0):
        m = dist <= r
        out.append(f"pixels within {r:g} m of the held-out light: {m.mean() * 100:.1f} % of "
                   f"pixels, {e2[m].sum() / e2.sum() * 100:.0f} % of the squared error; "
                   f"the rest alone {np.sqrt(e2[~m].sum() / t2[~m].sum()):.4f}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", choices=list(SCENES), default="sponza")
    ap.add_argument("--folder", required=True, help="a `vlmfit generate` output folder")
    ap.add_argument("--ridges", nargs="+", type=float, default=[1e-3, 1e-2, float("inf")])
    ap.add_argument("--weightings", nargs="+", choices=["global", "start"],
                    default=["global", "start"])
    ap.add_argument("--pixels", nargs="+", choices=["noedge", "all"],
                    default=["noedge", "all"])
    ap.add_argument("--gains", nargs="+", choices=["gain", "nogain"],
                    default=["gain", "nogain"])
    ap.add_argument("--out", default="out/color_stage_cv")
    args = ap.parse_args(argv)

    import vlmfit

    vlmfit.enable_compilation_cache()
    os.makedirs(args.out, exist_ok=True)
    scene = SCENES[args.scene].load()
    train = SCENES[args.scene].load_views("train")
    held = SCENES[args.scene].load_views("heldout")
    w, h = held[0].camera.width, held[0].camera.height
    href, _ = cached_references(scene, held, 1024, 1000, os.path.join(
        args.out, f"refs_{args.scene}_held_{w}x{h}_1024spp.npz"))
    d = build_design(scene, train, held, args.folder, href,
                     os.path.join(args.out, f"design_{args.scene}.npz"))
    for line in error_sites(scene, held, d):
        print(line)
    cs = ColourStage(d)
    nv = cs.nv
    start = [cs.error(cs.c0, v) for v in range(nv + 1)]
    print(f"start: held-out {start[-1]:.4f}, training views "
          + " ".join(f"{e:.3f}" for e in start[:-1]))
    records = []
    for px, wt, gain, ridge in itertools.product(args.pixels, args.weightings, args.gains,
                                                 args.ridges):
        g = gain == "gain"
        c = cs.solve(range(nv), px, wt, ridge, g)
        loo = [cs.error(cs.solve([u for u in range(nv) if u != v], px, wt, ridge, g), v)
               for v in range(nv)]
        rec = {"scene": args.scene, "pixels": px, "weighting": wt, "gain": g,
               "ridge": ridge, "heldout": cs.error(c, nv),
               "heldout_start": start[-1], "loo_mean": float(np.mean(loo)),
               "loo_mean_start": float(np.mean(start[:-1])),
               **{f"loo_{v}": e for v, e in enumerate(loo)}}
        records.append(rec)
        print(f"{px:6s} {wt:6s} {gain:6s} ridge {ridge:<7g}: held-out {rec['heldout']:.4f} "
              f"(start {start[-1]:.4f}), left-out training views "
              + " ".join(f"{e:.3f}" for e in loo)
              + f" mean {rec['loo_mean']:.4f} (start {rec['loo_mean_start']:.4f})",
              flush=True)
        write_records(os.path.join(args.out, f"color_stage_cv_{args.scene}.csv"), records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
