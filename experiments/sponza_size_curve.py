"""Sponza's held-out error against VLM size, unfitted and fitted.

For each budget N: `optim.generate_vlm` on the training views of
`experiments/views/sponza_train.json`, the unfitted VLM (albedo colours) and the VLM
after the generate pipeline's fit (exact bounded colours, then `--steps` L-BFGS steps on
positions and colours) are scored against the held-out camera + light of
`experiments/views/sponza_heldout.json` (relative L2, indirect only). Writes
`size_curve.csv` and `size_curve.png` to `--out`, with the machine's load beside the
timings.

    python -m experiments.sponza_size_curve --out out/sponza_size_curve \\
        [--sizes 500 1000 2000 4000 8000 16000] [--steps 100] [--model seed]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import optim
import vlmfit

from ._report_common import write_records

HERE = os.path.dirname(os.path.abspath(__file__))


def run(sizes, steps, model, spp, heldout_spp, pixels, out, log=print):
    scene = vlmfit.load_scene(vlmfit.scene_path("sponza-dabrovic", "sponza.obj"))
    train = vlmfit.load_views(os.path.join(HERE, "views", "sponza_train.json"))
    held = vlmfit.load_views(os.path.join(HERE, "views", "sponza_heldout.json"))
    refs, _ = optim.render_references(scene, train, spp=spp)
    hrefs, herrs = optim.render_references(scene, held, spp=heldout_spp, seed=1000)
    noise = float(np.linalg.norm(herrs[0]) / np.linalg.norm(hrefs[0]))
    rows = []
    for n in sizes:
        t0 = time.perf_counter()
        r = optim.generate(scene, train, int(n), targets=refs, heldout_views=held,
                           heldout_refs=hrefs, solver="lbfgs", max_steps=steps,
                           pixels_per_view=pixels, model=model)
        row = {"faces": r.vlm.num_faces, "unfitted_rel_l2": r.heldout_start[0]["rel_l2"],
               "fitted_rel_l2": r.heldout_fit[0]["rel_l2"], "reference_noise": noise,
               "fit_s": r.times["fit_s"], "total_s": time.perf_counter() - t0,
               "load": os.getloadavg()[0]}
        rows.append(row)
        log(", ".join(f"{k} {v:.4g}" for k, v in row.items()))
        write_records(os.path.join(out, "size_curve.csv"), rows)  # after every size
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    faces = [r["faces"] for r in rows]
    ax.plot(faces, [r["unfitted_rel_l2"] for r in rows], "o--", label="unfitted")
    ax.plot(faces, [r["fitted_rel_l2"] for r in rows], "o-", label=f"fitted ({steps} steps)")
    ax.axhline(noise, color="grey", lw=0.8, label="reference noise")
    ax.set_xscale("log")
    ax.set_xlabel("VLM faces")
    ax.set_ylabel("held-out relative L2")
    ax.set_title(f"Sponza, {model} model, held-out camera + light")
    ax.legend()
    fig.tight_layout()
    with vlmfit.atomic_path(os.path.join(out, "size_curve.png")) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000, 4000, 8000,
                                                             16000])
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--model", default="seed", choices=("seed", "shadowed", "real"))
    p.add_argument("--spp", type=int, default=256)
    p.add_argument("--heldout-spp", type=int, default=1024)
    p.add_argument("--pixels", type=int, default=256)
    a = p.parse_args(argv)
    vlmfit.enable_compilation_cache()
    run(a.sizes, a.steps, a.model, a.spp, a.heldout_spp, a.pixels, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
