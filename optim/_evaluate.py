"""Held-out evaluation: relative L2 and PSNR of a VLM's indirect image against a
reference, per view."""

from __future__ import annotations

import numpy as np

import vlmfit

# the fitting pipeline's shading model: phase-1 quadrature 2 and indirect shadows (why:
# vlmfit.ShadingModel)
DEFAULT_MODEL = vlmfit.SHADOWED_MODEL
# scenes of more than LARGE_SCENE_TRIANGLES triangles are fitted under LARGE_SCENE_MODEL
# (the large-face model; docs/decisions.md)
LARGE_SCENE_TRIANGLES = 10_000
LARGE_SCENE_MODEL = vlmfit.LARGE_FACE_MODEL


def model_for_scene(num_triangles: int) -> vlmfit.ShadingModel:
    """The model the generation pipeline fits a scene of `num_triangles` under when none is
    asked for: :data:`LARGE_SCENE_MODEL` above :data:`LARGE_SCENE_TRIANGLES`, else
    :data:`DEFAULT_MODEL`."""
    return LARGE_SCENE_MODEL if num_triangles > LARGE_SCENE_TRIANGLES else DEFAULT_MODEL


def relative_l2(image, reference) -> float:
    """`|image - reference|_2 / |reference|_2` over all pixels and channels."""
    r = np.asarray(reference, np.float64)
    return float(np.linalg.norm(np.asarray(image, np.float64) - r) / max(np.linalg.norm(r),
                                                                         1e-30))


def psnr(image, reference) -> float:
    """`10 log10(peak^2 / MSE)` with `peak` = the reference's maximum, dB."""
    r = np.asarray(reference, np.float64)
    mse = float(np.mean((np.asarray(image, np.float64) - r) ** 2))
    peak = float(r.max())
    return float("inf") if mse == 0 else 10.0 * np.log10(max(peak, 1e-30) ** 2 / mse)


def check_render_memory(vlm, views, model=None):
    """Raise the one-line :class:`vlmfit.VlmfitError` of :func:`vlmfit.render_blocks` if
    any view's render of `vlm` with the shading `model` (`None`: the one `vlm` records,
    else :data:`DEFAULT_MODEL`) cannot be cut to fit the render budget; a workflow calls
    this before its first work."""
    model = vlmfit.model_of(vlm, model, DEFAULT_MODEL)
    for view in views:
        vlmfit.render_blocks(vlm, view.camera, model)


def evaluate_vlm(scene, vlm, views, references, stderrs=None, model=None):
    """Render `vlm` for each view (vlmfit.render_view with the shading `model`, indirect
    only, pixel centres; `None`: the model `vlm` records, else :data:`DEFAULT_MODEL`) and
    compare with `references` (list of `(H, W, 3)`). Returns `(rows, images)`: one dict
    per view with `rel_l2`, `psnr` and `noise_floor` (the relative L2 a perfect model
    would have from the reference's own Monte Carlo error, if `stderrs` are given), and
    the rendered images. Every view's render is checked against the render budget first
    (:func:`vlmfit.render_blocks`), so a view too large to cut into blocks is refused
    before any is rendered."""
    model = vlmfit.model_of(vlm, model, DEFAULT_MODEL)
    check_render_memory(vlm, views, model)
    rows, images = [], []
    for k, (view, ref) in enumerate(zip(views, references)):
        img = vlmfit.render_view(scene, vlm, view.camera, view.lights,
                                 indirect_only=True, model=model).indirect
        row = {"view": k, "rel_l2": relative_l2(img, ref), "psnr": psnr(img, ref)}
        if stderrs is not None:
            row["noise_floor"] = float(np.linalg.norm(stderrs[k])
                                       / max(np.linalg.norm(ref), 1e-30))
        rows.append(row)
        images.append(img)
    return rows, images
