"""Report section 1: error against frame time, the Pareto front (Cornell box).

Each point is a configuration: a VLM (size; unfitted or fitted when section 3 left
fitted VLMs in the shared context) x an optional grid (resolution x capacity x range).
Error: relative L2 of the indirect image against the project's path-traced reference
over the held-out views (camera and lights not used for fitting). Time: median frame
time of the JAX renderer (the VLM part: phase 1 + phase 2 over a fixed G-buffer) and of
the GL renderer when an OpenGL 4.3 context exists.
"""

from __future__ import annotations

import os

import numpy as np

from vlmfit import SEED_MODEL, build_grid

from ._common import NotRun, SectionResult, new_figure, quiet_grid_log, save_figure
from ._cornell import GLTimer, jax_frame_time


def pareto_front(points):
    """Indices of the non-dominated points `(time, error)` (both minimised), sorted by
    time."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in order:
        t, e = points[i]
        if np.isfinite(e) and np.isfinite(t) and e < best:
            front.append(i)
            best = e
    return front


def tolerance_pick(rows, tol, time_key):
    """The configuration `--tolerance tol` picks: the fastest whose held-out error is at
    most `tol` (None if none qualifies)."""
    ok = [r for r in rows if r["error"] <= tol and np.isfinite(r.get(time_key, np.nan))]
    return min(ok, key=lambda r: r[time_key]) if ok else None


def mark_fronts(rows, with_gl, tolerance):
    """Mark each row's membership of the JAX (and GL) time/error front (`front_jax`,
    `front_gl`); returns `(time keys, tolerance pick per key)`."""
    keys = ["jax_ms"] + (["gl_ms"] if with_gl else [])
    for key in keys:
        front = pareto_front([(r[key], r["error"]) for r in rows])
        for i, r in enumerate(rows):
            r[f"front_{key[:-3]}"] = i in front
    return keys, {k: tolerance_pick(rows, tolerance, k) for k in keys}


def plot_front(ax, rows, key, tolerance, pick):
    """One panel: error against the `key` frame time of every configuration (fitted:
    squares, unfitted: circles; grids hollow and orange), horizontal bars = the timing
    spread, the Pareto front as a step line, the tolerance and its pick (a red star)."""
    pts = [(r[key], r["error"]) for r in rows]
    front = pareto_front(pts)
    for fitted, marker in ((False, "o"), (True, "s")):
        sel = [r for r in rows if r["fitted"] == fitted]
        if not sel:
            continue
        gridded = np.array([r["grid"] != "none" for r in sel])
        x = np.array([r[key] for r in sel])
        y = np.array([r["error"] for r in sel])
        xe = np.array([r[key + "_spread"] for r in sel])
        lab = "fitted" if fitted else "unfitted"
        if (~gridded).any():
            ax.errorbar(x[~gridded], y[~gridded], xerr=xe[~gridded], fmt=marker, color="C0",
                        label=f"{lab}, no grid", ms=5, capsize=2)
        if gridded.any():
            ax.errorbar(x[gridded], y[gridded], xerr=xe[gridded], fmt=marker, color="C1",
                        label=f"{lab}, grid", ms=5, capsize=2, mfc="none")
    fx = [pts[i][0] for i in front]
    fy = [pts[i][1] for i in front]
    ax.step(fx, fy, where="post", color="k", lw=1, label="Pareto front")
    ax.axhline(tolerance, color="r", ls=":", lw=1, label=f"tolerance {tolerance}")
    if pick is not None:
        ax.plot([pick[key]], [pick["error"]], "*", color="r", ms=14,
                label=f"tolerance pick: {pick['vlm']} grid {pick['grid']}")
    else:
        ax.plot([], [], "*", color="r", ms=10, label="tolerance pick: none reaches it")
    for r in rows:
        if r["grid"] == "none":
            ax.annotate(str(r["faces"]), (r[key], r["error"]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        elif r in [rows[i] for i in front]:
            ax.annotate(f"{r['grid'].split('x')[0]}^3/{r['capacity']}/{r['range']:g}",
                        (r[key], r["error"]), fontsize=6, xytext=(3, -8),
                        textcoords="offset points", color="C1")
    ax.set_xscale("log")
    ax.set_xlabel(f"{'JAX' if key == 'jax_ms' else 'GL'} frame time (ms, median)")
    ax.set_ylabel("held-out relative L2 (indirect)")
    ax.legend(fontsize=7)


def _model_of_time(row, time_key):
    """The model name of `row`'s `time_key` frame time (`gl_ms`: the GL frame's)."""
    return row.get("gl_model", row["model"]) if time_key == "gl_ms" else row["model"]


def grid_configs(mode):
    """(resolution, capacity, range) grid configurations per report size. Capacity
    "all" = the VLM's face count (with a range of 64 face radii every face is a
    candidate everywhere in the Cornell box: the grid's error is the dense error, the
    check that the grid path is right); these and capacities >= 256 are tried on the
    largest VLM only. Small ranges (1.5, 4) lose most of the light in the small closed
    box; 16 keeps the error within a few % of dense."""
    if mode == "smoke":
        return [((4, 4, 4), 8, 2.0), ((4, 4, 4), "all", 64.0)]
    if mode == "quick":
        return [((4, 4, 4), 16, 1.5), ((4, 4, 4), 128, 8.0), ((4, 4, 4), 256, 16.0),
                ((8, 8, 8), 256, 16.0), ((4, 4, 4), "all", 64.0)]
    return [(res, cap, rng) for res in ((4, 4, 4), (8, 8, 8))
            for cap, rng in ((16, 1.5), (128, 4.0), (128, 16.0), (256, 16.0), (512, 16.0))
            ] + [((4, 4, 4), "all", 64.0)]


def configs_for(vlm, largest, mode):
    """The grid configurations tried on `vlm` (capacities resolved to ints): capacities
    below its face count; "all" and capacities >= 256 on the largest VLM only."""
    out = []
    for res, cap, rng in grid_configs(mode):
        big = cap == "all" or cap >= 256
        if big and vlm.num_faces != largest:
            continue
        c = vlm.num_faces if cap == "all" else cap
        if c < vlm.num_faces or cap == "all":
            out.append((res, c, rng))
    return out


def grid_stats(grid):
    """The grid's overflow statistics, memory and build time (vlmfit.Grid fields)."""
    return {"overflow_cells": int(grid.num_overflow), "max_count": int(grid.max_count),
            "memory_kb": grid.memory_bytes / 1024.0,
            "build_ms": 1e3 * float(grid.build_seconds)}


def grid_bounds(scene):
    """The bounds the report's grids use: the scene's (receivers on the outer walls, a
    rounding error outside, get the edge cells through `Grid.cell_index`'s tolerance)."""
    return np.asarray(scene.bounds, np.float32)


def run(ctx, out_dir, mode, repeats, tolerance) -> SectionResult:
    res = SectionResult("1. Error against frame time (Pareto front), Cornell box")
    cb = ctx["cornell"]
    scene = cb.scene
    refs = cb.heldout_refs()
    view0, gb0 = refs[0].view, refs[0].gbuffer
    vlms = dict(ctx.get("vlms", {}))
    if not vlms:
        raise NotRun("no VLMs in the shared context")
    gl = None
    try:
        gl = GLTimer(scene, view0.camera)
    except NotRun as exc:
        res.notes.append(f"GL frame times: not run: {exc}")
    rows = []
    dense_energy = {}
    largest = max(v.num_faces for v in vlms.values())
    # both shading models: the seed's (cheaper) and the fitting pipeline's (shadowed);
    # fitted VLMs only with the model they were fitted with; grids with the seed's
    models = [cb.model] + ([SEED_MODEL] if cb.model != SEED_MODEL else [])
    try:
        for label, vlm in vlms.items():
            configs = [None]
            # grids only where they can pay: VLMs of at least 60 faces (smoke: the
            # largest VLM only), capacities below the face count
            if vlm.num_faces >= min(60, largest) and (
                    mode != "smoke" or vlm.num_faces == largest):
                configs += configs_for(vlm, largest, mode)
            # the shadowed model without a grid only: its indirect-shadow rays (JAX)
            # and hemicube lookups (GL) are per face, so a grid does not remove its
            # main cost, and it keeps the section inside the report's time budget
            pairs = [(c, m) for c in configs for m in models
                     if not (label.startswith("fit") and m != cb.model)
                     and (c is None or m == SEED_MODEL)]
            for cfg, model in pairs:
                grid = None
                row = {"vlm": label, "model": model.name, "faces": int(vlm.num_faces),
                       "fitted": label.startswith("fit"),
                       "grid": "none" if cfg is None else "x".join(map(str, cfg[0])),
                       "capacity": "" if cfg is None else cfg[1],
                       "range": "" if cfg is None else cfg[2]}
                if cfg is not None:
                    with quiet_grid_log():  # overflow goes into the table instead
                        grid = build_grid(vlm, resolution=cfg[0], capacity=cfg[1],
                                          range=cfg[2], method="fast",
                                          bounds=grid_bounds(scene))
                    row.update(grid_stats(grid))
                err, per, imgs = cb.heldout_error(vlm, grid, model)
                energy = float(sum(np.sum(i, dtype=np.float64) for i in imgs))
                if cfg is None:
                    dense_energy[model] = energy
                row["error"] = err
                # the share of the dense indirect energy (held-out views) the grid drops
                row["energy_loss"] = max(0.0, 1.0 - energy / max(dense_energy[model], 1e-30))
                row["error_views"] = " ".join(f"{e:.3f}" for e in per)
                t = jax_frame_time(scene, vlm, view0, gb0, grid, repeats, model)
                row["jax_ms"] = 1e3 * t.median
                row["jax_ms_spread"] = 1e3 * t.spread
                if gl is not None:
                    tg, tl = gl.frame_time(vlm, view0, grid, repeats, model=model)
                    row["gl_model"] = gl.model.name  # what the GL frame shaded with
                    row["gl_ms"] = 1e3 * tg.median
                    row["gl_ms_spread"] = 1e3 * tg.spread
                    row["gl_lighting_ms"] = 1e3 * tl.median
                    img = gl.indirect()
                    row["gl_error_view0"] = float(
                        np.linalg.norm(img - refs[0].indirect) / np.linalg.norm(refs[0].indirect))
                rows.append(row)
    finally:
        if gl is not None:
            gl.close()
    keys, picks = mark_fronts(rows, gl is not None, tolerance)
    res.tables["pareto_cornell"] = rows
    # chart
    fig, axes = new_figure(len(keys))
    for ax, key in zip(axes, keys):
        plot_front(ax, rows, key, tolerance, picks[key])
        ax.set_title(f"Cornell box, {cb.width}x{cb.height}, {len(refs)} held-out views; "
                     "models " + ", ".join(dict.fromkeys(
                         _model_of_time(r, key) for r in rows)), fontsize=9)
    png = "pareto_cornell.png"
    save_figure(fig, os.path.join(out_dir, png), ctx["machine_line"],
                f"median of {repeats} repeats, bars = half IQR; reference noise "
                f"{cb.reference_noise():.3f} rel. L2")
    res.figures.append(png)
    for key, pick in picks.items():
        name = "JAX" if key == "jax_ms" else "GL"
        if pick is None:
            best = min(rows, key=lambda r: r["error"])
            res.text.append(f"{name}: no configuration reaches the tolerance {tolerance}; "
                            f"best error {best['error']:.4f} ({best['vlm']}, "
                            f"{best['model']} model).")
        else:
            res.text.append(f"{name}: `--tolerance {tolerance}` picks {pick['vlm']} "
                            f"({pick['faces']} faces, {pick['model']} model), "
                            f"grid {pick['grid']} "
                            f"{pick['capacity']}/{pick['range']}: error {pick['error']:.4f}, "
                            f"{pick[key]:.2f} ms.")
    res.text.append("Shading models (column `model`: the JAX images, errors and frames; "
                    "`gl_model`: the GL frames): "
                    + ", ".join(f"`{m.name}`" for m in models)
                    + f" without a grid (fitted VLMs: `{cb.model.name}` only, the model "
                    f"they were fitted with), `{SEED_MODEL.name}` with a grid.")
    res.text.append(f"Held-out references: {cb.heldout_spp} spp; their own noise is "
                    f"{cb.reference_noise():.4f} relative L2 (an error floor). Frame times at "
                    f"{cb.width}x{cb.height}, held-out view 0: JAX = the VLM part of a frame "
                    "(phase 1 with shadow rays + phase 2) over a fixed G-buffer; GL = a "
                    "whole indirect-only frame (shadow maps, G-buffer, phase 1 on the GPU, "
                    "lighting), `gl_lighting_ms` = its phase-2 pass alone.")
    # grid speedup: the largest VLM, dense against the fastest grid configuration that
    # keeps its error (at most 10% above dense, plus 0.01)
    big = max(vlms.items(), key=lambda kv: kv[1].num_faces)[0]
    dense = [r for r in rows if r["vlm"] == big and r["grid"] == "none"]
    grids = [r for r in rows if r["vlm"] == big and r["grid"] != "none"]
    if dense and grids:
        d = dense[0]
        keep = [r for r in grids if r["error"] <= 1.1 * d["error"] + 0.01]
        bestg = min(grids, key=lambda r: r["error"])
        for key in keys:
            name = key[:-3]
            if not keep:
                res.headline[f"grid_speedup_{name}_config"] = (
                    f"no grid configuration of {big} ({d['faces']} faces) keeps the dense "
                    f"error {d['error']:.4f} ({d['model']} model) within 10% (best grid "
                    f"error {bestg['error']:.4f}, {bestg['model']} model)")
                continue
            g = min(keep, key=lambda r: r[key])
            res.headline[f"grid_speedup_{name}"] = d[key] / g[key]
            res.headline[f"grid_speedup_{name}_config"] = (
                f"{big} ({d['faces']} faces): {d[key]:.2f} ms dense "
                f"({_model_of_time(d, key)} model) vs {g[key]:.2f} ms "
                f"with grid {g['grid']} capacity {g['capacity']} range {g['range']} "
                f"({_model_of_time(g, key)} model) "
                f"(error {d['error']:.4f} -> {g['error']:.4f})")
    return res
