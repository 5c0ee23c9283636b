"""Two-phase shading: phase 1 (VLM face radiance) and phase 2 (indirect light through
the form factor), the shading models, and rendering a view in blocks under a memory budget.

Modules (their public names are re-exported by :mod:`vlmfit`):

- :mod:`.model`: Which VLM shading model to evaluate: the seed's, or the shadowed extension.
- :mod:`.render`: The JAX renderer: a view of a scene lit directly and through a VLM.
- :mod:`.render_memory`: The memory budget of a render: how :func:`vlmfit.render_view` cuts
  phase 2 (and the indirect shadows it multiplies in) into blocks of receivers x faces, and
  phase 1 into blocks of faces, so that a VLM of any size renders in bounded memory.
- :mod:`.shading`: Two-phase VLM shading (seed 3.3).
- :mod:`.sharded`: Phase 2 split over pixels: :func:`shade_indirect` under `shard_map` on a
  receiver mesh.
"""
