"""`vlmfit generate`: make a VLM from a scene to a triangle budget and fit it."""

from __future__ import annotations

import os

from ._common import add_scene_argument, ensure_dir, load_scene_arg


def register(sub):
    from .fit import add_fit_options

    p = sub.add_parser(
        "generate", help="generate a VLM from a scene and fit it to references",
        description="Per object, reduce the visible scene mesh to a triangle budget "
                    "(quadric decimation, or refinement when the scene has fewer faces), "
                    "move it behind the surfaces, colour it by albedo, then fit it to "
                    "reference images of the training views. With --tolerance, search the "
                    "smallest budget whose held-out error is within it. Writes DIR/vlm.ply.")
    add_scene_argument(p)
    p.add_argument("--views", required=True, help="training views JSON")
    p.add_argument("--budget", type=int, required=True,
                   help="triangle budget (with --tolerance: the largest budget tried)")
    p.add_argument("--tolerance", type=float,
                   help="held-out relative L2 to reach; needs --heldout")
    p.add_argument("--heldout", help="held-out views JSON (evaluation, --tolerance)")
    p.add_argument("--offset", type=float, default=0.01, help="metres behind the surface")
    add_fit_options(p)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    import optim
    from optim._outputs import write_summary
    from vlmfit import VlmfitError, load_views, save_vlm

    from ._common import check_positive
    from .fit import run_fit

    check_positive("--budget", args.budget)
    scene = load_scene_arg(args)
    out = ensure_dir(args.out)
    views = load_views(args.views)
    held = load_views(args.heldout) if args.heldout else []
    print(f"rendering {len(views) + len(held)} reference(s) at {args.spp} spp ...")
    targets, _ = optim.render_references(scene, views, spp=args.spp, seed=args.seed)
    hrefs = optim.render_references(scene, held, spp=args.spp, seed=args.seed + 1000)[0] \
        if held else []
    budget = args.budget
    curve = None
    if args.tolerance is not None:
        if not held:
            raise VlmfitError("--tolerance needs --heldout views")
        budgets = [b for b in (8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512)
                   if b < args.budget] + [args.budget]
        positions = "frozen" if getattr(args, "colors_only", False) else args.positions

        def report(row):
            print(f"  budget {row['budget']:>4}: held-out worst relative L2 "
                  f"{row['start_rel_l2']:.3f} -> {row['heldout_rel_l2']:.3f} "
                  f"({row['fit_s']:.1f} s)")

        best, curve = optim.search_budget(
            scene, views, held, args.tolerance, budgets=budgets, targets=targets,
            heldout_refs=hrefs, callback=report, solver=args.solver, max_steps=args.steps,
            positions=positions, pixels_per_view=args.pixels, colors_linear=not args.no_linear,
            priors=optim.Priors(behind=args.behind, ridge=args.ridge, smooth=args.smooth),
            offset=args.offset, model=args.model)
        if best is None:
            print(f"no budget up to {args.budget} reached held-out relative L2 "
                  f"{args.tolerance}; fitting the largest")
        else:
            budget = best.vlm.num_faces
    start = optim.generate_vlm(scene, views, budget, offset=args.offset)
    summary, res = run_fit(args, scene, start, views, targets, [None] * len(views), out,
                           label="generate")
    summary["budget"] = budget
    if curve is not None:
        summary["budget_curve"] = curve
        summary["tolerance"] = args.tolerance
    if held:
        hs, _ = optim.evaluate_vlm(scene, start, held, hrefs, model=args.model)
        hf, _ = optim.evaluate_vlm(scene, res.vlm, held, hrefs, model=args.model)
        summary["heldout"] = [{"view": a["view"], "start_rel_l2": a["rel_l2"],
                               "fit_rel_l2": b["rel_l2"], "start_psnr": a["psnr"],
                               "fit_psnr": b["psnr"]} for a, b in zip(hs, hf)]
    write_summary(os.path.join(out, "summary.json"), summary)
    save_vlm(res.vlm, os.path.join(out, "vlm.ply"))
    msg = ""
    if held:
        h = summary["heldout"]
        msg = (f"; held-out worst relative L2 {max(r['start_rel_l2'] for r in h):.3f}"
               f" -> {max(r['fit_rel_l2'] for r in h):.3f}")
    print(f"generate: {res.vlm.num_faces} faces, {res.status}{msg} -> {out}/vlm.ply")
    return 0 if res.ok else 1
