"""Report section 3b: error against VLM size on a large scene (Sponza), unfitted against
fitted, with the pipeline of `vlmfit generate` and its defaults.

Scene: Sponza (`sponza-dabrovic/sponza.obj` of the test scenes, read in place), the 4
training views of `experiments/views/sponza_train.json` and the held-out camera + light
of `sponza_heldout.json` (the views' own 128 x 72). The smoke size runs the same code
on the Cornell box (the report's own training and held-out views and references) to
test the path in seconds.

For every budget N, what `vlmfit generate --budget N` does, with the library's settings
that the command's defaults are (:func:`generate_settings`: `optim.FitSettings()`, on a
scene of more than `optim.LARGE_SCENE_TRIANGLES` triangles the `large` model, the
held-out samples of `optim.heldout_samples`): the generated start VLM
(:func:`optim.start_from_faces` of the faces the training views see or light, computed
once for all budgets), the exact bounded colour stage and the solver on positions and
colours (:func:`optim.default_problem`, :func:`optim.fit`), scored by
:func:`optim.evaluate_vlm` on the held-out view (relative L2 of the indirect image
against the one-bounce path-traced reference; references rendered once for all sizes).
The fit runs at the command's pixels per view, halved until the memory preflight
(:func:`optim.preflight_generate`, the machine's available memory or
`VLMFIT_MEMORY_LIMIT`) accepts it, down to :data:`MIN_PIXELS`; a size that still does not
fit is reported unfitted with the preflight's reason.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import os
import resource
import time

import numpy as np

from ..scenes import SCENES
from ._common import (
    NotRun,
    SectionResult,
    cached_scene,
    new_figure,
    save_figure,
    write_csv,
)

TITLE = "3b. Error against VLM size on a large scene (Sponza)"
# issue 22's goal for the Sponza held-out camera + light
TARGET = 0.15
# the fit's pixels per view are halved (from the command's default) until the memory
# preflight accepts them; below this many a size is reported unfitted
MIN_PIXELS = 32
TRAIN_FILE = SCENES["sponza"].train_file
HELDOUT_FILE = SCENES["sponza"].heldout_file

# budgets and solver steps per report size (steps None: the command's default); the
# smoke size fits one small Cornell VLM for one step (its cost is the compilation, ~15 s)
CONFIG = {
    "smoke": {"scene": "cornell", "sizes": (8,), "steps": 1},
    "quick": {"scene": "sponza", "sizes": (500, 2000), "steps": 10},
    "full": {"scene": "sponza", "sizes": (500, 1000, 2000, 4000, 8000, 16000),
             "steps": None},
}


@dataclasses.dataclass
class Inputs:
    """What every size shares: the scene (and the `--scene` argument that names it),
    training views and their reference images, the held-out views, their references and
    the references' own noise (relative L2 of the Monte Carlo standard error), a
    description, and the seconds the references took."""

    scene: object
    scene_arg: str
    train: list
    targets: list
    heldout: list
    heldout_refs: list
    noise: float
    where: str
    references_s: float = 0.0


def generate_settings(scene, scene_arg: str):
    """The :class:`optim.FitSettings` and held-out samples per pixel that `vlmfit
    generate --scene SCENE_ARG` uses without further options: the library's defaults
    (`optim.FitSettings()`, :func:`optim.heldout_samples`) with the model by scene size
    (:func:`optim.model_for_scene`, by name as the command passes it). Returns
    `(settings, heldout_spp)`; `scene_arg` only names the scene."""
    import optim

    s = optim.FitSettings(model=optim.model_for_scene(scene.num_triangles).name)
    return s, optim.heldout_samples(s.spp)


def fit_pixels(views, budget: int, settings, available=None):
    """`(pixels, estimate, reason)`: the largest pixels per view, the command's default
    halved until :func:`optim.preflight_generate` accepts the fit of a `budget`-face VLM
    to `views`, and its :class:`optim.MemoryEstimate`; `(None, None, reason)` with the
    preflight's one-line refusal when even :data:`MIN_PIXELS` does not fit. `available`:
    bytes (default: what the preflight finds)."""
    import optim
    from vlmfit import VlmfitError

    px = int(settings.pixels)
    while True:
        try:
            est = optim.preflight_generate(views, budget, dataclasses.replace(
                settings, pixels=px), available)
            return px, est, None
        except VlmfitError as exc:
            if px // 2 < MIN_PIXELS:
                return None, None, f"{exc} (at {px} pixels per view)"
            px //= 2


def _repo_path(path: str) -> str:
    """`path` relative to the repository root (for the report's text)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return os.path.relpath(path, root)


def sponza_path() -> str:
    """Sponza in the test scenes' folder (:func:`vlmfit.scene_path`, `VLMFIT_SCENES`);
    :class:`NotRun` if it is missing."""

    path = SCENES["sponza"].path()
    if not os.path.isfile(path):
        raise NotRun(f"Sponza is missing ({path})")
    return path


def sponza_inputs(ctx, settings_for) -> Inputs:
    """Sponza, its training and held-out view files and their references (the
    command's samples per pixel and seeds, as :func:`app.run_generate` renders them)."""
    import optim
    import vlmfit

    path = sponza_path()
    scene = cached_scene(ctx, path)
    s, hspp = settings_for(scene, path)
    train = vlmfit.load_views(TRAIN_FILE)
    held = vlmfit.load_views(HELDOUT_FILE)
    t0 = time.perf_counter()
    targets, _ = optim.render_references(scene, train, spp=s.spp, seed=s.seed)
    hrefs, herrs = optim.render_references(scene, held, spp=hspp, seed=s.seed + 1000)
    noise = float(np.linalg.norm(herrs[0]) / max(np.linalg.norm(hrefs[0]), 1e-30))
    where = (f"Sponza ({scene.num_triangles:,} triangles), {len(train)} training views "
             f"(`{_repo_path(TRAIN_FILE)}`, references {s.spp} spp), the held-out "
             f"camera + light of `{_repo_path(HELDOUT_FILE)}` ({held[0].camera.width}"
             f"x{held[0].camera.height}, reference {hspp} spp)")
    return Inputs(scene, path, train, targets, held, hrefs, noise, where,
                  time.perf_counter() - t0)


def cornell_inputs(ctx) -> Inputs:
    """The report's Cornell box, training and held-out views and references (the smoke
    size's stand-in for a large scene)."""
    cb = ctx["cornell"]
    t0 = time.perf_counter()
    tr = cb.train_refs()
    ho = cb.heldout_refs()[:1]
    return Inputs(cb.scene, "cornell", list(cb.train_views), [r.indirect for r in tr],
                  [ho[0].view], [ho[0].indirect], float(ho[0].noise),
                  f"Cornell box (the smoke size's stand-in for a large scene), "
                  f"{len(tr)} training views, 1 held-out view, {cb.width}x{cb.height}",
                  time.perf_counter() - t0)


def _peak_rss_gib() -> float:
    """This process's peak resident memory so far, GiB (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def measure(inp: Inputs, sizes, settings, steps=None, log=print, available=None,
            on_row=None) -> list:
    """One row per budget in `sizes` (see the module docstring): faces, the held-out
    relative L2 unfitted and fitted, the pixels per view and memory estimate of the fit,
    the solver, its steps and status, and seconds (generation, fit, the held-out
    renders), the load average and the process's peak memory after the row. `steps`:
    solver steps (`None`: `settings.steps`); `on_row(rows)`: called after every row (e.g.
    to write the rows so far)."""
    import jax

    import optim
    import vlmfit

    s = settings if steps is None else dataclasses.replace(settings, steps=int(steps))
    model = vlmfit.shading_model(s.model)  # the held-out renders' and the fit's
    scene = inp.scene
    optim.check_views(scene, inp.train)
    t0 = time.perf_counter()
    keep = optim.visible_faces(scene, inp.train)
    tri = scene.triangles[keep].astype(np.float64)
    ids, alb = scene.ids[keep], scene.albedo[keep]
    lights = tuple(light for v in inp.train for light in v.lights)
    visible_s = time.perf_counter() - t0
    log(f"    size curve: {int(keep.sum()):,} visible faces ({visible_s:.1f} s), model "
        f"{model.name}, solver {s.solver}, {s.steps} steps, sizes {list(sizes)}")
    rows = []
    for n in sizes:
        t_row = time.perf_counter()
        t0 = time.perf_counter()
        start = optim.start_from_faces(scene, tri, ids, alb, lights, int(n)).with_names(
            scene.names)
        row = {"budget": int(n), "model": model.name, "faces": int(start.num_faces)}
        row["generation_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        hs, _ = optim.evaluate_vlm(scene, start, inp.heldout, inp.heldout_refs, model=model)
        row["unfitted_error"] = float(hs[0]["rel_l2"])
        eval_s = time.perf_counter() - t0
        px, est, reason = fit_pixels(inp.train, int(n), s, available)
        row["pixels_per_view"] = px if px is not None else ""
        row["memory_estimate_gib"] = est.total / 2**30 if est is not None else ""
        if px is None:
            row["fit_status"] = f"not fitted: {reason}"
            log(f"    size curve {n}: not fitted: {reason}")
        else:
            vlm = _fit(inp, start, s, px, row, log)
            if vlm is not None:
                t0 = time.perf_counter()
                hf, _ = optim.evaluate_vlm(scene, vlm, inp.heldout, inp.heldout_refs,
                                           model=model)
                eval_s += time.perf_counter() - t0
                row["fitted_error"] = float(hf[0]["rel_l2"])
        row["eval_s"] = eval_s
        row["total_s"] = time.perf_counter() - t_row
        row["load"] = os.getloadavg()[0]
        row["peak_rss_gib"] = _peak_rss_gib()
        rows.append(row)
        if on_row is not None:
            on_row(rows)
        # every size compiles executables for its own shapes: dropped, so that the
        # process does not grow with each size
        jax.clear_caches()
        gc.collect()
        fitted = f"{px} pixels per view" if px else "not fitted"
        log(f"    size curve {n}: {row['faces']} faces, held-out "
            f"{row['unfitted_error']:.4f} -> {row.get('fitted_error', float('nan')):.4f} "
            f"({fitted}, {row['total_s']:.0f} s, load {row['load']:.1f}, peak "
            f"{row['peak_rss_gib']:.1f} GiB)")
    return rows


def _fit(inp: Inputs, start, s, pixels: int, row: dict, log):
    """Fit `start` as `vlmfit generate` does (settings `s`, `pixels` per view); fills
    `row`'s fit columns and returns the fitted VLM, or `None` (the reason in
    `row["fit_status"]`) if the fit raised. The problem is freed on return, before the
    held-out render."""
    import optim

    n = start.num_faces
    prob = optim.default_problem(inp.scene, start, inp.train, inp.targets, s.positions,
                                 pixels, s.priors, s.relative, s.seed, s.model)
    last = [time.perf_counter()]

    def progress(p):
        if time.perf_counter() - last[0] > 30.0 or p.step == s.steps:
            last[0] = time.perf_counter()
            log(f"    size curve {n}: step {p.step}/{s.steps}, loss {p.loss:.4g} "
                f"({p.elapsed:.0f} s)")

    row["fit_model"] = prob.model.name  # what the fit's residual shades with
    t0 = time.perf_counter()
    try:
        res = optim.fit(prob, solver=s.solver, max_steps=s.steps, tol=s.tol,
                        callback=progress, fallback=s.fallback,
                        learning_rate=s.learning_rate, colors_linear=s.colors_linear)
    except Exception as exc:  # noqa: BLE001 - the row says why, the curve goes on
        row["fit_s"] = time.perf_counter() - t0
        row["fit_status"] = f"failed: {type(exc).__name__}: {exc}"[:200]
        log(f"    size curve {n}: {row['fit_status']}")
        return None
    row["fit_s"] = time.perf_counter() - t0
    row.update({"fit_solver": "+".join(res.solvers), "fit_steps": res.steps,
                "fit_status": res.status})
    return res.vlm


def plot(rows, noise: float, path: str, title: str, machine_text: str, note: str) -> str:
    """Held-out error against faces (log x): unfitted and fitted, the reference's noise
    and the :data:`TARGET` goal; written to `path`."""
    fig, (ax,) = new_figure()
    fr = [r for r in rows if "fitted_error" in r]
    ax.plot([r["faces"] for r in rows], [r["unfitted_error"] for r in rows], "o--",
            label="unfitted (generated, albedo colours)")
    if fr:
        ax.plot([r["faces"] for r in fr], [r["fitted_error"] for r in fr], "s-",
                label="fitted (colour stage + solver)")
    for r in rows:
        if "fitted_error" not in r:
            ax.annotate("not fitted", (r["faces"], r["unfitted_error"]), fontsize=7,
                        textcoords="offset points", xytext=(4, 4))
    ax.axhline(TARGET, color="r", ls=":", lw=1, label=f"goal {TARGET}")
    ax.axhline(noise, color="0.5", ls="--", lw=1, label=f"reference noise ({noise:.3f})")
    ax.set_xscale("log")
    faces = sorted({r["faces"] for r in rows})
    ax.set_xticks(faces, [f"{f:,}" for f in faces])
    ax.minorticks_off()
    ax.set_xlabel("VLM faces")
    ax.set_ylabel("held-out relative L2 (indirect)")
    ax.set_ylim(bottom=0)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return save_figure(fig, path, machine_text, note)


def run(ctx, out_dir, mode, sizes=None, steps=None, settings_for=generate_settings,
        available=None, on_row=None) -> SectionResult:
    """The section (see the module docstring) at report size `mode`; `sizes` and `steps`
    override the mode's; `available`, `on_row`: see :func:`fit_pixels`, :func:`measure`
    (default `on_row`: write `out_dir/size_large.csv` after every size). Writes
    `size_large.png` into `out_dir`; the rows are the table `size_large`."""
    import vlmfit

    res = SectionResult(TITLE)
    cfg = CONFIG[mode]
    sizes = tuple(cfg["sizes"] if sizes is None else sizes)
    steps = cfg["steps"] if steps is None else steps
    log = ctx.get("log", print)
    if cfg["scene"] == "sponza":
        inp = sponza_inputs(ctx, settings_for)
        name = "Sponza"
    else:
        inp = cornell_inputs(ctx)
        name = "Cornell (smoke stand-in)"
    s, _ = settings_for(inp.scene, inp.scene_arg)
    model = vlmfit.shading_model(s.model)  # the one measure() shades with
    log(f"    size curve: references {inp.references_s:.1f} s")
    if on_row is None:  # the rows so far survive a run that is stopped
        on_row = functools.partial(write_csv, os.path.join(out_dir, "size_large.csv"))
    rows = measure(inp, sizes, s, steps, log=log, available=available, on_row=on_row)
    res.tables["size_large"] = rows
    nsteps = s.steps if steps is None else int(steps)
    png = "size_large.png"
    plot(rows, inp.noise, os.path.join(out_dir, png),
         f"{name}: held-out error against VLM size ({model.name} model)",
         ctx.get("machine_line", ""),
         f"one held-out camera + light; fits: {s.solver}, {nsteps} steps (solver run, pixels "
         "per view and load average in the table)")
    res.figures.append(png)
    priors = s.priors
    res.text.append(
        f"{inp.where}. Each size is what `vlmfit generate --budget N` runs with its "
        f"defaults on this scene: model `{model.name}` (column `model`: the held-out "
        f"renders'; `fit_model`: the fit's), colour ridge {priors.ridge} towards "
        + ("the least-squares multiple of the albedo" if priors.ridge_gain else
           "the start colours")
        + f", the exact bounded colour stage, then `{s.solver}` (column `fit_solver`: what "
        f"ran) on positions ({s.positions}) and "
        f"colours for {nsteps} steps at the pixels per view of column `pixels_per_view` "
        f"(the command's {s.pixels}, halved until the memory preflight accepts the fit; "
        f"available memory: `VLMFIT_MEMORY_LIMIT` or the machine's). The references "
        f"({inp.references_s:.1f} s) and the visible faces are computed once for all "
        f"sizes; `total_s` = generation + fit + the two held-out renders; `load` = the "
        f"1-minute load average after the row; `peak_rss_gib` = this process's peak "
        f"memory so far. Reference noise {inp.noise:.4f} relative L2.")
    for r in rows:
        if "fitted_error" not in r:
            res.notes.append(f"{r['faces']} faces: {r['fit_status']}")
    fitted = [r for r in rows if "fitted_error" in r]
    curve = "; ".join(f"{r['faces']:,}: {r['unfitted_error']:.3f} -> "
                      + (f"{r['fitted_error']:.3f}" if "fitted_error" in r else "not fitted")
                      for r in rows)
    hit = sorted((r for r in fitted if r["fitted_error"] <= TARGET), key=lambda r: r["faces"])
    if hit:
        verdict = f"smallest fitted VLM at <= {TARGET}: {hit[0]['faces']:,} faces"
    elif fitted:
        best = min(fitted, key=lambda r: r["fitted_error"])
        verdict = (f"no fitted size reaches {TARGET} (best {best['fitted_error']:.3f} at "
                   f"{best['faces']:,} faces)")
    else:
        verdict = "no size was fitted"
    res.headline["large_scene_size_curve"] = (
        f"{name} held-out, unfitted -> fitted ({model.name} model): {curve}; {verdict}")
    return res
