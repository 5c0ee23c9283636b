"""`vlmfit demo`: the main job, the whole pipeline on the embedded Cornell box.

References for the training views (3 cameras x 3 light positions inside the box) with
the project's reference renderer -> a generated VLM of `--budget` faces -> exact
colours by bounded linear least squares -> BFGS on positions and colours
-> held-out evaluation (a held-out camera, a held-out light position, and both) against
references, next to the unfitted 34-triangle scene VLM and the generated start. Writes
images of target, start, fit and error, the loss curve, views JSON, VLMs and a JSON
summary into `--out`, and prints one line.
"""

from __future__ import annotations

import os

from ._common import add_model_argument


def register(sub):
    p = sub.add_parser("demo", help="the whole pipeline on the Cornell box",
                       description="References, VLM generation, fit and held-out evaluation "
                                   "on the embedded Cornell box (a few minutes on 2 cores).")
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--size", type=int, default=64, help="image width and height (default 64)")
    p.add_argument("--budget", type=int, default=64, help="VLM triangles (default 64)")
    p.add_argument("--steps", type=int, default=300, help="solver steps (default 300)")
    p.add_argument("--solver", default="bfgs", choices=("lm", "gn", "gn-cg", "bfgs", "adam"))
    p.add_argument("--positions", default="free", choices=("free", "normal", "frozen"))
    p.add_argument("--pixels", type=int, default=512,
                   help="fit pixels per training view (default 512)")
    p.add_argument("--spp", type=int, default=256, help="training reference spp")
    p.add_argument("--heldout-spp", type=int, default=1024, help="held-out reference spp")
    p.add_argument("--seed", type=int, default=0)
    add_model_argument(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    from tqdm import tqdm

    import optim
    from optim._outputs import write_loss_curve, write_summary, write_view_images
    from vlmfit import (
        load_scene,
        render_view,
        save_views,
        save_vlm,
        shading_model,
        vlm_from_scene,
        write_png,
    )

    from ._common import check_positive, ensure_dir

    for name in ("size", "budget", "steps", "pixels", "spp", "heldout_spp"):
        check_positive("--" + name.replace("_", "-"), getattr(args, name))
    t_all = time.perf_counter()
    out = ensure_dir(args.out)
    scene = load_scene("cornell", width=args.size, height=args.size)
    train, held = optim.cornell_views(args.size)
    save_views(train, os.path.join(out, "train_views.json"))
    save_views(held, os.path.join(out, "heldout_views.json"))

    t0 = time.perf_counter()
    with tqdm(total=len(train) + len(held), desc="references", unit="view") as bar:
        def tick(_done, _total):
            bar.update(1)

        targets, _ = optim.render_references(scene, train, spp=args.spp, seed=args.seed,
                                             progress=tick)
        hrefs, herrs = optim.render_references(scene, held, spp=args.heldout_spp,
                                               seed=args.seed + 1000, progress=tick)
    t_ref = time.perf_counter() - t0

    t0 = time.perf_counter()
    model = shading_model(args.model)
    start = optim.generate_vlm(scene, train, args.budget)
    prob = optim.default_problem(scene, start, train, targets, positions=args.positions,
                                 pixels_per_view=args.pixels, seed=args.seed, model=model)
    with tqdm(total=args.steps, desc=f"fit ({args.solver})", unit="step") as bar:
        def progress(p):
            bar.n = p.step
            bar.set_postfix(loss=f"{p.loss:.4g}")
            bar.refresh()

        res = optim.fit(prob, solver=args.solver, max_steps=args.steps, callback=progress,
                        colors_linear=prob.param.colors,
                        checkpoint_path=os.path.join(out, "checkpoint.npz"),
                        vlm_path=os.path.join(out, "vlm.ply"))
    t_fit = time.perf_counter() - t0
    save_vlm(start, os.path.join(out, "start.ply"))

    scene_vlm = vlm_from_scene(scene, 0)
    # the baseline: the scene's own triangles, albedo colours, the seed's model
    rows_scene, _ = optim.evaluate_vlm(scene, scene_vlm, held, hrefs, herrs, model="seed")
    rows_start, imgs_start = optim.evaluate_vlm(scene, start, held, hrefs, herrs, model=model)
    rows_fit, imgs_fit = optim.evaluate_vlm(scene, res.vlm, held, hrefs, herrs, model=model)
    names = ("held-out camera", "held-out light", "held-out camera + light")
    heldout = []
    for k in range(len(held)):
        write_view_images(out, k, hrefs[k], imgs_start[k], imgs_fit[k])
        heldout.append({"view": names[k], "noise_floor": rows_fit[k]["noise_floor"],
                        "scene34_rel_l2": rows_scene[k]["rel_l2"],
                        "start_rel_l2": rows_start[k]["rel_l2"],
                        "fit_rel_l2": rows_fit[k]["rel_l2"],
                        "scene34_psnr": rows_scene[k]["psnr"],
                        "start_psnr": rows_start[k]["psnr"], "fit_psnr": rows_fit[k]["psnr"]})
    write_loss_curve(os.path.join(out, "loss.png"), res.losses, res.times,
                     title=f"Cornell fit ({res.vlm.num_faces} faces, {args.solver})")
    combined = render_view(scene, res.vlm, scene.camera, model=model).combined
    write_png(os.path.join(out, "combined_fit.png"), combined)
    summary = {"scene": "cornell", "size": args.size, "budget": args.budget,
               "faces": res.vlm.num_faces, "train_views": len(train), "spp": args.spp,
               "heldout_spp": args.heldout_spp, "solver": args.solver,
               "positions": args.positions, "model": model.to_dict(), "fit": res.summary(),
               "references_s": t_ref, "fit_s": t_fit, "total_s": time.perf_counter() - t_all,
               "heldout": heldout, "losses": res.losses, "loss_times": res.times,
               "files": sorted(os.listdir(out))}
    write_summary(os.path.join(out, "summary.json"), summary)
    worst = {k: max(r[k] for r in heldout) for k in ("scene34_rel_l2", "start_rel_l2",
                                                     "fit_rel_l2")}
    print(f"demo: Cornell {args.size}px, {res.vlm.num_faces}-face VLM fitted in {t_fit:.0f} s "
          f"({res.status}); held-out worst relative L2: 34-tri scene VLM "
          f"{worst['scene34_rel_l2']:.3f}, start {worst['start_rel_l2']:.3f}, fitted "
          f"{worst['fit_rel_l2']:.3f} -> {out}/")
    return 0 if res.ok else 1
