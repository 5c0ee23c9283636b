"""One image of a view, from either backend: what `vlmfit render` runs.

The JAX backend is the model itself (:func:`vlmfit.render_view`); the GL backend is the
real-time renderer (:func:`render.render_frame`) with phase 1 uploaded from the JAX model
by default, so the two differ only where the renderer estimates (pixel sampling, and the
shadowed model's hemicubes when `vlm_shadow_method="hemicube"`) and in float32 round-off
(the large model's keep split, :mod:`render._large_occlusion`).
"""

from __future__ import annotations

import time

import numpy as np

BACKENDS = ("jax", "gl")


def render_image(scene, vlm, view, *, backend: str = "jax", model=None, grid=None,
                 indirect_only: bool = False, shadows: bool = True, supersample: int = 1,
                 gl_phase1: bool = False, vlm_shadow_method: str = "auto"):
    """Render `view` of `scene` lit by `vlm` with one backend.

    **Arguments:**

    - `scene`, `vlm`: a :class:`vlmfit.Scene` and a :class:`vlmfit.VLM`.
    - `view`: a :class:`vlmfit.View` (camera and real lights).
    - `backend`: `"jax"` (:func:`vlmfit.render_view`) or `"gl"` (:func:`render_frame`).
    - `model`: a :class:`vlmfit.ShadingModel` or its name; `None` = the model `vlm`
      records (`VLM.model`), else the seed's.
    - `grid`: optional :class:`vlmfit.Grid` for phase 2.
    - `indirect_only`: return only the VLM's light (else direct + indirect).
    - `shadows`: shadow rays (JAX) / shadow maps (GL) for direct light and phase 1.
    - `supersample`: `k` for `k x k` samples per pixel (JAX only).
    - `gl_phase1`: GL only: phase 1 on the GPU with shadow maps instead of uploading the
      JAX model's (refused for a model with `phase1_spacing`, e.g. `"real"`).
    - `vlm_shadow_method`: GL only, the indirect shadows (:class:`Renderer`; the large
      model needs `"exact"` or `"auto"`).

    **Returns:** `(image, seconds)`: `(H, W, 3)` float32 linear radiance (row 0 at the
    top) and the wall time of the render. Raises :class:`vlmfit.VlmfitError` on options
    the backend does not take.
    """
    from vlmfit import VlmfitError, model_of, render_view, vlm_face_radiance

    if backend not in BACKENDS:
        raise VlmfitError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    model = model_of(vlm, model)
    t0 = time.perf_counter()
    if backend == "gl":
        if supersample != 1:
            raise VlmfitError("supersampling needs the jax backend (gl samples pixel centres)")
        from ._renderer import render_frame

        if gl_phase1 and model.phase1_spacing is not None:
            raise VlmfitError(f"--gl-phase1: the GPU phase 1 has no per-face sample orders "
                              f"(the {model.name} model's phase1_spacing); leave it off")
        radiance = None if gl_phase1 else vlm_face_radiance(
            scene, vlm, tuple(view.lights), shadows, model.quadrature,
            model.phase1_orders(vlm.triangles))
        img = render_frame(scene, vlm, view.camera, view.lights, grid=grid,
                           indirect_only=indirect_only, shadows=shadows, radiance=radiance,
                           model=model, vlm_shadow_method=vlm_shadow_method)
    else:
        res = render_view(scene, vlm, view.camera, view.lights, grid=grid, shadows=shadows,
                          supersample=supersample, indirect_only=indirect_only, model=model)
        img = res.indirect if indirect_only else res.combined
    return np.asarray(img, np.float32), time.perf_counter() - t0
