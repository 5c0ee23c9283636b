"""Report section 4: the seed's Tables 5.1-5.3 on this machine, with the seed's own
numbers (Intel i7 4770 + NVIDIA GeForce GTX 950, seed chapter 5) as reference lines.

- Table 5.1 (frame time vs VLM size, no grid) and 5.3 (frame time vs candidate list
  size, 50^3 grid): the renderer contributor's `experiments.bench.render`.
- Table 5.2 (grid build time vs grid size x light count, both builders): the grid
  contributor's `experiments.bench.grid.bench`.
"""

from __future__ import annotations

import inspect
import os

import numpy as np

from ..scenes import SCENES
from ._common import (
    NOT_SHADED,
    NotRun,
    SectionResult,
    missing_dependency,
    new_figure,
    quiet_grid_log,
    save_figure,
)

# Seed Table 5.1: virtual lights -> frame time (ms), Sponza 1280x720, no grid, GTX 950.
SEED_T51 = {20: 2.40, 40: 6.25, 60: 11.07, 80: 12.88, 100: 17.15, 120: 21.03, 140: 24.41,
            160: 26.63, 180: 30.85, 200: 33.14, 220: 38.22, 240: 41.37}
# Seed Table 5.3: candidate list size -> frame time (ms), 50^3 grid, Sponza, GTX 950.
SEED_T53 = {10: 12.96, 20: 15.77, 30: 16.54, 40: 27.03, 50: 29.77, 60: 33.57, 70: 51.60,
            80: 79.55, 90: 86.09, 100: 89.86, 110: 96.75, 120: 115.26}
# Seed Table 5.2: build time (ms) by grid edge (rows) and light count (columns).
_T52_LIGHTS = (10000, 20000, 30000, 40000, 50000, 60000, 70000, 80000, 90000, 100000)
_T52 = {
    10: (1.18, 2.58, 3.77, 4.86, 6.15, 7.37, 8.88, 9.89, 11.27, 12.56),
    20: (9.82, 20.11, 30.19, 39.68, 49.71, 59.82, 69.91, 79.41, 90.23, 99.38),
    30: (33.73, 67.58, 101.46, 135.43, 168.72, 203.09, 236.03, 269.02, 302.78, 337.15),
    40: (80.24, 159.53, 240.63, 319.92, 400.41, 480.56, 559.17, 640.57, 719.61, 800.26),
    50: (155.63, 313.28, 467.55, 623.61, 782.03, 935.03, 1092.83, 1248.53, 1405.72, 1560.68),
    60: (269.67, 540.71, 810.61, 1080.84, 1346.55, 1618.38, 1890.37, 2158.08, 2428.02,
         2699.22),
    70: (428.74, 858.15, 1286.98, 1713.08, 2143.82, 2567.63, 2999.58, 3428.62, 3851.54,
         4281.91),
    80: (638.51, 1278.62, 1918.07, 2559.05, 3195.69, 3833.15, 4472.84, 5113.12, 5758.82,
         6389.94),
    90: (908.59, 1820.62, 2733.54, 3640.62, 4547.87, 5462.31, 6375.11, 7280.95, 8192.07,
         9109.06),
    100: (1247.95, 2500.49, 3749.59, 4990.72, 6240.62, 7488.04, 8737.14, 9994.31, 11244.98,
          12494.19),
}
SEED_T52 = {(n, c): ms for n, row in _T52.items() for c, ms in zip(_T52_LIGHTS, row)}
SEED_MACHINE = "seed: Intel i7 4770 + GeForce GTX 950"


def config(mode):
    return {
        # smoke: the embedded Cornell box's faces split to 2,000 lights (no Sponza load)
        "smoke": {"grid_sizes": [6], "grid_lights": [2000], "grid_repeats": 1,
                  "seed_max_pairs": 5e6, "scene": "cornell"},
        "quick": {"grid_sizes": [10, 20], "grid_lights": [10000], "grid_repeats": 1,
                  "seed_max_pairs": 1e8},
        "full": {"grid_sizes": [10, 20, 30, 50], "grid_lights": [10000, 50000],
                 "grid_repeats": 3, "seed_max_pairs": 5e8},
    }[mode]


def _call(fn, **kw):
    """Call `fn` with the keyword arguments it accepts."""
    params = inspect.signature(fn).parameters
    return fn(**{k: v for k, v in kw.items() if k in params})


def grid_table(ctx, mode, log=print):
    """Table 5.2 rows from bench_grid.bench, with the seed's time beside each."""
    from ..bench import grid as bg

    cfg = config(mode)
    if "scene" in cfg:
        kw = {"scene_path": cfg["scene"]}
    else:
        kw = {"scene_path": SCENES["sponza"].path()}
        if not os.path.isfile(kw["scene_path"]):
            raise NotRun(f"Sponza is missing ({kw['scene_path']})")
    with quiet_grid_log():  # overflow is recorded in the table instead
        rows = _call(bg.bench, sizes=cfg["grid_sizes"], counts=cfg["grid_lights"],
                     repeats=cfg["grid_repeats"], seed_max_pairs=cfg["seed_max_pairs"],
                     log=lambda *a: None, **kw)
    out = []
    for r in rows:
        r = {"model": NOT_SHADED, **r}  # build times: no image is shaded
        r["fast_ms"] = 1e3 * r.pop("fast_s")
        for end in ("min", "max"):  # the spread of the repeats
            r[f"fast_{end}_ms"] = 1e3 * r.pop(f"fast_{end}_s")
        r["seed_builder_ms"] = 1e3 * r.pop("seed_s")
        r["gtx950_ms"] = SEED_T52.get((int(r["grid"]), int(r["lights"])), np.nan)
        out.append(r)
    return out


RENDER = {
    "smoke": None,  # no Sponza frame timings in the test size
    "quick": {"sizes": (20, 240), "lists": (10, 120), "width": 160, "height": 90,
              "jax_size": (80, 45), "repeats": 2, "jax_repeats": 1, "grid_faces": 1000,
              "resolution": 16},
    # full: 320x180 (at the seed's 1280x720 the llvmpipe lighting pass takes seconds per
    # frame, 20 minutes for the two tables; 16x fewer pixels), every other size
    "full": {"sizes": (20, 60, 100, 140, 180, 240), "lists": (10, 30, 50, 70, 90, 120),
             "width": 320, "height": 180, "jax_size": (160, 90), "repeats": 3,
             "jax_repeats": 2, "grid_faces": 10000, "resolution": 50},
}


def render_tables(ctx, mode):
    """Tables 5.1 and 5.3 from experiments.bench.render's `table_5_1` / `table_5_3`
    (Sponza, its benchmark camera, one GL renderer for both)."""
    cfg = RENDER[mode]
    if cfg is None:
        raise NotRun("the smoke size skips the Sponza frame timings (run --quick)")
    from ..bench import render as br

    try:
        from render import Renderer
    except ImportError as exc:
        if missing_dependency(exc) is None:
            raise
        raise NotRun(f"the GL renderer is not importable ({exc})") from exc
    from ._common import cached_scene

    path = SCENES["sponza"].path()
    if not os.path.isfile(path):
        raise NotRun(f"Sponza is missing ({path})")
    scene = cached_scene(ctx, path)  # shared with the large-scene Pareto section
    try:
        renderer = Renderer(scene, br.bench_camera(cfg["width"], cfg["height"]), scene.lights)
    except Exception as exc:  # noqa: BLE001 - no GL context here
        raise NotRun(f"GL renderer unavailable: {exc}") from exc
    quiet = dict(progress=lambda *a: None)
    try:
        t51 = br.table_5_1(scene, renderer, cfg["sizes"], cfg["width"], cfg["height"],
                           cfg["jax_size"], cfg["repeats"], cfg["jax_repeats"], **quiet)
        with quiet_grid_log():
            t53 = br.table_5_3(scene, renderer, cfg["lists"], cfg["resolution"],
                               cfg["grid_faces"], width=cfg["width"], height=cfg["height"],
                               jax_size=cfg["jax_size"], repeats=cfg["repeats"],
                               jax_repeats=cfg["jax_repeats"], **quiet)
        speed = grid_speedup(br, scene, renderer, cfg, t53)
    finally:
        renderer.release()
    return t51, t53, speed


def grid_speedup(br, scene, renderer, cfg, t53):
    """The grid's speedup on the large scene: the GL frame of Table 5.3's VLM without a
    grid against the same VLM with the grid at the list size nearest the seed's 30,
    both at the smaller (JAX) size where the dense frame stays affordable."""
    k = min((r["list_size"] for r in t53), key=lambda v: abs(v - 30))
    row = next(r for r in t53 if r["list_size"] == k)
    w, h = cfg["jax_size"]
    vlm = br.make_sponza_vlm(scene, cfg["grid_faces"])
    renderer.set_lights(scene.lights)
    renderer.set_vlm(vlm)
    renderer.set_camera(br.bench_camera(w, h))
    dense = br.time_gl(renderer, cfg["repeats"])
    return {"model": renderer.model.name, "faces": int(vlm.num_faces),
            "list_size": int(k), "size": f"{w}x{h}",
            "dense_ms": float(dense["ms"]), "dense_ms_spread": float(dense["spread"]),
            "grid_ms": float(row["gl_small_ms"]), "speedup": float(dense["ms"]) /
            float(row["gl_small_ms"]), "resolution": int(cfg["resolution"])}


def _frame_lines(ax, rows, xkey):
    size = f"{rows[0].get('width', '?')}x{rows[0].get('height', '?')}"
    small = rows[0].get("small_size", "")
    for key, lab in (("gl_ms", f"GL {size}"), ("gl_small_ms", f"GL {small}"),
                     ("jax_ms", f"JAX {small}")):
        pts = [r for r in rows if np.isfinite(float(r.get(key, np.nan)))]
        if pts:
            ax.errorbar([r[xkey] for r in pts], [r[key] for r in pts],
                        yerr=[r.get(key + "_spread", 0) for r in pts], fmt="o-",
                        label=f"this machine, {lab}", capsize=2)


def run(ctx, out_dir, mode, repeats) -> SectionResult:
    res = SectionResult("4. The seed's tables on this machine")
    cfg = config(mode)
    t52 = t51 = t53 = None
    try:
        t52 = grid_table(ctx, mode)
        res.tables["seed_table_5_2_grid_build"] = t52
    except NotRun as exc:
        res.notes.append(f"Table 5.2 (grid build): not run: {exc}")
    try:
        t51, t53, speed = render_tables(ctx, mode)
        res.tables["seed_table_5_1_frame_vs_size"] = t51
        res.tables["seed_table_5_3_frame_vs_list"] = t53
        res.tables["grid_speedup_sponza"] = [speed]
        res.headline["grid_speedup_sponza_gl"] = speed["speedup"]
        res.headline["grid_speedup_sponza_gl_config"] = (
            f"Sponza, {speed['faces']:,} VLM faces, GL at {speed['size']} "
            f"({speed['model']} model): "
            f"{speed['dense_ms']:.1f} ms without a grid vs {speed['grid_ms']:.1f} ms with "
            f"the {speed['resolution']}^3 grid, list size {speed['list_size']} (its energy "
            "loss against dense shading is not measured here)")
    except NotRun as exc:
        res.notes.append(f"Tables 5.1 and 5.3 (frame times): not run: {exc}")
    if t52 is None and t51 is None:
        raise NotRun("; ".join(res.notes))
    if t51:
        gl_models = ", ".join(f"`{m}`" for m in dict.fromkeys(r["model"] for r in t51 + t53))
        jax_models = ", ".join(f"`{m}`" for m in dict.fromkeys(
            r["jax_model"] for r in t51 + t53 if "jax_model" in r))
        res.text.append(f"Tables 5.1 and 5.3 shade with the {gl_models} model (GL frames, "
                        "column `model`)" + (f" and the {jax_models} model (JAX frames, "
                                             "column `jax_model`)" if jax_models else "")
                        + ".")
        res.text.append("Tables 5.1 and 5.3: bench_render's Sponza VLMs and camera; GL "
                        "frames are whole frames (shadow maps, G-buffer, GPU phase 1, "
                        "direct + indirect lighting), median of "
                        f"{RENDER[mode]['repeats']} after a warm-up, error bars = half IQR; "
                        "JAX frames at the smaller size named in the legend. Sizes of this "
                        f"mode: {RENDER[mode]['width']}x{RENDER[mode]['height']} GL, grid "
                        f"{RENDER[mode]['resolution']}^3 for Table 5.3 (the seed: 1280x720, "
                        "50^3).")
    fig, axes = new_figure(3, width=5.0)
    ax = axes[0]
    ax.plot(list(SEED_T51), list(SEED_T51.values()), "k--", label=SEED_MACHINE)
    if t51:
        _frame_lines(ax, t51, "lights")
    ax.set(xlabel="virtual lights (no grid)", ylabel="frame time (ms)", yscale="log",
           title="Table 5.1: frame time vs VLM size")
    ax.legend(fontsize=7)
    ax = axes[1]
    if t52:
        for c in sorted({r["lights"] for r in t52}):
            rr = sorted((r for r in t52 if r["lights"] == c), key=lambda r: r["grid"])
            x = [r["grid"] ** 3 for r in rr]
            ax.plot(x, [r["fast_ms"] for r in rr], "o-", label=f"fast, {c:,} lights")
            ax.plot(x, [r["seed_builder_ms"] for r in rr], "x-",
                    label=f"seed builder, {c:,} lights")
            ref = [(r["grid"] ** 3, r["gtx950_ms"]) for r in rr if np.isfinite(r["gtx950_ms"])]
            if c in _T52_LIGHTS:
                xs = [n ** 3 for n in _T52]
                ax.plot(xs, [SEED_T52[(n, c)] for n in _T52], "k--", lw=0.8,
                        label=f"{SEED_MACHINE}, {c:,}")
            del ref
    ax.set(xscale="log", yscale="log", xlabel="grid cells", ylabel="build time (ms)",
           title="Table 5.2: grid build time")
    ax.legend(fontsize=6)
    ax = axes[2]
    ax.plot(list(SEED_T53), list(SEED_T53.values()), "k--", label=SEED_MACHINE)
    if t53:
        _frame_lines(ax, t53, "list_size")
    res3 = RENDER[mode]["resolution"] if RENDER[mode] else 50
    ax.set(xlabel=f"candidate list size ({res3}^3 grid; seed: 50^3)", ylabel="frame time (ms)",
           yscale="log",
           title="Table 5.3: frame time vs list size")
    ax.legend(fontsize=7)
    save_figure(fig, os.path.join(out_dir, "seed_tables.png"), ctx["machine_line"],
                (f"frame times: median of {RENDER[mode]['repeats']} frames after a "
                 "warm-up, bars = half IQR (JAX: median of "
                 f"{RENDER[mode]['jax_repeats']}); " if RENDER[mode] else "")
                + f"build times: median of {cfg['grid_repeats']} builds after a warm-up "
                "(no spread: bench_grid reports medians only); dashed: the seed's GTX 950 "
                "numbers")
    res.figures.append("seed_tables.png")
    if t52:
        honest = [r for r in t52 if not r.get("seed_extrapolated")]
        pick = max(honest or t52, key=lambda r: (r["grid"] ** 3 * r["lights"]))
        res.headline["fast_builder_speedup"] = float(pick["speedup"])
        res.headline["fast_builder_speedup_config"] = (
            f"{pick['grid']}^3 cells x {pick['lights']:,} lights: seed builder "
            f"{pick['seed_builder_ms']:.1f} ms"
            f"{' (extrapolated)' if pick.get('seed_extrapolated') else ''} vs fast "
            f"{pick['fast_ms']:.1f} ms (GTX 950 in the seed: {pick['gtx950_ms']:.1f} ms)")
        res.text.append("Table 5.2 uses Sponza-derived VLMs (bench_grid.make_vlm); seed "
                        "builder times marked `seed_extrapolated` were timed on a subset of "
                        "the cells and scaled linearly. It times grid builds, which shade "
                        f"nothing (column `model`: {NOT_SHADED}).")
    return res
