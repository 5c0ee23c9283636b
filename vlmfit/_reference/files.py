"""The files of a reference rendering (`vlmfit reference`): linear EXRs, a tonemapped PNG
beside each image, the per-pixel standard error and the G-buffer. Every file is written
atomically (:func:`vlmfit.write_exr`, :func:`vlmfit.write_png`)."""

from __future__ import annotations

import os

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._reference.images import write_exr, write_png


def _exr_path(flag: str, path: str) -> str:
    if not path.lower().endswith(".exr"):
        raise VlmfitError(f"{flag} must be an .exr path, got {path}")
    return path


def check_reference_paths(out: str, direct_out: str | None = None,
                          stderr_out: str | None = None) -> None:
    """Raise a one-line :class:`VlmfitError` unless every image path given is an `.exr`
    (checked before rendering, so that a long render is not lost to a bad name)."""
    _exr_path("--out", out)
    if direct_out:
        _exr_path("--direct-out", direct_out)
    if stderr_out:
        _exr_path("--stderr-out", stderr_out)


def write_reference(result, out: str, direct_out: str | None = None,
                    stderr_out: str | None = None, gbuffer_out: str | None = None) -> list:
    """Write a :class:`ReferenceResult`: the indirect image to `out` (EXR, and PNG beside
    it), the direct image to `direct_out` (EXR + PNG), the standard error to `stderr_out`
    (EXR, 0 where it is undefined) and the G-buffer's `position`, `normal`, `albedo`,
    `ids` and `coverage` EXRs into folder `gbuffer_out`. Returns the paths written."""
    check_reference_paths(out, direct_out, stderr_out)

    def both(path, img):
        write_exr(path, img)
        png = os.path.splitext(path)[0] + ".png"
        write_png(png, img)
        return [path, png]

    written = both(out, result.indirect)
    if direct_out:
        written += both(direct_out, result.direct)
    if stderr_out:
        write_exr(stderr_out, np.nan_to_num(result.stderr, nan=0.0))
        written.append(stderr_out)
    if gbuffer_out:
        gb = result.gbuffer
        ids = gb.ids.reshape(gb.height, gb.width, gb.spp)[:, :, 0].astype(np.float32)
        for name, img in (("position", gb.resolve(gb.position)),
                          ("normal", gb.resolve(gb.normal)),
                          ("albedo", gb.resolve(gb.albedo)),
                          ("ids", ids),
                          ("coverage", gb.pixel_coverage.astype(np.float32))):
            path = os.path.join(gbuffer_out, f"{name}.exr")
            write_exr(path, img)
            written.append(path)
    return written


def relative_mc_error(result) -> float:
    """`|stderr|_2 / |indirect|_2`: the reference's relative Monte Carlo error (0 for a
    black image; undefined standard errors count as 0)."""
    s = np.nan_to_num(result.stderr, nan=0.0)
    norm = float(np.linalg.norm(result.indirect))
    return float(np.linalg.norm(s)) / norm if norm > 0 else 0.0
