"""Image files through OpenImageIO: linear float EXR, tonemapped sRGB PNG.

OpenImageIO reports failures by return value; every call that can fail is checked
here and turned into one :class:`VlmfitError`. Writes are atomic.
"""

from __future__ import annotations

import os

import numpy as np

from vlmfit._atomic import atomic_path
from vlmfit._errors import VlmfitError


def _oiio():
    import OpenImageIO as oiio

    return oiio


def _as_hwc(img) -> np.ndarray:
    a = np.asarray(img, np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise VlmfitError(f"an image must be (H, W), (H, W, 1), (H, W, 3) or (H, W, 4); "
                          f"got {a.shape}")
    return np.ascontiguousarray(a)


def _oiio_error(obj=None) -> str:
    """The pending OpenImageIO error message (object's, else global), or a fallback."""
    msg = ""
    try:
        msg = obj.geterror() if obj is not None else ""
        msg = msg or _oiio().geterror()
    except Exception:  # noqa: BLE001 - error reporting must not fail
        pass
    return " ".join(str(msg).split()) or "unknown OpenImageIO error"


def _write(path: str, data: np.ndarray, fmt, extra=None):
    """Write `data (H, W, C)` to `path` through a temporary file beside it.

    Every OpenImageIO call is checked; any failure (also an OS error creating the folder
    or the temporary file, or renaming it) raises :class:`VlmfitError`, removes the
    temporary file and leaves an existing `path` as it was."""
    oiio = _oiio()
    h, w, c = data.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    for key, value in (extra or {}).items():
        spec.attribute(key, value)
    if os.path.isdir(path):
        raise VlmfitError(f"cannot write {path}: it is a directory")
    try:
        with atomic_path(path) as tmp:
            out = oiio.ImageOutput.create(tmp)
            if out is None:
                raise VlmfitError(f"cannot write {path}: {_oiio_error()}")
            opened = False
            try:
                if not out.open(tmp, spec):
                    raise VlmfitError(f"cannot write {path}: {_oiio_error(out)}")
                opened = True
                if not out.write_image(data):
                    raise VlmfitError(f"cannot write {path}: {_oiio_error(out)}")
            except BaseException:
                if opened:
                    out.close()
                raise
            if not out.close():
                raise VlmfitError(f"cannot write {path}: {_oiio_error(out)}")
    except OSError as exc:
        raise VlmfitError(f"cannot write {path}: {exc.strerror or exc}") from exc


def write_exr(path: str, img) -> str:
    """Write a linear float32 EXR (RGB, RGBA or one channel), atomically."""
    data = _as_hwc(img)
    if not np.all(np.isfinite(data)):
        raise VlmfitError(f"refusing to write {path}: the image has non-finite pixels")
    _write(path, data, _oiio().FLOAT, {"compression": "zip"})
    return path


def linear_to_srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_to_linear(x):
    x = np.asarray(x, np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def tonemap(img, exposure: float | None = None) -> np.ndarray:
    """Linear HDR `(H, W, C)` to display sRGB in [0, 1]: scale by `exposure` (default: so
    that the 99th percentile maps to 1), clip, sRGB-encode."""
    a = _as_hwc(img)
    if exposure is None:
        ref = float(np.percentile(a[..., :3], 99.0)) if a.size else 1.0
        exposure = 1.0 / ref if ref > 0 else 1.0
    return linear_to_srgb(a * exposure).astype(np.float32)


def write_png(path: str, img, exposure: float | None = None, linear: bool = True) -> str:
    """Write an 8-bit sRGB PNG, atomically. `linear=True` tonemaps a linear image (see
    :func:`tonemap`); `linear=False` writes values in [0, 1] as they are."""
    a = _as_hwc(img)
    a = tonemap(a, exposure) if linear else np.clip(a, 0.0, 1.0)
    _write(path, (np.round(a * 255.0)).astype(np.uint8), _oiio().UINT8)
    return path


def read_image(path: str, channels: int | None = 3, linear: bool | None = None) -> np.ndarray:
    """Read an image as float32 `(H, W, C)`.

    **Arguments:**

    - `path`: the image file.
    - `channels`: `3` keeps RGB (a one-channel image is broadcast; fewer than 3 channels
      otherwise is an error); `None` keeps what the file has.
    - `linear`: `None` (default) takes float formats (EXR, HDR, float TIFF) as linear and
      8/16-bit formats (PNG, JPEG, TIFF) as sRGB, which it linearises; `True` takes the
      stored values as they are (in [0, 1] for integer formats: masks and weights);
      `False` always sRGB-decodes.

    Missing files, unreadable or truncated data, missing channels and non-finite pixels
    raise :class:`VlmfitError`.
    """
    oiio = _oiio()
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise VlmfitError(f"image not found: {path}")
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise VlmfitError(f"cannot read {path}: {_oiio_error()}")
    try:
        spec = inp.spec()
        if spec.width < 1 or spec.height < 1 or spec.nchannels < 1:
            raise VlmfitError(f"cannot read {path}: empty image "
                              f"({spec.width}x{spec.height}, {spec.nchannels} channels)")
        try:
            data = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
        except Exception as exc:  # noqa: BLE001 - some readers raise instead of returning
            raise VlmfitError(f"cannot read {path}: {exc}") from exc
        if data is None:
            raise VlmfitError(f"cannot read {path}: {_oiio_error(inp)}")
        fmt = str(spec.format)
    finally:
        inp.close()
    data = np.asarray(data, np.float32)
    if data.size != spec.height * spec.width * spec.nchannels:
        raise VlmfitError(f"cannot read {path}: got {data.size} values for a "
                          f"{spec.width}x{spec.height}x{spec.nchannels} image")
    data = data.reshape(spec.height, spec.width, spec.nchannels)
    is_float = fmt in ("float", "half", "double")
    if linear is False or (linear is None and not is_float):
        data = srgb_to_linear(data)
    if channels is not None:
        if data.shape[2] == 1:
            data = np.repeat(data, channels, axis=2)
        elif data.shape[2] < channels:
            raise VlmfitError(f"{path} has {data.shape[2]} channels, {channels} are needed")
        data = data[:, :, :channels]
    if not np.all(np.isfinite(data)):
        n = int((~np.isfinite(data)).any(axis=2).sum())
        raise VlmfitError(f"{path} has {n} pixels with NaN or infinite values")
    return np.ascontiguousarray(data, np.float32)
