"""Report section 2: error against fitting wall time, per solver (same start, same step
budget), on the Cornell box.

Each solver fits the same start VLM (positions and colours; optim's generated VLM) to the
path-traced training references with optim's default problem and `fit` (exact colour
stage first, then the solver); the callback keeps the parameters after every step and
the held-out error (path-traced references of views and lights not used for training)
is evaluated afterwards at a few of those snapshots, against the fit's own wall clock.
"""

from __future__ import annotations

import os

import numpy as np

from ._common import SectionResult, new_figure, save_figure

SOLVERS = ("lm", "gn", "bfgs", "adam")


def config(mode):
    gen = _has_generate()
    return {"smoke": {"solvers": ("adam",), "start": "gen16" if gen else 0, "snapshots": 2},
            "quick": {"solvers": SOLVERS, "start": "gen32" if gen else 0, "snapshots": 4},
            "full": {"solvers": SOLVERS, "start": "gen64" if gen else "hand60",
                     "snapshots": 8}}[mode]


def _has_generate():
    try:
        from optim import generate_vlm  # noqa: F401
    except ImportError:
        return False
    return True


FIT_SOLVERS = {"smoke": {"budget": 16, "steps": 2, "pixels": 96, "solvers": ("adam",)},
               "quick": {"budget": 32, "steps": 4, "pixels": 96, "solvers": SOLVERS},
               "full": {"budget": 64, "steps": 20, "pixels": 256, "solvers": SOLVERS}}


def run(ctx, out_dir, mode) -> SectionResult:
    """The fitting contributor's `experiments.bench.fit_solvers.solver_comparison` on the
    report's references when it exists, else the report's own per-solver fits."""
    import importlib

    try:
        fs = importlib.import_module("experiments.bench.fit_solvers")
        fs.solver_comparison  # noqa: B018 - presence check
    except (ImportError, AttributeError):
        return run_own(ctx, out_dir, mode)
    return run_fit_solvers(ctx, out_dir, mode, fs)


def run_fit_solvers(ctx, out_dir, mode, fs) -> SectionResult:
    res = SectionResult("2. Error against fitting wall time, per solver")
    cb = ctx["cornell"]
    cfg = FIT_SOLVERS[mode]
    # fit_solvers' `setup` dict, filled with the report's own scene, views and references
    train, held = cb.train_refs(), cb.heldout_refs()
    setup = {"scene": cb.scene, "train": [r.view for r in train],
             "held": [r.view for r in held], "refs": [r.indirect for r in train],
             "hrefs": [r.indirect for r in held]}
    sub = os.path.join(out_dir, "fit_solvers")
    curve, summary = fs.solver_comparison(setup, budget=cfg["budget"], steps=cfg["steps"],
                                          pixels=cfg["pixels"], solvers=cfg["solvers"],
                                          out_dir=sub)
    from ._common import Timing

    summary = [dict(r) for r in summary]
    for r in summary:
        # per-step wall time after the first step (which compiles): median and spread
        t = [c["seconds"] for c in curve if c["solver"] == r["solver"]]
        steps = Timing(tuple(np.diff(t[1:]))) if len(t) > 2 else None
        r["first_step_s"] = t[1] - t[0] if len(t) > 1 else np.nan
        r["step_ms_median"] = 1e3 * steps.median if steps else np.nan
        r["step_ms_spread"] = 1e3 * steps.spread if steps else np.nan
    res.tables["solvers"] = summary
    res.tables["solvers_curve"] = [dict(r) for r in curve]
    fig, axes = new_figure(2)
    ax = axes[0]
    for r in summary:
        ax.plot([r["seconds"]], [r["heldout_rel_l2_mean"]], "o", ms=8,
                label=f"{r['solver']} ({r['status']}, {r['steps']} steps)")
        ax.plot([r["seconds"]], [r["heldout_rel_l2_worst"]], "x", color="0.4")
    ax.axhline(0.12, color="r", ls=":", lw=1, label="goal 0.12")
    ax.set(xlabel="fit wall time (s, incl. compilation)",
           ylabel="held-out relative L2 (o mean, x worst view)",
           title=f"Cornell, {summary[0]['faces'] if summary else '?'} faces, same start"
                 + (f", {summary[0]['model']} model" if summary else ""))
    ax.legend(fontsize=7)
    ax = axes[1]
    for name in dict.fromkeys(r["solver"] for r in curve):
        pts = [(r["seconds"], r["loss"]) for r in curve if r["solver"] == name]
        ax.semilogy(*zip(*pts), "-o", ms=3, label=name)
    ax.set(xlabel="fit wall time (s)", ylabel="training loss 0.5 |r|^2",
           title="training loss per step")
    ax.legend(fontsize=7)
    save_figure(fig, os.path.join(out_dir, "solvers_cornell.png"), ctx["machine_line"],
                "one fit per solver (its wall time includes compiling the first step); "
                "per-step time = median of the later steps, spread = half IQR (table "
                "`solvers`: step_ms_median, step_ms_spread); start = optim's generated VLM "
                "with exact colours")
    res.figures.append("solvers_cornell.png")
    models = ", ".join(f"`{m}`" for m in dict.fromkeys(r["model"] for r in summary + curve))
    res.text.append(f"`experiments.bench.fit_solvers.solver_comparison` (budget {cfg['budget']}, "
                    f"{cfg['steps']} steps, {cfg['pixels']} pixels per training view, "
                    f"{len(train)} training views) on this report's references; its own "
                    "CSV and PNG are in `fit_solvers/`. Losses and held-out errors shaded "
                    f"with the {models or 'no'} model (column `model`: the fit problem's).")
    return res


def run_own(ctx, out_dir, mode) -> SectionResult:
    from ._fit import Fitter

    res = SectionResult("2. Error against fitting wall time, per solver")
    cfg = config(mode)
    fitter = Fitter(ctx)
    cb = ctx["cornell"]
    start = cb.unfitted_vlm(cfg["start"])
    model = cb.model  # the held-out errors'; the fits use their problem's (`fit_model`)
    start_err, _, _ = cb.heldout_error(start, model=model)
    rows, curves = [], {}
    for solver in cfg["solvers"]:
        try:
            out, problem, snaps = fitter.fit_cornell(_label(cfg["start"]), start, mode,
                                                     solver)
        except Exception as exc:  # noqa: BLE001 - report, keep the other solvers
            rows.append({"solver": solver, "model": model.name,
                         "status": f"raised {type(exc).__name__}: {exc}"[:100]})
            continue
        pick = np.unique(np.linspace(0, len(snaps) - 1, cfg["snapshots"]).round().astype(int)) \
            if snaps else []
        curve = [(0.0, start_err, out.losses[0] if out.losses else np.nan)]
        for i in pick:
            step, t, params, loss = snaps[i]
            vlm = problem.param.numpy_vlm(params)
            e, _, _ = cb.heldout_error(vlm, model=model)
            curve.append((t, e, loss))
        final_err, _, _ = cb.heldout_error(out.vlm, model=model)
        curves[solver] = curve
        first_step = out.times[1] if len(out.times) > 1 else np.nan
        per_step = (np.median(np.diff(out.times[1:])) if len(out.times) > 2 else np.nan)
        rows.append({"solver": solver, "model": model.name,
                     "fit_model": problem.model.name, "faces": int(start.num_faces),
                     "steps": out.steps,
                     "status": out.status, "wall_s": out.seconds,
                     "first_step_s": first_step, "median_step_s": float(per_step),
                     "start_loss": out.start_loss, "best_loss": out.best_loss,
                     "heldout_start": start_err, "heldout_final": final_err})
        for t, e, loss in curve:
            res.tables.setdefault("solvers_curve", []).append(
                {"solver": solver, "model": model.name, "fit_model": problem.model.name,
                 "wall_s": t, "heldout_error": e, "train_loss": loss})
    res.tables = {"solvers": rows, **{k: v for k, v in res.tables.items()}}
    fig, axes = new_figure(2)
    for solver, curve in curves.items():
        t = np.array([c[0] for c in curve])
        axes[0].plot(t, [c[1] for c in curve], "o-", label=solver)
        axes[1].plot(t[1:], [c[2] for c in curve][1:], "o-", label=solver)
    axes[0].set_xlabel("fit wall time (s)")
    axes[0].set_ylabel("held-out relative L2")
    axes[0].set_title(f"Cornell, start {start.num_faces} faces, {_steps(mode)} steps")
    axes[1].set_xlabel("fit wall time (s)")
    axes[1].set_ylabel("training loss")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.legend(fontsize=8)
    save_figure(fig, os.path.join(out_dir, "solvers_cornell.png"), ctx["machine_line"],
                "one fit per solver (wall time includes compilation of the first step)")
    res.figures.append("solvers_cornell.png")
    fit_models = ", ".join(f"`{m}`" for m in dict.fromkeys(
        r["fit_model"] for r in rows if "fit_model" in r))
    res.text.append("Each solver: one run from the same start with the same step budget; "
                    "wall time from optim's fit (compilation of the first step included, "
                    f"see `first_step_s`). Held-out errors shaded with the `{model.name}` "
                    "model (column `model`), the fits' training loss with the "
                    f"{fit_models or 'no'} model (column `fit_model`).")
    return res


def _label(size):
    from ._size import label_of

    return label_of(size)


def _steps(mode):
    from ._fit import BUDGET

    return BUDGET[mode]["steps"]
