"""`vlmfit render`: render a view of a scene lit by a VLM (JAX or GL backend)."""

from __future__ import annotations

import os

from ._common import (
    add_model_argument,
    add_scene_argument,
    add_vlm_shadows_argument,
    load_scene_arg,
    load_views_arg,
    resolve_vlm_model,
)


def register(sub):
    p = sub.add_parser("render", help="render a scene with a VLM for one view",
                       description="Render direct + indirect light (or indirect only) for a "
                                   "view and write a linear EXR (and a tonemapped PNG beside it).")
    add_scene_argument(p)
    p.add_argument("--vlm", help="VLM file, .ply/.glb/.gltf (default: the hand-made Cornell VLM)")
    p.add_argument("--view", help="view JSON (default: the scene's camera and lights); "
                                  "a views file renders its first view")
    p.add_argument("--out", required=True, help="output EXR path")
    p.add_argument("--indirect-only", action="store_true", help="write only the VLM's light")
    p.add_argument("--backend", choices=("jax", "gl"), default="jax")
    add_model_argument(p, recorded="the --vlm file")
    p.add_argument("--no-shadows", action="store_true", help="skip shadow rays")
    p.add_argument("--gl-phase1", action="store_true",
                   help="gl backend: compute phase 1 on the GPU with shadow maps (not for "
                        "--model real, whose per-face sample orders it lacks; default: "
                        "upload the JAX model's, as the jax backend computes it)")
    add_vlm_shadows_argument(p)
    p.add_argument("--supersample", type=int, default=1, help="k for k x k samples per pixel")
    p.add_argument("--grid", type=int, nargs=3, metavar=("NX", "NY", "NZ"),
                   help="use a candidate grid of this resolution")
    p.add_argument("--capacity", type=int, default=32, help="grid candidates per cell")
    p.add_argument("--range", type=float, default=4.0, help="grid active-hemisphere range")
    p.set_defaults(func=run)


def run(args) -> int:
    from vlmfit import (
        VlmfitError,
        cornell_vlm,
        load_vlm,
        render_blocks,
        write_exr,
        write_png,
    )

    scene = load_scene_arg(args)
    view = load_views_arg(args.view, scene)[0]
    if args.vlm:
        vlm = load_vlm(args.vlm).validate(args.vlm, len(scene.names))
    elif scene.source.startswith("cornell"):
        vlm = cornell_vlm(scene)
    else:
        raise VlmfitError("--vlm is required for scenes other than the Cornell box")
    if not args.out.lower().endswith(".exr"):
        raise VlmfitError(f"--out must be an .exr path, got {args.out}")
    model = resolve_vlm_model("render", args.model, vlm, args.vlm, "shadowed")
    if args.backend == "jax":  # a render too large to cut into blocks: refused before work
        render_blocks(vlm, view.camera, model, capacity=args.capacity if args.grid else None,
                      supersample=args.supersample)
    grid = None
    if args.grid:
        from vlmfit import build_grid

        from ._progress import progress_bar

        # receivers on the outermost walls, a rounding error outside scene.bounds, still
        # get the edge cells (Grid.cell_index's BOUNDS_TOL)
        with progress_bar("grid build", "step") as progress:
            grid = build_grid(vlm, resolution=tuple(args.grid), capacity=args.capacity,
                              range=args.range, bounds=scene.bounds, progress=progress)
    from render import render_image

    img, dt = render_image(scene, vlm, view, backend=args.backend, model=model, grid=grid,
                           indirect_only=args.indirect_only, shadows=not args.no_shadows,
                           supersample=args.supersample, gl_phase1=args.gl_phase1,
                           vlm_shadow_method=args.vlm_shadows)
    write_exr(args.out, img)
    png = os.path.splitext(args.out)[0] + ".png"
    write_png(png, img)
    print(f"rendered {img.shape[1]}x{img.shape[0]} ({args.backend}, {model.name} model, "
          f"{vlm.num_faces} VLM faces) "
          f"in {dt:.2f} s -> {args.out}, {png}")
    return 0
