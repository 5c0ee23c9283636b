"""Fitting experiments on the Cornell box: solvers, VLM size, stability.

- :func:`solver_comparison`: training loss against wall time for each solver from the
  same start (generated VLM, colours by the exact linear stage), same step budget, and
  the held-out relative L2 each reaches.
- :func:`size_sweep`: held-out relative L2 and PSNR against VLM size, unfitted (albedo),
  colours only (bounded linear least squares) and fitted (colours + positions, LM).
- :func:`stability`: fits from seeded perturbed starts (vertices jittered along their
  normals, colours scaled); a fit "converges" when it ends without failure and its
  loss is within 10 % of the best loss any solver reached.

Each writes a CSV and a PNG into `out_dir` (default `out/fit_solvers/`) and returns the
rows, so another report can call them. `main()` runs all three (`--quick`: small).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import optim
import vlmfit

from ..common import write_records

SOLVERS = ("lm", "gn", "bfgs", "adam")


def machine() -> str:
    return f"{platform.platform()}, {os.cpu_count()} CPUs, python {platform.python_version()}"


def cornell_setup(size: int = 48, spp: int = 256, heldout_spp: int = 1024, seed: int = 0,
                  cache_dir: str | None = None):
    """Scene, training and held-out views and their references (cached as `.npz` in
    `cache_dir` when given). Returns a dict."""
    scene = vlmfit.load_scene("cornell", width=size, height=size)
    train, held = optim.cornell_views(size)
    path = None if cache_dir is None else os.path.join(
        cache_dir, f"refs_{size}_{spp}_{heldout_spp}_{seed}.npz")
    if path and os.path.isfile(path):
        z = np.load(path)
        refs, hrefs = list(z["refs"]), list(z["hrefs"])
    else:
        refs, _ = optim.render_references(scene, train, spp=spp, seed=seed)
        hrefs, _ = optim.render_references(scene, held, spp=heldout_spp, seed=seed + 1000)
        if path:
            os.makedirs(cache_dir, exist_ok=True)
            with vlmfit.internal.atomic_path(path) as tmp:
                with open(tmp, "wb") as fh:
                    np.savez(fh, refs=np.stack(refs), hrefs=np.stack(hrefs))
    return {"scene": scene, "train": train, "held": held, "refs": refs, "hrefs": hrefs}


def heldout_errors(setup, vlm, model=None):
    """Relative L2 and PSNR per held-out view (`optim.evaluate_vlm` with `model`; `None`:
    the model `vlm` records, else optim's default)."""
    rows, _ = optim.evaluate_vlm(setup["scene"], vlm, setup["held"], setup["hrefs"],
                                 model=model)
    return [r["rel_l2"] for r in rows], [r["psnr"] for r in rows]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def solver_comparison(setup, budget: int = 64, steps: int = 20, pixels: int = 256,
                      solvers=SOLVERS, learning_rate: float = 0.01, out_dir="out/fit_solvers"):
    """Loss against wall time per solver (same start, same step budget). Returns
    `(curve rows, summary rows)`, each naming the shading `model` of its losses and
    held-out errors (the problem's); writes `solvers_curve.csv`, `solvers.csv`,
    `solvers.png`."""
    os.makedirs(out_dir, exist_ok=True)
    scene = setup["scene"]
    start = optim.generate_vlm(scene, setup["train"], budget)
    prob = optim.default_problem(scene, start, setup["train"], setup["refs"],
                                 pixels_per_view=pixels)
    y0, _ = optim.fit_colors_linear(prob, prob.param.init())
    curve, summary = [], []
    for name in solvers:
        t0 = time.perf_counter()
        res = optim.fit(prob, solver=name, max_steps=steps, params=y0, fallback=None,
                        learning_rate=learning_rate)
        wall = time.perf_counter() - t0
        for k, (loss, t) in enumerate(zip(res.losses, res.times)):
            curve.append({"solver": name, "model": prob.model.name, "step": k,
                          "seconds": t, "loss": loss})
        rel, ps = heldout_errors(setup, res.vlm, prob.model)
        summary.append({"solver": name, "model": prob.model.name,
                        "faces": start.num_faces, "steps": res.steps,
                        "seconds": wall, "start_loss": res.start_loss,
                        "best_loss": res.best_loss, "status": res.status,
                        "heldout_rel_l2_worst": max(rel), "heldout_rel_l2_mean": np.mean(rel),
                        "heldout_psnr_mean": np.mean(ps)})
    write_records(os.path.join(out_dir, "solvers_curve.csv"), curve)
    write_records(os.path.join(out_dir, "solvers.csv"), summary)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for name in solvers:
        pts = [(r["seconds"], r["loss"]) for r in curve if r["solver"] == name]
        ax.semilogy(*zip(*pts), "-o", ms=2, label=name)
    ax.set_xlabel("wall time, s (first step includes compilation)")
    ax.set_ylabel("training loss 0.5 |r|^2")
    ax.set_title(f"Cornell fit, {start.num_faces} faces, same start, {prob.model.name} model")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "solvers.png"), dpi=100)
    plt.close(fig)
    return curve, summary


def size_sweep(setup, budgets=(32, 64, 128), steps: int = 20, pixels: int = 256,
               solver: str = "lm", out_dir="out/fit_solvers"):
    """Held-out error against VLM size: unfitted, colours only (linear), fitted.
    Writes `sizes.csv` and `sizes.png`."""
    os.makedirs(out_dir, exist_ok=True)
    scene = setup["scene"]
    rows = []
    for b in budgets:
        start = optim.generate_vlm(scene, setup["train"], b)
        prob = optim.default_problem(scene, start, setup["train"], setup["refs"],
                                     pixels_per_view=pixels)
        y0, _ = optim.fit_colors_linear(prob, prob.param.init())
        t0 = time.perf_counter()
        res = optim.fit(prob, solver=solver, max_steps=steps, params=y0)
        wall = time.perf_counter() - t0
        for label, vlm in (("unfitted", start), ("colours", prob.param.numpy_vlm(y0)),
                           ("fitted", res.vlm)):
            rel, ps = heldout_errors(setup, vlm)
            rows.append({"budget": b, "faces": vlm.num_faces, "vlm": label,
                         "rel_l2_camera": rel[0], "rel_l2_light": rel[1],
                         "rel_l2_both": rel[2], "rel_l2_worst": max(rel),
                         "psnr_camera": ps[0], "psnr_light": ps[1], "psnr_both": ps[2],
                         "fit_seconds": wall if label == "fitted" else 0.0})
    write_records(os.path.join(out_dir, "sizes.csv"), rows)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for label in ("unfitted", "colours", "fitted"):
        pts = [(r["faces"], r["rel_l2_worst"]) for r in rows if r["vlm"] == label]
        ax.plot(*zip(*pts), "-o", label=label)
    ax.axhline(0.12, ls="--", c="k", lw=0.8, label="goal 0.12")
    ax.set_xscale("log")
    ax.set_xlabel("VLM faces")
    ax.set_ylabel("worst held-out relative L2")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "sizes.png"), dpi=100)
    plt.close(fig)
    return rows


def perturbed_start(param, seed: int, jitter: float = 0.01, color_scale: float = 0.3):
    """Parameters of a seeded perturbed start: vertices up to `jitter` metres along
    their normals (behind more often than in front), colours x U(1 - s, 1 + s)."""
    rng = np.random.default_rng(seed)
    start = param.start
    v = np.asarray(start.vertices) + (rng.uniform(-jitter, 0.5 * jitter,
                                                  (start.vertices.shape[0], 1))
                                      * param._vertex_normals)
    c = np.asarray(start.colors) * rng.uniform(1 - color_scale, 1 + color_scale,
                                               start.colors.shape)
    return param.params_from_vlm(vlmfit.VLM(v, start.faces, c.astype(np.float32),
                                            start.ids))


def stability(setup, budget: int = 64, starts: int = 4, steps: int = 20, pixels: int = 256,
              solvers=SOLVERS, out_dir="out/fit_solvers"):
    """How many perturbed starts converge per solver. Writes `stability.csv`/`.png`."""
    os.makedirs(out_dir, exist_ok=True)
    scene = setup["scene"]
    start = optim.generate_vlm(scene, setup["train"], budget)
    prob = optim.default_problem(scene, start, setup["train"], setup["refs"],
                                 pixels_per_view=pixels)
    runs = []
    for name in solvers:
        for s in range(starts):
            y = perturbed_start(prob.param, seed=100 + s)
            res = optim.fit(prob, solver=name, max_steps=steps, params=y, fallback=None)
            runs.append({"solver": name, "seed": 100 + s, "status": res.status,
                         "start_loss": res.start_loss, "best_loss": res.best_loss,
                         "seconds": res.wall_time, "message": res.message})
    best = min(r["best_loss"] for r in runs)
    for r in runs:
        r["converged"] = bool(r["status"] in ("converged", "max_steps")
                              and r["best_loss"] <= 1.1 * best)
    write_records(os.path.join(out_dir, "stability.csv"), runs)
    counts = {n: sum(r["converged"] for r in runs if r["solver"] == n) for n in solvers}
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.5, 3))
    ax.bar(list(counts), list(counts.values()))
    ax.set_ylim(0, starts)
    ax.set_ylabel(f"converged of {starts} starts")
    ax.set_title("loss within 10% of the best, no failure")
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "stability.png"), dpi=100)
    plt.close(fig)
    return runs, counts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, few steps")
    ap.add_argument("--out", default="out/fit_solvers")
    ap.add_argument("--only", choices=("solvers", "sizes", "stability"), nargs="*")
    a = ap.parse_args(argv)
    cfg = (dict(size=32, spp=128, hspp=512, budget=40, steps=6, pixels=128, budgets=(24, 48),
                starts=2) if a.quick else
           dict(size=48, spp=256, hspp=1024, budget=64, steps=20, pixels=256,
                budgets=(32, 64, 128), starts=3))
    print(f"machine: {machine()}")
    setup = cornell_setup(cfg["size"], cfg["spp"], cfg["hspp"], cache_dir=a.out)
    only = a.only or ("solvers", "sizes", "stability")
    if "solvers" in only:
        _, summary = solver_comparison(setup, cfg["budget"], cfg["steps"], cfg["pixels"],
                                       out_dir=a.out)
        print(f"{'solver':>6} {'steps':>5} {'seconds':>8} {'loss0':>8} {'best':>8} "
              f"{'held-out worst':>14} status")
        for r in summary:
            print(f"{r['solver']:>6} {r['steps']:>5} {r['seconds']:>8.1f} "
                  f"{r['start_loss']:>8.4f} {r['best_loss']:>8.4f} "
                  f"{r['heldout_rel_l2_worst']:>14.3f} {r['status']}")
    if "sizes" in only:
        rows = size_sweep(setup, cfg["budgets"], cfg["steps"], cfg["pixels"], out_dir=a.out)
        print(f"{'faces':>5} {'vlm':>9} {'camera':>7} {'light':>7} {'both':>7} {'PSNR':>6}")
        for r in rows:
            print(f"{r['faces']:>5} {r['vlm']:>9} {r['rel_l2_camera']:>7.3f} "
                  f"{r['rel_l2_light']:>7.3f} {r['rel_l2_both']:>7.3f} {r['psnr_both']:>6.2f}")
    if "stability" in only:
        _, counts = stability(setup, cfg["budget"], cfg["starts"], cfg["steps"], cfg["pixels"],
                              out_dir=a.out)
        print("converged starts per solver:", counts)
    print(f"-> {a.out}/")


if __name__ == "__main__":
    main()
