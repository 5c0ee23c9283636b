"""Strong scaling of one fit step (loss + gradient) over devices and processes.

The same problem as `experiments.bench.fit_step` (a generated VLM fitted to constant
targets: the step's time does not depend on their values) as an
:class:`optim.ShardedProblem` over 1, 2 and 4 host devices in one process
(`XLA_FLAGS=--xla_force_host_platform_device_count=N`) and over 2 processes x 1 and
2 devices on localhost (`jax.distributed`, gloo CPU collectives). Each configuration
runs in fresh processes; with one device, the plain :class:`optim.FitProblem` is timed
in the same process, interleaved, for the mesh's overhead.

- `cornell`: the demo's problem (9 views at 64 x 64, 64 faces, 512 pixels per view,
  shadowed model).
- `sponza`: the report's Sponza views (3 at 64 x 36, 2,000 faces, seed model).

Memory per device is XLA's own account of the compiled step (arguments + outputs +
temporaries on one device, `Compiled.memory_analysis()`); the peak resident memory of
each process is printed beside it. Forced host devices share the machine's cores, so
on a small CPU machine this shows correctness and overhead, not speed-up.

Host work per process (`--host`): the CPU seconds (all threads) and wall seconds each
process spends on the references (`optim.shared_references`, `--spp` samples) and on
building the sharded problem (`optim.sharded_fit_problem`: G-buffers, phase-1 and
indirect shadow rays); the table gives the largest share of any process. Processes on
one machine share its cores, so CPU seconds per process, not wall time, show the split.

    python -m experiments.bench.scale [--scenes cornell sponza] [--configs 1x1 2x1]
        [--host [--spp N]] [--out out/bench_scale]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import socket
import statistics
import subprocess
import sys
import time

from ..common import write_records

CONFIGS = ((1, 1), (1, 2), (1, 4), (2, 1), (2, 2))  # (processes, devices per process)


def _step_stats(problem, repeats: int) -> dict:
    import jax

    params, args = problem.param.init(), problem.args
    step = jax.jit(jax.value_and_grad(problem.loss))
    t0 = time.perf_counter()
    compiled = step.lower(params, args).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    per_device = None if mem is None else int(
        mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes)
    t0 = time.perf_counter()
    jax.block_until_ready(step(params, args))
    first = time.perf_counter() - t0
    return {"step": step, "params": params, "args": args, "first_s": first,
            "compile_s": compile_s,
            "device_bytes": per_device, "times": []}


def _time_once(stats) -> None:
    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(stats["step"](stats["params"], stats["args"]))
    stats["times"].append(time.perf_counter() - t0)


def _host_work(plain, case: dict, spp: int) -> dict:
    """CPU and wall seconds of this process's references and sharded problem build for
    the views and start VLM of the problem `plain`, the largest over the processes (a
    collective)."""
    import numpy as np

    import optim
    import vlmfit

    scene, views, vlm = plain.scene, plain.views, plain.param.start
    out = {}
    c0, w0 = time.process_time(), time.perf_counter()
    targets, _ = optim.shared_references(scene, views, spp=spp)
    out["references"] = (time.process_time() - c0, time.perf_counter() - w0)
    tv = [optim.TrainingView(v.camera, v.lights, t) for v, t in zip(views, targets)]
    c0, w0 = time.process_time(), time.perf_counter()
    optim.sharded_fit_problem(scene, optim.Parameterisation(vlm, positions="free"), tv,
                              pixels_per_view=case["pixels"], model=case["model"])
    out["problem"] = (time.process_time() - c0, time.perf_counter() - w0)
    mine = np.asarray([[*out["references"], *out["problem"]]], np.float64)
    worst = vlmfit.internal.gather_shares(mine).max(0)
    return {"host_references_cpu_s": worst[0], "host_references_wall_s": worst[1],
            "host_problem_cpu_s": worst[2], "host_problem_wall_s": worst[3],
            "host_spp": spp}


def run_case(scene_key: str, repeats: int, host_spp: int = 0) -> dict | None:
    """One configuration in this process (and its peers); the row on process 0."""
    import vlmfit

    if vlmfit.internal.distributed_environment():
        vlmfit.initialize_distributed()
    import jax

    import optim

    from .fit_step import CASES, _problem

    case = CASES[scene_key]
    t0 = time.perf_counter()
    plain, faces, n_views = _problem(scene_key, case["budget"], case["model"],
                                     case["pixels"])
    build_s = time.perf_counter() - t0
    sharded = optim.ShardedProblem(plain)
    runs = {"sharded": _step_stats(sharded, repeats)}
    if len(jax.devices()) == 1:
        runs["plain"] = _step_stats(plain, repeats)
    for _ in range(repeats):  # interleaved, so load changes hit both alike
        for stats in runs.values():
            _time_once(stats)
    host = _host_work(plain, case, host_spp) if host_spp else {}
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if not vlmfit.internal.is_writer():
        return None
    row = {"scene": scene_key, "faces": faces, "views": n_views,
           "pixels_per_view": case["pixels"], "model": case["model"],
           "processes": jax.process_count(), "devices": len(jax.devices()),
           "receiver_rows": sharded.num_rows, "build_s": build_s,
           "gradient": ("compiled kernel" if vlmfit.compiled_gradients_available()
                        else "JAX autodiff"), "peak_rss_mb_process0": rss, **host}
    for name, stats in runs.items():
        row[f"{name}_median_s"] = statistics.median(stats["times"])
        row[f"{name}_first_s"] = stats["first_s"]
        row[f"{name}_compile_s"] = stats["compile_s"]
        row[f"{name}_device_mb"] = (None if stats["device_bytes"] is None
                                    else stats["device_bytes"] / 2**20)
    return row


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(scene_key, processes, devices, repeats, host_spp=0) -> dict:
    import vlmfit

    port = _free_port()
    procs = []
    for k in range(processes):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
        for key in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
            env.pop(key, None)
        if processes > 1:
            env.update(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
                       JAX_NUM_PROCESSES=str(processes), JAX_PROCESS_ID=str(k))
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "experiments.bench.scale", "--case", scene_key,
             "--repeats", str(repeats), "--host-spp", str(host_spp)], env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True))
    outs = [p.communicate() for p in procs]
    for k, (p, (_, err)) in enumerate(zip(procs, outs)):
        if p.returncode != 0:
            tail = (err.strip().splitlines() or ["no output"])[-1]
            raise vlmfit.VlmfitError(f"bench_scale: {scene_key} {processes}x{devices}, "
                                     f"process {k} failed: {tail}")
    return json.loads(outs[0][0].strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["cornell", "sponza"],
                    choices=["cornell", "sponza"])
    ap.add_argument("--configs", nargs="*", default=[f"{p}x{d}" for p, d in CONFIGS],
                    help="processes x devices per process, e.g. 1x4 2x2")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="out/bench_scale")
    ap.add_argument("--host", action="store_true",
                    help="also time each process's host work (references, problem build)")
    ap.add_argument("--spp", type=int, default=64, help="reference samples with --host")
    ap.add_argument("--case", help=argparse.SUPPRESS)  # internal: one configuration
    ap.add_argument("--host-spp", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.case:
        row = run_case(a.case, a.repeats, a.host_spp)
        if row is not None:
            print(json.dumps(row))
        return 0

    print(f"machine: {platform.platform()}, os.cpu_count()={os.cpu_count()}, "
          f"load average {os.getloadavg()}; forced host devices share these cores")
    rows = []
    for key in a.scenes:
        for cfg in a.configs:
            procs, devs = (int(x) for x in cfg.split("x"))
            row = _launch(key, procs, devs, a.repeats, a.spp if a.host else 0)
            rows.append(row)
            plain = (f"  plain {1e3 * row['plain_median_s']:8.1f} ms"
                     if "plain_median_s" in row else "")
            mb = row["sharded_device_mb"]
            print(f"{key:8s} {row['faces']:5d} faces {procs} proc x {devs} dev "
                  f"({row['devices']} devices): step {1e3 * row['sharded_median_s']:8.1f} ms "
                  f"(compile {row['sharded_compile_s']:.1f} s){plain}; per device "
                  f"{'n/a' if mb is None else f'{mb:.1f} MB'}, process 0 peak RSS "
                  f"{row['peak_rss_mb_process0']:.0f} MB", flush=True)
            if a.host:
                print(f"{'':8s} host work, largest process share: references "
                      f"{row['host_references_cpu_s']:.1f} s CPU "
                      f"({row['host_references_wall_s']:.1f} s wall), problem build "
                      f"{row['host_problem_cpu_s']:.1f} s CPU "
                      f"({row['host_problem_wall_s']:.1f} s wall)", flush=True)
    path = os.path.join(a.out, "bench_scale.csv")
    write_records(path, rows)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
