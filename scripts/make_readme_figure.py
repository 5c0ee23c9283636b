"""Compose the README figure from a demo run:
`python scripts/make_readme_figure.py out/demo [docs/images/demo.png] [wire.png]`.

Row: path-traced target, generated start, fitted VLM, |fit - target| for the held-out
camera + light view (at the fit's resolution, shown enlarged), the fitted VLM in the GL
preview at `preview_size` pixels (shadowed model, the VLM's light only, as the fit
images; phase 1 on the GPU), and the VLM wireframe from `vlmfit view --screenshot` if
given. Each panel is `panel_px` pixels wide in the saved PNG.
"""

import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import vlmfit  # noqa: E402


def gl_preview(demo_dir, view, size):
    """The fitted VLM (`demo_dir/vlm.ply`) on the Cornell box from held-out view `view`,
    rendered by the GL preview at `size` pixels wide: `(H, W, 3)` linear radiance, the
    VLM's light only (as the fit images)."""
    from render import render_frame

    held = vlmfit.load_views(os.path.join(demo_dir, "heldout_views.json"))[view]
    cam = held.camera
    height = max(1, round(size * cam.height / cam.width))
    cam = vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, size, height)
    scene = vlmfit.load_scene("cornell", width=size, height=height)
    vlm = vlmfit.load_vlm(os.path.join(demo_dir, "vlm.ply")).validate("vlm.ply",
                                                                      len(scene.names))
    return render_frame(scene, vlm, cam, held.lights, indirect_only=True, model="shadowed")


def main(demo_dir, out_png, wire=None, view=2, preview_size=512, panel_px=512):
    with open(os.path.join(demo_dir, "summary.json")) as fh:
        summary = json.load(fh)
    held = summary["heldout"][view]
    tgt = vlmfit.read_image(os.path.join(demo_dir, f"target_{view}.exr"))
    start = vlmfit.read_image(os.path.join(demo_dir, f"start_{view}.exr"))
    fit = vlmfit.read_image(os.path.join(demo_dir, f"fit_{view}.exr"))
    exposure = 1.0 / max(float(abs(tgt).max()), 1e-12) * 2.0
    px = tgt.shape[1]
    preview = gl_preview(demo_dir, view, preview_size)
    panels = [(vlmfit.tonemap(tgt, exposure), f"path-traced target (1 bounce), {px} px"),
              (vlmfit.tonemap(start, exposure), f"start, {summary['faces']} faces: "
                                                f"{held['start_rel_l2']:.3f}"),
              (vlmfit.tonemap(fit, exposure), f"fitted: {held['fit_rel_l2']:.3f} rel. L2"),
              (vlmfit.tonemap(abs(fit - tgt), exposure * 2), "|fit - target| x2"),
              (vlmfit.tonemap(preview, exposure),
               f"fitted VLM, GL preview at {preview.shape[1]} px")]
    if wire:
        panels.append((vlmfit.read_image(wire), "VLM wireframe (GL viewer)"))
    inch = 3.2
    fig, axes = plt.subplots(1, len(panels), figsize=(inch * len(panels), inch * 1.15))
    for ax, (img, title) in zip(axes, panels):
        ax.imshow(img.clip(0, 1), interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"Cornell box, {held['view']} (not used for fitting)", fontsize=10)
    fig.tight_layout()
    with vlmfit.internal.atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=panel_px / (0.9 * inch))  # axes are ~0.9 of a panel
    plt.close(fig)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "docs/images/demo.png",
         sys.argv[3] if len(sys.argv) > 3 else None)
