"""Benchmark of the candidate grid builders (seed Table 5.2 shape).

Build time of `vlmfit.build_grid` versus grid size (10^3 ... 100^3 cells) and number of
lights (10,000 ... 100,000 VLM faces made from a scene's real triangles, decimated with
fast-simplification, or split along their longest edges to reach the count exactly),
for the fast builder and the seed's brute-force builder, in one run. The seed's table is
Sponza's; Sibenik and Conference (scaled to metres) give rows of other real geometry
(`--scenes`). Scenes are read in place from `vlmfit.scenes_dir()` (`VLMFIT_SCENES`).
Each entry is the median of `--repeats` builds after one untimed warm-up build (which
compiles). Where the seed builder would take too long it is timed on a subset of the
cells (`--seed-max-pairs`): its cost is linear in cells x lights by construction, so the
whole-grid time is extrapolated from the subset and labelled `extrapolated`.

    python -m experiments.bench.grid [--quick] [--scenes sponza sibenik conference]
        [--out out/bench_grid]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import resource
import statistics
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES


def load_bench_scene(scene: str):
    """A scene of :data:`SCENES` by name, or any name or path `vlmfit.load_scene` takes
    (at its own scale)."""
    import vlmfit

    if scene in SCENES:
        return SCENES[scene].load(must_exist=True)
    return vlmfit.load_scene(scene)



def split_longest(tri: np.ndarray, count: int) -> np.ndarray:
    """Split the largest triangles at the midpoint of their longest edge until there are
    `count` (orientation kept)."""
    tri = np.asarray(tri, np.float64)
    while tri.shape[0] < count:
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        m = min(count - tri.shape[0], tri.shape[0])
        big = np.argpartition(-area, m - 1)[:m]
        t = tri[big]
        e = np.stack([np.linalg.norm(t[:, 1] - t[:, 0], axis=1),
                      np.linalg.norm(t[:, 2] - t[:, 1], axis=1),
                      np.linalg.norm(t[:, 0] - t[:, 2], axis=1)], 1)
        k = e.argmax(1)
        # rotate so that the longest edge is (a, b)
        idx = np.stack([k, (k + 1) % 3, (k + 2) % 3], 1)
        t = np.take_along_axis(t, idx[:, :, None], axis=1)
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        mid = 0.5 * (a + b)
        keep = np.ones(tri.shape[0], bool)
        keep[big] = False
        tri = np.concatenate([tri[keep], np.stack([a, mid, c], 1), np.stack([mid, b, c], 1)])
    return tri


def make_vlm(scene, count: int):
    """A VLM of exactly `count` faces from the scene's triangles (decimated or split);
    colours from the albedo of the nearest scene face centroid, ids 0."""
    import fast_simplification
    from scipy.spatial import cKDTree

    import vlmfit

    tri = scene.triangles.astype(np.float64)
    if count < tri.shape[0]:
        verts, faces = vlmfit.internal.weld(tri, np.zeros(tri.shape[0], np.int32), decimals=5)
        target = 1.0 - 0.97 * count / tri.shape[0]
        v2, f2 = fast_simplification.simplify(verts, faces, target_reduction=target)
        tri = v2[f2].astype(np.float64)
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        tri = tri[area > 0]
        if tri.shape[0] > count:  # drop the smallest
            area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
            tri = tri[np.sort(np.argsort(-area)[:count])]
    tri = split_longest(tri, count)
    cent = scene.triangles.mean(1)
    _, near = cKDTree(cent).query(tri.mean(1))
    colors = scene.albedo[near]
    return vlmfit.VLM(vertices=tri.reshape(-1, 3), faces=np.arange(3 * count).reshape(-1, 3),
                      colors=colors, ids=np.zeros(count, np.int32))


def time_runs(fn, repeats: int, long_s: float = 10.0, cpu_times=None):
    """Seconds of `repeats` timed calls after one untimed warm-up call (which compiles);
    a single timed call when the warm-up took longer than `long_s`. `cpu_times`: a list
    that gets each timed call's process CPU seconds (all threads), steadier than wall
    time on a shared machine."""
    t = time.perf_counter()
    fn()
    if time.perf_counter() - t > long_s:
        repeats = 1
    times = []
    for _ in range(repeats):
        t, c = time.perf_counter(), _cpu_seconds()
        fn()
        times.append(time.perf_counter() - t)
        if cpu_times is not None:
            cpu_times.append(_cpu_seconds() - c)
    return times


def _cpu_seconds():
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def time_build(fn, repeats: int, long_s: float = 10.0):
    """Median of :func:`time_runs`."""
    return statistics.median(time_runs(fn, repeats, long_s))


def time_seed_full(vlm, res, capacity, rng, bounds):
    """One whole-grid run of the seed builder's kernel, compiled ahead (untimed, as the
    fast builder's warm-up build is), to its numpy lists; the light parameters, prepared
    once per build, are timed on their own and added."""
    from vlmfit.internal import seed_grid_kernel

    run, _, setup = seed_grid_kernel(vlm, res, capacity, rng, bounds)
    t0 = time.perf_counter()
    run()
    return time.perf_counter() - t0 + setup



def time_seed(vlm, res, capacity, rng, bounds, repeats, max_pairs, full=False):
    """Seed builder time; on a subset of the cells when cells x lights > max_pairs
    (unless `full`), extrapolated linearly. Returns `(seconds, extrapolated)`."""
    import vlmfit

    cells = int(np.prod(res))
    t = vlm.num_faces
    if full:
        return time_seed_full(vlm, res, capacity, rng, bounds), False
    if cells * t <= max_pairs:
        return time_build(lambda: vlmfit.build_grid(vlm, res, capacity, rng, "seed", bounds),
                          repeats), False
    # time the seed kernel on the first `sub` cells (whole cell chunks) and scale
    from vlmfit.internal import seed_grid_kernel

    # the kernel scales with the cells; the per-build setup is added once
    run, sub_cells, setup = seed_grid_kernel(vlm, res, capacity, rng, bounds,
                                             max_pairs=max_pairs)
    sub = time_build(run, repeats)
    return sub * cells / sub_cells + setup, True


def bench(sizes, counts, capacity=32, rng=2.5, repeats=3, seed_max_pairs=1e8,
          scene_path="sponza", log=print, seed_full=()):
    """Rows of fast and seed build times on one scene (`scene_path`: a name of
    :data:`SCENES` or what `vlmfit.load_scene` takes), one per (lights, grid)."""
    import vlmfit

    scene = load_bench_scene(scene_path)
    name = os.path.splitext(os.path.basename(str(scene_path)))[0]
    bounds = scene.bounds
    rows = []
    for count in counts:
        t = time.perf_counter()
        vlm = make_vlm(scene, count)
        log(f"VLM with {vlm.num_faces} faces from {scene.num_triangles} triangles "
            f"({time.perf_counter() - t:.1f} s)")
        for n in sizes:
            res = (n, n, n)
            # every repeat for the fast builder: its warm-up call is mostly compilation,
            # which says nothing of a build's length
            cpu = []
            runs = time_runs(lambda: vlmfit.build_grid(vlm, res, capacity, rng, "fast", bounds),
                             repeats, long_s=math.inf, cpu_times=cpu)
            # the spread of the repeats beside the median: a shared machine's speed moves
            # in phases
            tf, tf_min, tf_max = statistics.median(runs), min(runs), max(runs)
            g = vlmfit.build_grid(vlm, res, capacity, rng, "fast", bounds)
            ts, extrap = time_seed(vlm, res, capacity, rng, bounds, repeats, seed_max_pairs,
                                   full=(n, count) in seed_full)
            tc = statistics.median(cpu)
            row = dict(scene=name, grid=n, lights=count, fast_s=tf, fast_min_s=tf_min,
                       fast_max_s=tf_max, fast_cpu_s=tc, seed_s=ts, seed_extrapolated=extrap,
                       speedup=ts / tf,
                       overflow_cells=g.num_overflow, max_count=g.max_count,
                       total_candidates=g.total_candidates, memory_mb=g.memory_bytes / 2**20)
            rows.append(row)
            log(f"{name} {n:4d}^3 x {count:7d}: fast {tf * 1e3:10.1f} ms "
                f"({tf_min * 1e3:.0f}-{tf_max * 1e3:.0f}, CPU {tc:.2f} s)  "
                f"seed {ts * 1e3:12.1f} ms"
                f"{' (extrapolated)' if extrap else ''}  speedup {ts / tf:7.1f}x  "
                f"overflow {g.num_overflow}/{n ** 3} (worst {g.max_count})  "
                f"mem {g.memory_bytes / 2**20:.1f} MiB")
    return rows


def write_outputs(rows, out):
    import vlmfit

    path = os.path.join(out, "bench_grid.csv")
    write_records(path, rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    scenes = list(dict.fromkeys(r.get("scene", "") for r in rows))
    counts = sorted({r["lights"] for r in rows})
    sizes = sorted({r["grid"] for r in rows})
    for scene in scenes:
        for count in counts:
            rr = [r for r in rows if r["lights"] == count and r.get("scene", "") == scene]
            if not rr:
                continue
            x = [r["grid"] ** 3 for r in rr]
            label = f"{scene}, {count:,} lights"
            ax[0].plot(x, [r["fast_s"] for r in rr], "o-", label=f"fast, {label}")
            if scene == scenes[0]:
                ax[0].plot(x, [r["seed_s"] for r in rr], "x--", label=f"seed, {label}")
    ax[0].set(xscale="log", yscale="log", xlabel="cells", ylabel="build time (s)",
              title="Grid build time (median)")
    ax[0].legend(fontsize=7)
    for n in sizes:
        rr = [r for r in rows if r["grid"] == n and r.get("scene", "") == scenes[0]]
        ax[1].plot([r["lights"] for r in rr], [r["speedup"] for r in rr], "o-",
                   label=f"{scenes[0]}, {n}^3")
    ax[1].set(yscale="log", xlabel="lights", ylabel="seed / fast", title="Speed-up")
    ax[1].legend(fontsize=7)
    fig.suptitle(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; "
                 "x = seed timed on a subset where marked in the CSV", fontsize=8)
    fig.tight_layout()
    with vlmfit.internal.atomic_path(os.path.join(out, "bench_grid.png")) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path


def print_table(rows):
    """The seed's Table 5.2 layout per scene: grid sizes down, light counts across (ms)."""
    for scene in dict.fromkeys(r.get("scene", "") for r in rows):
        _print_scene_table([r for r in rows if r.get("scene", "") == scene], scene)


def _print_scene_table(rows, scene):
    counts = sorted({r["lights"] for r in rows})
    sizes = sorted({r["grid"] for r in rows})
    by = {(r["grid"], r["lights"]): r for r in rows}
    for name, key in (("fast builder", "fast_s"), ("seed builder (* = extrapolated)", "seed_s"),
                      ("speed-up seed / fast", "speedup")):
        print(f"\n{scene}: {name}" + ("" if key == "speedup" else ", ms"))
        print(f"{'grid':>10}" + "".join(f"{c:>14,}" for c in counts))
        for n in sizes:
            cells = []
            for c in counts:
                r = by.get((n, c))
                if r is None:
                    cells.append(f"{'':>14}")
                elif key == "speedup":
                    cells.append(f"{r[key]:>14.1f}")
                else:
                    mark = "*" if key == "seed_s" and r["seed_extrapolated"] else " "
                    cells.append(f"{r[key] * 1e3:>13.1f}{mark}")
            print(f"{f'{n}^3':>10}" + "".join(cells))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="small sizes, one repeat")
    p.add_argument("--out", default="out/bench_grid")
    p.add_argument("--sizes", type=int, nargs="*")
    p.add_argument("--lights", type=int, nargs="*")
    p.add_argument("--capacity", type=int, default=32)
    p.add_argument("--range", type=float, default=2.5)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seed-full", nargs="*", default=["50x50000"],
                   help="GRIDxLIGHTS entries where the seed builder runs on all cells")
    p.add_argument("--seed-max-pairs", type=float, default=1e8,
                   help="time the seed builder on a subset of cells beyond this many "
                        "cell-light tests and extrapolate")
    p.add_argument("--scenes", nargs="*", default=["sponza"],
                   help=f"scenes of {sorted(SCENES)} or paths (default sponza: the seed's "
                        "table)")
    a = p.parse_args(argv)
    if a.quick:
        sizes, counts, repeats, maxp = [10, 20, 30], [10000, 20000], 1, 2e7
        a.seed_full = []
    else:
        sizes = [10, 25, 50, 75, 100]
        counts = [10000, 25000, 50000, 75000, 100000]
        repeats, maxp = a.repeats, a.seed_max_pairs
    sizes = a.sizes or sizes
    counts = a.lights or counts
    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"os.cpu_count()={os.cpu_count()}; capacity {a.capacity}, range {a.range}, "
          f"median of {repeats} after a warm-up build; load average "
          f"{os.getloadavg()[0]:.1f} at start")
    full = {tuple(int(v) for v in s.split("x")) for s in a.seed_full}
    rows = []
    for scene in a.scenes:
        rows += bench(sizes, counts, a.capacity, a.range, repeats, maxp, scene,
                      seed_full=full if scene == "sponza" else ())
    path = write_outputs(rows, a.out)
    print_table(rows)
    print(f"wrote {path} and bench_grid.png")


if __name__ == "__main__":
    main()
