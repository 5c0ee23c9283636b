"""`vlmfit evaluate`: a VLM's error per view against the project's reference
(:func:`app.run_evaluate`)."""

from __future__ import annotations

from ._common import add_model_argument, add_scene_argument, load_scene_arg, resolve_vlm_model


def register(sub):
    p = sub.add_parser("evaluate", help="relative L2 and PSNR of a VLM per view",
                       description="Render the reference (vlmfit.render_reference) and the "
                                   "VLM's indirect light for each view and print relative "
                                   "L2 and PSNR per view.")
    add_scene_argument(p)
    p.add_argument("--vlm", required=True, help="VLM (PLY)")
    p.add_argument("--views", required=True, help="views JSON (cameras and lights)")
    p.add_argument("--spp", type=int, default=1024, help="reference samples per pixel")
    p.add_argument("--seed", type=int, default=1000, help="reference seed")
    p.add_argument("--json", help="also write the rows to this JSON file")
    add_model_argument(p, recorded="the --vlm file", by_scene=True)
    p.set_defaults(func=run)


def run(args) -> int:
    import app
    import optim
    from vlmfit import load_views, load_vlm

    scene = load_scene_arg(args)
    vlm = load_vlm(args.vlm).validate(args.vlm, len(scene.names))
    model = resolve_vlm_model("evaluate", args.model, vlm, args.vlm,
                              optim.model_for_scene(scene.num_triangles))
    views = load_views(args.views)
    rows = app.run_evaluate(scene, vlm, views, spp=args.spp, seed=args.seed,
                              model=model, json_path=args.json, source=args.vlm)
    print(f"{'view':>4} {'rel_L2':>8} {'PSNR_dB':>8} {'ref_noise':>9}")
    for r in rows:
        print(f"{r['view']:>4} {r['rel_l2']:>8.4f} {r['psnr']:>8.2f} {r['noise_floor']:>9.4f}")
    return 0
