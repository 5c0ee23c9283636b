"""Phase 2 split over pixels: a one-device phase 2 (`shade`, which
:func:`vlmfit.shade_indirect` passes in) under `shard_map` on a receiver mesh.

Receivers are padded (with copies of row 0) to a multiple of the mesh's shards and split
along :data:`vlmfit.internal.RECEIVER_AXIS`; the VLM, its radiance and the grid are replicated.
Each shard runs the one-device phase 2 on its rows, so the result equals the one-device
image row for row. This module takes that function as an argument instead of importing
it, so the one-device module alone depends on this one.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.sharding import PartitionSpec

from vlmfit._parallel.distributed import RECEIVER_AXIS, mesh_size, shard_map


def pad_rows(x, rows: int):
    """`x (N, ...)` padded to `rows` rows with copies of row 0 (finite values whose
    results are cut off)."""
    n = x.shape[0]
    if n == rows:
        return x
    return jnp.concatenate([x, jnp.broadcast_to(x[:1], (rows - n,) + x.shape[1:])])


@functools.partial(jax.jit, static_argnames=("mesh", "chunk_size", "occlusion_slots", "shade"))
def shade_rows(points, normals, albedo, ids, vlm, radiance, grid, occlusion, *, mesh,
               chunk_size, occlusion_slots, shade):
    """`shade` (the one-device :func:`vlmfit.shade_indirect`) of row-sharded receivers
    `(M, ...)` (`M` a multiple of the mesh's shards; the inputs may be global arrays of
    several processes). Returns the row-sharded `(M, 3)` radiance."""
    row = PartitionSpec(RECEIVER_AXIS)

    def body(p, n, a, i, vlm, rad, grid, occ):
        return shade(p, n, a, i, vlm, rad, grid=grid, chunk_size=chunk_size,
                     occlusion=occ, occlusion_slots=occlusion_slots)

    specs = (row, row, row, row, PartitionSpec(), PartitionSpec(), PartitionSpec(),
             row if occlusion is not None else PartitionSpec())
    return shard_map(body, mesh=mesh, in_specs=specs, out_specs=row)(
        points, normals, albedo, ids, vlm, radiance, grid, occlusion)


def shade_indirect_sharded(points, normals, albedo, ids, vlm, radiance, grid=None,
                           chunk_size=None, occlusion=None, occlusion_slots: bool = False,
                           *, mesh, shade):
    """`shade` (the one-device :func:`vlmfit.shade_indirect`, same arguments) with the
    receivers split over `mesh` (all `(N, ...)` receiver arrays whole on every process).
    Returns `(N, 3)`."""
    points = jnp.asarray(points, jnp.float32)
    n = points.shape[0]
    if n == 0:
        return jnp.zeros((0, 3), jnp.float32)
    d = mesh_size(mesh)
    rows = -(-n // d) * d
    arrays = [pad_rows(jnp.asarray(x, dt), rows) for x, dt in
              ((points, jnp.float32), (normals, jnp.float32), (albedo, jnp.float32),
               (ids, jnp.int32))]
    occ = None if occlusion is None else pad_rows(jnp.asarray(occlusion, jnp.float32), rows)
    out = shade_rows(*arrays, vlm, jnp.asarray(radiance), grid, occ, mesh=mesh,
                     chunk_size=chunk_size, occlusion_slots=occlusion_slots, shade=shade)
    return out[:n]
