"""The fit, generate and evaluate workflows behind `vlmfit fit`, `vlmfit generate` and
`vlmfit evaluate`: fit a VLM, render it against the targets, and write the output folder.

An output folder holds `start.ply` and `vlm.ply`, per view `target_k`, `start_k`,
`fit_k` (EXR + PNG) and `error_k.png`, `loss.png`, `checkpoint.npz` and `summary.json`
(see :mod:`app._outputs`). Progress goes to :mod:`app._progress` (a bar on a terminal, a
log line at most every 10 s otherwise).
"""

from __future__ import annotations

import os
import time

import vlmfit
from optim import (
    DEFAULT_MODEL,
    SEARCH_BUDGETS,
    FitProblem,
    FitSettings,
    Parameterisation,
    TrainingView,
    check_render_memory,
    evaluate_vlm,
    fit,
    generate_vlm,
    heldout_samples,
    load_targets,
    preflight_generate,
    psnr,
    relative_l2,
    render_references,
    search_budget,
    sharded_fit_problem,
    shared_references,
)
from optim.internal import check_same_everywhere, gib
from vlmfit import VlmfitError

from ._outputs import write_loss_curve, write_summary, write_view_images
from ._progress import Progress


def progress_bar(total: int, desc: str):
    """`(bar, callback)`: a :class:`app._progress.Progress` of `total` steps and the
    :func:`optim.fit` callback that moves it (loss, best loss and solver beside it)."""
    bar = Progress(total, desc, "step")

    def callback(p):
        bar.update(p.step, loss=f"{p.loss:.4g}", best=f"{p.best_loss:.4g}", solver=p.solver)

    return bar, callback


def run_fit(scene, start, views, targets, weights, out: str, settings: FitSettings,
            label: str = "fit"):
    """Fit `start` to `targets` (one `(H, W, 3)` image per view; `weights`: per view
    `None` or a weight image, 0 = ignore the pixel) and write the output folder `out`.

    Returns `(summary, result)`: the dict written to `summary.json` (per view relative L2
    and PSNR of start and fit, over the weighted pixels) and the :class:`FitResult`."""
    s = settings
    check_render_memory(start, views, s.model)  # the evaluation renders after the fit
    os.makedirs(out, exist_ok=True)
    param = Parameterisation(start, positions=s.positions, free_objects=s.free_objects)
    tviews = [TrainingView(v.camera, v.lights, t, w, name=f"view {k}")
              for k, (v, t, w) in enumerate(zip(views, targets, weights))]
    make = sharded_fit_problem if s.distributed else FitProblem
    prob = make(scene, param, tviews, priors=s.priors, pixels_per_view=s.pixels,
                relative=s.relative, seed=s.seed, model=s.model)
    mesh = prob.mesh if s.distributed else None
    if s.distributed and s.resume:
        check_same_everywhere(os.path.isfile(os.path.join(out, "checkpoint.npz")),
                              "--resume: whether DIR/checkpoint.npz exists")
    writer = vlmfit.internal.is_writer()  # one process writes the outputs
    bar, callback = progress_bar(s.steps, label)
    if writer:
        vlmfit.save_vlm(start.with_model(prob.model), os.path.join(out, "start.ply"))
    t0 = time.perf_counter()
    try:
        res = fit(prob, solver=s.solver, max_steps=s.steps, tol=s.tol, callback=callback,
                  checkpoint_path=os.path.join(out, "checkpoint.npz"),
                  checkpoint_every=s.checkpoint_every, resume=s.resume, fallback=s.fallback,
                  learning_rate=s.learning_rate,
                  vlm_path=os.path.join(out, "vlm.ply") if writer else None,
                  colors_linear=s.colors_linear and param.colors)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    rows = []
    for k, (v, t, w) in enumerate(zip(views, targets, weights)):
        s_img = vlmfit.render_view(scene, start, v.camera, v.lights, indirect_only=True,
                                   model=s.model, mesh=mesh).indirect
        f_img = vlmfit.render_view(scene, res.vlm, v.camera, v.lights, indirect_only=True,
                                   model=s.model, mesh=mesh).indirect
        if writer:
            write_view_images(out, k, t, s_img, f_img)
        m = None if w is None else (w.reshape(w.shape[0], w.shape[1], -1).max(-1) > 0)
        tt, ss, ff = (t, s_img, f_img) if m is None else (t[m], s_img[m], f_img[m])
        rows.append({"view": k, "start_rel_l2": relative_l2(ss, tt),
                     "fit_rel_l2": relative_l2(ff, tt),
                     "start_psnr": psnr(ss, tt), "fit_psnr": psnr(ff, tt)})
    if writer:
        write_loss_curve(os.path.join(out, "loss.png"), res.losses, res.times,
                         title=f"{label}: {res.solvers[-1] if res.solvers else ''}")
    summary = {"command": label, "faces": res.vlm.num_faces, "positions": s.positions,
               "model": vlmfit.shading_model(s.model).to_dict(), "solver": s.solver,
               "fit": res.summary(), "fit_wall_s": wall, "views": rows, "losses": res.losses}
    if writer:
        write_summary(os.path.join(out, "summary.json"), summary)
    return summary, res


def fit_to_folder(scene, start, views, out: str, settings: FitSettings, targets=None,
                  masks=None, log=print):
    """`vlmfit fit`: fit `start` to artist `targets` (image paths, optional `masks`) or,
    without them, to references rendered at `settings.spp` for `views`; writes `out`
    (see :func:`run_fit`). Returns `(summary, result)`."""
    if targets or masks:
        images, weights = load_targets(views, targets, masks)
    else:
        log(f"rendering {len(views)} reference(s) at {settings.spp} spp ...")
        refs = shared_references if settings.distributed else render_references
        images, _ = refs(scene, views, spp=settings.spp, seed=settings.seed)
        weights = [None] * len(views)
    return run_fit(scene, start, views, images, weights, out, settings)


def run_generate(scene, views, budget: int, out: str, settings: FitSettings, heldout=(),
                 tolerance: float | None = None, offset: float = 0.01, log=print,
                 heldout_spp: int | None = None):
    """`vlmfit generate`: a VLM of `budget` faces from `scene` (see
    :func:`optim.generate_vlm`), fitted to references of `views`, written to `out`.

    With `tolerance`, first search the smallest budget up to `budget` whose fitted VLM
    reaches that worst held-out relative L2 (needs `heldout` views). `heldout_spp`: the
    held-out references' samples per pixel (default `max(settings.spp, 1024)`: their
    noise is part of the error they measure). A fit that would not fit in memory is
    refused before the references are rendered (:func:`preflight_generate`). Returns
    `(summary, result)`; the summary adds `budget`, the search's `budget_curve`, the
    memory estimate, timings and, with held-out views, their start and fit errors."""
    s = settings
    if budget is None or budget < 1:
        raise VlmfitError(f"--budget must be at least 1, got {budget}")
    if tolerance is not None and not heldout:
        raise VlmfitError("--tolerance needs --heldout views")
    hspp = heldout_samples(s.spp, heldout_spp)
    if hspp < 1:
        raise VlmfitError(f"--heldout-spp must be at least 1, got {hspp}")
    est = preflight_generate(views, budget, s)
    log(f"memory: about {gib(est.total)} for {est.receivers:,} receivers x {budget:,} faces")
    times = {}
    t0 = time.perf_counter()
    log(f"rendering {len(views)} reference(s) at {s.spp} spp"
        + (f" and {len(heldout)} held-out at {hspp} spp" if heldout else "") + " ...")
    refs = shared_references if s.distributed else render_references
    targets, _ = refs(scene, views, spp=s.spp, seed=s.seed)
    hrefs = refs(scene, heldout, spp=hspp, seed=s.seed + 1000)[0] \
        if heldout else []
    times["references_s"] = time.perf_counter() - t0
    curve = None
    if tolerance is not None:
        def report(row):
            log(f"  budget {row['budget']:>4}: held-out worst relative L2 "
                f"{row['start_rel_l2']:.3f} -> {row['heldout_rel_l2']:.3f} "
                f"({row['fit_s']:.1f} s)")

        best, curve = search_budget(
            scene, views, heldout, tolerance,
            budgets=[b for b in SEARCH_BUDGETS if b < budget] + [budget], targets=targets,
            heldout_refs=hrefs, callback=report, solver=s.solver, max_steps=s.steps,
            positions=s.positions, pixels_per_view=s.pixels, colors_linear=s.colors_linear,
            priors=s.priors, offset=offset, model=s.model)
        if best is None:
            log(f"no budget up to {budget} reached held-out relative L2 {tolerance}; "
                "fitting the largest")
        else:
            budget = best.vlm.num_faces
    t0 = time.perf_counter()
    start = generate_vlm(scene, views, budget, offset=offset).with_names(scene.names)
    times["generation_s"] = time.perf_counter() - t0
    log(f"generated {start.num_faces} faces in {times['generation_s']:.1f} s; fitting ...")
    t0 = time.perf_counter()
    summary, res = run_fit(scene, start, views, targets, [None] * len(views), out, s,
                           label="generate")
    times["fit_s"] = time.perf_counter() - t0
    summary["budget"] = budget
    summary["memory_estimate_bytes"] = est.total
    summary["times"] = times
    summary["heldout_spp"] = hspp
    if curve is not None:
        summary["budget_curve"] = curve
        summary["tolerance"] = tolerance
    if heldout:
        hs, _ = evaluate_vlm(scene, start, heldout, hrefs, model=s.model)
        hf, _ = evaluate_vlm(scene, res.vlm, heldout, hrefs, model=s.model)
        summary["heldout"] = [{"view": a["view"], "start_rel_l2": a["rel_l2"],
                               "fit_rel_l2": b["rel_l2"], "start_psnr": a["psnr"],
                               "fit_psnr": b["psnr"]} for a, b in zip(hs, hf)]
    if vlmfit.internal.is_writer():
        write_summary(os.path.join(out, "summary.json"), summary)
    return summary, res  # run_fit's fit wrote the VLM to out/vlm.ply


def run_evaluate(scene, vlm, views, spp: int = 1024, seed: int = 1000, model=None,
                 json_path: str | None = None, source: str | None = None):
    """`vlmfit evaluate`: references of `views` at `spp` (view `k` with seed `seed + k`)
    and `vlm`'s rows against them (:func:`optim.evaluate_vlm`, noise floors included;
    `model`: `None` = the one `vlm` records, else :data:`DEFAULT_MODEL`); also written to
    `json_path` when given (with `source`, the VLM's file, and the model). Returns the
    rows."""
    model = vlmfit.model_of(vlm, model, DEFAULT_MODEL)
    if spp is None or spp < 1:
        raise VlmfitError(f"--spp must be at least 1, got {spp}")
    check_render_memory(vlm, views, model)  # before the references' work
    refs, errs = render_references(scene, views, spp=spp, seed=seed)
    rows, _ = evaluate_vlm(scene, vlm, views, refs, errs, model=model)
    if json_path:
        write_summary(json_path, {"vlm": source, "faces": vlm.num_faces, "spp": spp,
                                  "model": model.to_dict(), "views": rows})
    return rows
