"""Indirect shadows of large faces on the exact rays: the JAX model's estimator in the
lighting pass (`shaders/large_occlusion.glsl`).

A model with :attr:`vlmfit.ShadingModel.large_face_occlusion` (the `"large"` model)
estimates `V_t(x)` as :func:`vlmfit.vlm_occlusion_pairs` does with
:meth:`vlmfit.ShadingModel.occlusion_kwargs` and the phase-1 importance of
:func:`vlmfit.render_view`:

- each face has its own lattice order (`occlusion_spacing`), so the samples are ragged:
  one SSBO of every face's surface points, contiguous per face, and one record per face
  with its first sample and count (:func:`occlusion_rows`);
- each sample weighs `max(0, cos_r) max(0, cos_e) / r^2` from the lifted receiver
  (`"form_factor"`, samples of weight 0 cast nothing and count for nothing) or 1 (a
  sample the receiver is behind counts as seen); rays stop `eps + slack` short;
- with `occlusion_keep`, each pixel ranks its pairs (all faces, or its cell's candidates)
  by `F * importance` in a local array and a binary heap and splits them as
  :func:`vlmfit._visibility.occlusion_pairs.split_pairs` (the full pairs the estimator above, the
  tail one uniform ray to the centroid's surface point, pairs of weight 0 nothing);
- with `occlusion_coarse = c`, a full pair of at least `2c` samples casts every `c`-th
  first and the rest only where those disagree.

What differs from JAX is float32 where it uses float64: the weights and their sums, and
the keep split's running sum and total (JAX sums in rank order in float64, GL the total
in slot order and the running sum in rank order, both in float32), so a pair whose
running sum lies within round-off of `keep` of the total can fall on the other side of
the split. Ties in `F * importance` go by slot, as numpy's stable argsort.

The keep split is a pass of its own (`VLM_RANK_PASS`): it stores, per pixel, the last
full pair (its weight and slot) in a texture, and the lighting passes (`VLM_SLICE_PASS`)
classify each pair against it. Its local arrays hold `VLM_MAX_PAIRS` pairs per pixel (8
bytes each): the grid's capacity, or the VLM's faces without a grid, rounded up to a
power of two; more than :data:`MAX_KEPT_PAIRS` is refused (use a grid).

llvmpipe (Mesa's CPU driver, the headless context of the tests) ends the loops of one
shader invocation after 65,535 iterations in all, silently: a pixel of a 2,000-face VLM
casts thousands of rays through the BVH. So the BVH walk takes up to 8 nodes per loop
iteration (`shaders/scene_rays.glsl`), and the indirect light is summed over additive
passes of a slice of each pixel's pairs each (:func:`slice_pairs`: at most
:data:`PASS_RAYS` rays per pixel and pass); the rank pass takes about 5 iterations a pair
(11,000 for 2,000 faces).
"""

from __future__ import annotations

import numpy as np

from vlmfit import VlmfitError
from vlmfit.internal import SHADOW_EPS

from ._gl import set_uniform

FACES_BINDING, SAMPLES_BINDING = 10, 11
MAX_KEPT_PAIRS = 1 << 12  # pairs per pixel in the keep split's local arrays
# rays per pixel and additive lighting pass at most (its slots: PASS_RAYS over the most
# samples of a face): about 70 loop iterations a ray on Sponza's BVH, so ~18,000 of
# llvmpipe's 65,535 (tests/test_render_gl_models.py counts them)
PASS_RAYS = 256


def loop_capped(ctx) -> bool:
    """Whether `ctx`'s driver ends a shader invocation's loops early (Mesa's llvmpipe):
    only there are a pixel's pairs split over additive passes."""
    return "llvmpipe" in str(ctx.info.get("GL_RENDERER", "")).lower()


def slice_pairs(max_samples: int, pairs: int, capped: bool = True) -> int:
    """Slots of each pixel's `pairs` pairs per additive pass for faces of at most
    `max_samples` occlusion samples: all of them in one pass where the driver's loops are
    not `capped`."""
    if not capped:
        return max(int(pairs), 1)
    return max(1, PASS_RAYS // max(int(max_samples), 1))


def occlusion_orders(model, triangles) -> np.ndarray:
    """`(T,)` int64 occlusion lattice orders of `model` (its `quadrature` for every face
    without `occlusion_spacing`), as :func:`vlmfit.vlm_occlusion_pairs` takes them."""
    orders = model.occlusion_orders(triangles)
    if orders is None:
        orders = np.full(len(np.asarray(triangles)), model.quadrature, np.int64)
    return np.asarray(orders, np.int64)


def occlusion_rows(scene, vlm, model, origin):
    """The SSBO rows of the large-face estimator (layouts in
    `shaders/large_occlusion.glsl`).

    **Arguments:** `scene`, `vlm`, `model` (a :class:`vlmfit.ShadingModel`); `origin`
    `(3,)`, the scene rays' origin (float32, as the shader's `scene_origin`).

    **Returns:** `(faces (T, 8) float32, samples (S, 4) float32)`: per face the tail
    point (the real surface point in front of its centroid, only with `occlusion_keep`)
    and, as int32 bits, its first sample and count; every face's lattice surface points
    (:func:`vlmfit.internal.ragged_surface_points` of :func:`occlusion_orders`), all relative to
    `origin` (subtracted in float64).
    """
    from vlmfit.internal import ragged_surface_points

    orders = occlusion_orders(model, vlm.triangles)
    t = vlm.num_faces
    o = np.asarray(origin, np.float32).astype(np.float64)
    with np.errstate(invalid="ignore"):  # faces with no surface in front: inf * 0
        q = ragged_surface_points(scene, vlm, orders)
        tail = (ragged_surface_points(scene, vlm, np.ones(t, np.int64))
                if model.occlusion_keep is not None else np.zeros((t, 3)))
    count = orders * orders
    faces = np.zeros((t, 8), np.float32)
    faces[:, :3] = tail - o
    ranges = faces.view(np.int32)
    ranges[:, 4] = np.concatenate([[0], np.cumsum(count)[:-1]]) if t else []
    ranges[:, 5] = count
    samples = np.zeros((max(len(q), 1), 4), np.float32)
    samples[: len(q), :3] = q - o
    return faces, samples


def occlusion_defines(model, pairs: int) -> dict:
    """The lighting pass's extra `#define`s for `model`'s large-face estimator, with at
    most `pairs` pairs per pixel (the grid's capacity or the VLM's faces)."""
    out = {"VLM_LARGE_OCCLUSION": 1}
    if model.occlusion_keep is not None:
        if pairs > MAX_KEPT_PAIRS:
            raise VlmfitError(f"renderer: occlusion_keep ranks at most {MAX_KEPT_PAIRS:,} "
                              f"pairs per pixel in GL, this VLM has {pairs:,} without a "
                              f"grid: use a grid (its capacity is the pairs per pixel)")
        out["VLM_OCCLUSION_KEEP"] = 1
        out["VLM_MAX_PAIRS"] = 1 << max(int(pairs) - 1, 1).bit_length()
    return out


def upload_key(model):
    """What of `model` the uploaded rows depend on (a new upload when it changes)."""
    return (model.quadrature, model.occlusion_spacing, model.occlusion_keep is not None)


def set_occlusion_uniforms(prog, model):
    """The estimator's uniforms of `prog` for `model`."""
    set_uniform(prog, "occlusion_weighted", int(model.occlusion_weighting == "form_factor"))
    set_uniform(prog, "occlusion_stop", float(SHADOW_EPS + model.occlusion_slack))
    set_uniform(prog, "occlusion_coarse", int(model.occlusion_coarse or 0))
    set_uniform(prog, "occlusion_keep", float(model.occlusion_keep or 1.0))
