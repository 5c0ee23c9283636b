"""The JAX renderer: a view of a scene lit directly and through a VLM.

`render_view` = ray-cast G-buffer -> direct light with shadow rays -> phase 1 (VLM
face radiance, shadowed from the real surface point) -> phase 2 (clipped form factors,
id exclusion or not, optional grid) -> images resolved over the pixel's samples.

Phase 1 runs over blocks of faces, phase 2 and its indirect shadows over blocks of
receivers x faces (:mod:`vlmfit._shading.render_memory`), so the memory of a render is bounded
by the render budget whatever the VLM's size; a render that fits in one block is
computed exactly as it would be whole.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from vlmfit._parallel.distributed import gather_rows, global_rows, padded_rows, process_rows
from vlmfit._parallel.process_share import shared_gbuffer, shared_light_visibility
from vlmfit._shading.model import model_of, no_shared_id
from vlmfit._shading.render_memory import (
    RenderBlocks,
    face_slice,
    phase1_face_blocks,
    plan_blocks,
    samples_per_face,
)
from vlmfit._shading.shading import DEFAULT_PAIR_BUDGET, shade_direct, shade_indirect, vlm_radiance
from vlmfit._shading.sharded import shade_rows
from vlmfit._visibility.gbuffer import GBuffer, render_gbuffer
from vlmfit._visibility.visibility import (
    light_visibility,
    occlusion_samples,
    vlm_light_visibility,
    vlm_occlusion,
    vlm_occlusion_pairs,
)


@dataclasses.dataclass(frozen=True)
class RenderResult:
    """`direct`, `indirect`, `combined`: `(H, W, 3)` float32 linear radiance images;
    `gbuffer`: the :class:`GBuffer`; `radiance`: `(T, 3)` phase-1 VLM face radiance;
    `blocks`: the :class:`vlmfit.internal.RenderBlocks` phase 2 was cut into."""

    direct: np.ndarray
    indirect: np.ndarray
    combined: np.ndarray
    gbuffer: GBuffer
    radiance: np.ndarray
    blocks: RenderBlocks | None = None


def vlm_face_radiance(scene, vlm, lights, shadows: bool = True, quadrature: int = 1,
                      orders=None, shared: bool = False, face_block: int | None = None):
    """Phase 1 with shadow rays from the real surface points: `(T, 3)` radiance
    (`quadrature = m`: averaged over `m^2` samples per face; `orders (T,)`: a lattice
    order per face instead, :meth:`ShadingModel.phase1_orders`; `shared`: each process
    casts its share of the faces' rays, :func:`vlmfit.internal.shared_light_visibility`).

    Computed `face_block` faces at a time (default: as many as the render budget's ray
    batch holds, :func:`vlmfit._shading.render_memory.phase1_face_blocks`); each face's radiance
    depends on that face alone."""
    lights = tuple(lights)
    t = vlm.num_faces
    if face_block is None:
        face_block = phase1_face_blocks(t, samples_per_face(quadrature, orders),
                                        lights=len(lights))
    if t > face_block:
        parts = []
        for a in range(0, t, face_block):
            b = min(a + face_block, t)
            parts.append(np.asarray(vlm_face_radiance(
                scene, face_slice(vlm, a, b), lights, shadows, quadrature,
                None if orders is None else np.asarray(orders)[a:b], shared, face_block=t)))
        return jax.numpy.asarray(np.concatenate(parts))
    visibility = shared_light_visibility if shared else vlm_light_visibility
    vis = (visibility(scene, vlm, lights, quadrature=quadrature, orders=orders)
           if shadows and lights else None)
    return vlm_radiance(vlm, lights, vis, quadrature, orders)


def render_blocks(vlm, camera, model=None, grid=None, supersample: int = 1,
                  receivers: int | None = None, budget: int | None = None,
                  capacity: int | None = None) -> RenderBlocks:
    """How :func:`render_view` would cut phase 2 of `vlm` seen by `camera` under the
    render budget (`budget` bytes; default :func:`vlmfit.render_memory_budget`), for
    `receivers` (default: every pixel's `supersample^2` samples, an upper bound); with
    `grid`, or a grid of `capacity` candidates not built yet.

    Raises the one-line :class:`VlmfitError` that :func:`render_view` raises before any
    work when the render cannot be cut small enough (a command can call this first).
    `model`: as :func:`render_view`'s (`None`: the one `vlm` records, else the seed's)."""
    model = model_of(vlm, model)
    n = (int(camera.width) * int(camera.height) * int(supersample) ** 2
         if receivers is None else int(receivers))
    keep = model.indirect_shadows and model.occlusion_keep is not None
    if grid is not None:
        capacity = int(grid.capacity)
    return plan_blocks(n, vlm.num_faces, capacity, whole_rows=keep, budget=budget)


_shade_indirect_jit = jax.jit(shade_indirect, static_argnames=("chunk_size", "occlusion_slots"))


def render_view(scene, vlm, camera, lights=None, grid=None, shadows: bool = True,
                supersample: int = 1, gbuffer: GBuffer | None = None,
                indirect_only: bool = False, model=None, progress=None,
                mesh=None, budget: int | None = None) -> RenderResult:
    """Render a view with the JAX model.

    **Arguments:**

    - `scene`, `vlm`: the :class:`Scene` and :class:`VLM`.
    - `camera`: a :class:`Camera`; `lights`: real lights (default: the scene's).
    - `grid`: optional :class:`Grid` for phase 2.
    - `shadows`: shadow rays for direct light and phase 1.
    - `supersample`: `k` for `k x k` jittered samples per pixel (1 = pixel centres).
    - `gbuffer`: reuse a G-buffer made by :func:`render_gbuffer`.
    - `indirect_only`: skip the direct light (`direct` is then zeros).
    - `model`: the :class:`ShadingModel` (or its name, "seed" / "shadowed" / "real" /
      "large"); `None` = the model `vlm` records (`VLM.model`, from its file), else the
      seed's (centroid phase 1, no indirect shadows). Its `exclusion =
      "visibility"` turns the receivers' id test off; `phase1_spacing` sets phase-1
      samples by face size. With a grid, indirect shadows are cast for each
      receiver's candidates only.
    - `progress`: optional `progress(done, total)` callback (receivers, times the blocks
      of faces when faces are split) for the occlusion rays (the grid's candidates' or
      every pair's).
    - `mesh`: optional receiver mesh (:func:`vlmfit.receiver_mesh`): phase 2 is split
      over its devices by pixel, and with several processes each one casts the indirect
      shadow rays of its own pixels only, its band of the G-buffer's rows and its share
      of the phase-1 rays (:mod:`vlmfit._parallel.process_share`); every process gets the whole
      image. The direct light is computed whole by each process.
    - `budget`: bytes of phase-1 and phase-2 blocks at a time (default
      :func:`vlmfit.render_memory_budget`: `VLMFIT_RENDER_MEMORY`, else from the
      available memory); a render that cannot be cut to fit is refused with a
      :class:`VlmfitError` before any work (:func:`render_blocks`).
    """
    model = model_of(vlm, model)
    lights = tuple(scene.lights if lights is None else lights)
    render_blocks(vlm, camera, model, grid, supersample,
                  None if gbuffer is None else len(gbuffer.covered()[0]), budget)
    if gbuffer is not None:
        gb = gbuffer
    elif mesh is not None:
        gb = shared_gbuffer(scene, camera, supersample)
    else:
        gb = render_gbuffer(scene, camera, supersample)
    p, n, a, i = gb.covered()
    if model.exclusion == "visibility":  # no receiver shares an id with a VLM face
        i = np.full_like(i, no_shared_id(vlm.ids))
    orders = model.phase1_orders(vlm.triangles)
    radiance = vlm_face_radiance(scene, vlm, lights, shadows, model.quadrature, orders,
                                 shared=mesh is not None,
                                 face_block=None if budget is None else phase1_face_blocks(
                                     vlm.num_faces, samples_per_face(model.quadrature, orders),
                                     budget, len(lights)))
    plan = render_blocks(vlm, camera, model, grid, receivers=len(p), budget=budget)
    ind = _indirect(scene, vlm, p, n, a, i, radiance, grid, model, progress, plan,
                    mesh if len(p) else None)
    if indirect_only or not lights:
        d = np.zeros_like(ind)
    else:
        vis = light_visibility(scene, p, n, lights) if shadows else None
        d = np.asarray(shade_direct(p, n, a, lights, vis))
    direct = gb.resolve(gb.scatter(d))
    indirect = gb.resolve(gb.scatter(ind))
    return RenderResult(direct, indirect, direct + indirect, gb, np.asarray(radiance), plan)



class _Occlusion:
    """The indirect-shadow factors of one render's blocks: the faces' sample points are
    computed once, each block casts its receivers' rays to its faces' samples."""

    def __init__(self, scene, vlm, grid, model, radiance, ray_budget):
        self.scene, self.vlm, self.grid = scene, vlm, grid
        self.kw = model.occlusion_kwargs(vlm.triangles)
        self.kw["ray_budget"] = int(ray_budget)
        if model.occlusion_keep is not None:
            self.kw["importance"] = np.asarray(radiance, np.float64).clip(min=0).sum(-1)
        self.on = model.indirect_shadows
        self.samples = None
        if self.on:
            sample_kw = {k: v for k, v in self.kw.items()
                         if k not in ("ray_budget", "importance")}
            self.samples = occlusion_samples(scene, vlm, **sample_kw)

    def __call__(self, p, n, faces, progress):
        """`(occlusion or None, per_slot)` of receivers `p, n` and faces `faces = (a, b)`
        (with a grid: the receivers' candidate slots)."""
        if not self.on:
            return None, False
        if self.grid is not None:
            # rays only for the receivers' candidates: N x K, not N x T
            return vlm_occlusion_pairs(self.scene, self.vlm, p, n,
                                       np.asarray(self.grid.query(p)), progress=progress,
                                       samples=self.samples, **self.kw), True
        rng = None if faces == (0, self.vlm.num_faces) else faces
        return vlm_occlusion(self.scene, self.vlm, p, n, progress=progress,
                             face_range=rng, samples=self.samples, **self.kw), False


def _pad(x, rows: int):
    """`x (N, ...)` padded to `rows` rows with copies of row 0."""
    x = np.asarray(x)
    if x.shape[0] >= rows:
        return x
    return np.concatenate([x, np.repeat(x[:1], rows - x.shape[0], 0)])


def _block_progress(progress, offset: int, total: int):
    if progress is None:
        return None
    return lambda done, _total: progress(offset + done, total)


def _indirect(scene, vlm, p, n, a, i, radiance, grid, model, progress, plan, mesh=None):
    """Phase 2 of receivers `p, n, a, i` over the blocks of `plan`: `(N, 3)`. One block is
    the whole computation as it was before blocks; several pad each to the plan's shape
    (rows with copies of row 0, faces with copies of the block's first face that emit
    nothing), so one compiled kernel serves them all, and sum the blocks of faces. With
    a `mesh`, each block's rows are split over it (:func:`_sharded_block`)."""
    occlusion = _Occlusion(scene, vlm, grid, model, radiance, plan.ray_budget)
    t = vlm.num_faces
    if plan.count == 1:
        if mesh is not None:
            return _sharded_block(occlusion, (0, t), vlm, p, n, a, i, radiance, grid, mesh,
                                  None, progress)
        occ, slots = occlusion(p, n, (0, t), progress)
        return np.asarray(_shade_indirect_jit(p, n, a, i, vlm, radiance, grid=grid,
                                              occlusion=occ, occlusion_slots=slots))
    rows, cols = plan.rows, plan.columns
    chunk = min(max(256, DEFAULT_PAIR_BUDGET // max(cols, 1)), rows)
    radiance = np.asarray(radiance, np.float32)
    out = np.zeros((len(p), 3), np.float32)
    ranges = plan.column_ranges() if grid is None else [(0, t)]
    total = len(p) * len(ranges)
    for r0, r1 in plan.row_ranges():
        for j, (f0, f1) in enumerate(ranges):
            vlm_b, rad_b = vlm, radiance
            if (f0, f1) != (0, t):
                idx = np.full(cols, f0)  # faces f0:f1, then copies of f0 that emit nothing
                idx[:f1 - f0] = np.arange(f0, f1)
                vlm_b = type(vlm)(vlm.vertices, vlm.faces[idx], vlm.colors[idx],
                                  vlm.ids[idx], vlm.names)
                rad_b = radiance[idx]
                rad_b[f1 - f0:] = 0.0
            blk = [x[r0:r1] for x in (p, n, a, i)]
            prog = _block_progress(progress, r0 * len(ranges) + j * (r1 - r0), total)
            if mesh is not None:
                ind = _sharded_block(occlusion, (f0, f1), vlm_b, *blk, rad_b, grid, mesh,
                                     chunk, prog)
            else:
                occ, slots = occlusion(*blk[:2], (f0, f1), prog)
                occ = None if occ is None else _pad(_pad_columns(occ, cols, grid), rows)
                blk = [_pad(x, rows) for x in blk]
                ind = np.asarray(_shade_indirect_jit(*blk, vlm_b, rad_b, grid=grid,
                                                     chunk_size=chunk, occlusion=occ,
                                                     occlusion_slots=slots))
            if j == 0:
                out[r0:r1] = ind[:r1 - r0]
            else:
                out[r0:r1] += ind[:r1 - r0]
    return out


def _pad_columns(occ, cols: int, grid):
    """Dense occlusion `(R, F)` padded with zeros to `cols` faces (a grid's is per slot)."""
    if grid is not None or occ.shape[1] >= cols:
        return occ
    return np.pad(occ, ((0, 0), (0, cols - occ.shape[1])))


def _sharded_block(occlusion, faces, vlm, p, n, a, i, radiance, grid, mesh, chunk, progress):
    """Phase 2 of a block over the mesh: this process ray-casts its own rows' shadows
    only (to `faces = (a, b)` of the whole VLM; `vlm` and `radiance` are the block's)."""
    rows = padded_rows(len(p), mesh)
    pad = rows - len(p)
    p, n, a, i = (np.concatenate([x, np.repeat(x[:1], pad, 0)]) if pad else x
                  for x in (p, n, a, i))
    start, stop = process_rows(rows, mesh)
    occ, slots = occlusion(p[start:stop], n[start:stop], faces, progress)
    glob = [global_rows(x[start:stop], rows, mesh) for x in
            (p.astype(np.float32), n.astype(np.float32), a.astype(np.float32),
             i.astype(np.int32))]
    if occ is not None:
        occ = global_rows(_pad_columns(occ, vlm.num_faces, grid).astype(np.float32), rows,
                          mesh)
    out = shade_rows(*glob, vlm, jax.numpy.asarray(radiance), grid, occ, mesh=mesh,
                     chunk_size=chunk, occlusion_slots=slots, shade=shade_indirect)
    return gather_rows(out)[:rows - pad]
