"""`vlmfit demo`: the main job on the embedded Cornell box."""

from __future__ import annotations

import os


def register(sub):
    p = sub.add_parser("demo", help="render the Cornell box with its hand-made VLM",
                       description="Render the embedded Cornell box lit by its hand-made VLM: "
                                   "direct, indirect and combined images (EXR + PNG).")
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--size", type=int, default=256, help="image width and height in pixels")
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    import numpy as np

    from vlmfit import cornell_vlm, load_scene, render_view, save_vlm, write_exr, write_png

    from ._common import check_positive, ensure_dir

    check_positive("--size", args.size)
    out = ensure_dir(args.out)
    scene = load_scene("cornell", width=args.size, height=args.size)
    vlm = cornell_vlm(scene)
    t0 = time.perf_counter()
    res = render_view(scene, vlm, scene.camera)
    dt = time.perf_counter() - t0
    exposure = 1.0 / max(float(np.percentile(res.combined, 99)), 1e-12)
    for name in ("direct", "indirect", "combined"):
        img = getattr(res, name)
        write_exr(os.path.join(out, f"{name}.exr"), img)
        write_png(os.path.join(out, f"{name}.png"), img, exposure=exposure)
    save_vlm(vlm, os.path.join(out, "vlm.ply"))
    print(f"demo: Cornell box {args.size}x{args.size}, {vlm.num_faces}-face hand-made VLM, "
          f"rendered in {dt:.2f} s; mean direct {res.direct.mean():.4f}, indirect "
          f"{res.indirect.mean():.4f} W/m^2/sr -> {out}/")
    return 0
