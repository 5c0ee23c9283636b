"""`vlmfit generate`: make a VLM from a scene to a triangle budget and fit it.

The work is :func:`app.run_generate` (references, the budget search, generation, the
fit and the output folder)."""

from __future__ import annotations

from ._common import add_scene_argument, ensure_dir, load_scene_arg, start_distributed


def resolve_model(args, scene) -> None:
    """Set `args.model` to :func:`optim.model_for_scene` of `scene` where it was not
    given."""
    if args.model is None:
        import optim

        args.model = optim.model_for_scene(scene.num_triangles).name


def register(sub):
    from .fit import add_fit_options

    p = sub.add_parser(
        "generate", help="generate a VLM from a scene and fit it to references",
        description="Reduce the visible scene mesh to exactly the triangle budget (its "
                    "faces split into cells of at most 1 m, clustered where the radiance "
                    "under the training lights and their pairwise midpoints varies, one "
                    "face per cluster; refinement when the scene has fewer faces), move "
                    "it behind the "
                    "surfaces, colour it by albedo, then fit it to "
                    "reference images of the training views. With --tolerance, search the "
                    "smallest budget whose held-out error is within it. Writes DIR/vlm.ply.")
    add_scene_argument(p)
    p.add_argument("--views", required=True, help="training views JSON")
    p.add_argument("--budget", type=int, required=True,
                   help="triangle budget, any N >= 1: the VLM has exactly N faces (with "
                        "--tolerance: the largest budget tried)")
    p.add_argument("--tolerance", type=float,
                   help="held-out relative L2 to reach; needs --heldout")
    p.add_argument("--heldout", help="held-out views JSON (evaluation, --tolerance)")
    p.add_argument("--heldout-spp", type=int, default=None,
                   help="samples per pixel of the held-out references (default: the "
                        "larger of --spp and 1024)")
    p.add_argument("--offset", type=float, default=0.01, help="metres behind the surface")
    add_fit_options(p, recorded=None, by_scene=True)
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run)


def run(args) -> int:
    start_distributed(args)  # before any JAX work (importing optim is some)
    import app
    import optim
    from vlmfit import load_views

    from ._common import check_positive
    from .fit import fit_settings

    check_positive("--budget", args.budget)
    scene = load_scene_arg(args)
    resolve_model(args, scene)
    settings = fit_settings(args)
    views = load_views(args.views)
    held = load_views(args.heldout) if args.heldout else []
    # before the references are rendered: no lights, a camera that sees nothing
    optim.check_views(scene, views)
    if held:
        optim.check_views(scene, held, label="held-out view")
    out = ensure_dir(args.out)
    summary, res = app.run_generate(scene, views, args.budget, out, settings, heldout=held,
                                      tolerance=args.tolerance, offset=args.offset,
                                      heldout_spp=args.heldout_spp)
    msg = ""
    if held:
        h = summary["heldout"]
        msg = (f"; held-out worst relative L2 {max(r['start_rel_l2'] for r in h):.3f}"
               f" -> {max(r['fit_rel_l2'] for r in h):.3f}")
    print(f"generate: {res.vlm.num_faces} faces, {res.status}{msg} -> {out}/vlm.ply")
    return 0 if res.ok else 1
