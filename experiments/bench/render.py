"""Frame times of the real-time renderer: the seed's Tables 5.1 and 5.3 on this machine.

- **Table 5.1**: frame time at 1280x720 versus VLM size (20 ... 240 virtual lights),
  no grid (phase 2 sums every face).
- **Table 5.3**: frame time versus the candidate list size (10 ... 120 slots per cell)
  of a 50^3 grid, for a large VLM.

Scene: Sponza (`vlmfit.scene_path("sponza-dabrovic", "sponza.obj")`: the scenes folder
of `$VLMFIT_SCENES`, default `../shared/scenes`, read in place) seen from
inside the atrium, its point light (6 shadow-map tiles); VLMs made by decimating the
scene with fast-simplification (largest faces kept to reach the count exactly), 5 cm
behind the real surfaces, colours and ids from the nearest scene face.

- **Shading models** (`--tables models`): 1280x720 frames of the seed model against the
  models with exact indirect shadows (rays through the scene's BVH): Sponza with a
  generated 2,000-face VLM and a 16^3 grid of 32 candidates, seed against real model;
  the Cornell box's 60-face VLM (no grid), seed against shadowed model. Frames of the
  models interleaved (one of each per round), medians of `--repeats` rounds; the real
  model's phase 1 comes from the JAX model, computed once per VLM and lights (not in
  the frame times). Writes `table_models.csv` and a preview of the Sponza real-model
  frame (`sponza_real.png`).

A GL frame is the whole pipeline: shadow maps, G-buffer, phase 1 on the GPU (shadow-map
lookups), lighting (direct + indirect). Each time is the median of `--repeats` frames
after one warm-up frame, wall clock around `render()` + `ctx.finish()`; GL timer
queries (`timer_query_ms`) are reported where plausible: NaN where the driver answers ~0,
or at moderngl's 32-bit nanosecond wrap (frames over 4.295 s). The JAX renderer
(`vlmfit.render_view` with a reused G-buffer: phase 1 with shadow rays, phase 2, direct
light with shadow rays) runs at a smaller resolution (default 320x180, labelled) because
1280x720 takes minutes per frame on a CPU; the GL renderer is timed at that resolution
too, for a like-for-like ratio.

    python -m experiments.bench.render [--quick] [--out out/bench_render]
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
import time

import numpy as np

import vlmfit

from ..common import write_records
from ..scenes import SCENES, bench_camera, large_views

SPONZA = SCENES["sponza"].path()
SIZES_5_1 = tuple(range(20, 241, 20))
LISTS_5_3 = tuple(range(10, 121, 10))
# the seed's GTX 950 figures (ms)
SEED_5_1 = dict(zip(SIZES_5_1, (2.40, 6.25, 11.07, 12.88, 17.15, 21.03, 24.41, 26.63, 30.85,
                                33.14, 38.22, 41.37)))
SEED_5_3 = dict(zip(LISTS_5_3, (12.96, 15.77, 16.54, 27.03, 29.77, 33.57, 51.60, 79.55, 86.09,
                                89.86, 96.75, 115.26)))


def make_sponza_vlm(scene, count: int, offset: float = 0.05):
    """A VLM of exactly `count` faces (if the decimation gets there) from the scene:
    decimated with fast-simplification, the `count` largest faces kept, moved `offset`
    metres behind the surface; colours and ids from the nearest scene face centroid."""
    import fast_simplification
    from scipy.spatial import cKDTree

    tri = scene.triangles.astype(np.float64)
    verts, faces = vlmfit.internal.weld(tri, np.zeros(tri.shape[0], np.int32), decimals=4)
    target = 1.0 - min(1.0, 1.5 * count / faces.shape[0])
    if target > 0:
        verts, faces = fast_simplification.simplify(verts, faces, target_reduction=target)
    tri = verts[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = np.sort(np.argsort(-area)[:count])
    tri, cross, area = tri[keep], cross[keep], area[keep]
    normal = cross / np.maximum(2 * area, 1e-30)[:, None]
    tri = tri - offset * normal[:, None, :]
    _, near = cKDTree(scene.triangles.mean(1)).query(tri.mean(1))
    n = tri.shape[0]
    return vlmfit.VLM(vertices=tri.reshape(-1, 3), faces=np.arange(3 * n).reshape(n, 3),
                      colors=scene.albedo[near], ids=scene.ids[near])


def padded_bounds(scene):
    lo, hi = scene.bounds
    pad = 1e-3 * float((hi - lo).max()) + 1e-6
    return np.stack([lo - pad, hi + pad])


def _median_spread(xs):
    xs = sorted(xs)
    med = statistics.median(xs)
    if len(xs) < 4:
        return med, 0.5 * (xs[-1] - xs[0])
    q = statistics.quantiles(xs, n=4)
    return med, 0.5 * (q[2] - q[0])


_TIMER_WRAP_MS = 2.0**32 * 1e-6  # moderngl reads the query result as 32-bit nanoseconds


def _timer_ms(gpu_ms: float, wall_ms: float) -> float:
    """A timer-query result in ms, or NaN where it cannot be right: implausibly small
    (a driver without timer queries answers ~0) or at the 32-bit wrap (4.295 s)."""
    if not (gpu_ms >= 1e-3 * wall_ms) or gpu_ms >= 0.999 * _TIMER_WRAP_MS:
        return float("nan")
    return gpu_ms


def time_gl(renderer, repeats: int) -> dict:
    """Median frame time (ms) of `renderer.render()` + `ctx.finish()`, its spread (half
    the interquartile range, or half the range for < 4 repeats), GL timer-query time
    where plausible, and a per-pass breakdown from one extra frame."""
    ctx = renderer.ctx
    renderer.render(update_shadows=True)
    ctx.finish()  # warm-up: shader specialisation, first uploads
    walls, gpus = [], []
    query = getattr(renderer, "_bench_query", None)
    if query is None:  # moderngl queries have no release(): one per renderer
        query = renderer._bench_query = ctx.query(time=True)
    for _ in range(repeats):
        t0 = time.perf_counter()
        with query:
            renderer.render(update_shadows=True)  # lights may move: every pass, every frame
        ctx.finish()
        walls.append(1e3 * (time.perf_counter() - t0))
        gpus.append(query.elapsed * 1e-6)
    med, spread = _median_spread(walls)
    gpu = _timer_ms(statistics.median(gpus), med)
    renderer.render(timings=True, update_shadows=True)
    passes = {f"{k}_ms": v for k, v in renderer.timings.items()}
    return {"ms": med, "spread": spread, "timer_query_ms": gpu, **passes}


def time_jax(scene, vlm, camera, lights, grid, gbuffer, repeats: int,
             model=None) -> tuple[float, float]:
    """Median and spread (ms) of `vlmfit.render_view` with a reused G-buffer and shading
    `model` (`None`: the one `vlm` records, else the seed's), after one warm-up call that
    compiles."""
    def once():
        r = vlmfit.render_view(scene, vlm, camera, lights, grid=grid, gbuffer=gbuffer,
                               model=model)
        np.asarray(r.combined)

    once()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        once()
        ts.append(1e3 * (time.perf_counter() - t0))
    return _median_spread(ts)


def filled_slots(grid, points) -> float:
    """Mean number of non-sentinel candidates over the cells of `points (N, 3)`."""
    idx = np.asarray(grid.query(points))
    return float((idx != grid.sentinel).sum(1).mean()) if len(idx) else 0.0


def _timed_row(renderer, scene, vlm, lights, grid, small_cam, gb, jax_size, repeats,
               jax_repeats):
    """GL frame timings at the renderer's camera, then (if `jax_size`) GL and JAX at the
    small camera: the shared columns of Tables 5.1 and 5.3, with the shading models of
    the GL frames (`model`, the renderer's) and of the JAX frames (`jax_model`)."""
    gl = time_gl(renderer, repeats)
    row = {"model": renderer.model.name, "gl_ms": gl.pop("ms"),
           "gl_ms_spread": gl.pop("spread"), **gl}
    row["gl_fps"] = 1e3 / row["gl_ms"]
    row["gl_small_ms"] = row["jax_ms"] = row["jax_ms_spread"] = float("nan")
    if jax_size:
        renderer.set_camera(small_cam)
        row["gl_small_ms"] = time_gl(renderer, repeats)["ms"]
        model = vlmfit.model_of(vlm)  # what render_view picks for it
        row["jax_model"] = model.name
        row["jax_ms"], row["jax_ms_spread"] = time_jax(scene, vlm, small_cam, lights, grid,
                                                       gb, jax_repeats, model)
    row["small_size"] = f"{jax_size[0]}x{jax_size[1]}" if jax_size else ""
    return row


def table_5_1(scene, renderer, sizes=SIZES_5_1, width=1280, height=720, jax_size=(320, 180),
              repeats=5, jax_repeats=3, progress=print) -> list[dict]:
    """Frame time vs VLM size without a grid. Rows: `lights`, `gl_ms`, `gl_ms_spread`,
    `gl_small_ms` (GL at the JAX resolution), `jax_ms`, `jax_ms_spread` (NaN when
    `jax_size` is None), pass breakdown, `seed_gtx950_ms`."""
    lights = scene.lights
    cam = bench_camera(width, height)
    rows = []
    small_cam = gb = None
    if jax_size:
        small_cam = bench_camera(*jax_size)
        gb = vlmfit.render_gbuffer(scene, small_cam)
    for n in sizes:
        vlm = make_sponza_vlm(scene, n)
        renderer.set_lights(lights)
        renderer.set_vlm(vlm)
        renderer.set_camera(cam)
        row = {"lights": vlm.num_faces, "width": width, "height": height}
        row.update(_timed_row(renderer, scene, vlm, lights, None, small_cam, gb, jax_size,
                              repeats, jax_repeats))
        row["seed_gtx950_ms"] = SEED_5_1.get(n, float("nan"))
        rows.append(row)
        progress(f"  5.1  {row['lights']:4d} lights: GL {row['gl_ms']:9.1f} ms   "
                 f"GL@small {row['gl_small_ms']:8.1f} ms   JAX@small {row['jax_ms']:9.1f} ms")
    return rows


def table_5_3(scene, renderer, lists=LISTS_5_3, resolution=50, vlm_faces=10000,
              range_=8.0, width=1280, height=720, jax_size=(320, 180), repeats=5,
              jax_repeats=3, progress=print) -> list[dict]:
    """Frame time vs candidate list size on a `resolution`^3 grid. One grid is built with
    the largest capacity; smaller ones are its truncations (lists are priority-sorted, so
    a truncation equals a build with that capacity). Rows: `list_size`, `filled` (mean
    non-empty slots at visible points), `gl_ms`, `gl_ms_spread`, `gl_small_ms`, `jax_ms`,
    `jax_ms_spread`, pass breakdown, `seed_gtx950_ms`; the grid build time is in
    `build_s`."""
    lights = scene.lights
    vlm = make_sponza_vlm(scene, vlm_faces)
    t0 = time.perf_counter()
    full = vlmfit.build_grid(vlm, resolution=(resolution,) * 3, capacity=max(lists),
                             range=range_, bounds=padded_bounds(scene))
    build_s = time.perf_counter() - t0
    progress(f"  5.3  grid {resolution}^3 for {vlm.num_faces} faces, capacity {max(lists)}, "
             f"range {range_}: built in {build_s:.1f} s")
    cam = bench_camera(width, height)
    small_cam = bench_camera(*jax_size) if jax_size else None
    gb = vlmfit.render_gbuffer(scene, small_cam or bench_camera(320, 180))
    pts = gb.covered()[0]
    rows = []
    renderer.set_lights(lights)
    for k in lists:
        grid = full.truncate(k)
        renderer.set_vlm(vlm, grid=grid)
        renderer.set_camera(cam)
        row = {"list_size": k, "filled": filled_slots(grid, pts), "faces": vlm.num_faces,
               "resolution": resolution, "width": width, "height": height}
        row.update(_timed_row(renderer, scene, vlm, lights, grid, small_cam, gb, jax_size,
                              repeats, jax_repeats))
        row["build_s"] = build_s
        row["seed_gtx950_ms"] = SEED_5_3.get(k, float("nan"))
        rows.append(row)
        progress(f"  5.3  list {k:3d} (filled {row['filled']:5.1f}): GL {row['gl_ms']:9.1f} ms"
                 f"   GL@small {row['gl_small_ms']:8.1f} ms   JAX@small {row['jax_ms']:9.1f} ms")
    return rows


def _model_setups(ctx, width, height, shadow_size, progress=print):
    """`[(label, renderer)]` for the shading-model table (see the module docstring)."""
    import optim
    from render import Renderer

    setups = []
    sponza = vlmfit.load_scene(SPONZA, width=width, height=height)
    train, _, _ = large_views("sponza", sponza, 64, 36)
    t0 = time.perf_counter()
    vlm = optim.generate_vlm(sponza, train, 2000, progress=False)
    grid = vlmfit.build_grid(vlm, resolution=(16, 16, 16), capacity=32, range=8.0,
                             bounds=padded_bounds(sponza))
    progress(f"  models: Sponza VLM of {vlm.num_faces} faces and its 16^3 x 32 grid in "
             f"{time.perf_counter() - t0:.1f} s")
    cam = bench_camera(width, height)
    for model in ("seed", "real"):
        r = Renderer(sponza, cam, train[0].lights, ctx=ctx, model=model,
                     shadow_size=shadow_size)
        r.set_vlm(vlm, grid=grid)
        setups.append((f"sponza {model}", r))
    cornell = vlmfit.load_scene("cornell", width=width, height=height)
    c = cornell.camera
    ccam = vlmfit.Camera(c.eye, c.target, c.up, c.fov_y, width, height)
    for model in ("seed", "shadowed"):
        r = Renderer(cornell, ccam, cornell.lights, ctx=ctx, model=model,
                     shadow_size=shadow_size)
        r.set_vlm(vlmfit.cornell_vlm(cornell))
        setups.append((f"cornell {model}", r))
    return setups


def table_models(ctx, width=1280, height=720, repeats=3, shadow_size=1024,
                 out_dir=None, progress=print) -> list[dict]:
    """Frame times of the shading models (see the module docstring). Rows: `setup`,
    `model`, `vlm_faces`, `scene_triangles`, `gl_ms` (median), `gl_ms_spread`, the
    frames' times `frames_ms`, `bvh_depth`, `load_start` / `load_end` (1-minute load
    average), `ratio_to_seed` (against the same scene's seed frame)."""
    load_start = os.getloadavg()[0]
    setups = _model_setups(ctx, width, height, shadow_size, progress)
    times = {label: [] for label, _ in setups}
    try:
        for label, r in setups:  # warm-up at a small size: shaders, BVH, JAX phase 1
            cam = r.camera
            r.set_camera(vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, 64, 36))
            r.render(update_shadows=True)
            ctx.finish()
            r.set_camera(cam)
        for k in range(repeats):
            for label, r in setups:
                t0 = time.perf_counter()
                r.render(update_shadows=True)
                ctx.finish()
                times[label].append(1e3 * (time.perf_counter() - t0))
                progress(f"  models: round {k + 1}/{repeats} {label}: "
                         f"{times[label][-1]:.0f} ms")
                if k == 0 and label == "sponza real" and out_dir:
                    vlmfit.write_png(os.path.join(out_dir, "sponza_real.png"), r.read())
        rows = []
        for label, r in setups:
            med, spread = _median_spread(times[label])
            rays = r._scene_rays
            rows.append({"setup": label, "model": r.model.name, "vlm_faces": r.num_faces,
                         "scene_triangles": r.scene.num_triangles,
                         "grid": "16^3 x 32" if r.grid is not None else "none",
                         "width": width, "height": height, "gl_ms": med,
                         "gl_ms_spread": spread,
                         "frames_ms": " ".join(f"{t:.0f}" for t in times[label]),
                         "bvh_depth": rays.depth if rays is not None and
                         r.model.indirect_shadows else ""})
    finally:
        for _, r in setups:
            r.release()
    load_end = os.getloadavg()[0]
    seed = {row["setup"].split()[0]: row["gl_ms"] for row in rows if row["model"] == "seed"}
    for row in rows:
        row["ratio_to_seed"] = row["gl_ms"] / seed[row["setup"].split()[0]]
        row["load_start"], row["load_end"] = load_start, load_end
    return rows


def _print_models(rows):
    r0 = rows[0]
    print(f"\nShading models, {int(r0['width'])}x{int(r0['height'])}, medians of interleaved "
          f"frames (load average {r0['load_start']:.1f} at start, {r0['load_end']:.1f} at end)")
    print(f"{'setup':>16s} {'faces':>6s} {'grid':>10s} {'GL ms':>9s} {'+-':>8s} "
          f"{'x seed':>7s}  frames (ms)")
    for r in rows:
        print(f"{r['setup']:>16s} {int(r['vlm_faces']):6d} {r['grid']:>10s} {r['gl_ms']:9.0f} "
              f"{r['gl_ms_spread']:8.0f} {r['ratio_to_seed']:7.2f}  {r['frames_ms']}")


def _print_table(title, key, rows, small):
    print(f"\n{title}")
    print(f"{key:>10s} {'GL ms':>9s} {'+-':>7s} {'FPS':>6s} {'timerq':>8s} {'shadow':>7s} "
          f"{'gbuf':>6s} {'light':>8s} {'GL@' + small:>11s} {'JAX@' + small:>11s} "
          f"{'JAX/GL':>6s} {'GTX950':>7s}")
    for r in rows:
        ratio = r["jax_ms"] / r["gl_small_ms"] if r["gl_small_ms"] > 0 else float("nan")
        print(f"{int(r[key]):>10d} {r['gl_ms']:9.1f} {r['gl_ms_spread']:7.1f} "
              f"{r['gl_fps']:6.2f} {r['timer_query_ms']:8.1f} {r.get('shadows_ms', 0):7.1f} "
              f"{r.get('gbuffer_ms', 0):6.1f} {r.get('lighting_ms', 0):8.1f} "
              f"{r['gl_small_ms']:11.1f} {r['jax_ms']:11.1f} {ratio:6.2f} "
              f"{r['seed_gtx950_ms']:7.2f}")


def load_csv(path) -> list[dict]:
    """Rows of a table written by this script (numbers as float, text kept)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out = {}
            for k, v in r.items():
                try:
                    out[k] = float(v)
                except (TypeError, ValueError):
                    out[k] = v
            rows.append(out)
    return rows


def _plot(path, t51, t53, machine, size, small):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, rows, key, seed, title, xlabel in (
            (axes[0], t51, "lights", SEED_5_1, "Table 5.1: no grid", "virtual lights in VLM"),
            (axes[1], t53, "list_size", SEED_5_3, "Table 5.3: 50^3 grid",
             "cell list size")):
        if not rows:
            ax.set_title(title + " (not run)")
            continue
        x = [r[key] for r in rows]
        ax.errorbar(x, [r["gl_ms"] for r in rows], yerr=[r["gl_ms_spread"] for r in rows],
                    fmt="o-", capsize=2, label=f"GL {size} (this machine)")
        if any(np.isfinite(r["gl_small_ms"]) for r in rows):
            ax.plot(x, [r["gl_small_ms"] for r in rows], "s-", label=f"GL {small}")
            ax.errorbar(x, [r["jax_ms"] for r in rows],
                        yerr=[r["jax_ms_spread"] for r in rows], fmt="^-", capsize=2,
                        label=f"JAX {small}")
        if all("lighting_ms" in r for r in rows):
            ax.plot(x, [r["lighting_ms"] for r in rows], "o:",
                    label=f"GL {size}, lighting pass only")
        ax.plot(list(seed), list(seed.values()), "k--", label="seed, GTX 950, 1280x720")
        ax.set(yscale="log", xlabel=xlabel, ylabel="frame time (ms)", title=title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"vlmfit real-time renderer frame times - {machine}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def bench_render(out_dir: str = "out/bench_render", quick: bool = False, repeats: int = 5,
                 jax_repeats: int = 3, width: int = 1280, height: int = 720,
                 jax_size=(320, 180), grid_faces: int = 10000, grid_range: float = 8.0,
                 tables=("5.1", "5.3"), scene_path: str = SPONZA,
                 shadow_size: int = 1024) -> dict:
    """Run the benchmark; writes `table_5_1.csv`, `table_5_3.csv`, `bench_render.png` and
    `machine.txt` into `out_dir` (`shadow_size`: shadow-map tile texels). `quick`: 3
    sizes / list sizes, 320x180 GL, 160x90 JAX, 2 repeats, a 2,000-face VLM for the grid.
    Returns `{"5.1": rows, "5.3": rows, "machine": str}`."""
    from render import Renderer

    sizes, lists = SIZES_5_1, LISTS_5_3
    if quick:
        sizes, lists = (20, 120, 240), (10, 60, 120)
        width, height, jax_size = 320, 180, (160, 90) if jax_size else None
        repeats, jax_repeats, grid_faces = 2, 1, 2000
    os.makedirs(out_dir, exist_ok=True)
    scene = vlmfit.load_scene(scene_path, width=width, height=height)
    renderer = Renderer(scene, bench_camera(width, height), scene.lights,
                        shadow_size=shadow_size)
    try:
        info = renderer.ctx.info
        machine = (f"{platform.platform()}, {platform.processor() or platform.machine()}, "
                   f"{os.cpu_count()} CPUs; GL: {info.get('GL_RENDERER')} "
                   f"({info.get('GL_VERSION')})")
        print(f"machine: {machine}")
        small = f", JAX and GL@small at {jax_size[0]}x{jax_size[1]}" if jax_size else ""
        print(f"scene: {scene_path} ({scene.num_triangles} triangles); GL at "
              f"{width}x{height}{small}")
        out = {"machine": machine, "5.1": [], "5.3": [], "models": []}
        if "5.1" in tables:
            out["5.1"] = table_5_1(scene, renderer, sizes, width, height, jax_size, repeats,
                                   jax_repeats)
        if "5.3" in tables:
            out["5.3"] = table_5_3(scene, renderer, lists, 50, grid_faces, grid_range, width,
                                   height, jax_size, repeats, jax_repeats)
        if "models" in tables:
            out["models"] = table_models(renderer.ctx, width, height, repeats, shadow_size,
                                         out_dir)
    finally:
        renderer.release()
    size = f"{width}x{height}"
    small = f"{jax_size[0]}x{jax_size[1]}" if jax_size else "-"
    if out["5.1"]:
        write_records(os.path.join(out_dir, "table_5_1.csv"), out["5.1"])
        _print_table(f"Table 5.1: frame time vs VLM size, no grid (GL at {size})", "lights",
                     out["5.1"], small)
    if out["5.3"]:
        write_records(os.path.join(out_dir, "table_5_3.csv"), out["5.3"])
        _print_table(f"Table 5.3: frame time vs list size, 50^3 grid, "
                     f"{out['5.3'][0]['faces']} faces (GL at {size})", "list_size",
                     out["5.3"], small)
    if out["models"]:
        write_records(os.path.join(out_dir, "table_models.csv"), out["models"])
        _print_models(out["models"])
    if out["5.1"] or out["5.3"]:
        _plot(os.path.join(out_dir, "bench_render.png"), out["5.1"], out["5.3"], machine,
              size, small)
    with open(os.path.join(out_dir, "machine.txt"), "w") as f:
        f.write(machine + "\n")
    written = [f"table_5_{k[-1]}.csv" for k in ("5.1", "5.3") if out[k]]
    written += ["bench_render.png"] if out["5.1"] or out["5.3"] else []
    written += ["table_models.csv", "sponza_real.png"] if out["models"] else []
    print(f"\nwrote {', '.join(os.path.join(out_dir, w) for w in written)}")
    return out


def replot(out_dir: str = "out/bench_render"):
    """Print the tables and redraw the chart from the CSVs of an earlier run."""
    t51 = t53 = []
    p51, p53 = (os.path.join(out_dir, f"table_5_{k}.csv") for k in (1, 3))
    if os.path.exists(p51):
        t51 = load_csv(p51)
    if os.path.exists(p53):
        t53 = load_csv(p53)
    for r in t51 + t53:
        r["timer_query_ms"] = _timer_ms(r["timer_query_ms"], r["gl_ms"])
    rows = t51 or t53
    if not rows:
        raise SystemExit(f"no table_5_*.csv in {out_dir}")
    r0 = rows[0]
    size = f"{int(r0['width'])}x{int(r0['height'])}"
    small = r0.get("small_size") or "-"
    machine_path = os.path.join(out_dir, "machine.txt")
    machine = open(machine_path).read().strip() if os.path.exists(machine_path) else ""
    if t51:
        _print_table(f"Table 5.1: frame time vs VLM size, no grid (GL at {size})", "lights",
                     t51, small)
    if t53:
        _print_table(f"Table 5.3: frame time vs list size, 50^3 grid, "
                     f"{int(t53[0]['faces'])} faces (GL at {size})", "list_size", t53, small)
    _plot(os.path.join(out_dir, "bench_render.png"), t51, t53, machine, size, small)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="out/bench_render")
    p.add_argument("--quick", action="store_true", help="3 points per table, small images")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--jax-repeats", type=int, default=3)
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--jax-size", type=int, nargs=2, default=(320, 180), metavar=("W", "H"))
    p.add_argument("--no-jax", action="store_true", help="GL only")
    p.add_argument("--grid-faces", type=int, default=10000, help="VLM faces for Table 5.3")
    p.add_argument("--grid-range", type=float, default=8.0)
    p.add_argument("--tables", nargs="+", default=["5.1", "5.3"], choices=["5.1", "5.3", "models"])
    p.add_argument("--scene", default=SPONZA)
    p.add_argument("--shadow-size", type=int, default=1024, help="shadow-map tile size")
    p.add_argument("--replot", action="store_true",
                   help="only print the tables and redraw the chart from --out's CSVs")
    a = p.parse_args(argv)
    if a.replot:
        replot(a.out)
        return
    bench_render(a.out, a.quick, a.repeats, a.jax_repeats, a.width, a.height,
                 None if a.no_jax else tuple(a.jax_size), a.grid_faces, a.grid_range,
                 tuple(a.tables), a.scene, a.shadow_size)


if __name__ == "__main__":
    main()
