"""Two-phase VLM shading (seed 3.3).

Phase 1 (:func:`vlm_radiance`): the real lights' irradiance `E_v` at each VLM face's
centroid (or its mean over `m^2` lattice samples of the face, `quadrature = m`), with
the face's normal, optionally shadowed; the face re-emits `L_v = colors_v * E_v / pi`
(W/m^2/sr, RGB).

Phase 2 (:func:`shade_indirect`): a receiver `x` with albedo `rho` gets outgoing diffuse
radiance `rho * sum_v L_v F_v(x)` from every VLM face whose object id differs from its
own (seed 3.4), where `F_v` is the exact clipped form factor. With a grid, only the
candidates of the receiver's cell are summed. Optionally each `F_v(x)` is multiplied by
an indirect-shadow factor `V_v(x)` in `[0, 1]` (:func:`vlmfit.vlm_occlusion`); the
seed's model has none.

Direct light (:func:`shade_direct`): `rho / pi * E(x)` from the real lights.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._formfactor.form_factor import form_factor, form_factor_pairs
from vlmfit._scene.lights import lights_irradiance
from vlmfit._shading.sharded import shade_indirect_sharded
from vlmfit._visibility.face_samples import ragged_samples, sample_points

# Receiver x light pairs evaluated at once; bounds memory to a few hundred MB.
DEFAULT_PAIR_BUDGET = 1 << 21


def face_irradiance(triangles, normals, lights, visibility=None, quadrature: int = 1,
                    orders=None):
    """Phase-1 irradiance `(T, 3)` of faces `triangles (T, 3, 3)` with unit `normals
    (T, 3)`: the mean over the face's `quadrature^2` lattice samples
    (:mod:`vlmfit._visibility.face_samples`; order 1 = the centroid) of the shadowed irradiance.
    `visibility`: `None`, `(T, L)` (one value per face and light, used for every
    sample) or `(T, S, L)` (per sample). Differentiable in the vertices.

    `orders`: optional `(T,)` numpy ints, a lattice order per face (then `quadrature`
    is ignored): the samples of :func:`vlmfit._visibility.face_samples.ragged_samples`, and
    `visibility` is `None`, `(T, L)` or `(S_total, L)` per sample."""
    if orders is not None:
        return _ragged_face_irradiance(triangles, normals, lights, visibility, orders)
    q = sample_points(triangles, quadrature)  # (T, S, 3)
    t, s = q.shape[:2]
    n = jnp.broadcast_to(jnp.asarray(normals)[:, None, :], q.shape).reshape(-1, 3)
    vis = None
    if visibility is not None:
        vis = jnp.asarray(visibility, q.dtype)
        if vis.ndim == 2:
            vis = jnp.broadcast_to(vis[:, None, :], (t, s, vis.shape[-1]))
        if vis.shape[:2] != (t, s):
            raise VlmfitError(f"phase-1 visibility has shape {tuple(vis.shape)}; expected "
                              f"({t}, L) or ({t}, {s}, L) for quadrature {quadrature}")
        vis = vis.reshape(t * s, -1)
    e = lights_irradiance(lights, q.reshape(-1, 3), n, vis)
    return jnp.mean(e.reshape(t, s, 3), axis=1)


def _ragged_face_irradiance(triangles, normals, lights, visibility, orders):
    orders = np.asarray(orders, np.int64)
    t = int(orders.shape[0])
    face, bary = ragged_samples(orders)
    tri = jnp.asarray(triangles)
    q = jnp.einsum("sv,svk->sk", jnp.asarray(bary, tri.dtype), tri[face])
    n = jnp.asarray(normals)[face]
    vis = None
    if visibility is not None:
        vis = jnp.asarray(visibility, q.dtype)
        if vis.shape[0] == t and t != face.shape[0]:
            vis = vis[face]
        if vis.shape[0] != face.shape[0]:
            raise VlmfitError(f"phase-1 visibility has {vis.shape[0]} rows; expected {t} "
                              f"(faces) or {face.shape[0]} (samples)")
    e = lights_irradiance(lights, q, n, vis)
    count = np.bincount(face, minlength=t).astype(np.float32)
    total = jax.ops.segment_sum(e, jnp.asarray(face), num_segments=t)
    return total / jnp.asarray(np.maximum(count, 1.0))[:, None]


def vlm_radiance(vlm, lights, visibility=None, quadrature: int = 1, orders=None):
    """Phase 1: emitted radiance of each VLM face.

    **Arguments:**

    - `vlm`: the :class:`VLM`.
    - `lights`: sequence of real lights.
    - `visibility`: optional `(T, L)` or `(T, quadrature^2, L)` in `[0, 1]`: whether
      light `l` reaches face `t` (or its samples), from shadow rays,
      :func:`vlmfit.internal.vlm_light_visibility`. `None` = unshadowed.
    - `quadrature`: lattice order `m`; the irradiance is averaged over `m^2` samples of
      each face (1 = the centroid, the seed's phase 1).
    - `orders`: optional `(T,)` lattice order per face (samples by face size,
      :meth:`vlmfit.ShadingModel.phase1_orders`); then `visibility` is per sample of
      :func:`vlmfit._visibility.face_samples.ragged_samples`.

    **Returns:** `(T, 3)` radiance `colors * E / pi`, W/m^2/sr.
    """
    e = face_irradiance(vlm.triangles, vlm.normals, lights, visibility, quadrature, orders)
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
    def fn(p, n, a, i, occ=None):
        f = form_factor(p, n, triangles)  # (c, T)
        f = jnp.where(i[:, None] != vlm_ids[None, :], f, 0.0)
        if occ is not None:
            f = f * occ
        return a * (f @ radiance)

    return fn


def _grid_chunk(grid, triangles, radiance, vlm_ids, per_slot=False):
    zero_tri = jnp.zeros((1, 3, 3), triangles.dtype)
    tri_ext = jnp.concatenate([triangles, zero_tri])
    rad_ext = jnp.concatenate([radiance, jnp.zeros((1, 3), radiance.dtype)])
    ids_ext = jnp.concatenate([vlm_ids, jnp.full((1,), -1, vlm_ids.dtype)])

    def fn(p, n, a, i, occ=None):
        idx = grid.query(p)  # (c, K); grid.sentinel == T marks empty slots
        k = idx.shape[1]
        f = form_factor_pairs(
            jnp.broadcast_to(p[:, None, :], (p.shape[0], k, 3)),
            jnp.broadcast_to(n[:, None, :], (p.shape[0], k, 3)),
            tri_ext[idx],
        )
        f = jnp.where(ids_ext[idx] != i[:, None], f, 0.0)
        if occ is not None and per_slot:
            f = f * occ
        elif occ is not None:
            occ_ext = jnp.concatenate([occ, jnp.zeros((occ.shape[0], 1), occ.dtype)], 1)
            f = f * jnp.take_along_axis(occ_ext, idx, axis=1)
        return a * jnp.einsum("ck,ckj->cj", f, rad_ext[idx])

    return fn


def shade_indirect(points, normals, albedo, ids, vlm, radiance, grid=None, chunk_size=None,
                   occlusion=None, occlusion_slots: bool = False, mesh=None):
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
    - `occlusion`: optional `(N, T)` in `[0, 1]` multiplying each form factor: the
      indirect shadows of :func:`vlmfit.vlm_occlusion` (`None`: the seed's model, VLM
      light is not occluded).
    - `occlusion_slots`: with a grid, `occlusion` is `(N, capacity)` instead, one value
      per candidate slot of `grid.query(points)` (:func:`vlmfit.vlm_occlusion_pairs`:
      N x K rays, not N x T).
    - `mesh`: optional receiver mesh (:func:`vlmfit.receiver_mesh`): the receivers are
      split over its devices under `shard_map` (VLM, radiance and grid replicated); the
      same values as without it.

    **Returns:** `(N, 3)` outgoing radiance `albedo * sum_v L_v F_v(x)`, W/m^2/sr.
    """
    if mesh is not None:
        return shade_indirect_sharded(points, normals, albedo, ids, vlm, radiance, grid,
                                      chunk_size, occlusion, occlusion_slots, mesh=mesh,
                                      shade=shade_indirect)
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
        fn = _grid_chunk(grid, triangles, radiance, vlm.ids,
                         occlusion is not None and occlusion_slots)
    if chunk_size is None:
        chunk_size = max(256, DEFAULT_PAIR_BUDGET // max(width, 1))
    arrays = (points, normals, albedo, ids)
    if occlusion is not None:
        occlusion = jnp.asarray(occlusion, jnp.float32)
        if occlusion_slots and grid is None:
            raise VlmfitError("occlusion_slots needs a grid (one value per candidate slot)")
        want, what = (((points.shape[0], grid.capacity), "receivers, grid slots")
                      if occlusion_slots else
                      ((points.shape[0], triangles.shape[0]), "receivers, faces"))
        if occlusion.shape != want:
            raise VlmfitError(f"occlusion has shape {tuple(occlusion.shape)}; expected "
                              f"{want} ({what})")
        arrays = arrays + (occlusion,)
    return _map_chunks(fn, int(chunk_size), *arrays)
