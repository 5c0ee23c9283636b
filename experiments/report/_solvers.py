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
FIT_SOLVERS = {"smoke": {"budget": 16, "steps": 2, "pixels": 96, "solvers": ("adam",)},
               "quick": {"budget": 32, "steps": 4, "pixels": 96, "solvers": SOLVERS},
               "full": {"budget": 64, "steps": 20, "pixels": 256, "solvers": SOLVERS}}


def run(ctx, out_dir, mode) -> SectionResult:
    """`experiments.bench.fit_solvers.solver_comparison` on the report's references."""
    from ..bench import fit_solvers as fs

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


