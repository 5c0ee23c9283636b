"""Shadow rays: real-light visibility for receivers and for VLM faces.

A VLM face sits slightly *behind* the real surface it stands for (seed 3.4), so a
shadow ray from its centroid would hit that very surface. :func:`vlm_light_visibility`
therefore shoots from the corresponding real surface point: it casts a ray from the
centroid along the face normal and, if it meets a scene face of the same object id
within `max_offset`, starts the shadow ray there (lifted by `eps`).
"""

from __future__ import annotations

import numpy as np

from ._lights import DirectionalLight

SHADOW_EPS = 1e-4  # metres


def shadow_ray_visibility(caster, origins, lights, eps: float = SHADOW_EPS, dtype=np.float64):
    """`(N, L)` float32 in {0, 1}: is light `l` unoccluded from `origins (N, 3)`?

    One occlusion ray per origin and light, stopped `eps` short of a positional light
    (directional lights: unbounded). `dtype` is the precision of the ray set-up (the
    reference renderer uses float32 for speed; embree itself is float32)."""
    origins = np.asarray(origins, dtype)
    out = np.ones((len(origins), len(lights)), np.float32)
    for k, light in enumerate(lights):
        if isinstance(light, DirectionalLight):
            d = np.broadcast_to(-np.asarray(light.direction, dtype), origins.shape)
            tmax = np.full(len(origins), 1e30, dtype)
        else:
            d = np.asarray(light.position, dtype)[None] - origins
            dist = np.linalg.norm(d, axis=1)
            d = d / np.maximum(dist, 1e-30)[:, None]
            tmax = np.maximum(dist - eps, 0.0)
        out[:, k] = ~caster.occluded(origins, d, tmax)
    return out


def light_visibility(scene, points, normals, lights, eps: float = SHADOW_EPS):
    """`(N, L)` float32 in {0, 1}: is light `l` visible from receiver `n`?

    `points (N, 3)` and `normals (N, 3)` (facing the side being shaded): each shadow
    ray starts `eps` metres off the surface."""
    p = np.asarray(points, np.float64) + eps * np.asarray(normals, np.float64)
    return shadow_ray_visibility(scene.ray_caster, p, lights, eps)


def vlm_surface_points(scene, vlm, max_offset: float = 0.05, eps: float = SHADOW_EPS):
    """Where each VLM face's shadow rays start: `(T, 3)` float64.

    The real surface point in front of the face's centroid (a scene face of the same
    object id, hit within `max_offset` metres along the face normal) lifted by `eps`;
    the centroid lifted by `eps` where no such surface is found."""
    c = np.asarray(vlm.centroids, np.float64)
    n = np.asarray(vlm.normals, np.float64)
    t, prim = scene.ray_caster.intersect(c - 1e-6 * n, n)
    own = (prim >= 0) & (t <= max_offset)
    own &= scene.ids[np.maximum(prim, 0)] == np.asarray(vlm.ids)
    t_own = np.where(own, t, 1e-6)  # t is inf for misses: keep inf * 0 out
    start = np.where(own[:, None], c + (t_own[:, None] - 1e-6) * n, c)
    return start + eps * n


def vlm_light_visibility(scene, vlm, lights, max_offset: float = 0.05,
                         eps: float = SHADOW_EPS):
    """`(T, L)` float32 in {0, 1}: does real light `l` reach VLM face `t`? Feed it to
    :func:`vlmfit.vlm_radiance` as `visibility`."""
    starts = vlm_surface_points(scene, vlm, max_offset, eps)
    return shadow_ray_visibility(scene.ray_caster, starts, lights, eps)
