"""Two-phase VLM shading (seed 3.3).

Phase 1 (:func:`vlm_radiance`): the real lights' irradiance `E_v` at each VLM face's
centroid, with the face's normal, optionally shadowed; the face re-emits
`L_v = colors_v * E_v / pi` (W/m^2/sr, RGB).

Phase 2 (:func:`shade_indirect`): a receiver `x` with albedo `rho` gets outgoing diffuse
radiance `rho * sum_v L_v F_v(x)` from every VLM face whose object id differs from its
own (seed 3.4), where `F_v` is the exact clipped form factor. With a grid, only the
candidates of the receiver's cell are summed.

Direct light (:func:`shade_direct`): `rho / pi * E(x)` from the real lights.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from ._errors import VlmfitError
from ._form_factor import form_factor, form_factor_pairs
from ._lights import lights_irradiance

# Receiver x light pairs evaluated at once; bounds memory to a few hundred MB.
DEFAULT_PAIR_BUDGET = 1 << 21


def vlm_radiance(vlm, lights, visibility=None):
    """Phase 1: emitted radiance of each VLM face.

    **Arguments:**

    - `vlm`: the :class:`VLM`.
    - `lights`: sequence of real lights.
    - `visibility`: optional `(T, L)` in `[0, 1]`: whether light `l` reaches face `t`
      (shadow rays, :func:`vlmfit.vlm_light_visibility`). `None` = unshadowed.

    **Returns:** `(T, 3)` radiance `colors * E / pi`, W/m^2/sr.
    """
    e = lights_irradiance(lights, vlm.centroids, vlm.normals, visibility)
    return vlm.colors * e / math.pi


def shade_direct(points, normals, albedo, lights, visibility=None):
    """Direct diffuse light: `(N, 3)` outgoing radiance `albedo / pi * E(x)`.

    `points`, `normals`, `albedo`: `(N, 3)`; `visibility`: optional `(N, L)`."""
    return jnp.asarray(albedo) * lights_irradiance(lights, points, normals, visibility) / math.pi


def _map_chunks(fn, chunk: int, *arrays):
    """Apply `fn` to `chunk`-row slices of `arrays` (same leading size) and concatenate.

    Rows are padded to a multiple of `chunk` (with copies of row 0) and the result is
    cut back; `fn` is rematerialised in the backward pass so memory stays bounded.
    """
    n = arrays[0].shape[0]
    if n <= chunk:
        return fn(*arrays)
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n

    def prep(a):
        if pad:
            a = jnp.concatenate([a, jnp.broadcast_to(a[:1], (pad,) + a.shape[1:])])
        return a.reshape((n_chunks, chunk) + a.shape[1:])

    out = jax.lax.map(jax.checkpoint(lambda xs: fn(*xs)), tuple(prep(a) for a in arrays))
    return out.reshape((n_chunks * chunk,) + out.shape[2:])[:n]


def _dense_chunk(triangles, radiance, vlm_ids):
    def fn(p, n, a, i):
        f = form_factor(p, n, triangles)  # (c, T)
        f = jnp.where(i[:, None] != vlm_ids[None, :], f, 0.0)
        return a * (f @ radiance)

    return fn


def _grid_chunk(grid, triangles, radiance, vlm_ids):
    zero_tri = jnp.zeros((1, 3, 3), triangles.dtype)
    tri_ext = jnp.concatenate([triangles, zero_tri])
    rad_ext = jnp.concatenate([radiance, jnp.zeros((1, 3), radiance.dtype)])
    ids_ext = jnp.concatenate([vlm_ids, jnp.full((1,), -1, vlm_ids.dtype)])

    def fn(p, n, a, i):
        idx = grid.query(p)  # (c, K); grid.sentinel == T marks empty slots
        k = idx.shape[1]
        f = form_factor_pairs(
            jnp.broadcast_to(p[:, None, :], (p.shape[0], k, 3)),
            jnp.broadcast_to(n[:, None, :], (p.shape[0], k, 3)),
            tri_ext[idx],
        )
        f = jnp.where(ids_ext[idx] != i[:, None], f, 0.0)
        return a * jnp.einsum("ck,ckj->cj", f, rad_ext[idx])

    return fn


def shade_indirect(points, normals, albedo, ids, vlm, radiance, grid=None, chunk_size=None):
    """Phase 2: indirect diffuse light from the VLM at receivers.

    **Arguments:**

    - `points`: `(N, 3)` receiver positions, metres.
    - `normals`: `(N, 3)` unit receiver normals.
    - `albedo`: `(N, 3)` receiver linear RGB albedo.
    - `ids`: `(N,)` receiver object ids; VLM faces with the same id are skipped.
    - `vlm`: the :class:`VLM`.
    - `radiance`: `(T, 3)` face radiance from :func:`vlm_radiance`.
    - `grid`: optional :class:`vlmfit.Grid`; then only each receiver cell's candidates
      are evaluated (sentinel slots emit nothing).
    - `chunk_size`: receivers per chunk (default: about 2M receiver-light pairs).

    **Returns:** `(N, 3)` outgoing radiance `albedo * sum_v L_v F_v(x)`, W/m^2/sr.
    """
    points = jnp.asarray(points, jnp.float32)
    normals = jnp.asarray(normals, jnp.float32)
    albedo = jnp.asarray(albedo, jnp.float32)
    ids = jnp.asarray(ids, jnp.int32)
    triangles = vlm.triangles
    radiance = jnp.asarray(radiance)
    if grid is None:
        width = triangles.shape[0]
        fn = _dense_chunk(triangles, radiance, vlm.ids)
    else:
        if grid.sentinel != triangles.shape[0]:
            raise VlmfitError(f"the grid was built for a VLM of {grid.sentinel} faces, this VLM "
                              f"has {triangles.shape[0]}: rebuild it (or combine_grids)")
        width = grid.capacity
        fn = _grid_chunk(grid, triangles, radiance, vlm.ids)
    if chunk_size is None:
        chunk_size = max(256, DEFAULT_PAIR_BUDGET // max(width, 1))
    return _map_chunks(fn, int(chunk_size), points, normals, albedo, ids)
