"""Images for painting: an indirect image exported for an image editor, and the painted
file linearised back into a fit target.

A linear image `x` (W/m^2/sr, `>= 0`) is exported as an 8-bit sRGB PNG of

    y = x e / (1 + x e)           (Reinhard: every x >= 0 fits, nothing clips)

with the view's `exposure` `e` (so that the image's 90th percentile maps to `y = 0.5`),
limited to `Y_MAX` so that no unpainted pixel is pure white. A painted PNG is read back
with the inverse, `x = y / ((1 - y) e)` (`y` the sRGB-decoded value, limited to `Y_MAX`:
white paint is the brightest exported value). The two are exact inverses, so a PNG
written by :func:`export_paint_images` and linearised by :func:`paint_decode` encodes to
the same bytes again; unpainted pixels come back to within the 8-bit step.

The exposures are recorded in `PAINT_FILE` (`paint.json`) beside the images:
`{"tonemap": "reinhard-srgb8", "views": [{"png": ..., "exr": ..., "exposure": e}, ...]}`
(the EXR is the same image, linear, for editors that paint HDR).
"""

from __future__ import annotations

import json
import os

import numpy as np

from vlmfit._atomic import atomic_write_text
from vlmfit._errors import VlmfitError
from vlmfit._reference.images import linear_to_srgb, srgb_to_linear, write_exr, write_png

PAINT_FILE = "paint.json"
TONEMAP = "reinhard-srgb8"
Y_MAX = float(srgb_to_linear(np.float32(254.0 / 255.0)))  # the brightest exported value


def paint_exposure(img) -> float:
    """The exposure `e` that maps the 90th percentile of `img`'s non-zero values to
    `y = 0.5` (1 for a black image)."""
    a = np.asarray(img, np.float64)[..., :3]
    nz = a[a > 0]
    ref = float(np.percentile(nz, 90.0)) if nz.size else 0.0
    return 1.0 / ref if ref > 0 else 1.0


def paint_encode(img, exposure: float) -> np.ndarray:
    """Linear `(H, W, 3)` to the exported 8-bit sRGB values `(H, W, 3)` uint8."""
    _check_exposure(exposure)
    x = np.maximum(np.asarray(img, np.float64), 0.0) * exposure
    y = np.minimum(x / (1.0 + x), Y_MAX)
    return np.round(linear_to_srgb(y) * 255.0).astype(np.uint8)


def paint_decode(srgb_linear, exposure: float) -> np.ndarray:
    """The linear image of a painted file: `srgb_linear (H, W, 3)` are its sRGB-decoded
    values in [0, 1] (what :func:`vlmfit.read_image` returns for a PNG); float32."""
    _check_exposure(exposure)
    y = np.clip(np.asarray(srgb_linear, np.float64), 0.0, Y_MAX)
    return (y / ((1.0 - y) * exposure)).astype(np.float32)


def _check_exposure(exposure):
    if not (np.isfinite(exposure) and exposure > 0):
        raise VlmfitError(f"paint exposure must be finite and > 0, got {exposure}")


def export_paint_images(images, out_dir: str, prefix: str = "paint") -> str:
    """Write one PNG (to paint) and one EXR (linear) per image `(H, W, 3)` into `out_dir`
    (`{prefix}_{k}.png/.exr`), and `paint.json` with their exposures. Atomic writes.
    Returns the path of `paint.json`."""
    os.makedirs(out_dir, exist_ok=True)
    rows = []
    for k, img in enumerate(images):
        img = np.asarray(img, np.float32)
        e = paint_exposure(img)
        png, exr = f"{prefix}_{k}.png", f"{prefix}_{k}.exr"
        write_png(os.path.join(out_dir, png), paint_encode(img, e).astype(np.float32) / 255.0,
                  linear=False)
        write_exr(os.path.join(out_dir, exr), img)
        rows.append({"view": k, "png": png, "exr": exr, "exposure": e})
    path = os.path.join(out_dir, PAINT_FILE)
    atomic_write_text(path, json.dumps({"tonemap": TONEMAP, "views": rows}, indent=1) + "\n")
    return path


def load_paint_exposures(path: str) -> list[float]:
    """The per-view exposures recorded in a `paint.json` (view order)."""
    try:
        with open(path) as fh:
            doc = json.load(fh)
        if doc.get("tonemap") != TONEMAP:
            raise VlmfitError(f"{path}: unknown tonemap {doc.get('tonemap')!r} "
                              f"(expected {TONEMAP!r})")
        out = [float(r["exposure"]) for r in doc["views"]]
    except OSError as exc:
        raise VlmfitError(f"cannot read {path}: {exc.strerror}") from exc
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise VlmfitError(f"{path}: malformed paint file ({type(exc).__name__}: {exc})") \
            from exc
    for e in out:
        _check_exposure(e)
    return out
