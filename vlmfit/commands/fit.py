"""`vlmfit fit`: fit an existing VLM to references or artist targets for given views."""

from __future__ import annotations

import os

from ._common import add_model_argument, add_scene_argument, ensure_dir, load_scene_arg


def add_fit_options(p):
    p.add_argument("--solver", default="bfgs", choices=("lm", "gn", "gn-cg", "bfgs", "adam"),
                   help="optimiser (default bfgs; lm = Levenberg-Marquardt)")
    p.add_argument("--steps", type=int, default=100, help="solver steps (default 100)")
    p.add_argument("--tol", type=float, default=1e-5, help="relative tolerance")
    p.add_argument("--positions", default="free", choices=("free", "normal", "frozen"),
                   help="how vertices may move (default free)")
    p.add_argument("--pixels", type=int, default=256,
                   help="random pixels per view in the residual (default 256)")
    p.add_argument("--relative", action="store_true",
                   help="relative weighting: divide residuals by target + eps")
    p.add_argument("--no-linear", action="store_true",
                   help="skip the exact bounded linear colour stage before the solver")
    p.add_argument("--ridge", type=float, default=1e-2, help="pull towards start colours")
    p.add_argument("--smooth", type=float, default=0.0, help="neighbour colour smoothness")
    p.add_argument("--behind", type=float, default=1.0, help="stay-behind-surface weight")
    p.add_argument("--spp", type=int, default=256, help="reference samples per pixel")
    p.add_argument("--learning-rate", type=float, default=0.01, help="Adam step size")
    p.add_argument("--fallback", default="adam", help="solver after a failure ('none': stop)")
    p.add_argument("--checkpoint-every", type=int, default=10, help="steps between checkpoints")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    p.add_argument("--seed", type=int, default=0, help="pixel subset and reference seed")
    add_model_argument(p)


def register(sub):
    p = sub.add_parser(
        "fit", help="fit a VLM's positions and colours to targets",
        description="Fit a VLM to target indirect images: references rendered by the "
                    "project for the given views, or artist targets (EXR/PNG, optional "
                    "masks). Writes DIR/vlm.ply, images, loss.png and summary.json.")
    add_scene_argument(p)
    p.add_argument("--vlm", required=True, help="start VLM (PLY)")
    p.add_argument("--views", required=True, help="views JSON (cameras and lights)")
    p.add_argument("--targets", nargs="+", help="artist target images, one per view")
    p.add_argument("--masks", nargs="+", help="mask/weight images, one per target")
    p.add_argument("--colors-only", action="store_true",
                   help="freeze positions (same as --positions frozen)")
    add_fit_options(p)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def build_priors(args):
    from optim import Priors

    return Priors(behind=args.behind, ridge=args.ridge, smooth=args.smooth)


def progress_bar(total, desc):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="step")

    def callback(p):
        bar.n = p.step
        bar.set_postfix(loss=f"{p.loss:.4g}", best=f"{p.best_loss:.4g}", solver=p.solver)
        bar.refresh()

    return bar, callback


def run_fit(args, scene, start, views, targets, weights, out, label="fit"):
    """Shared by `fit` and `generate`: build the problem, fit, write outputs.
    Returns the summary dict."""
    import time

    import optim
    import vlmfit
    from optim._outputs import write_loss_curve, write_summary, write_view_images
    from vlmfit import VlmfitError, render_view, save_vlm

    positions = "frozen" if getattr(args, "colors_only", False) else args.positions
    param = optim.Parameterisation(start, positions=positions)
    tviews = [optim.TrainingView(v.camera, v.lights, t, w, name=f"view {k}")
              for k, (v, t, w) in enumerate(zip(views, targets, weights))]
    prob = optim.FitProblem(scene, param, tviews, priors=build_priors(args),
                            pixels_per_view=args.pixels, relative=args.relative,
                            seed=args.seed, model=args.model)
    bar, callback = progress_bar(args.steps, label)
    fallback = None if args.fallback in ("none", "") else args.fallback
    if fallback is not None and fallback not in optim.SOLVERS:
        raise VlmfitError(f"--fallback must be one of {', '.join(optim.SOLVERS)} or none")
    save_vlm(start, os.path.join(out, "start.ply"))
    t0 = time.perf_counter()
    try:
        res = optim.fit(prob, solver=args.solver, max_steps=args.steps, tol=args.tol,
                        callback=callback, checkpoint_path=os.path.join(out, "checkpoint.npz"),
                        checkpoint_every=args.checkpoint_every, resume=args.resume,
                        fallback=fallback, learning_rate=args.learning_rate,
                        vlm_path=os.path.join(out, "vlm.ply"),
                        colors_linear=not args.no_linear and param.colors)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    rows = []
    for k, (v, t, w) in enumerate(zip(views, targets, weights)):
        s_img = render_view(scene, start, v.camera, v.lights, indirect_only=True,
                            model=args.model).indirect
        f_img = render_view(scene, res.vlm, v.camera, v.lights, indirect_only=True,
                            model=args.model).indirect
        write_view_images(out, k, t, s_img, f_img)
        m = None if w is None else (w.reshape(w.shape[0], w.shape[1], -1).max(-1) > 0)
        tt, ss, ff = (t, s_img, f_img) if m is None else (t[m], s_img[m], f_img[m])
        rows.append({"view": k, "start_rel_l2": optim.relative_l2(ss, tt),
                     "fit_rel_l2": optim.relative_l2(ff, tt),
                     "start_psnr": optim.psnr(ss, tt), "fit_psnr": optim.psnr(ff, tt)})
    write_loss_curve(os.path.join(out, "loss.png"), res.losses, res.times,
                                    title=f"{label}: {res.solvers[-1] if res.solvers else ''}")
    summary = {"command": label, "faces": res.vlm.num_faces, "positions": positions,
               "model": vlmfit.shading_model(args.model).to_dict(), "solver": args.solver,
               "fit": res.summary(), "fit_wall_s": wall, "views": rows, "losses": res.losses}
    write_summary(os.path.join(out, "summary.json"), summary)
    return summary, res


def run(args) -> int:
    from vlmfit import VlmfitError, load_views, load_vlm

    scene = load_scene_arg(args)
    out = ensure_dir(args.out)
    start = load_vlm(args.vlm).validate(args.vlm, len(scene.names))
    views = load_views(args.views)
    if args.masks and not args.targets:
        raise VlmfitError("--masks needs --targets")
    if args.targets:
        from vlmfit._targets import load_target

        if len(args.targets) != len(views):
            raise VlmfitError(f"--targets: {len(args.targets)} images for {len(views)} views")
        masks = args.masks or [None] * len(views)
        if len(masks) != len(views):
            raise VlmfitError(f"--masks: {len(masks)} images for {len(views)} targets")
        targets, weights = [], []
        for v, t, m in zip(views, args.targets, masks):
            img, w = load_target(t, v.camera, m)
            targets.append(img)
            weights.append(None if m is None else w)
    else:
        import optim

        print(f"rendering {len(views)} reference(s) at {args.spp} spp ...")
        targets, _ = optim.render_references(scene, views, spp=args.spp, seed=args.seed)
        weights = [None] * len(views)
    summary, res = run_fit(args, scene, start, views, targets, weights, out)
    worst = max(r["fit_rel_l2"] for r in summary["views"])
    worst0 = max(r["start_rel_l2"] for r in summary["views"])
    print(f"fit: {res.vlm.num_faces} faces, {res.status} ({res.message}); worst view "
          f"relative L2 {worst0:.3f} -> {worst:.3f} in {summary['fit_wall_s']:.1f} s "
          f"-> {out}/vlm.ply")
    return 0 if res.ok else 1
