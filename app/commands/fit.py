"""`vlmfit fit`: fit an existing VLM to references or artist targets for given views.

The work is :func:`app.fit_to_folder` (fit, render, metrics, the output folder).
`--objects` frees only those objects' VLM faces (an artist's edit of some objects: the
rest of the VLM stays exactly where it was); `--paint paint.json` linearises PNG targets
painted over `vlmfit edit --export` images with their recorded exposures."""

from __future__ import annotations

from ._common import (
    add_distributed_argument,
    add_model_argument,
    add_scene_argument,
    ensure_dir,
    load_scene_arg,
    resolve_vlm_model,
    start_distributed,
)

# `optim.SOLVERS`, written out so that `vlmfit --help` does not import optim (and JAX);
# tests/test_cli.py checks that the two agree
SOLVERS = ("lm", "gn", "gn-cg", "bfgs", "lbfgs", "adam")


def add_solver_argument(p, default="bfgs"):
    p.add_argument("--solver", default=default, choices=SOLVERS,
                   help=f"optimiser (default {default}; lm = Levenberg-Marquardt)")


def add_fit_options(p, recorded: str | None = "the start VLM file", by_scene: bool = False):
    """The fit's options; `--model` defaults to the model `recorded` names, or with
    `by_scene` to the pipeline's choice for the scene's size (see
    :func:`add_model_argument`), else `shadowed`."""
    add_solver_argument(p)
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
    p.add_argument("--ridge", type=float, default=None,
                   help="pull towards start colours (default 0.01; 0 with fit --objects, "
                        "whose edit must move those objects' colours away from the start)")
    p.add_argument("--smooth", type=float, default=0.0, help="neighbour colour smoothness")
    p.add_argument("--behind", type=float, default=1.0, help="stay-behind-surface weight")
    p.add_argument("--spp", type=int, default=256, help="reference samples per pixel")
    p.add_argument("--learning-rate", type=float, default=0.01, help="Adam step size")
    p.add_argument("--fallback", default="adam", help="solver after a failure ('none': stop)")
    p.add_argument("--checkpoint-every", type=int, default=10, help="steps between checkpoints")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.npz")
    p.add_argument("--seed", type=int, default=0, help="pixel subset and reference seed")
    add_model_argument(p, recorded=recorded, by_scene=by_scene)
    add_distributed_argument(p)


def fit_settings(args):
    """The :class:`optim.FitSettings` of the options :func:`add_fit_options` adds (the
    priors built from `--behind`, `--ridge`, `--smooth`)."""
    import optim

    positions = "frozen" if getattr(args, "colors_only", False) else args.positions
    ridge = args.ridge
    if ridge is None:
        ridge = 0.0 if getattr(args, "objects", None) else 1e-2
    return optim.FitSettings(
        solver=args.solver, steps=args.steps, tol=args.tol, positions=positions,
        pixels=args.pixels, relative=args.relative, colors_linear=not args.no_linear,
        priors=optim.Priors(behind=args.behind, ridge=ridge, smooth=args.smooth),
        spp=args.spp, learning_rate=args.learning_rate,
        fallback=None if args.fallback in ("none", "") else args.fallback,
        checkpoint_every=args.checkpoint_every, resume=args.resume, seed=args.seed,
        model=args.model, distributed=getattr(args, "distributed", False))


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
    p.add_argument("--objects", nargs="+", metavar="NAME",
                   help="fit only these objects' VLM faces (scene names or ids); every "
                        "other face stays exactly as it is")
    p.add_argument("--paint", metavar="PAINT_JSON",
                   help="the paint.json of `vlmfit edit --export`: PNG targets painted over "
                        "its images are linearised with the exposures it records")
    add_fit_options(p)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    start_distributed(args)  # before any JAX work (importing optim is some)
    import dataclasses

    import numpy as np

    import app
    import optim
    from vlmfit import VlmfitError, load_paint_exposures, load_views, load_vlm, object_ids

    scene = load_scene_arg(args)
    start = load_vlm(args.vlm).validate(args.vlm, len(scene.names))
    args.model = resolve_vlm_model("fit", args.model, start, args.vlm, "shadowed")
    settings = fit_settings(args)
    if not start.names:
        start = start.with_names(scene.names)  # so the fitted file names its objects
    if args.objects:
        ids = object_ids(start, args.objects, scene.names)
        settings = dataclasses.replace(settings, free_objects=ids)
        print(f"fit: only {', '.join(map(str, args.objects))} (ids {list(ids)}, "
              f"{int(np.isin(np.asarray(start.ids), ids).sum())} of {start.num_faces} faces)")
    views = load_views(args.views)
    if args.paint and not args.targets:
        raise VlmfitError("--paint needs --targets (the painted images)")
    out = ensure_dir(args.out)
    if args.paint:
        exposures = load_paint_exposures(args.paint)
        if len(exposures) != len(views):
            raise VlmfitError(f"--paint: {args.paint} records {len(exposures)} views, the "
                              f"views file has {len(views)}")
        images, weights = optim.load_targets(views, args.targets, args.masks,
                                             exposures=exposures)
        summary, res = app.run_fit(scene, start, views, images, weights, out, settings)
    else:
        summary, res = app.fit_to_folder(scene, start, views, out, settings,
                                           targets=args.targets, masks=args.masks)
    worst = max(r["fit_rel_l2"] for r in summary["views"])
    worst0 = max(r["start_rel_l2"] for r in summary["views"])
    print(f"fit: {res.vlm.num_faces} faces, {res.status} ({res.message}); worst view "
          f"relative L2 {worst0:.3f} -> {worst:.3f} in {summary['fit_wall_s']:.1f} s "
          f"-> {out}/vlm.ply")
    return 0 if res.ok else 1
