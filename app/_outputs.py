"""Files a fit leaves in its output folder: the VLMs (PLY), per-view images (target,
start, fit, error: EXR + PNG with a shared exposure), the loss curve (PNG) and a JSON
summary. All writes are atomic (:func:`vlmfit.internal.atomic_path`)."""

from __future__ import annotations

import json
import os

import numpy as np

import vlmfit
from vlmfit.internal import atomic_path, atomic_write_text


def write_loss_curve(path: str, losses, times=None, title: str = "fit loss") -> str:
    """Loss (log scale) against step (and wall time on a second axis label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.semilogy(np.arange(len(losses)), np.maximum(np.asarray(losses, float), 1e-30), "-o",
                ms=2)
    ax.set_xlabel("step" if times is None else f"step ({times[-1]:.1f} s in all)")
    ax.set_ylabel("0.5 |r|^2")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
    return path


def write_view_images(out_dir: str, k: int, target, start, fitted) -> dict:
    """`target_k`, `start_k`, `fit_k` (EXR + PNG) and `error_k.png` (|fit - target|
    summed over channels, same exposure x 4). Returns the file names."""
    exposure = 1.0 / max(float(np.percentile(target, 99)), 1e-12)
    names = {}
    for name, img in (("target", target), ("start", start), ("fit", fitted)):
        base = os.path.join(out_dir, f"{name}_{k}")
        vlmfit.write_exr(base + ".exr", img)
        vlmfit.write_png(base + ".png", img, exposure=exposure)
        names[name] = base + ".png"
    err = np.abs(np.asarray(fitted) - np.asarray(target)).sum(-1, keepdims=True)
    err = np.repeat(err, 3, axis=-1)
    path = os.path.join(out_dir, f"error_{k}.png")
    vlmfit.write_png(path, err, exposure=4 * exposure / 3)
    names["error"] = path
    return names


def write_summary(path: str, summary: dict) -> str:
    def default(o):
        if isinstance(o, (np.floating, np.integer)):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        return str(o)

    atomic_write_text(path, json.dumps(summary, indent=2, default=default))
    return path
