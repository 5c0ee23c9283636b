"""The main job behind `vlmfit demo`: the whole pipeline on the embedded Cornell box.

References for the training views (:func:`optim.cornell_views`: 3 cameras x 3 light
positions inside the box) with the project's reference renderer -> :func:`optim.generate`
(a generated VLM of `budget` faces, exact colours by bounded linear least squares, then
the solver on positions and colours) -> held-out evaluation (a held-out camera, a
held-out light position, and both) against references, next to the unfitted
34-triangle scene VLM (the scene's own triangles and albedo, the seed's model) and the
generated start. Writes images of target, start, fit and error, the loss curve, the
views, the VLMs and `summary.json` into the output folder.
"""

from __future__ import annotations

import os
import time

import vlmfit
from optim import cornell_views, evaluate_vlm, generate, render_references
from vlmfit import VlmfitError

from ._outputs import write_loss_curve, write_summary, write_view_images
from ._progress import Progress

HELDOUT_NAMES = ("held-out camera", "held-out light", "held-out camera + light")


def run_demo(out: str = "out/demo", size: int = 64, budget: int = 64, steps: int = 300,
             solver: str = "bfgs", positions: str = "free", pixels: int = 512,
             spp: int = 256, heldout_spp: int = 1024, seed: int = 0,
             model="shadowed"):
    """Run the demo into folder `out` (images `size` x `size` pixels; references at
    `spp` for training, `heldout_spp` for the held-out views; `pixels` random pixels
    per training view in the residual). Returns `(summary, result)`: the dict written to
    `out/summary.json` (per held-out view the relative L2 and PSNR of the 34-triangle
    scene VLM (`scene34_*`), the start and the fit, its noise floor, the shading model
    of each (`scene34_model`: the seed's; `start_model`, `fit_model`: `model`, also the
    top-level `"model"` with every field), and timings) and the :class:`FitResult`."""
    for name, value in (("size", size), ("budget", budget), ("steps", steps),
                        ("pixels", pixels), ("spp", spp), ("heldout-spp", heldout_spp)):
        if value is None or value < 1:
            raise VlmfitError(f"--{name} must be at least 1, got {value}")
    t_all = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    model = vlmfit.shading_model(model)
    scene = vlmfit.load_scene("cornell", width=size, height=size)
    train, held = cornell_views(size)
    vlmfit.save_views(train, os.path.join(out, "train_views.json"))
    vlmfit.save_views(held, os.path.join(out, "heldout_views.json"))

    t0 = time.perf_counter()
    with Progress(len(train) + len(held), "references", "view") as bar:
        def tick(_done, _total):
            bar.update(bar.n + 1)

        targets, _ = render_references(scene, train, spp=spp, seed=seed, progress=tick)
        hrefs, herrs = render_references(scene, held, spp=heldout_spp, seed=seed + 1000,
                                         progress=tick)
    t_ref = time.perf_counter() - t0

    with Progress(steps, f"fit ({solver})", "step") as bar:
        def progress(p):
            bar.update(p.step, loss=f"{p.loss:.4g}")

        gen = generate(scene, train, budget, targets=targets, solver=solver,
                       max_steps=steps, positions=positions, pixels_per_view=pixels,
                       callback=progress, seed=seed, model=model,
                       checkpoint_path=os.path.join(out, "checkpoint.npz"),
                       vlm_path=os.path.join(out, "vlm.ply"))
    res, start = gen.fit, gen.start
    t_fit = gen.times["fit_s"]
    vlmfit.save_vlm(start.with_model(model), os.path.join(out, "start.ply"))

    scene_vlm = vlmfit.vlm_from_scene(scene, 0)
    scene_model = vlmfit.SEED_MODEL  # the seed's VLM with the seed's model
    rows_scene, _ = evaluate_vlm(scene, scene_vlm, held, hrefs, herrs, model=scene_model)
    rows_start, imgs_start = evaluate_vlm(scene, start, held, hrefs, herrs, model=model)
    rows_fit, imgs_fit = evaluate_vlm(scene, res.vlm, held, hrefs, herrs, model=model)
    heldout = []
    for k in range(len(held)):
        write_view_images(out, k, hrefs[k], imgs_start[k], imgs_fit[k])
        heldout.append({"view": HELDOUT_NAMES[k], "noise_floor": rows_fit[k]["noise_floor"],
                        "scene34_model": scene_model.name, "start_model": model.name,
                        "fit_model": model.name,
                        "scene34_rel_l2": rows_scene[k]["rel_l2"],
                        "start_rel_l2": rows_start[k]["rel_l2"],
                        "fit_rel_l2": rows_fit[k]["rel_l2"],
                        "scene34_psnr": rows_scene[k]["psnr"],
                        "start_psnr": rows_start[k]["psnr"], "fit_psnr": rows_fit[k]["psnr"]})
    write_loss_curve(os.path.join(out, "loss.png"), res.losses, res.times,
                     title=f"Cornell fit ({res.vlm.num_faces} faces, {solver})")
    combined = vlmfit.render_view(scene, res.vlm, scene.camera, model=model).combined
    vlmfit.write_png(os.path.join(out, "combined_fit.png"), combined)
    summary = {"scene": "cornell", "size": size, "budget": budget,
               "faces": res.vlm.num_faces, "train_views": len(train), "spp": spp,
               "heldout_spp": heldout_spp, "solver": solver, "positions": positions,
               "model": model.to_dict(), "fit": res.summary(), "references_s": t_ref,
               "fit_s": t_fit, "total_s": time.perf_counter() - t_all, "heldout": heldout,
               "losses": res.losses, "loss_times": res.times,
               "files": sorted(os.listdir(out))}
    write_summary(os.path.join(out, "summary.json"), summary)
    return summary, res
