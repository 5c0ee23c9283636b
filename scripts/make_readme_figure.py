"""Compose the README figure from a demo run: `python scripts/make_readme_figure.py out/demo`.

Row: path-traced target, generated start, fitted VLM, |fit - target| for the held-out
camera + light view, and the VLM wireframe from `vlmfit view --screenshot` if given.
"""

import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import vlmfit  # noqa: E402


def main(demo_dir, out_png, wire=None, view=2):
    summary = json.load(open(os.path.join(demo_dir, "summary.json")))
    held = summary["heldout"][view]
    tgt = vlmfit.read_image(os.path.join(demo_dir, f"target_{view}.exr"))
    start = vlmfit.read_image(os.path.join(demo_dir, f"start_{view}.exr"))
    fit = vlmfit.read_image(os.path.join(demo_dir, f"fit_{view}.exr"))
    exposure = 1.0 / max(float(abs(tgt).max()), 1e-12) * 2.0
    panels = [(vlmfit.tonemap(tgt, exposure), "path-traced target (1 bounce)"),
              (vlmfit.tonemap(start, exposure), f"start, {summary['faces']} faces: "
                                                f"{held['start_rel_l2']:.3f}"),
              (vlmfit.tonemap(fit, exposure), f"fitted: {held['fit_rel_l2']:.3f} rel. L2"),
              (vlmfit.tonemap(abs(fit - tgt), exposure * 2), "|fit - target| x2")]
    if wire:
        panels.append((vlmfit.read_image(wire), "VLM wireframe (GL viewer)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.6))
    for ax, (img, title) in zip(axes, panels):
        ax.imshow(img.clip(0, 1), interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"Cornell box, {held['view']} (not used for fitting)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "docs/images/demo.png",
         sys.argv[3] if len(sys.argv) > 3 else None)
