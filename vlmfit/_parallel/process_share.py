"""Host work split over processes: each casts and traces its share, all get the whole.

With several processes (:func:`vlmfit.initialize_distributed`), ray casting and path
tracing are host work that every process would otherwise repeat. Here process `k` of
`P` takes the contiguous share `[k n // P, (k + 1) n // P)` of `n` items (image rows of
a view, VLM faces), computes only that, and the shares are all-gathered (as raw bytes,
so every dtype arrives bit for bit) into the array one process would have computed:

- :func:`shared_gbuffer`: a view's G-buffer, each process casting its band of rows;
- :func:`shared_reference`: the one-bounce reference, each process tracing its band
  (the Monte Carlo numbers are a hash of the sample's index, so a band equals the whole
  image's rows);
- :func:`shared_light_visibility`: phase-1 shadow rays, each process its share of
  faces.

Every process must make the same calls in the same order (they are collectives). In
one process they are the plain functions.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from vlmfit._visibility.gbuffer import GBuffer, render_gbuffer


def process_share(n: int, index: int | None = None, count: int | None = None):
    """`(start, stop)`: process `index`'s (default: this one's) contiguous share of `n`
    items split over `count` processes (default: all), sizes differing by at most 1."""
    k = jax.process_index() if index is None else int(index)
    p = jax.process_count() if count is None else int(count)
    return k * int(n) // p, (k + 1) * int(n) // p


def gather_shares(local) -> np.ndarray:
    """Concatenate every process's `local (n_k, ...)` array in process order (same dtype
    and trailing shape on all; `n_k` may differ): the whole array, on every process."""
    local = np.ascontiguousarray(local)
    if jax.process_count() == 1:
        return local
    from jax.experimental import multihost_utils

    counts = np.asarray(multihost_utils.process_allgather(
        np.asarray([local.shape[0]], np.int32))).ravel()
    width = int(np.prod(local.shape[1:], dtype=np.int64)) * local.dtype.itemsize
    raw = np.zeros((int(counts.max()), max(width, 1)), np.uint8)
    raw[:local.shape[0], :width] = local.reshape(local.shape[0], -1).view(np.uint8) \
        .reshape(local.shape[0], width)
    every = np.asarray(multihost_utils.process_allgather(raw))  # (P, max, width)
    parts = [every[k, :c, :width] for k, c in enumerate(counts)]
    whole = np.ascontiguousarray(np.concatenate(parts))
    return whole.view(local.dtype).reshape((int(counts.sum()),) + local.shape[1:])


def _gather_rows_of(band, rows, per_row: int):
    """The whole `(H * per_row, ...)` array from this process's band of image rows
    `rows = (y0, y1)` of `band` (a whole-size array valid only in that band)."""
    y0, y1 = rows
    return gather_shares(np.asarray(band)[y0 * per_row:y1 * per_row])


def shared_gbuffer(scene, camera, supersample: int = 1, seed: int = 0) -> GBuffer:
    """:func:`vlmfit.render_gbuffer` with each process casting its share of the image
    rows; returns the same whole :class:`GBuffer` on every process."""
    if jax.process_count() == 1:
        return render_gbuffer(scene, camera, supersample, seed)
    rows = process_share(camera.height)
    band = render_gbuffer(scene, camera, supersample, seed, rows=rows)
    per_row = camera.width * band.spp
    fields = {f: _gather_rows_of(getattr(band, f), rows, per_row)
              for f in ("position", "normal", "albedo", "ids", "coverage", "prim")}
    return dataclasses.replace(band, **fields)


def shared_reference(scene, camera, lights=None, spp: int = 256, seed: int = 0, **kwargs):
    """:func:`vlmfit.render_reference` with each process tracing its share of the image
    rows (`kwargs`: its other options, not `gbuffer`); returns the same whole
    :class:`ReferenceResult` on every process (`rays`: summed over the processes;
    `seconds`: this process's)."""
    from vlmfit._reference.reference import render_reference

    if jax.process_count() == 1:
        return render_reference(scene, camera, lights, spp=spp, seed=seed, **kwargs)
    rows = process_share(camera.height)
    band = render_gbuffer(scene, camera, kwargs.pop("supersample", 1), seed, rows=rows)
    res = render_reference(scene, camera, lights, spp=spp, seed=seed, gbuffer=band, **kwargs)
    y0, y1 = rows
    images = {f: gather_shares(getattr(res, f)[y0:y1]) for f in ("indirect", "direct", "stderr")}
    per_row = camera.width * band.spp
    gb = dataclasses.replace(band, **{f: _gather_rows_of(getattr(band, f), rows, per_row)
                                      for f in ("position", "normal", "albedo", "ids",
                                                "coverage", "prim")})
    rays = int(gather_shares(np.asarray([res.rays], np.int64)).sum())
    return dataclasses.replace(res, gbuffer=gb, rays=rays, **images)


def light_visibility_share(scene, vlm, lights, index: int, count: int, quadrature: int = 1,
                           orders=None):
    """Process `index` of `count`'s rows of :func:`vlmfit.internal.vlm_light_visibility`: those of
    its share of the faces (:func:`process_share`; for `orders`, their ragged samples)."""
    from vlmfit._visibility.visibility import vlm_light_visibility
    from vlmfit._vlm.vlm import VLM

    t0, t1 = process_share(vlm.num_faces, index, count)
    sub = VLM(vertices=np.asarray(vlm.vertices), faces=np.asarray(vlm.faces)[t0:t1],
              colors=np.asarray(vlm.colors)[t0:t1], ids=np.asarray(vlm.ids)[t0:t1])
    if orders is not None:
        return vlm_light_visibility(scene, sub, lights, orders=np.asarray(orders)[t0:t1])
    return vlm_light_visibility(scene, sub, lights, quadrature=quadrature)


def shared_light_visibility(scene, vlm, lights, quadrature: int = 1, orders=None):
    """:func:`vlmfit.internal.vlm_light_visibility` (same arguments and result) with each process
    casting the shadow rays of its share of the faces."""
    from vlmfit._visibility.visibility import vlm_light_visibility

    if jax.process_count() == 1:
        return vlm_light_visibility(scene, vlm, lights, quadrature=quadrature, orders=orders)
    return gather_shares(light_visibility_share(scene, vlm, lights, jax.process_index(),
                                                jax.process_count(), quadrature, orders))
