"""Peak memory and wall time of JAX renders (`vlmfit.render_view`), each in its own process.

Each case runs in a fresh child process, started by a small launcher process of its own,
so `resource.getrusage(RUSAGE_CHILDREN).ru_maxrss` in the launcher is that child's peak
resident memory alone (the figure only grows within a process). The wall time is the
child's `render_view` call (scene and VLM loading excluded); the child also reports how
many blocks the render was cut into (`vlmfit.RenderResult.blocks`; none before blocks).

- `--scene` (a name or path), `--vlm PATH` (.ply/.glb; default: the Cornell box's
  hand-made VLM);
- `--view`: a views file (its first view; default: the scene's camera); `--size W H`
  re-sizes its camera;
- `--model`: seed / shadowed / real / large; `--grid NX NY NZ` with `--capacity`;
- `--budget BYTES` sets `VLMFIT_RENDER_MEMORY` in the child (default: the module's);
- `--repeats k`: k children, medians reported; `--root DIR` runs the child with its working
  directory (and so the `vlmfit` it imports) in `DIR`: an older checkout, for an old-vs-new
  comparison on the same machine; `--max-gib G`: exit 1 if a child's peak exceeds G GiB.

Example (the dense Sponza VLM of issue 31 at 96 x 54, 4 GB bound):

    python -m experiments.bench.render_memory --scene sponza.obj --vlm dense.ply \\
        --view experiments/views/sponza_heldout.json --size 96 54 --model real --max-gib 4
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

_LAUNCH = ("import json, resource, subprocess, sys; "
           "r = subprocess.run(sys.argv[2:], cwd=sys.argv[1], capture_output=True, text=True); "
           "peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024; "
           "print(json.dumps({'rc': r.returncode, 'out': r.stdout, 'err': r.stderr[-4000:], "
           "'peak': peak}))")


def _child(args) -> int:
    import time

    import vlmfit

    scene = vlmfit.load_scene(args.scene)
    if args.vlm:
        vlm = vlmfit.load_vlm(args.vlm)
    else:
        vlm = vlmfit.cornell_vlm(scene)
    if args.view:
        view = vlmfit.load_views(args.view)[0]
        cam, lights = view.camera, tuple(view.lights)
    else:
        cam, lights = scene.camera, tuple(scene.lights)
    if args.size:
        cam = vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, *args.size)
    grid = None
    if args.grid:
        grid = vlmfit.build_grid(vlm, resolution=tuple(args.grid), capacity=args.capacity,
                                 bounds=scene.bounds)
    t0 = time.perf_counter()
    res = vlmfit.render_view(scene, vlm, cam, lights, grid=grid, model=args.model)
    wall = time.perf_counter() - t0
    img = res.combined
    print(json.dumps({"wall_s": wall, "faces": int(vlm.num_faces),
                      "pixels": int(cam.width * cam.height),
                      # an older renderer (before blocks) reports none
                      "blocks": getattr(getattr(res, "blocks", None), "count", None),
                      "mean": float(img.mean()), "max": float(img.max()),
                      "finite": bool(abs(img).sum() < float("inf"))}))
    if args.save:
        import numpy as np

        np.save(args.save, img)
    return 0


def measure(argv: list[str], root: str | None = None, budget: int | None = None) -> dict:
    """Run one child render (`argv`: this module's child arguments) and return its report
    with `peak_bytes` (the child's peak resident memory) and `rc`."""
    env = dict(os.environ)
    if budget is not None:
        env["VLMFIT_RENDER_MEMORY"] = str(int(budget))
    root = os.path.abspath(root or os.getcwd())
    # `python -c` imports `vlmfit` from the working directory `root` (this file may be
    # newer than that checkout, so it is run by path)
    script = os.path.abspath(__file__)
    cmd = [sys.executable, "-c", "import runpy, sys; sys.argv = ['bench'] + sys.argv[1:]; "
           f"runpy.run_path({script!r}, run_name='__main__')", "--child", *argv]
    r = subprocess.run([sys.executable, "-c", _LAUNCH, root, *cmd], capture_output=True,
                       text=True, env=env)
    rep = json.loads(r.stdout)
    out = {"rc": rep["rc"], "peak_bytes": rep["peak"]}
    if rep["rc"] == 0:
        out.update(json.loads(rep["out"].strip().splitlines()[-1]))
    else:
        out["error"] = rep["err"].strip().splitlines()[-1] if rep["err"].strip() else ""
    return out


def _parser():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--scene", default="cornell")
    p.add_argument("--vlm")
    p.add_argument("--view")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"))
    p.add_argument("--model", default="seed")
    p.add_argument("--grid", type=int, nargs=3, metavar=("NX", "NY", "NZ"))
    p.add_argument("--capacity", type=int, default=32)
    p.add_argument("--save", help=argparse.SUPPRESS)
    p.add_argument("--budget", type=int, help="VLMFIT_RENDER_MEMORY for the child (bytes)")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--root", help="run the child from this checkout (old-vs-new)")
    p.add_argument("--max-gib", type=float, help="exit 1 if the peak exceeds this")
    return p


def main(argv=None) -> int:
    args, rest = _parser().parse_known_args(argv)
    if args.child:
        return _child(args)
    child = [a for a in (argv if argv is not None else sys.argv[1:])
             if a not in ("--child",)]
    # the parent's own options are not the child's
    drop = {"--budget": 1, "--repeats": 1, "--root": 1, "--max-gib": 1}
    keep, skip = [], 0
    for a in child:
        if skip:
            skip -= 1
            continue
        if a in drop:
            skip = drop[a]
            continue
        keep.append(a)
    runs = [measure(keep, args.root, args.budget) for _ in range(args.repeats)]
    ok = [r for r in runs if r["rc"] == 0]
    summary = {"runs": runs}
    if ok:
        summary["median_wall_s"] = statistics.median(r["wall_s"] for r in ok)
        summary["median_peak_gib"] = statistics.median(r["peak_bytes"] for r in ok) / 2**30
    print(json.dumps(summary, indent=1))  # noqa: T201
    if not ok:
        return 1
    if args.max_gib is not None and max(r["peak_bytes"] for r in ok) > args.max_gib * 2**30:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
