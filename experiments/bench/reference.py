"""Speed and accuracy of the one-bounce reference renderer (`vlmfit.render_reference`).

Part 1, speed: the Cornell box (blocks in) at `--size` pixels and `--spp` samples per
pixel, for 1 and all threads; wall time, CPU time and rays per second (hemisphere + shadow
rays), median of `--repeats` runs after one warm-up (which compiles the irradiance
kernel). On a shared machine the wall time depends on the load (printed); rays per
CPU-second does much less.

Part 2, agreement: in the empty (convex) Cornell box, where a VLM that copies the walls is
exact up to its phase-1 centroid rule, the relative L2 between the reference and
`vlmfit.render_view` with `vlm_from_scene(subdivisions=s, offset=0)`, away from edges,
beside the reference's own relative Monte Carlo error.

    python -m experiments.bench.reference [--quick] [--out out/bench_reference]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

from ..common import write_records


def bench_speed(size: int, spp: int, repeats: int, threads_list):
    import vlmfit

    scene = vlmfit.load_scene("cornell", width=size, height=size)
    vlmfit.render_reference(scene, scene.camera, spp=8)  # warm-up: compile
    rows = []
    for threads in threads_list:
        walls, cpus, rays = [], [], 0
        for _ in range(repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            res = vlmfit.render_reference(scene, scene.camera, spp=spp, threads=threads)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            rays = res.rays
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        rows.append({"threads": threads, "size": size, "spp": res.spp, "rays": rays,
                     "wall_s": wall, "cpu_s": cpu, "mrays_per_s": rays / wall / 1e6,
                     "mrays_per_cpu_s": rays / cpu / 1e6, "load": os.getloadavg()[0]})
    return rows


def bench_agreement(size: int, spp: int, subdivisions):
    import vlmfit

    scene = vlmfit.load_scene("cornell-empty", width=size, height=size)
    ref = vlmfit.render_reference(scene, scene.camera, spp=spp, seed=5)
    keep = ~ref.gbuffer.edge_mask(1)
    a, s = ref.indirect[keep], ref.stderr[keep]
    rows = []
    for sub in subdivisions:
        vlm = vlmfit.vlm_from_scene(scene, subdivisions=sub, offset=0.0)
        v = vlmfit.render_view(scene, vlm, scene.camera, indirect_only=True,
                               gbuffer=ref.gbuffer).indirect[keep]
        rows.append({"subdivisions": sub, "faces": vlm.num_faces, "size": size, "spp": ref.spp,
                     "rel_l2": float(np.linalg.norm(v - a) / np.linalg.norm(a)),
                     "rel_mc": float(np.linalg.norm(s) / np.linalg.norm(a)),
                     "chi2_ratio": float(np.sum((v - a) ** 2) / np.sum(s**2)),
                     "mean_ratio": float(v.mean() / a.mean())})
    return rows


def _table(rows, keys):
    print("  ".join(f"{k:>14}" for k in keys))
    for r in rows:
        print("  ".join(f"{r[k]:>14.4g}" if isinstance(r[k], float) else f"{r[k]:>14}"
                        for k in keys))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small sizes (a smoke test)")
    p.add_argument("--out", default="out/bench_reference")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs ({cpus} usable), load {os.getloadavg()}")
    size, spp = (32, 64) if args.quick else (128, 1024)
    speed = bench_speed(size, spp, 1 if args.quick else args.repeats, sorted({1, cpus}))
    print(f"\nreference speed, Cornell box {size}x{size}, {spp} spp")
    _table(speed, list(speed[0]))
    write_records(os.path.join(args.out, "speed.csv"), speed)
    asize, aspp, subs = (16, 256, (2, 3)) if args.quick else (64, 4096, (1, 2, 3, 4, 5))
    agree = bench_agreement(asize, aspp, subs)
    print(f"\nreference vs VLM shading, empty Cornell box {asize}x{asize}, {aspp} spp, "
          f"edges excluded")
    _table(agree, list(agree[0]))
    write_records(os.path.join(args.out, "agreement.csv"), agree)
    print(f"\n-> {args.out}/speed.csv, {args.out}/agreement.csv")


if __name__ == "__main__":
    main()
