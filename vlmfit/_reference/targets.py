"""Artist targets: indirect-lighting images made elsewhere, for a view's camera.

A target is a linear RGB image of exactly the camera's size: an EXR (or another float
format) taken as it is, or an 8/16-bit PNG/TIFF/JPEG taken as sRGB and linearised. An
alpha channel is ignored. An optional weight image of the same size says how much each
pixel counts (0 = ignore it): a one-channel image, or the mean of the colour channels
of an RGB(A) one; its values are used as stored (a PNG's 255 is weight 1, no sRGB
decoding). A PNG painted over an image of :func:`vlmfit.export_paint_images` is
linearised with the exposure recorded for it (`exposure`, :mod:`vlmfit._vlm.paint`) instead
of as plain sRGB. Every problem is one :class:`VlmfitError` naming the file.
"""

from __future__ import annotations

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._reference.images import read_image
from vlmfit._vlm.paint import paint_decode


def _check_size(path, img, camera, what):
    h, w = img.shape[:2]
    if (h, w) != (camera.height, camera.width):
        raise VlmfitError(f"{what} {path} is {w}x{h} pixels but the view's camera is "
                          f"{camera.width}x{camera.height}")


def _is_float_file(path: str) -> bool:
    import os

    return os.path.splitext(path)[1].lower() in (".exr", ".hdr", ".pfm")


def load_weight(path: str, camera) -> np.ndarray:
    """A weight/mask image as `(H, W)` float32 >= 0 (0 = ignore the pixel)."""
    raw = read_image(path, channels=None, linear=True)
    _check_size(path, raw, camera, "weight image")
    c = raw.shape[2]
    weight = raw[:, :, 0] if c <= 2 else raw[:, :, :3].mean(axis=2)
    if np.any(weight < 0):
        n = int((weight < 0).sum())
        raise VlmfitError(f"weight image {path} has {n} negative pixels (weights must be >= 0)")
    if not np.any(weight > 0):
        raise VlmfitError(f"weight image {path} is zero everywhere: it would ignore every "
                          f"pixel")
    return np.ascontiguousarray(weight, np.float32)


def load_target(path: str, camera, mask_path: str | None = None,
                exposure: float | None = None):
    """Read an artist target for a view.

    **Arguments:**

    - `path`: the target image (EXR, or PNG linearised from sRGB), RGB or RGBA.
    - `camera`: the view's :class:`Camera`; the image must have its width and height.
    - `mask_path`: optional weight/mask image of the same size (0 = ignore the pixel).
    - `exposure`: for a painted 8/16-bit image, the exposure it was exported with
      (`paint.json`): it is linearised with the inverse of the export's tonemap. A float
      image (EXR) is linear and taken as it is.

    **Returns:** `(image (H, W, 3) float32 linear RGB, weight (H, W) float32)`; the weight
    is all ones without a mask.

    **Raises:** :class:`VlmfitError` for a missing or unreadable file, fewer than three
    channels, a size other than the camera's, NaN/infinite or negative pixels, negative
    weights or an all-zero mask.
    """
    img = read_image(path, channels=None)
    c = img.shape[2]
    if c < 3:
        raise VlmfitError(f"target {path} has {c} channel{'s' if c > 1 else ''}; a target "
                          f"needs R, G and B")
    img = img[:, :, :3]
    if exposure is not None and not _is_float_file(path):
        img = paint_decode(img, exposure)
    _check_size(path, img, camera, "target")
    if np.any(img < 0):
        n = int((img < 0).any(axis=2).sum())
        raise VlmfitError(f"target {path} has {n} pixels with negative values (light is "
                          f"non-negative)")
    if mask_path is None:
        weight = np.ones(img.shape[:2], np.float32)
    else:
        weight = load_weight(mask_path, camera)
    return np.ascontiguousarray(img, np.float32), weight
