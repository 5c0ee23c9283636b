"""Throughput of the clipped form factor: JAX on the CPU against a GLSL yardstick.

Receiver-triangle pairs per second of `vlmfit.form_factor` (float32, CPU):

- `fwd`: the `(N, T)` form factors;
- `fwd_sum`: `form_factor(...).sum(1)` (what the shader computes);
- `fwd_grad`: value and gradient of `sum(F @ L)` w.r.t. the triangles' vertices and the
  points (`L` a `(T, 3)` radiance), the default path (on CPU, float32: the compiled
  kernel of vlmfit/_form_factor_native.py);
- `fwd_grad_autodiff`: the same through JAX's own autodiff of the kernel
  (`vlmfit.internal.form_factor_autodiff`: what the derivatives fall back to without a C++
  compiler, and off the CPU).

The `grad/fwd` column is the forward's time over the mode's (the goal for `fwd_grad`:
>= 0.25).

In the same run, the same formula in a GLSL fragment shader through moderngl's headless
EGL context (Mesa llvmpipe here): one fragment per point, points and normals in float
textures, triangles in an SSBO, output the sum over triangles of F (one pass, read
back after `ctx.finish()`). The shader includes `render/shaders/form_factor.glsl`
(`vlm_form_factor(p, n, a, b, c)`), the renderer's own include. Its output is checked
against JAX (max abs difference).

Run: `python -m experiments.bench.kernel [--runs 7] [--out out/bench_kernel]`. Medians
of `--runs` timed runs after a warm-up, the JAX modes interleaved run by run; machine
and load are printed.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

SHAPES = ((65536, 64), (16384, 1024))
GLSL_PATH = Path(__file__).resolve().parent.parent / "render" / "shaders" / "form_factor.glsl"


def make_inputs(n_pts: int, n_tri: int, seed: int = 0):
    """Receivers on a floor-like patch with random tilts, triangles around them (about
    a third of front-facing pairs straddle the horizon)."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (n_pts, 3)).astype(np.float32)
    normals = rng.normal(size=(n_pts, 3))
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    centres = rng.uniform(-1.5, 1.5, (n_tri, 1, 3))
    triangles = (centres + 0.3 * rng.normal(size=(n_tri, 3, 3))).astype(np.float32)
    radiance = rng.uniform(0, 1, (n_tri, 3)).astype(np.float32)
    return points, normals, triangles, radiance


def _median_time(fn, runs: int) -> tuple[float, float]:
    """Median wall seconds and median process CPU seconds (all threads) of `fn()`."""
    fn()  # warm-up (compile)
    wall, cpu = [], []
    for _ in range(runs):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def _median_times(fns: dict, runs: int) -> dict:
    """Per name, median wall and process-CPU seconds; the functions interleaved."""
    for fn in fns.values():
        fn()  # warm-up (compile)
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(runs):
        for k, fn in fns.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in fns}


def bench_jax(points, normals, triangles, radiance, runs: int):
    import jax
    import jax.numpy as jnp

    import vlmfit

    fwd = jax.jit(vlmfit.form_factor)
    fwd_sum = jax.jit(lambda p, n, t: jnp.sum(vlmfit.form_factor(p, n, t), axis=1))

    def loss(t, p, n, rad):
        return jnp.sum(vlmfit.form_factor(p, n, t) @ rad)

    def loss_jax(t, p, n, rad):
        return jnp.sum(vlmfit.internal.form_factor_autodiff(p, n, t) @ rad)

    grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    grad_jax = jax.jit(jax.value_and_grad(loss_jax, argnums=(0, 1)))
    args = tuple(jax.device_put(x) for x in (points, normals, triangles, radiance))
    p, n, t, rad = args
    out = _median_times({
        "fwd": lambda: fwd(p, n, t).block_until_ready(),
        "fwd_sum": lambda: fwd_sum(p, n, t).block_until_ready(),
        "fwd_grad": lambda: jax.block_until_ready(grad(t, p, n, rad)),
        "fwd_grad_autodiff": lambda: jax.block_until_ready(grad_jax(t, p, n, rad)),
    }, runs)
    sums = np.asarray(fwd_sum(p, n, t), np.float64)
    return out, sums


FRAG = """#version 430
{include}
uniform sampler2D points_tex;
uniform sampler2D normals_tex;
uniform int num_tri;
layout(std430, binding = 0) readonly buffer Tris {{ vec4 tri[]; }};
out float result;
void main() {{
    ivec2 ij = ivec2(gl_FragCoord.xy);
    vec3 p = texelFetch(points_tex, ij, 0).xyz;
    vec3 n = texelFetch(normals_tex, ij, 0).xyz;
    float acc = 0.0;
    for (int k = 0; k < num_tri; ++k) {{
        acc += vlm_form_factor(p, n, tri[3 * k].xyz, tri[3 * k + 1].xyz, tri[3 * k + 2].xyz);
    }}
    result = acc;
}}
"""

VERT = """#version 430
in vec2 pos;
void main() { gl_Position = vec4(pos, 0.0, 1.0); }
"""


def glsl_source() -> tuple[str, str]:
    """The shader's include text and where it came from."""
    if GLSL_PATH.exists():
        return GLSL_PATH.read_text(), str(GLSL_PATH.relative_to(GLSL_PATH.parents[2]))
    raise FileNotFoundError(f"{GLSL_PATH} is missing")


def bench_glsl(points, normals, triangles, runs: int):
    import moderngl

    include, source = glsl_source()
    ctx = moderngl.create_context(standalone=True, backend="egl")
    try:
        n_pts = points.shape[0]
        width = 256
        height = -(-n_pts // width)
        pad = width * height - n_pts

        def tex(a):
            rgba = np.zeros((width * height, 4), np.float32)
            rgba[:n_pts, :3] = a
            if pad:
                rgba[n_pts:, :3] = a[0]
            t = ctx.texture((width, height), 4, rgba.tobytes(), dtype="f4")
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
            return t

        pts_tex, nrm_tex = tex(points), tex(normals)
        tri4 = np.zeros((triangles.shape[0] * 3, 4), np.float32)
        tri4[:, :3] = triangles.reshape(-1, 3)
        ssbo = ctx.buffer(tri4.tobytes())
        prog = ctx.program(vertex_shader=VERT, fragment_shader=FRAG.format(include=include))
        prog["points_tex"].value = 0
        prog["normals_tex"].value = 1
        prog["num_tri"].value = int(triangles.shape[0])
        quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], np.float32).tobytes())
        vao = ctx.vertex_array(prog, [(quad, "2f", "pos")])
        target = ctx.texture((width, height), 1, dtype="f4")
        fbo = ctx.framebuffer(color_attachments=[target])

        def run():
            fbo.use()
            ctx.viewport = (0, 0, width, height)
            pts_tex.use(0)
            nrm_tex.use(1)
            ssbo.bind_to_storage_buffer(0)
            vao.render(moderngl.TRIANGLE_STRIP)
            ctx.finish()
            return np.frombuffer(fbo.read(components=1, dtype="f4"), np.float32)[:n_pts]

        seconds = _median_time(run, runs)
        sums = run().astype(np.float64)
        info = ctx.info.get("GL_RENDERER", "?")
        for obj in (vao, prog, quad, ssbo, pts_tex, nrm_tex, fbo, target):
            obj.release()
        return seconds, sums, info, source
    finally:
        ctx.release()


def run_benchmark(shapes=SHAPES, runs: int = 7, out_dir: str = "out/bench_kernel",
                  glsl: bool = True):
    import jax

    import vlmfit

    grad_path = ("compiled CPU kernel" if vlmfit.compiled_gradients_available()
                 else "JAX autodiff")
    rows = []
    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"os.cpu_count()={os.cpu_count()}, load average {os.getloadavg()}")
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; XLA_FLAGS="
          f"{os.environ.get('XLA_FLAGS', '')!r}; gradient: {grad_path}")
    for n_pts, n_tri in shapes:
        points, normals, triangles, radiance = make_inputs(n_pts, n_tri)
        pairs = n_pts * n_tri
        times, jax_sums = bench_jax(points, normals, triangles, radiance, runs)
        for mode, (sec, cpu) in times.items():
            rows.append(dict(backend="jax-cpu", N=n_pts, T=n_tri, mode=mode, median_s=sec,
                             pairs_per_s=pairs / sec, pairs_per_cpu_s=pairs / cpu,
                             grad_over_fwd=times["fwd"][0] / sec, max_abs_diff_vs_jax=""))
        if glsl:
            try:
                (sec, cpu), gl_sums, renderer, source = bench_glsl(points, normals, triangles,
                                                                  runs)
            except Exception as err:  # no EGL here: report and go on
                print(f"GLSL skipped for {n_pts}x{n_tri}: {err}")
            else:
                diff = float(np.abs(gl_sums - jax_sums).max())
                rows.append(dict(backend=f"glsl ({renderer}; {source})", N=n_pts, T=n_tri,
                                 mode="fwd_sum", median_s=sec, pairs_per_s=pairs / sec,
                                 pairs_per_cpu_s=pairs / cpu, grad_over_fwd="",
                                 max_abs_diff_vs_jax=diff))
    # table
    print(f"\n{'backend':<14} {'N x T':>14} {'mode':<12} {'median s':>10} {'M pairs/s':>10} "
          f"{'M/cpu-s':>8} {'grad/fwd':>8} {'max|GL-JAX|':>12}")
    for r in rows:
        name = r["backend"].split(" ")[0]
        diff = r["max_abs_diff_vs_jax"]
        ratio = r["grad_over_fwd"]
        print(f"{name:<14} {r['N']:>7}x{r['T']:<6} {r['mode']:<12} {r['median_s']:>10.4f} "
              f"{r['pairs_per_s'] / 1e6:>10.2f} {r['pairs_per_cpu_s'] / 1e6:>8.2f} "
              f"{ratio if ratio == '' else f'{ratio:.3f}':>8} "
              f"{diff if diff == '' else f'{diff:.2e}':>12}")
    for n_pts, n_tri in shapes:
        sel = {(r["backend"].split(" ")[0], r["mode"]): r["pairs_per_s"] for r in rows
               if r["N"] == n_pts and r["T"] == n_tri}
        if ("glsl", "fwd_sum") in sel:
            gl = sel[("glsl", "fwd_sum")]
            print(f"{n_pts}x{n_tri}: JAX/GLSL ratio  fwd {sel[('jax-cpu', 'fwd')] / gl:.2f}  "
                  f"fwd_sum {sel[('jax-cpu', 'fwd_sum')] / gl:.2f}  "
                  f"fwd_grad {sel[('jax-cpu', 'fwd_grad')] / gl:.2f}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "bench_kernel.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) + ["machine", "cpu_count",
                                                               "xla_flags", "grad_path"])
        writer.writeheader()
        for r in rows:
            writer.writerow(dict(r, machine=platform.platform(), cpu_count=os.cpu_count(),
                                 xla_flags=os.environ.get("XLA_FLAGS", ""),
                                 grad_path=grad_path))
    print(f"wrote {out / 'bench_kernel.csv'}")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--out", default="out/bench_kernel")
    parser.add_argument("--shapes", default=",".join(f"{n}x{t}" for n, t in SHAPES),
                        help="comma-separated NxT, default %(default)s")
    parser.add_argument("--no-glsl", action="store_true")
    args = parser.parse_args(argv)
    shapes = [tuple(int(v) for v in s.split("x")) for s in args.shapes.split(",")]
    run_benchmark(shapes, args.runs, args.out, glsl=not args.no_glsl)


if __name__ == "__main__":
    main()
