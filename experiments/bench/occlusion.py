"""Indirect shadows that scale: a shadowed-model JAX render of Sponza with a grid.

The benchmark of issue 17 item 2: a 1280x720 render of Sponza lit through a 10,000-face
VLM (`experiments.bench.render.make_sponza_vlm`) with a 40^3 grid of 30 candidates,
shadowed model (phase 1 on the 2x2 lattice, indirect shadows). With a grid the
occlusion rays go to each receiver's candidates only (`vlmfit._visibility.
vlm_occlusion_pairs`, N x K x 4 rays) instead of every face (N x T x 4). Prints the
time of each stage (the G-buffer, the grid build, phase 1, the candidate occlusion,
phase 2, direct light) and the end-to-end `vlmfit.render_view` time.

    python -m experiments.bench.occlusion [--size 1280 720] [--faces 10000]
        [--grid 40] [--capacity 30] [--range 2.5]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, nargs=2, default=(1280, 720))
    ap.add_argument("--faces", type=int, default=10000)
    ap.add_argument("--grid", type=int, default=40)
    ap.add_argument("--capacity", type=int, default=30)
    ap.add_argument("--range", type=float, default=2.5)
    args = ap.parse_args(argv)
    from tqdm import tqdm

    import vlmfit
    from vlmfit import (
        light_visibility,
        render_view,
        shade_direct,
        shade_indirect,
        vlm_face_radiance,
        vlm_occlusion_pairs,
    )

    from ..scenes import SCENES, bench_camera
    from .render import make_sponza_vlm, padded_bounds

    print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}", flush=True)
    scene = vlmfit.load_scene(SCENES["sponza"].path())
    vlm = make_sponza_vlm(scene, args.faces)
    cam = bench_camera(*args.size)
    lights = scene.lights
    model = vlmfit.SHADOWED_MODEL
    times = {}

    def stage(name, fn):
        t0 = time.perf_counter()
        out = fn()
        times[name] = time.perf_counter() - t0
        print(f"  {name}: {times[name]:.1f} s", flush=True)
        return out

    gb = stage("G-buffer", lambda: vlmfit.render_gbuffer(scene, cam))
    p, n, a, i = gb.covered()
    grid = stage("grid build", lambda: vlmfit.build_grid(
        vlm, resolution=(args.grid,) * 3, capacity=args.capacity, range=args.range,
        bounds=padded_bounds(scene)))
    rad = stage("phase 1", lambda: vlm_face_radiance(scene, vlm, lights, True,
                                                      model.quadrature))
    idx = stage("grid query", lambda: np.asarray(grid.query(p)))
    bar = tqdm(total=len(p), desc="occlusion", unit="px", file=sys.stderr)

    def progress(done, total):
        bar.update(done - bar.n)

    occ = stage("occlusion (candidates)", lambda: vlm_occlusion_pairs(
        scene, vlm, p, n, idx, model.quadrature, progress=progress))
    bar.close()
    rays = int(((idx < vlm.num_faces).sum()) * model.quadrature ** 2)
    ind = stage("phase 2", lambda: np.asarray(shade_indirect(p, n, a, i, vlm, rad,
                                                             grid=grid, occlusion=occ,
                                                             occlusion_slots=True)))
    stage("direct", lambda: np.asarray(shade_direct(p, n, a, lights,
                                                    light_visibility(scene, p, n, lights))))
    total = sum(v for k, v in times.items() if k != "grid build")
    print(f"{args.size[0]}x{args.size[1]}, {vlm.num_faces} faces, grid {args.grid}^3 x "
          f"{args.capacity}: {len(p)} receivers, {rays / 1e6:.1f} M occlusion rays "
          f"(dense would be {len(p) * vlm.num_faces * model.quadrature ** 2 / 1e9:.1f} G); "
          f"stages without the grid build {total:.1f} s, grid build "
          f"{times['grid build']:.1f} s; indirect mean {ind.mean():.4g}", flush=True)
    t0 = time.perf_counter()
    r = render_view(scene, vlm, cam, grid=grid, gbuffer=None, model=model)
    e2e = time.perf_counter() - t0
    print(f"render_view end to end (G-buffer, phase 1, candidate occlusion, phase 2, "
          f"direct; grid prebuilt): {e2e:.1f} s; same indirect: "
          f"{np.allclose(r.indirect, gb.resolve(gb.scatter(ind)), rtol=1e-4, atol=1e-7)}",
          flush=True)


if __name__ == "__main__":
    main()
