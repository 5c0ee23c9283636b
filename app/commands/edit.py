"""`vlmfit edit`: an artist's per-object bounce controls on a VLM file, and images to
paint over (:func:`vlmfit.edit_objects`, :func:`vlmfit.export_paint_images`).

`--object` names one or more objects (scene names or ids; the VLM file's own names
first, else the scene's); their faces' light colours are multiplied by `--gain` and
`--tint R G B`, which scales exactly their share of the indirect light (colours enter
the image linearly). `--export DIR --views views.json` writes, per view, the VLM's
indirect image as a PNG to paint over (and an EXR), with `DIR/paint.json` recording
each exposure; `vlmfit fit --targets painted.png ... --paint DIR/paint.json` linearises
the painted PNGs back exactly.
"""

from __future__ import annotations

from ._common import add_model_argument, add_scene_argument, load_scene_arg, resolve_vlm_model


def register(sub):
    p = sub.add_parser(
        "edit", help="per-object bounce gain and tint of a VLM; images to paint over",
        description="Scale the bounce light of some objects of a VLM (gain, RGB tint) and "
                    "write the edited VLM; or export per-view indirect images (PNG + EXR, "
                    "paint.json with the exposures) to paint fit targets over.")
    add_scene_argument(p)
    p.add_argument("--vlm", required=True, help="VLM file (.ply/.glb/.gltf)")
    p.add_argument("--object", nargs="+", metavar="NAME", dest="objects",
                   help="objects to edit: scene names (e.g. red_wall) or ids")
    p.add_argument("--gain", type=float, default=1.0, help="bounce gain (default 1)")
    p.add_argument("--tint", type=float, nargs=3, default=(1.0, 1.0, 1.0),
                   metavar=("R", "G", "B"), help="bounce tint, linear RGB (default 1 1 1)")
    p.add_argument("--out", help="the edited VLM (.ply/.glb/.gltf; may be --vlm itself)")
    p.add_argument("--views", help="views JSON for --export (default: the scene's view)")
    p.add_argument("--export", metavar="DIR",
                   help="write the (edited) VLM's indirect image per view to paint over: "
                        "DIR/paint_K.png, DIR/paint_K.exr and DIR/paint.json")
    add_model_argument(p, recorded="the --vlm file")
    p.set_defaults(func=run)


def run(args) -> int:
    from vlmfit import (
        VlmfitError,
        edit_objects,
        export_paint_images,
        load_vlm,
        render_view,
        save_vlm,
    )

    from ._common import load_views_arg

    if not args.out and not args.export:
        raise VlmfitError("nothing to do: give --out (the edited VLM) and/or --export DIR")
    vlm = load_vlm(args.vlm)
    scene = None
    if args.export or not vlm.names:
        scene = load_scene_arg(args)
        vlm.validate(args.vlm, len(scene.names))
    if args.objects:
        names = scene.names if scene is not None else None
        vlm = edit_objects(vlm, args.objects, args.gain, args.tint, names=names)
        print(f"edit: {', '.join(args.objects)}: gain {args.gain:g}, tint "
              f"{' '.join(f'{t:g}' for t in args.tint)}")
    elif args.gain != 1.0 or tuple(args.tint) != (1.0, 1.0, 1.0):
        raise VlmfitError("--gain / --tint need --object")
    # the edited file records the model the edit was made (and exported) under
    vlm = vlm.with_model(resolve_vlm_model("edit", args.model, vlm, args.vlm, "shadowed"))
    if args.out:
        save_vlm(vlm, args.out)
        print(f"wrote {args.out} ({vlm.num_faces} faces)")
    if args.export:
        views = load_views_arg(args.views, scene)
        images = [render_view(scene, vlm, v.camera, v.lights, indirect_only=True,
                              model=vlm.model).indirect for v in views]
        path = export_paint_images(images, args.export)
        print(f"wrote {len(images)} image(s) to paint over and {path}")
    return 0
