"""The artist's edit of issue 21 on the Cornell box: make the red wall's bounce blue.

Start: the fitted 64-face VLM of the demo's generation (`vlmfit demo`'s settings:
9 training views, BFGS, shadowed model). The truth of the edit: one-bounce references of
the box whose red wall has the reflectance `(b, g, r)` of the red one (blue). Targets:
those references at 4 of the training views, masked to 0 on the red wall's own pixels
(an artist paints the light the wall throws, not the wall). Three edits are compared:

- `fit all faces`: `vlmfit fit --targets --masks` as it was: every face re-optimised;
- `fit --objects red_wall`: only the red wall's VLM faces move (positions and colours);
- `edit --tint`: no fit: the red wall's face colours times the albedo ratio
  `(b/r, 1, r/b)` (`vlmfit edit --object red_wall --tint ...`).

Measured on held-out views (a held-out camera, light, and both; truth and unmodified
truth at the same reference seed, so their difference has little noise), over the
pixels that are not the red wall's own (its own colour is its albedo, which no VLM edit
changes; the targets mask them out for the same reason):

- edit transfer `|(fit - start) - (truth - unmodified)| / |truth - unmodified|`
  (0: all of the edit carried over; 1: nothing did), goal <= 0.4;
- blue/red energy ratio (sum of blue over sum of red of the image) of the edit over the
  truth's, goal within 5 %;
- relative L2 to the truth, goal no worse than the start's.

Run: `python -m experiments.studies.artist_edit --out out/artist_edit` (2.5 min wall on a
2-core machine, 2 GB; the generated start VLM is kept in the folder and reused).
`--figure PATH` writes the README's picture.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np

import optim
import vlmfit
from optim import HELDOUT_NAMES
from vlmfit.internal import paint_exposure

EDIT_VIEWS = (0, 4, 8, 2)  # of optim.cornell_views' 9 training views: all 3 cameras and lights
OBJECT = "red_wall"


def blue_scene(scene, name=OBJECT):
    """`scene` with object `name`'s albedo `(r, g, b)` made `(b, g, r)`."""
    sel = scene.ids == scene.names.index(name)
    alb = scene.albedo.copy()
    alb[sel] = alb[sel][:, ::-1]
    return dataclasses.replace(scene, albedo=alb)


def edit_metrics(start_img, edit_img, truth, unmodified, keep):
    """The three goals' numbers for one held-out view (images `(H, W, 3)`) over the
    pixels `keep (H, W)` (all but the red wall's own: its own colour is the scene's
    albedo, not a bounce)."""
    start_img, edit_img, truth, unmodified = (np.asarray(a, np.float64)[keep] for a in
                                              (start_img, edit_img, truth, unmodified))
    d_truth = truth - unmodified
    d_edit = edit_img - start_img
    ratio = lambda im: float(im[:, 2].sum() / max(im[:, 0].sum(), 1e-30))  # noqa: E731
    return {"transfer": float(np.linalg.norm(d_edit - d_truth) / np.linalg.norm(d_truth)),
            "blue_red_vs_truth": ratio(edit_img) / ratio(truth),
            "rel_l2": optim.relative_l2(edit_img, truth),
            "unmodified_rel_l2": optim.relative_l2(start_img, unmodified)}


def start_vlm(scene, train, targets, out, steps, log):
    """The demo's generated and fitted 64-face VLM (kept in `out/start.ply`)."""
    path = os.path.join(out, "start.ply")
    if os.path.isfile(path):
        log(f"start VLM: {path} (kept)")
        return vlmfit.load_vlm(path)
    t0 = time.perf_counter()
    gen = optim.generate(scene, train, 64, targets=targets, solver="bfgs", max_steps=steps,
                         pixels_per_view=512, model="shadowed")
    vlm = gen.fit.vlm.with_names(scene.names)
    vlmfit.save_vlm(vlm, path)
    log(f"start VLM: generated and fitted in {time.perf_counter() - t0:.0f} s -> {path}")
    return vlm


def fit_edit(scene, start, views, targets, masks, steps, free_objects=()):
    """Fit `start` to the masked targets; `free_objects`: ids (empty: every face, with
    `vlmfit fit`'s default priors). With objects, the edit mode of `vlmfit fit --objects`:
    the other faces are frozen and the colour ridge (a pull towards the start colours,
    which the edit must leave) is off."""
    param = optim.Parameterisation(start, positions="free", free_objects=free_objects)
    tv = [optim.TrainingView(v.camera, v.lights, t, m) for v, t, m in
          zip(views, targets, masks)]
    priors = optim.Priors(ridge=0.0) if free_objects else optim.Priors()
    prob = optim.FitProblem(scene, param, tv, priors=priors, pixels_per_view=512,
                            model="shadowed")
    return optim.fit(prob, solver="bfgs", max_steps=steps, colors_linear=True).vlm


def run_artist_edit(out="out/artist_edit", size=64, gen_steps=300, edit_steps=100,
                    spp=256, heldout_spp=1024, figure=None, log=print):
    """Run the experiment into `out` (see the module docstring); returns the summary
    dict written to `out/summary.json`."""
    os.makedirs(out, exist_ok=True)
    scene = vlmfit.load_scene("cornell", width=size, height=size)
    blue = blue_scene(scene)
    red_id = scene.names.index(OBJECT)
    train, held = optim.cornell_views(size)
    refs, _ = optim.render_references(scene, train, spp=spp, seed=0)
    start = start_vlm(scene, train, refs, out, gen_steps, log)

    views = [train[k] for k in EDIT_VIEWS]
    targets, _ = optim.render_references(blue, views, spp=spp, seed=0)
    masks = [(vlmfit.render_gbuffer(scene, v.camera).ids.reshape(size, size) != red_id)
             .astype(np.float32) for v in views]
    truth, _ = optim.render_references(blue, held, spp=heldout_spp, seed=1000)
    unmod, _ = optim.render_references(scene, held, spp=heldout_spp, seed=1000)

    a = scene.albedo[scene.ids == red_id][0].astype(np.float64)
    tint = (a[2] / a[0], 1.0, a[0] / a[2])
    edits = {}
    t0 = time.perf_counter()
    edits["fit all faces"] = fit_edit(scene, start, views, targets, masks, edit_steps)
    t_all = time.perf_counter() - t0
    t0 = time.perf_counter()
    edits[f"fit --objects {OBJECT}"] = fit_edit(scene, start, views, targets, masks,
                                                edit_steps, free_objects=(red_id,))
    t_obj = time.perf_counter() - t0
    edits["edit --tint"] = vlmfit.edit_objects(start, [OBJECT], tint=tint)
    for name, vlm in edits.items():
        vlmfit.save_vlm(vlm, os.path.join(out, name.split()[0] + "_"
                                          + name.split()[-1].strip("-") + ".ply"))

    def render(vlm, v):
        return np.asarray(vlmfit.render_view(scene, vlm, v.camera, v.lights,
                                             indirect_only=True, model="shadowed").indirect)

    rows, images = [], {}
    for k, v in enumerate(held):
        s_img = render(start, v)
        keep = vlmfit.render_gbuffer(scene, v.camera).ids.reshape(size, size) != red_id
        m0 = edit_metrics(s_img, s_img, truth[k], unmod[k], keep)
        row = {"view": HELDOUT_NAMES[k], "start_rel_l2": m0["rel_l2"],
               "start_blue_red_vs_truth": m0["blue_red_vs_truth"],
               "start_vs_unmodified_rel_l2": m0["unmodified_rel_l2"]}
        images[k] = {"start": s_img, "truth": truth[k]}
        for name, vlm in edits.items():
            img = render(vlm, v)
            images[k][name] = img
            row[name] = edit_metrics(s_img, img, truth[k], unmod[k], keep)
        rows.append(row)
        log(f"{row['view']}: start rel L2 {row['start_rel_l2']:.3f} (to the unmodified "
            f"truth {row['start_vs_unmodified_rel_l2']:.3f}), blue/red "
            f"{row['start_blue_red_vs_truth']:.3f} of the truth's")
        for name in edits:
            m = row[name]
            log(f"  {name:>24}: transfer {m['transfer']:.3f}, blue/red {m['blue_red_vs_truth']:.3f}"
                f", rel L2 {m['rel_l2']:.3f}")
    summary = {"size": size, "gen_steps": gen_steps, "edit_steps": edit_steps, "spp": spp,
               "heldout_spp": heldout_spp, "edit_views": list(EDIT_VIEWS), "tint": tint,
               "fit_all_s": t_all, "fit_objects_s": t_obj, "heldout": rows}
    vlmfit.internal.atomic_write_text(os.path.join(out, "summary.json"),
                             json.dumps(summary, indent=1) + "\n")
    if figure:
        write_figure(figure, views[0], targets[0], masks[0], images[2],
                     render(start, views[0]), render(edits[f"fit --objects {OBJECT}"], views[0]),
                     rows[2])
    return summary


def write_figure(path, view, target, mask, held, start_img, fit_img, row):
    """The README's picture: the training view before, the masked painted target, after;
    the held-out camera + light: start, fit (--objects), truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    name = f"fit --objects {OBJECT}"
    exposure = paint_exposure(held["truth"])  # one exposure for all panels
    tm = lambda im: vlmfit.internal.paint_encode(im, exposure)  # noqa: E731
    masked = np.where(mask[..., None] > 0, target, 0.0)
    panels = [("before (training view)", tm(start_img)),
              ("target: blue wall, wall masked", tm(masked)),
              ("after: fit --objects red_wall", tm(fit_img)),
              ("held-out: start", tm(held["start"])),
              (f"held-out: fit (transfer {row[name]['transfer']:.2f})", tm(held[name])),
              ("held-out: truth", tm(held["truth"]))]
    fig, axes = plt.subplots(2, 3, figsize=(9, 6.4))
    for ax, (title, img) in zip(axes.ravel(), panels):
        ax.imshow(img, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    with vlmfit.internal.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="out/artist_edit")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--gen-steps", type=int, default=300)
    p.add_argument("--edit-steps", type=int, default=100)
    p.add_argument("--spp", type=int, default=256)
    p.add_argument("--heldout-spp", type=int, default=1024)
    p.add_argument("--figure", help="write the README picture (PNG) here")
    a = p.parse_args(argv)
    vlmfit.enable_compilation_cache()
    run_artist_edit(a.out, a.size, a.gen_steps, a.edit_steps, a.spp, a.heldout_spp, a.figure)


if __name__ == "__main__":
    main()
