"""`vlmfit reference`: a one-bounce diffuse path-traced reference (a fitting target).

The work is :func:`vlmfit.render_reference`; :func:`vlmfit.write_reference` writes its
files."""

from __future__ import annotations

from ._common import add_scene_argument, load_scene_arg, load_views_arg


def register(sub):
    p = sub.add_parser(
        "reference", help="path-trace one bounce of diffuse indirect light for a view",
        description="Monte Carlo reference of the light that bounced once off a scene "
                    "surface (cosine-weighted hemisphere rays, shadow rays at the hits, full "
                    "visibility). Writes a linear EXR and a tonemapped PNG beside it.")
    add_scene_argument(p)
    p.add_argument("--view", help="view JSON (default: the scene's camera and lights)")
    p.add_argument("--view-index", type=int, default=0,
                   help="which view of a views file (default: 0)")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"),
                   help="image size when no --view is given (default: 256 256)")
    p.add_argument("--spp", type=int, default=256,
                   help="hemisphere samples per pixel (default: 256)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--supersample", type=int, default=1,
                   help="k for k x k jittered G-buffer samples per pixel (default: 1, centres)")
    p.add_argument("--sampler", choices=("lattice", "random"), default="lattice")
    p.add_argument("--replicates", type=int, default=4,
                   help="independently shifted lattices per sample, for the error estimate")
    p.add_argument("--threads", type=int, help="worker threads (default: all CPUs)")
    p.add_argument("--out", required=True, help="output EXR path of the indirect image")
    p.add_argument("--direct-out", help="also write the direct image (EXR + PNG)")
    p.add_argument("--stderr-out", help="also write the per-pixel standard error (EXR)")
    p.add_argument("--gbuffer-out", metavar="DIR",
                   help="also write the G-buffer (position, normal, albedo, ids, coverage EXRs)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from vlmfit import VlmfitError, render_reference, write_reference
    from vlmfit.internal import check_reference_paths, relative_mc_error

    from ._common import check_positive
    from ._progress import progress_bar

    if args.spp is None or args.spp < 1:
        raise VlmfitError(f"--spp must be at least 1, got {args.spp}")
    check_positive("--supersample", args.supersample)
    check_positive("--replicates", args.replicates)
    if args.threads is not None:
        check_positive("--threads", args.threads)
    check_reference_paths(args.out, args.direct_out, args.stderr_out)
    width, height = args.size if args.size else (256, 256)
    check_positive("--size", min(width, height))
    scene = load_scene_arg(args, width=width, height=height)
    views = load_views_arg(args.view, scene)
    if not 0 <= args.view_index < len(views):
        raise VlmfitError(f"--view-index {args.view_index} is out of range: "
                          f"{args.view} has {len(views)} view(s)")
    view = views[args.view_index]

    with progress_bar("reference", "ray", args.quiet, unit_scale=True) as progress:
        res = render_reference(scene, view.camera, view.lights, spp=args.spp, seed=args.seed,
                               progress=progress, supersample=args.supersample,
                               sampler=args.sampler, replicates=args.replicates,
                               threads=args.threads)
    written = write_reference(res, args.out, args.direct_out, args.stderr_out,
                              args.gbuffer_out)
    h, w = res.indirect.shape[:2]
    print(f"reference {w}x{h}, {res.spp} spp, seed {args.seed}: {res.rays / 1e6:.1f} M rays "
          f"in {res.seconds:.2f} s ({res.rays_per_second / 1e6:.2f} M rays/s); mean indirect "
          f"{res.indirect.mean():.4g}, direct {res.direct.mean():.4g} W/m^2/sr; "
          f"relative MC error {relative_mc_error(res):.2%} -> {', '.join(written)}")
    return 0
