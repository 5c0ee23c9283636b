"""The JAX renderer: a view of a scene lit directly and through a VLM.

`render_view` = ray-cast G-buffer -> direct light with shadow rays -> phase 1 (VLM
face radiance, shadowed from the real surface point) -> phase 2 (clipped form factors,
id exclusion or not, optional grid) -> images resolved over the pixel's samples.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ._gbuffer import GBuffer, render_gbuffer
from ._shading import shade_direct, shade_indirect, vlm_radiance
from ._shading_model import no_shared_id, shading_model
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
                      orders=None):
    """Phase 1 with shadow rays from the real surface points: `(T, 3)` radiance
    (`quadrature = m`: averaged over `m^2` samples per face; `orders (T,)`: a lattice
    order per face instead, :meth:`ShadingModel.phase1_orders`)."""
    vis = (vlm_light_visibility(scene, vlm, lights, quadrature=quadrature, orders=orders)
           if shadows and lights else None)
    return vlm_radiance(vlm, lights, vis, quadrature, orders)


_shade_indirect_jit = jax.jit(shade_indirect, static_argnames=("chunk_size", "occlusion_slots"))


def render_view(scene, vlm, camera, lights=None, grid=None, shadows: bool = True,
                supersample: int = 1, gbuffer: GBuffer | None = None,
                indirect_only: bool = False, model=None, progress=None) -> RenderResult:
    """Render a view with the JAX model.

    **Arguments:**

    - `scene`, `vlm`: the :class:`Scene` and :class:`VLM`.
    - `camera`: a :class:`Camera`; `lights`: real lights (default: the scene's).
    - `grid`: optional :class:`Grid` for phase 2.
    - `shadows`: shadow rays for direct light and phase 1.
    - `supersample`: `k` for `k x k` jittered samples per pixel (1 = pixel centres).
    - `gbuffer`: reuse a G-buffer made by :func:`render_gbuffer`.
    - `indirect_only`: skip the direct light (`direct` is then zeros).
    - `model`: the :class:`ShadingModel` (or its name, "seed" / "shadowed" / "real"); `None`
      = the seed's (centroid phase 1, no indirect shadows). Its `exclusion =
      "visibility"` turns the receivers' id test off; `phase1_spacing` sets phase-1
      samples by face size. With a grid, indirect shadows are cast for each
      receiver's candidates only.
    - `progress`: optional `progress(done, total)` callback (receivers) for the
      occlusion rays (the grid's candidates' or every pair's).
    """
    model = shading_model(model)
    lights = tuple(scene.lights if lights is None else lights)
    gb = render_gbuffer(scene, camera, supersample) if gbuffer is None else gbuffer
    p, n, a, i = gb.covered()
    if model.exclusion == "visibility":  # no receiver shares an id with a VLM face
        i = np.full_like(i, no_shared_id(vlm.ids))
    radiance = vlm_face_radiance(scene, vlm, lights, shadows, model.quadrature,
                                 model.phase1_orders(vlm.triangles))
    occ, slots = None, False
    if model.indirect_shadows and grid is not None:
        # rays only for the receivers' candidates: N x K, not N x T
        occ, slots = vlm_occlusion_pairs(scene, vlm, p, n, np.asarray(grid.query(p)),
                                         model.quadrature, progress=progress), True
    elif model.indirect_shadows:
        occ = vlm_occlusion(scene, vlm, p, n, model.quadrature, progress=progress)
    ind = np.asarray(_shade_indirect_jit(p, n, a, i, vlm, radiance, grid=grid,
                                         occlusion=occ, occlusion_slots=slots))
    if indirect_only or not lights:
        d = np.zeros_like(ind)
    else:
        vis = light_visibility(scene, p, n, lights) if shadows else None
        d = np.asarray(shade_direct(p, n, a, lights, vis))
    direct = gb.resolve(gb.scatter(d))
    indirect = gb.resolve(gb.scatter(ind))
    return RenderResult(direct, indirect, direct + indirect, gb, np.asarray(radiance))
