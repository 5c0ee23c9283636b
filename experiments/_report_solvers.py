"""Report section 2: error against fitting wall time, per solver (same start, same step
budget), on the Cornell box.

Each solver fits the same start VLM (positions and colours) to the path-traced training
references with optim's `fit`; the callback keeps the parameters after every step and
the held-out error (path-traced references of views and lights not used for training)
is evaluated afterwards at a few of those snapshots, against the fit's own wall clock.
"""

from __future__ import annotations

import os

import numpy as np

from ._report_common import SectionResult, new_figure, save_figure

SOLVERS = ("lm", "gn", "bfgs", "adam")


def config(mode):
    return {"smoke": {"solvers": ("adam",), "start": 0, "snapshots": 2},
            "quick": {"solvers": SOLVERS, "start": 0, "snapshots": 4},
            "full": {"solvers": SOLVERS, "start": "hand60", "snapshots": 8}}[mode]


def run(ctx, out_dir, mode) -> SectionResult:
    from ._report_fit import Fitter

    res = SectionResult("2. Error against fitting wall time, per solver")
    cfg = config(mode)
    fitter = Fitter(ctx)
    cb = ctx["cornell"]
    start = cb.unfitted_vlm(cfg["start"])
    start_err, _, _ = cb.heldout_error(start)
    rows, curves = [], {}
    for solver in cfg["solvers"]:
        try:
            out, problem, snaps = fitter.fit_cornell(_label(cfg["start"]), start, mode,
                                                     solver)
        except Exception as exc:  # noqa: BLE001 - report, keep the other solvers
            rows.append({"solver": solver,
                         "status": f"raised {type(exc).__name__}: {exc}"[:100]})
            continue
        pick = np.unique(np.linspace(0, len(snaps) - 1, cfg["snapshots"]).round().astype(int)) \
            if snaps else []
        curve = [(0.0, start_err, out.losses[0] if out.losses else np.nan)]
        for i in pick:
            step, t, params, loss = snaps[i]
            vlm = problem.param.numpy_vlm(params)
            e, _, _ = cb.heldout_error(vlm)
            curve.append((t, e, loss))
        final_err, _, _ = cb.heldout_error(out.vlm)
        curves[solver] = curve
        first_step = out.times[1] if len(out.times) > 1 else np.nan
        per_step = (np.median(np.diff(out.times[1:])) if len(out.times) > 2 else np.nan)
        rows.append({"solver": solver, "faces": int(start.num_faces), "steps": out.steps,
                     "status": out.status, "wall_s": out.seconds,
                     "first_step_s": first_step, "median_step_s": float(per_step),
                     "start_loss": out.start_loss, "best_loss": out.best_loss,
                     "heldout_start": start_err, "heldout_final": final_err})
        for t, e, loss in curve:
            res.tables.setdefault("solvers_curve", []).append(
                {"solver": solver, "wall_s": t, "heldout_error": e, "train_loss": loss})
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
    res.text.append("Each solver: one run from the same start with the same step budget; "
                    "wall time from optim's fit (compilation of the first step included, "
                    "see `first_step_s`).")
    return res


def _label(size):
    from ._report_size import label_of

    return label_of(size)


def _steps(mode):
    from ._report_fit import BUDGET

    return BUDGET[mode]["steps"]
