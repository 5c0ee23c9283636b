"""New face colours for a :class:`Renderer`'s VLM without re-uploading it.

Colours enter the frame linearly: phase 1 is `colors * E / pi`, and nothing else of the
VLM (triangles, face samples, the real surface points in front of them, hemicubes or
exact-ray visibility, grid candidates) depends on them. :func:`recolor` therefore only

- rewrites the colour row of the phase-1 face records (binding 6, read by the GPU phase
  1 each frame), and
- scales phase-1 radiance computed elsewhere (the JAX model's, kept per shadow setting
  for models with per-face sample orders, or one uploaded by `set_radiance`) face by
  face and channel by channel by `new / old`; a channel whose old colour is 0 has no
  irradiance to scale, so those caches are dropped and computed once more.

The VLM's upload number (`vlm_upload`) is kept: its geometry did not change.
"""

from __future__ import annotations

import numpy as np

from vlmfit import VlmfitError

_PHASE1_ROW = 1  # the colour row of a face's (4, 4) float32 phase-1 record


def recolor(renderer, colors) -> None:
    """Give the renderer's VLM the face colours `colors (T, 3)` (linear HDR, `>= 0`) for
    the next frames, recomputing no phase-1 irradiance or visibility."""
    if renderer.vlm is None:
        raise VlmfitError("renderer: no VLM set (call set_vlm first)")
    t = renderer.num_faces
    new = np.asarray(colors, np.float32)
    if new.shape != (t, 3) or not np.all(np.isfinite(new)) or np.any(new < 0):
        raise VlmfitError(f"recolor: colours must be ({t}, 3), finite and >= 0, got "
                          f"{new.shape}")
    old = np.asarray(renderer.vlm.colors, np.float32)
    buf = renderer._ssbo["phase1"]
    p1 = np.frombuffer(buf.read(size=t * 64), np.float32).reshape(t, 4, 4).copy()
    p1[:, _PHASE1_ROW, :3] = new
    buf.write(p1.tobytes())
    renderer.vlm = renderer.vlm.with_colors(new)
    scalable = np.all((old > 0) | (new == 0))
    ratio = np.where(old > 0, new / np.where(old > 0, old, 1.0), 0.0).astype(np.float32)
    if scalable:
        for r4 in renderer._jax_phase1.values():
            r4[:t, :3] *= ratio
    else:
        renderer._jax_phase1 = {}
    if renderer._uploaded_radiance is not None:
        if scalable:
            renderer.set_radiance(renderer._uploaded_radiance * ratio)
        else:
            raise VlmfitError("recolor: an uploaded phase-1 radiance cannot be given colour "
                              "where the old colour was 0; upload it again")
