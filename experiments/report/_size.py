"""Report section 3: error against VLM size, unfitted (geometry only, albedo colours)
against fitted (the fitting contributor's pipeline: `optim.default_problem` + `optim.fit`
with the exact colour stage, LM), on the Cornell held-out views.

Fitted VLMs are left in the shared context (`ctx["vlms"]`) so the Pareto section can
place them on the front.
"""

from __future__ import annotations

import os

import numpy as np

from ._common import SectionResult, new_figure, save_figure

TARGET = 0.12


# the 544-face subdivision shows where more faces stop paying
BUDGETS = {"smoke": (16, 34), "quick": (32, 64, 128),
           "full": (16, 32, 64, 128, 256, 512)}
# solver and steps of the fits per mode (None: the report's fit budget); the full mode
# uses the demo's recipe (BFGS, 300 steps) so its headline is the demo's pipeline
SIZE_FIT = {"smoke": ("lm", None), "quick": ("lm", None), "full": ("bfgs", 300)}
# which VLMs are fitted (the rest are reported unfitted only)
FIT = {"smoke": (), "quick": ("gen64",),
       "full": ("gen16", "gen32", "gen64", "gen128", "hand60")}
SUBDIV = {"smoke": (), "quick": (2,), "full": (2, 3)}


def sizes(mode):
    """The VLM family: optim's generated VLMs of several budgets (simplification or
    refinement of the visible scene faces) when optim is there, the hand-made 60-face
    VLM, and the scene subdivided (544, 2,176 faces: where more triangles stop
    paying); without optim, the scene's own faces subdivided 0, 1, 2 times."""
    try:
        import optim

        optim.generate_vlm  # noqa: B018 - presence check
    except (ImportError, AttributeError):
        return [0, "hand60", 1] + ([2] if mode != "smoke" else [])
    return [f"gen{b}" for b in BUDGETS[mode]] + ["hand60"] + list(SUBDIV[mode])


def label_of(size):
    if size == "hand60" or (isinstance(size, str) and size.startswith("gen")):
        return size
    return f"sub{size}"


def run(ctx, out_dir, mode, repeats) -> SectionResult:
    from . import _fit

    res = SectionResult("3. Error against VLM size: unfitted against fitted")
    cb = ctx["cornell"]
    rows = []
    bars = {}  # label -> kind -> per-held-out-view errors (the plotted spread)
    vlms = ctx.setdefault("vlms", {})
    fitter = None
    try:
        fitter = _fit.Fitter(ctx)
    except _fit.NotRun as exc:
        res.notes.append(f"fitted VLMs: not run: {exc}")
    model = cb.model  # every held-out error of the section (unfitted, colours, fitted)
    for size in sizes(mode):
        vlm = cb.unfitted_vlm(size)
        label = label_of(size)
        vlms[label] = vlm
        err, per, _ = cb.heldout_error(vlm, model=model)
        row = {"vlm": label, "model": model.name, "faces": int(vlm.num_faces),
               "unfitted_error": err}
        spread = {"unfitted": per}
        if fitter is not None and label in FIT[mode]:
            try:
                colours = fitter.colours_only(label, vlm, mode)
                solver, steps = SIZE_FIT[mode]
                fit, problem, _ = fitter.fit_cornell(label, vlm, mode, solver=solver,
                                                     steps=steps)
            except Exception as exc:  # noqa: BLE001 - report the failure, keep going
                row["fit_status"] = f"failed: {type(exc).__name__}: {exc}"[:120]
            else:
                cerr, cper, _ = cb.heldout_error(colours, model=model)
                ferr, fper, _ = cb.heldout_error(fit.vlm, model=model)
                spread.update(colours_only=cper, fitted=fper)
                vlms["fit-" + label] = fit.vlm
                row.update({"fit_model": problem.model.name,
                            "colours_only_error": cerr, "fitted_error": ferr,
                            "fit_seconds": fit.seconds, "fit_solver": fit.solver,
                            "fit_steps": fit.steps, "fit_status": fit.status})
        for kind, per_view in spread.items():
            row[f"{kind}_views"] = " ".join(f"{e:.3f}" for e in per_view)
        rows.append(row)
        bars[label] = spread
    res.tables["size_cornell"] = rows
    fig, (ax,) = new_figure()
    for key, lab, mk in (("unfitted_error", "unfitted (albedo colours)", "o-"),
                         ("colours_only_error", "colours only (exact linear stage)", "^--"),
                         ("fitted_error", "fitted (colours + positions)", "s-")):
        fr = sorted((r for r in rows if key in r), key=lambda r: r["faces"])
        if fr:
            kind = key[:-len("_error")]
            y = np.array([r[key] for r in fr])
            per = [bars[r["vlm"]][kind] for r in fr]
            yerr = np.array([[max(0.0, v - min(p)) for v, p in zip(y, per)],
                             [max(0.0, max(p) - v) for v, p in zip(y, per)]])
            ax.errorbar([r["faces"] for r in fr], y, yerr=yerr, fmt=mk, capsize=2,
                        label=lab)
    ax.axhline(TARGET, color="r", ls=":", lw=1, label=f"goal {TARGET}")
    ax.axhline(cb.reference_noise(), color="0.5", ls="--", lw=1, label="reference noise")
    ax.set_xscale("log")
    ax.set_xlabel("VLM faces")
    ax.set_ylabel("held-out relative L2 (indirect)")
    ax.set_title(f"Cornell box: error against VLM size ({model.name} model)")
    ax.legend(fontsize=8)
    png = "size_cornell.png"
    save_figure(fig, os.path.join(out_dir, png), ctx["machine_line"],
                f"{len(cb.heldout_refs())} held-out views, {cb.heldout_spp} spp references; "
                "points: the error over all held-out views together, bars: the range of "
                "the per-view errors (errors are deterministic given the seeded references: "
                f"no repeats); fits: {len(cb.train_views)} training views, LM")
    res.figures.append(png)
    # headline: the smallest VLM reaching the goal, else the best reached
    cands = []
    for r in rows:
        for kind in ("unfitted", "colours_only", "fitted"):
            e = r.get(f"{kind}_error")
            if e is not None and np.isfinite(e):
                cands.append((r["faces"], e, kind, r["vlm"]))
    hit = sorted([c for c in cands if c[1] <= TARGET])
    if hit:
        f, e, kind, lab = hit[0]
        res.headline["smallest_vlm"] = (f"{kind} {lab}: {f} faces, error {e:.4f} "
                                        f"(<= {TARGET}; {model.name} model)")
        res.headline["smallest_vlm_label"] = ("fit-" + lab) if kind == "fitted" else lab
        res.headline["smallest_vlm_kind"] = kind
    elif cands:
        f, e, kind, lab = min(cands, key=lambda c: (c[1], c[0]))
        res.headline["smallest_vlm"] = (f"none reaches {TARGET}; best: {kind} {lab}, "
                                        f"{f} faces, error {e:.4f}; {model.name} model")
        res.headline["smallest_vlm_label"] = ("fit-" + lab) if kind == "fitted" else lab
        res.headline["smallest_vlm_kind"] = kind
    # where adding triangles stops paying: relative gain per doubling of faces
    for kind in ("unfitted", "colours_only", "fitted"):
        seq = sorted((r["faces"], r[f"{kind}_error"]) for r in rows if f"{kind}_error" in r)
        gains = [f"{a[0]}->{b[0]}: {a[1] - b[1]:+.3f}" for a, b in zip(seq, seq[1:])]
        if gains:
            res.text.append(f"{kind}: error change with size " + ", ".join(gains) + ".")
    fit_models = sorted({r["fit_model"] for r in rows if "fit_model" in r})
    res.text.append(f"Held-out errors shaded with the `{model.name}` model (column `model`)"
                    + (f"; fits with the `{'`, `'.join(fit_models)}` model (column "
                       "`fit_model`)" if fit_models else "") + ".")
    return res
