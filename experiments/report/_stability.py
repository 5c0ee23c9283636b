"""Report section 5: the stability map.

For each solver and each failure-prone situation, fits from several seeded starts to a
*synthetic* target (the JAX image of a known "truth" VLM at the training views, so
that a correct fit is well defined), and records the fraction that converge, the final
error and an image of the worst run.

Situations:

- `perturb-<s>`: vertex positions perturbed by N(0, s) metres and colours by a factor
  exp(N(0, 0.2)), growing `s`;
- `horizon`: one wall face pushed through the floor (it crosses the floor receivers'
  horizon, where the clipped form factor switches branches), plus a small perturbation;
- `grid-range`: phase 2 with a grid whose `range` is too small (seed Figure 5.6), target
  from dense shading;
- `grid-overflow`: a grid whose candidate lists overflow (capacity 2), target dense;
- `impossible`: the target modulated by a checkerboard no VLM can produce;
- `dark` / `bright`: the target scaled by 1e-4 / 1e4.

Converged means: optim's fit ended without failure (status `converged` or `max_steps`,
finite) and the final relative L2 of the fitted VLM's images to the targets at the
training views is at most `TOL`; for `impossible` (no VLM reaches the target) it means
ending without failure and below the start error.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from ..scenes import SCENES
from ._common import NotRun, SectionResult, new_figure, quiet_grid_log, save_figure

TOL = 0.05
SCALE = {"dark": 1e-4, "bright": 1e4}


def config(mode):
    if mode == "smoke":
        return {"solvers": ("adam",), "seeds": 1, "perturb": (0.003, 0.01),
                "situations": ("perturb",), "steps": 2}
    if mode == "quick":
        # the grid situations (plain autodiff through the grid query: minutes per fit
        # here) and the rest run in the full size
        return {"solvers": ("lm", "adam"), "seeds": 2, "perturb": (0.01,),
                "situations": ("perturb", "horizon", "bright"), "steps": 4,
                "sponza": SPONZA["quick"]}
    # full: sized for the 30-minute budget (the grid situations differentiate through
    # the grid query, tens of seconds per fit here: LM and Adam only)
    return {"solvers": ("lm", "gn", "bfgs", "adam"), "seeds": 3,
            "perturb": (0.003, 0.03), "grid_solvers": ("lm", "adam"),
            "situations": ("perturb", "horizon", "grid-range", "grid-overflow",
                           "impossible", "dark", "bright"), "steps": 10,
            "sponza": SPONZA["full"]}


# the real-scene row: a generated Sponza VLM of `faces` faces as the truth, synthetic
# targets at `views` of `experiments/views/sponza_train.json` (`size` pixels), starts
# perturbed by `perturb` metres (the atrium is 30 m long) and colours x exp(N(0, 0.2));
# no LM: its dense Jacobian (about 6,000 parameters x 384,000 pairs) needs ~28 GB, which
# the memory preflight refuses
SPONZA = {
    "quick": {"faces": 200, "size": (32, 18), "views": 2, "perturb": (0.03,),
              "solvers": ("adam",), "seeds": 1, "steps": 4, "pixels": 128},
    "full": {"faces": 500, "size": (48, 27), "views": 3, "perturb": (0.03, 0.1),
             "solvers": ("bfgs", "adam"), "seeds": 2, "steps": 10, "pixels": 256},
}


from ._cornell import report_model  # noqa: E402


def _quiet(gbuild):
    def build(vlm):
        with quiet_grid_log():  # overflow is the situation being mapped
            return gbuild(vlm)

    return build


def _images(scene, vlm, views, grid_builder=None, model=None):
    import vlmfit

    grid = None if grid_builder is None else _quiet(grid_builder)(vlm)
    if model is None:
        model = report_model()  # the model the Cornell fits use (optim.DEFAULT_MODEL)
    return [np.asarray(vlmfit.render_view(scene, vlm, v.camera, v.lights, grid=grid,
                                          indirect_only=True, model=model).indirect)
            for v in views]


def _error(images, targets):
    num = sum(float(np.sum((np.asarray(a, np.float64) - b) ** 2))
              for a, b in zip(images, targets))
    den = sum(float(np.sum(np.asarray(b, np.float64) ** 2)) for b in targets)
    return float(np.sqrt(num / den)) if den > 0 else float("nan")


def _perturbed(vlm, sigma, seed, color_sigma=0.2):
    import vlmfit

    rng = np.random.default_rng(seed)
    v = np.asarray(vlm.vertices) + rng.normal(0.0, sigma, vlm.vertices.shape)
    c = np.asarray(vlm.colors) * np.exp(rng.normal(0.0, color_sigma, vlm.colors.shape))
    return vlmfit.VLM(v.astype(np.float32), np.asarray(vlm.faces), c.astype(np.float32),
                      np.asarray(vlm.ids))


def _horizon_start(scene, vlm):
    """`vlm` with the back-wall face nearest the floor pushed 5 cm below the floor at
    its lowest vertex (that face then crosses the floor receivers' horizon)."""
    import vlmfit

    names = np.array(scene.names)
    v = np.asarray(vlm.vertices).copy()
    f = np.asarray(vlm.faces)
    back = np.flatnonzero(names[np.asarray(vlm.ids)] == "back_wall")
    if len(back) == 0:
        back = np.arange(vlm.num_faces)
    tri = v[f[back]]
    k = back[np.argmin(tri[:, :, 1].min(1))]
    low = f[k][np.argmin(v[f[k], 1])]
    # detach the vertex so only this face moves
    v = np.concatenate([v, v[low:low + 1]])
    new = len(v) - 1
    faces = f.copy()
    faces[k][faces[k] == low] = new
    v[new, 1] = -0.05
    v[new, 2] -= 0.05
    return vlmfit.VLM(v.astype(np.float32), faces, np.asarray(vlm.colors), np.asarray(vlm.ids))


def _checker(img, block=3):
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    c = ((yy // block + xx // block) % 2).astype(np.float32)
    return img * (0.4 + 1.2 * c)[..., None]


class _Start:
    """`start(seed) -> VLM`: `base` perturbed; `problem_start` is the VLM the fit
    problem is built on (same topology as every start)."""

    def __init__(self, base, sigma, color_sigma=0.2):
        self.problem_start = base
        self.sigma, self.color_sigma = sigma, color_sigma

    def __call__(self, seed):
        return _perturbed(self.problem_start, self.sigma, seed, self.color_sigma)


def situations(ctx, cfg, truth):
    """Yield `(name, description, start, target_fn(images) -> images or None,
    grid_builder, criterion, problem key)`."""
    scene = ctx["cornell"].scene
    for name in cfg["situations"]:
        if name == "perturb":
            for s in cfg["perturb"]:
                yield (f"perturb-{s:g}", f"vertices +N(0, {s:g} m), colours x exp(N(0, 0.2))",
                       _Start(truth, s), None, None, "tol", "truth")
        elif name == "horizon":
            yield ("horizon", "a back-wall face pushed 5 cm through the floor",
                   _Start(_horizon_start(scene, truth), 0.003, 0.05), None, None, "tol",
                   "horizon")
        elif name in ("grid-range", "grid-overflow"):
            from vlmfit import build_grid

            from ._pareto import grid_bounds

            if name == "grid-range":
                gbuild = functools.partial(build_grid, resolution=(4, 4, 4),
                                           capacity=truth.num_faces, range=0.3,
                                           bounds=grid_bounds(scene))
                desc = "grid 4^3, range 0.3 (too small), target from dense shading"
            else:
                gbuild = functools.partial(build_grid, resolution=(4, 4, 4), capacity=2,
                                           range=4.0, bounds=grid_bounds(scene))
                desc = "grid 4^3, capacity 2 (lists overflow), target from dense shading"
            yield (name, desc, _Start(truth, 0.005), None, gbuild, "tol", name)
        elif name == "impossible":
            yield ("impossible", "target x checkerboard (0.4 / 1.6) no VLM can produce",
                   _Start(truth, 0.005), lambda imgs: [_checker(i) for i in imgs], None,
                   "progress", name)
        elif name in SCALE:
            sc = SCALE[name]
            yield (name, f"target x {sc:g}", _Start(truth, 0.005),
                   lambda imgs, sc=sc: [i * sc for i in imgs], None, "tol", name)


def _map_solvers(ctx, fitter, problem, scene, views, targets, start_fn, gbuild, crit,
                 name, desc, solvers, cfg, model, rows, worst):
    """Fit `problem` from `cfg["seeds"]` starts `start_fn(seed)` with each solver and
    append one row per solver to `rows` (and the worst run to `worst[name]`). The images
    (targets' model) are shaded with `model` (`None`: the report's), the fits with the
    problem's model; each row names both (`model`, `fit_model`)."""
    if model is None:
        model = report_model()  # the model the Cornell fits use (optim.DEFAULT_MODEL)
    for solver in solvers:
        errs, conv, statuses = [], [], []
        for seed in range(cfg["seeds"]):
            start = start_fn(seed)
            params = problem.param.params_from_vlm(start)
            start_err = _error(_images(scene, start, views, gbuild, model), targets)
            try:
                out = fitter.run(problem, solver, "full", cfg["steps"], params=params)
            except Exception as exc:  # noqa: BLE001 - a crash is a failure to map
                statuses.append(f"raised {type(exc).__name__}")
                errs.append(float("nan"))
                conv.append(False)
                continue
            imgs = _images(scene, out.vlm, views, gbuild, model)
            err = _error(imgs, targets)
            ctx.get("log", print)(f"    stability {name} {solver} seed {seed}: "
                                  f"{out.status}, error {err:.4g}, {out.seconds:.1f} s")
            ok = out.ok and np.isfinite(err) and (
                err <= TOL if crit == "tol" else err < start_err)
            errs.append(err)
            conv.append(bool(ok))
            statuses.append(out.status)
            key = (not ok, err if np.isfinite(err) else np.inf)
            if name not in worst or key > worst[name][0]:
                worst[name] = (key, solver, seed, targets[0], imgs[0], err, out.status)
        errs = np.asarray(errs, np.float64)
        fin = np.isfinite(errs)
        rows.append({"situation": name, "solver": solver, "model": model.name,
                     "fit_model": problem.model.name, "seeds": cfg["seeds"],
                     "converged": float(np.mean(conv)),
                     "median_error": float(np.median(errs[fin])) if fin.any() else np.nan,
                     "worst_error": float(np.max(errs[fin])) if fin.any() else np.nan,
                     "statuses": " ".join(sorted(set(statuses))),
                     "criterion": f"err<={TOL}" if crit == "tol" else "err<start",
                     "what": desc})


def sponza_views(width, height, count):
    """The first `count` views of `experiments/views/sponza_train.json` at `width x
    height` pixels."""
    import vlmfit

    out = []
    for v in SCENES["sponza"].load_views("train")[:count]:
        c = v.camera
        out.append(vlmfit.View(vlmfit.Camera(c.eye, c.target, c.up, c.fov_y, width, height),
                               tuple(v.lights)))
    return out


def _sponza_rows(ctx, scfg, fitter, rows, worst):
    """The real-scene row (see :data:`SPONZA`): perturbed starts on Sponza. Returns a
    note for the report (what was mapped, or why it was not run)."""
    if scfg is None:
        return None

    from ._common import cached_scene

    path = SCENES["sponza"].path()
    if not os.path.isfile(path):
        return f"The Sponza row was not run: the scene is missing ({path})."
    import optim

    scene = cached_scene(ctx, path)
    model = optim.model_for_scene(scene.num_triangles)
    views = sponza_views(*scfg["size"], scfg["views"])
    truth = optim.generate_vlm(scene, views, scfg["faces"], progress=False)
    targets = _images(scene, truth, views, model=model)
    tviews = [fitter.TrainingView(v.camera, tuple(v.lights), np.asarray(t, np.float32), None,
                                  name=f"sponza{k}") for k, (v, t) in enumerate(zip(views,
                                                                                    targets))]
    problem = fitter.FitProblem(scene, fitter.Parameterisation(truth), tviews,
                                pixels_per_view=scfg["pixels"], model=model)
    for s in scfg["perturb"]:
        _map_solvers(ctx, fitter, problem, scene, views, targets, _Start(truth, s), None,
                     "tol", f"sponza-perturb-{s:g}",
                     f"Sponza, {scfg['faces']}-face generated VLM: vertices +N(0, {s:g} m), "
                     "colours x exp(N(0, 0.2))", scfg["solvers"], scfg, model, rows, worst)
    w, h = scfg["size"]
    return (f"Sponza columns: the truth is a {scfg['faces']}-face VLM generated from "
            f"{len(views)} views of `experiments/views/sponza_train.json` ({w} x {h}), "
            f"shaded with the {model.name} model (the large-scene default), "
            f"{scfg['pixels']} pixels per view, {scfg['steps']} steps per fit, "
            f"{scfg['seeds']} seed(s).")


def run(ctx, out_dir, mode) -> SectionResult:
    from vlmfit import write_png

    from ._fit import Fitter

    res = SectionResult("5. Stability map")
    cfg = config(mode)
    fitter = Fitter(ctx)
    cb = ctx["cornell"]
    scene = cb.scene
    truth = cb.unfitted_vlm(0 if mode != "full" else "hand60")
    # synthetic targets at 3 of the training views (one per camera) keep each fit small
    views = cb.train_views[::4][:3] if len(cb.train_views) > 3 else cb.train_views
    model = report_model()  # the Cornell situations' images and targets
    base = _images(scene, truth, views, model=model)
    rows, worst = [], {}
    problems = {}  # one problem per target and grid: its compiled steps are reused
    for name, desc, start_fn, target_fn, gbuild, crit, pkey in situations(ctx, cfg, truth):
        targets = base if target_fn is None else target_fn(base)
        if pkey not in problems:
            tviews = [fitter.TrainingView(v.camera, tuple(v.lights),
                                          np.asarray(t, np.float32), None, name=f"train{k}")
                      for k, (v, t) in enumerate(zip(views, targets))]
            problems[pkey] = fitter.problem(
                start_fn.problem_start, mode, tviews,
                grid_builder=None if gbuild is None else _quiet(gbuild))
        problem = problems[pkey]
        solvers = cfg["solvers"] if gbuild is None else cfg.get("grid_solvers", cfg["solvers"])
        _map_solvers(ctx, fitter, problem, scene, views, targets, start_fn, gbuild, crit,
                     name, desc, solvers, cfg, model, rows, worst)
    sponza_note = _sponza_rows(ctx, cfg.get("sponza"), fitter, rows, worst)
    if not rows:
        raise NotRun("no situation could be set up")
    res.tables["stability"] = rows
    # the map
    sits = list(dict.fromkeys(r["situation"] for r in rows))
    solvers = list(dict.fromkeys(r["solver"] for r in rows))
    frac = np.full((len(solvers), len(sits)), np.nan)
    err = np.full_like(frac, np.nan)
    worst_e = np.full_like(frac, np.nan)
    for r in rows:
        i, j = solvers.index(r["solver"]), sits.index(r["situation"])
        frac[i, j], err[i, j] = r["converged"], r["median_error"]
        worst_e[i, j] = r["worst_error"]
    fig, (ax,) = new_figure(1, width=max(7.5, 1.2 * len(sits) + 2.5),
                            height=2.8 + 0.6 * len(solvers))
    im = ax.imshow(frac, vmin=0, vmax=1, cmap="RdYlGn", aspect="auto")
    for i in range(len(solvers)):
        for j in range(len(sits)):
            txt = ("not run" if np.isnan(frac[i, j]) else
                   f"{frac[i, j]:.0%}\n{err[i, j]:.3g}\n({worst_e[i, j]:.3g})")
            ax.text(j, i, txt, ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(sits)), sits, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(solvers)), solvers)
    ax.set_title(f"fraction of {cfg['seeds']} seed(s) converged, median final error "
                 "(worst seed)\n"
                 f"{cfg['steps']} steps per fit, truth VLM {truth.num_faces} faces"
                 + (f"; sponza-*: {cfg['sponza']['faces']} faces, {cfg['sponza']['seeds']} "
                    f"seed(s), {cfg['sponza']['steps']} steps" if sponza_note and
                    "not run" not in sponza_note else ""),
                 fontsize=9)
    fig.colorbar(im, ax=ax, fraction=0.03)
    save_figure(fig, os.path.join(out_dir, "stability_map.png"), ctx["machine_line"],
                f"synthetic targets at {len(views)} training views; converged = {TOL} "
                f"rel. L2 (impossible: below start); median of {cfg['seeds']} seeds, "
                "spread = the worst seed (in brackets)")
    res.figures.append("stability_map.png")
    # what the worst run of each situation looked like
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(len(worst), 3, figsize=(7.5, 2.4 * len(worst)), squeeze=False)
    from vlmfit import tonemap

    for row_axes, (name, (_, solver, seed, tgt, img, e, status)) in zip(axs, worst.items()):
        scale = float(np.percentile(tgt, 99)) or 1.0
        diff = np.abs(img - tgt)
        for ax, pic, title in zip(row_axes, (tgt, img, diff),
                                  ("target", f"{solver} seed {seed}: {status}",
                                   f"|error| (rel. L2 {e:.3g})")):
            ax.imshow(np.asarray(tonemap(pic, exposure=1.0 / scale)))
            ax.set_title(f"{name}: {title}" if title == "target" else title, fontsize=7)
            ax.axis("off")
        write_png(os.path.join(out_dir, f"stability_worst_{name}.png"),
                  np.concatenate([tgt, img, diff], 1), exposure=1.0 / scale)
    save_figure(fig, os.path.join(out_dir, "stability_failures.png"), ctx["machine_line"],
                "worst run per situation (non-converged first, then the largest error; "
                "single runs, no repeats); training view 0, one exposure per row (the "
                "target's 99th percentile)")
    res.figures.append("stability_failures.png")
    res.text.append("Converged: " + __doc__.split("Converged means: ")[1].strip())
    fit_models = sorted({r["fit_model"] for r in rows if not r["situation"].startswith(
        "sponza-")})
    res.text.append(f"Cornell situations: targets and fitted images shaded with the "
                    f"`{model.name}` model (column `model`), the fits with the "
                    + ", ".join(f"`{m}`" for m in fit_models)
                    + " model (column `fit_model`).")
    if sponza_note:
        res.text.append(sponza_note)
    return res
