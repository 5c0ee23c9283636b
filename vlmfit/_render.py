"""The JAX renderer: a view of a scene lit directly and through a VLM.

`render_view` = ray-cast G-buffer -> direct light with shadow rays -> phase 1 (VLM
face radiance, shadowed from the real surface point) -> phase 2 (clipped form factors,
id exclusion or not, optional grid) -> images resolved over the pixel's samples.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ._distributed import gather_rows, global_rows, padded_rows, process_rows
from ._gbuffer import GBuffer, render_gbuffer
from ._process_share import shared_gbuffer, shared_light_visibility
from ._shading import shade_direct, shade_indirect, vlm_radiance
from ._shading_model import model_of, no_shared_id
from ._sharded_shading import shade_rows
from ._visibility import (
    light_visibility,
    vlm_light_visibility,
    vlm_occlusion,
    vlm_occlusion_pairs,
)


@dataclasses.dataclass(frozen=True)
class RenderResult:
    """`direct`, `indirect`, `combined`: `(H, W, 3)` float32 linear radiance images;
    `gbuffer`: the :class:`GBuffer`; `radiance`: `(T, 3)` phase-1 VLM face radiance."""

    direct: np.ndarray
    indirect: np.ndarray
    combined: np.ndarray
    gbuffer: GBuffer
    radiance: np.ndarray


def vlm_face_radiance(scene, vlm, lights, shadows: bool = True, quadrature: int = 1,
                      orders=None, shared: bool = False):
    """Phase 1 with shadow rays from the real surface points: `(T, 3)` radiance
    (`quadrature = m`: averaged over `m^2` samples per face; `orders (T,)`: a lattice
    order per face instead, :meth:`ShadingModel.phase1_orders`; `shared`: each process
    casts its share of the faces' rays, :func:`vlmfit.shared_light_visibility`)."""
    visibility = shared_light_visibility if shared else vlm_light_visibility
    vis = (visibility(scene, vlm, lights, quadrature=quadrature, orders=orders)
           if shadows and lights else None)
    return vlm_radiance(vlm, lights, vis, quadrature, orders)


_shade_indirect_jit = jax.jit(shade_indirect, static_argnames=("chunk_size", "occlusion_slots"))


def render_view(scene, vlm, camera, lights=None, grid=None, shadows: bool = True,
                supersample: int = 1, gbuffer: GBuffer | None = None,
                indirect_only: bool = False, model=None, progress=None,
                mesh=None) -> RenderResult:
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
    - `progress`: optional `progress(done, total)` callback (receivers) for the
      occlusion rays (the grid's candidates' or every pair's).
    - `mesh`: optional receiver mesh (:func:`vlmfit.receiver_mesh`): phase 2 is split
      over its devices by pixel, and with several processes each one casts the indirect
      shadow rays of its own pixels only, its band of the G-buffer's rows and its share
      of the phase-1 rays (:mod:`vlmfit._process_share`); every process gets the whole
      image. The direct light is computed whole by each process.
    """
    model = model_of(vlm, model)
    lights = tuple(scene.lights if lights is None else lights)
    if gbuffer is not None:
        gb = gbuffer
    elif mesh is not None:
        gb = shared_gbuffer(scene, camera, supersample)
    else:
        gb = render_gbuffer(scene, camera, supersample)
    p, n, a, i = gb.covered()
    if model.exclusion == "visibility":  # no receiver shares an id with a VLM face
        i = np.full_like(i, no_shared_id(vlm.ids))
    radiance = vlm_face_radiance(scene, vlm, lights, shadows, model.quadrature,
                                 model.phase1_orders(vlm.triangles), shared=mesh is not None)
    if mesh is not None and len(p):
        ind = _sharded_indirect(scene, vlm, p, n, a, i, radiance, grid, model, mesh, progress)
    else:
        ind = _indirect(scene, vlm, p, n, a, i, radiance, grid, model, progress)
    if indirect_only or not lights:
        d = np.zeros_like(ind)
    else:
        vis = light_visibility(scene, p, n, lights) if shadows else None
        d = np.asarray(shade_direct(p, n, a, lights, vis))
    direct = gb.resolve(gb.scatter(d))
    indirect = gb.resolve(gb.scatter(ind))
    return RenderResult(direct, indirect, direct + indirect, gb, np.asarray(radiance))


def _occlusion(scene, vlm, p, n, grid, model, progress, radiance):
    """Indirect-shadow factors of receivers `p, n`: `(occlusion or None, per_slot)`.
    With `model.occlusion_keep`, pairs are ranked by form factor times the face's
    phase-1 `radiance (T, 3)` summed over channels."""
    kw = model.occlusion_kwargs(vlm.triangles)
    if model.occlusion_keep is not None:
        kw["importance"] = np.asarray(radiance, np.float64).clip(min=0).sum(-1)
    if model.indirect_shadows and grid is not None:
        # rays only for the receivers' candidates: N x K, not N x T
        return vlm_occlusion_pairs(scene, vlm, p, n, np.asarray(grid.query(p)),
                                   progress=progress, **kw), True
    if model.indirect_shadows:
        return vlm_occlusion(scene, vlm, p, n, progress=progress, **kw), False
    return None, False


def _indirect(scene, vlm, p, n, a, i, radiance, grid, model, progress):
    occ, slots = _occlusion(scene, vlm, p, n, grid, model, progress, radiance)
    return np.asarray(_shade_indirect_jit(p, n, a, i, vlm, radiance, grid=grid,
                                          occlusion=occ, occlusion_slots=slots))


def _sharded_indirect(scene, vlm, p, n, a, i, radiance, grid, model, mesh, progress):
    """Phase 2 over the mesh: this process ray-casts its own rows' shadows only."""
    rows = padded_rows(len(p), mesh)
    pad = rows - len(p)
    p, n, a, i = (np.concatenate([x, np.repeat(x[:1], pad, 0)]) if pad else x
                  for x in (p, n, a, i))
    start, stop = process_rows(rows, mesh)
    occ, slots = _occlusion(scene, vlm, p[start:stop], n[start:stop], grid, model, progress,
                            radiance)
    glob = [global_rows(x[start:stop], rows, mesh) for x in
            (p.astype(np.float32), n.astype(np.float32), a.astype(np.float32),
             i.astype(np.int32))]
    occ = None if occ is None else global_rows(occ.astype(np.float32), rows, mesh)
    out = shade_rows(*glob, vlm, jax.numpy.asarray(radiance), grid, occ, mesh=mesh,
                     chunk_size=None, occlusion_slots=slots)
    return gather_rows(out)[:rows - pad]
