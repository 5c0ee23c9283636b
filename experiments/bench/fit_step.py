"""Time of one fit step's loss and gradient, with the form factor's compiled derivative
kernel against JAX's own autodiff.

Each case runs in a fresh process per gradient path (`VLMFIT_NATIVE=1` and `0`, read
when the loss is traced), on the same problem: a generated VLM of `--budget` faces, fitted
to the given views' pixels (`--pixels` per view). The targets are constant images: the
time of a loss and its gradient does not depend on their values.

- `cornell`: the demo's problem: its 9 training views at 64 x 64 (`optim.cornell_views`),
  64 faces, 512 pixels per view, shadowed model.
- `sponza`: the report's Sponza views (2 training + the held-out one) at 64 x 36, 2,000
  faces, seed model (`../shared/scenes` or `$VLMFIT_SCENES`).

Prints a table (median of `--repeats` after one compiling call) and writes
`bench_fit_step.csv`.

    python -m experiments.bench.fit_step [--scenes cornell sponza] [--out out/bench_fit_step]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

from ..common import write_records

CASES = {"cornell": {"budget": 64, "model": "shadowed", "pixels": 512},
         "sponza": {"budget": 2000, "model": "seed", "pixels": 256}}


def _problem(scene_key: str, budget: int, model: str, pixels: int):
    import numpy as np

    import optim
    import vlmfit

    if scene_key == "cornell":
        scene = vlmfit.load_scene("cornell", width=64, height=64)
        views = list(optim.cornell_views(64)[0])
    else:
        from ..scenes import SCENES, large_views

        scene = vlmfit.load_scene(SCENES["sponza"].path(must_exist=True))
        train, held, _ = large_views("sponza", scene, 64, 36)
        views = list(train) + [held]
    vlm = optim.generate_vlm(scene, views, budget)
    targets = [np.full((v.camera.height, v.camera.width, 3), 0.1, np.float32)
               for v in views]
    problem = optim.default_problem(scene, vlm, views, targets, pixels_per_view=pixels,
                                    model=model)
    return problem, vlm.num_faces, len(views)


def run_case(scene_key: str, repeats: int) -> dict:
    """One case in this process (the gradient path is whatever VLMFIT_NATIVE says)."""
    import jax

    import vlmfit

    case = CASES[scene_key]
    problem, faces, n_views = _problem(scene_key, case["budget"], case["model"],
                                       case["pixels"])
    params, args = problem.param.init(), problem.args
    step = jax.jit(jax.value_and_grad(lambda p: problem.loss(p, args)))
    t0 = time.perf_counter()
    jax.block_until_ready(step(params))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(step(params))
        times.append(time.perf_counter() - t0)
    return {"scene": scene_key, "faces": faces, "views": n_views,
            "pixels_per_view": case["pixels"], "model": case["model"],
            "gradient": ("compiled kernel" if vlmfit.compiled_gradients_available()
                         else "JAX autodiff"),
            "first_s": first, "median_s": statistics.median(times),
            "min_s": min(times), "max_s": max(times)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="out/bench_fit_step")
    ap.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case, print JSON
    a = ap.parse_args(argv)
    if a.case:
        print(json.dumps(run_case(a.case, a.repeats)))
        return 0
    import vlmfit

    print(f"machine: {platform.platform()}, os.cpu_count()={os.cpu_count()}, "
          f"load average {os.getloadavg()}")
    rows = []
    for key in a.scenes:
        for native in ("1", "0"):
            env = dict(os.environ, VLMFIT_NATIVE=native)
            out = subprocess.run([sys.executable, "-m", "experiments.bench.fit_step",
                                  "--case", key, "--repeats", str(a.repeats)],
                                 env=env, capture_output=True, text=True, check=False)
            if out.returncode != 0:
                tail = (out.stderr.strip().splitlines() or ["no output"])[-1]
                raise vlmfit.VlmfitError(f"bench_fit_step: {key} failed: {tail}")
            row = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(f"{key:8s} {row['faces']:6d} faces {row['views']} views x "
                  f"{row['pixels_per_view']} px  {row['gradient']:16s} "
                  f"loss+grad {1e3 * row['median_s']:9.1f} ms "
                  f"({1e3 * row['min_s']:.1f}-{1e3 * row['max_s']:.1f}; first "
                  f"{row['first_s']:.1f} s)", flush=True)
        pair = rows[-2:]
        print(f"{key:8s} speed-up of the compiled kernel: "
              f"{pair[1]['median_s'] / pair[0]['median_s']:.2f}x")
    path = os.path.join(a.out, "bench_fit_step.csv")
    write_records(path, rows)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
