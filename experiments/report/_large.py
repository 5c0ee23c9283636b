"""Report section 1b: error against frame time (the Pareto front) on a large scene.

Scene: Sponza (`sponza-dabrovic/sponza.obj` of the test scenes, read in place, 66,450
triangles; the smoke size uses the Cornell box instead, to test the code path in
seconds). Each point is a configuration: a generated VLM (size) x an optional grid
(resolution x capacity x range).

- VLMs, all *unfitted* (a fit of thousands of faces to Sponza references does not fit
  the report's time budget on 2 CPU cores): `decimN` = `experiments.bench.render.
  make_sponza_vlm` (the scene decimated to exactly N faces, 5 cm behind the surface,
  the VLMs of section 4), `genB` = `optim.generate_vlm` for budget B (per-object
  decimation of the faces the training views see or light, 1 cm behind; on Sponza it
  cannot go below about 5,000 faces), `copy` = `vlmfit.vlm_from_scene` of those faces.
  Colours are the albedo.
- Error: relative L2 of the indirect image (JAX renderer over the reference's G-buffer)
  against the project's one-bounce path-traced reference (`vlmfit.render_reference`)
  at a held-out view: a camera and a point light that no training view (the views that
  select the faces) uses. Errors and both renderers' frames use the seed's shading model
  (`vlmfit.SEED_MODEL`; the tables' `model` and `gl_model` columns name it).
- Time: the JAX renderer (`vlmfit.render_view`, VLM part: phase 1 with shadow rays +
  phase 2, fixed G-buffer) and the GL renderer (`render.Renderer`: G-buffer, phase 1 on
  the GPU, lighting; the lights are static, so the shadow maps are rendered once and
  their pass, the same for every configuration, is reported apart).
- Grids: one build per (resolution, range) with the largest capacity, smaller
  capacities are its truncations (lists are priority-sorted), with the seed's builder
  (same lists as the fast one; at these sizes the fast builder's compilation for each
  new shape, 13-22 s CPU here, costs more than the brute force); ranges large enough that
  the grid keeps most of the light; `energy_loss` = 1 - (indirect energy of the view
  with the grid) / (dense), from the two JAX images.
"""

from __future__ import annotations

import os

import numpy as np

from vlmfit import SEED_MODEL

from ..scenes import SCENES, large_views
from ._common import (
    NotRun,
    SectionResult,
    cached_scene,
    new_figure,
    quiet_grid_log,
    save_figure,
)
from ._cornell import GLTimer, jax_frame_time
from ._pareto import grid_stats, mark_fronts, plot_front

TITLE = "1b. Error against frame time (Pareto front), large scene"

# VLM (kind, size) and grid (resolution, capacity, range) per report size; a grid is
# tried on the VLMs whose face count exceeds its capacity ("all" = every face)
CONFIG = {
    "smoke": {"scene": "cornell", "size": (24, 24), "spp": 64, "repeats": 1,
              "vlms": (("gen", 64),),
              "grids": (((4, 4, 4), "all", 64.0),)},
    "quick": {"scene": "sponza", "size": (64, 36), "spp": 256, "repeats": 3,
              "vlms": (("decim", 1000), ("gen", 2000)),
              "grids": (((16, 16, 16), 256, 32.0), ((16, 16, 16), 1024, 32.0))},
    "full": {"scene": "sponza", "size": (96, 54), "spp": 1024, "repeats": 5,
             "vlms": (("decim", 1000), ("gen", 2000), ("gen", 8000),
                      ("copy", None)),
             "grids": (((8, 8, 8), 256, 16.0), ((8, 8, 8), 1024, 16.0),
                       ((16, 16, 16), 256, 32.0), ((16, 16, 16), 1024, 32.0),
                       ((16, 16, 16), 2048, 64.0))},
}
# grids are not built for the copy in the full size above this many faces (the build
# and the GL frames cost minutes there): its dense frame is the point of comparison
MAX_GRID_FACES = 20000


def make_vlm(kind, size, scene, train):
    """`(label, VLM)` of one VLM family member (see the module docstring)."""
    import vlmfit

    if kind == "decim":
        from ..bench.render import make_sponza_vlm

        return f"decim{size}", make_sponza_vlm(scene, int(size))
    import optim

    if kind == "gen":
        return f"gen{size}", optim.generate_vlm(scene, train, int(size))
    if kind == "copy":
        return "copy", vlmfit.vlm_from_scene(scene, 0, mask=optim.visible_faces(scene, train))
    raise ValueError(f"unknown VLM kind {kind!r}")


def run(ctx, out_dir, mode, repeats, tolerance) -> SectionResult:
    import vlmfit

    res = SectionResult(TITLE)
    cfg = CONFIG[mode]
    reps = cfg["repeats"] if repeats is None else min(int(repeats), cfg["repeats"])
    w, h = cfg["size"]
    if cfg["scene"] == "sponza":
        path = SCENES["sponza"].path()
        if not os.path.isfile(path):
            raise NotRun(f"Sponza is missing ({path})")
        scene = cached_scene(ctx, path)
    else:
        scene = ctx["cornell"].scene
    train, held, where = large_views(cfg["scene"], scene, w, h)
    log = ctx.get("log", print)
    ref = vlmfit.render_reference(scene, held.camera, held.lights, spp=cfg["spp"], seed=11)
    ref_img = np.asarray(ref.indirect, np.float64)
    noise = float(np.linalg.norm(np.nan_to_num(ref.stderr)) / max(np.linalg.norm(ref_img),
                                                                 1e-30))
    gb = ref.gbuffer
    gl = None
    try:
        gl = GLTimer(scene, held.camera)
    except NotRun as exc:
        res.notes.append(f"GL frame times: not run: {exc}")
    rows = []
    shadow_ms = float("nan")
    # one model for the errors and both renderers' frames: the seed's (the VLMs are
    # unfitted and record none: the one render_view would pick for them)
    model = SEED_MODEL
    try:
        for kind, size in cfg["vlms"]:
            label, vlm = make_vlm(kind, size, scene, train)
            dense_img = None
            configs = [None]
            if vlm.num_faces <= MAX_GRID_FACES or mode != "full":
                configs += [c for c in cfg["grids"]
                            if c[1] == "all" or c[1] < vlm.num_faces]
            full_grids = {}
            # the copy's dense frames take seconds each: fewer repeats there
            vreps = reps if vlm.num_faces <= MAX_GRID_FACES else min(reps, 3)
            for gcfg in configs:
                grid = None
                row = {"vlm": label, "model": model.name, "faces": int(vlm.num_faces),
                       "fitted": False,
                       "grid": "none" if gcfg is None else "x".join(map(str, gcfg[0])),
                       "capacity": "", "range": ""}
                if gcfg is not None:
                    gres, cap, rng = gcfg
                    cap = vlm.num_faces if cap == "all" else int(cap)
                    row["capacity"], row["range"] = cap, rng
                    want = max([vlm.num_faces if c[1] == "all" else int(c[1])
                                for c in configs[1:] if c[0] == gres and c[2] == rng])
                    key = (gres, rng)
                    if key not in full_grids:
                        with quiet_grid_log():  # overflow goes into the table instead
                            full_grids[key] = vlmfit.build_grid(
                                vlm, resolution=gres, capacity=want, range=rng,
                                method="seed", bounds=np.asarray(scene.bounds, np.float32))
                    grid = full_grids[key]
                    if cap < grid.capacity:
                        grid = grid.truncate(cap)
                    row.update(grid_stats(grid))
                r = vlmfit.render_view(scene, vlm, held.camera, held.lights, grid=grid,
                                       gbuffer=gb, indirect_only=True,
                                       model=model)
                img = np.asarray(r.indirect, np.float64)
                row["error"] = float(np.linalg.norm(img - ref_img) / np.linalg.norm(ref_img))
                if gcfg is None:
                    dense_img = img
                    row["energy_loss"] = 0.0
                else:
                    row["energy_loss"] = float(max(0.0, 1.0 - img.sum() /
                                                   max(dense_img.sum(), 1e-30)))
                t = jax_frame_time(scene, vlm, held, gb, grid, vreps, model)
                row["jax_ms"] = 1e3 * t.median
                row["jax_ms_spread"] = 1e3 * t.spread
                if gl is not None:
                    tg, tl = gl.frame_time(vlm, held, grid, vreps, update_shadows=None,
                                           model=model)
                    row["gl_model"] = gl.model.name
                    row["gl_ms"] = 1e3 * tg.median
                    row["gl_ms_spread"] = 1e3 * tg.spread
                    row["gl_lighting_ms"] = 1e3 * tl.median
                    gimg = gl.indirect()
                    row["gl_error"] = float(np.linalg.norm(gimg - ref_img) /
                                            np.linalg.norm(ref_img))
                row["repeats"] = vreps
                rows.append(row)
                log(f"    large {label} ({vlm.num_faces} faces) grid {row['grid']} "
                    f"{row['capacity']}/{row['range']}: error {row['error']:.3f}, JAX "
                    f"{row['jax_ms']:.0f} ms, GL {row.get('gl_ms', float('nan')):.0f} ms")
        if gl is not None:
            gl.r.render(indirect_only=True, timings=True, update_shadows=True)
            shadow_ms = float(gl.r.timings.get("shadows", float("nan")))
    finally:
        if gl is not None:
            gl.close()
    keys, picks = mark_fronts(rows, gl is not None, tolerance)
    res.tables["pareto_large"] = rows
    name = "Sponza" if cfg["scene"] == "sponza" else "Cornell (smoke stand-in)"
    fig, axes = new_figure(len(keys))
    best = min(rows, key=lambda r: r["error"])
    near = [r for r in rows if r["error"] <= 1.1 * best["error"]]
    for ax, key in zip(axes, keys):
        plot_front(ax, rows, key, tolerance, picks[key])
        if picks[key] is None:  # what a tolerance the scene can reach would pick
            fast = min(near, key=lambda r: r[key])
            ax.plot([fast[key]], [fast["error"]], "*", color="r", mfc="none", ms=14,
                    label="fastest within 10% of the best error")
            ax.legend(fontsize=7)
        ax.set_title(f"{name}, {w}x{h}, held-out view, unfitted VLMs, {model.name} model",
                     fontsize=9)
    png = "pareto_large.png"
    save_figure(fig, os.path.join(out_dir, png), ctx["machine_line"],
                f"median of {reps} repeats after a warm-up (column `repeats`), bars = half "
                "IQR; reference "
                f"{ref.spp} spp, its noise {noise:.3f} rel. L2; GL frames without the "
                f"shadow pass (static lights; {shadow_ms:.0f} ms, once)")
    res.figures.append(png)
    res.text.append(
        f"{where}. Reference: {ref.spp} spp one-bounce path tracing at {w}x{h}, its own "
        f"noise {noise:.4f} relative L2. Shading model: `{model.name}` for the errors and "
        "the JAX and GL frames (columns `model`, `gl_model`). VLMs are **unfitted** (albedo "
        "colours; a fit does not fit the time budget): `decimN` = bench_render's "
        "decimation to N faces, `genB` "
        "= `optim.generate_vlm` for budget B (it stops at the per-object decimation limit "
        "on Sponza), `copy` = the faces the training views see or light. `energy_loss` = "
        "the share of the view's dense indirect energy the grid drops. GL frame = "
        "G-buffer + GPU phase 1 + lighting with the shadow maps of the static lights "
        f"rendered once (that pass: {shadow_ms:.1f} ms, the same for every "
        "configuration); JAX frame = phase 1 with shadow rays + phase 2 over a fixed "
        "G-buffer.")
    head = []
    for key, pick in picks.items():
        rname = "JAX" if key == "jax_ms" else "GL"
        head.append(f"{rname}: " + ("none reaches it" if pick is None else
                                    f"{pick['vlm']} grid {pick['grid']} "
                                    f"{pick['capacity']}/{pick['range']}, error "
                                    f"{pick['error']:.4f}, {pick[key]:.1f} ms"))
        if pick is None:
            fast = min(near, key=lambda r: r[key])
            res.text.append(
                f"{rname}: no configuration reaches the tolerance {tolerance} on this scene "
                f"(best error {best['error']:.4f}: {best['vlm']}, grid {best['grid']}); the "
                f"fastest within 10% of the best: {fast['vlm']} ({fast['faces']} faces), "
                f"grid {fast['grid']} {fast['capacity']}/{fast['range']}, error "
                f"{fast['error']:.4f}, {fast[key]:.1f} ms.")
        else:
            res.text.append(f"{rname}: `--tolerance {tolerance}` picks {pick['vlm']} "
                            f"({pick['faces']} faces), grid {pick['grid']} "
                            f"{pick['capacity']}/{pick['range']}: error {pick['error']:.4f}, "
                            f"{pick[key]:.1f} ms.")
    res.headline["large_scene_pick"] = (
        f"{name} at {w}x{h}: " + "; ".join(head) + f" (best error {best['error']:.4f}: "
        f"{best['vlm']}, {best['faces']} faces, grid {best['grid']}; unfitted VLMs, "
        f"{model.name} model)")
    return res
