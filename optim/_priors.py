"""Priors of the fit, as residual vectors (each `sqrt(weight) * r`, so `0.5 * |r|^2` is
the penalty a least-squares solver minimises).

- :func:`behind_residuals`: the VLM stays behind the real surface it stands for
  (seed 3.4): `relu(n_real . (v - p_real) + margin) / 0.01 m` for each face corner, where
  `(p_real, n_real)` is the real surface plane in front of the face's start position.
- :func:`area_residuals`: no collapse: `relu(1 - area / start_area)`.
- :func:`normal_residuals`: no flipping: `1 - n . n_start` (0 unchanged, 2 flipped).
- :func:`smoothness_residuals`: colours of edge-neighbouring faces of one object close.
- :func:`ridge_residuals`: colours close to the start colours (or to a multiple of them,
  `Priors.ridge_gain`).

:func:`real_surface_planes` finds the planes from the start geometry by ray casting.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

BEHIND_LENGTH = 0.01  # metres: 1 cm in front of the surface is a residual of 1


@dataclasses.dataclass(frozen=True)
class Priors:
    """Prior weights (0 disables one) and the behind-surface `margin` in metres (a
    positive margin asks the VLM to stay at least that far behind). `ridge_gain`: the
    ridge pulls the colours towards `g x` the start colours instead of the start colours,
    `g` the least-squares scale of the start colours on the training data (found by the
    exact colour stage, :func:`optim.fit_colors_linear`): a VLM whose faces are smaller
    than the surfaces they stand for (faces clustered across objects cover about 80 % of
    Sponza's visible area at 2,000 faces) keeps the start's colour ratios, not its
    energy deficit."""

    behind: float = 1.0
    area: float = 0.05
    normal: float = 0.05
    smooth: float = 0.0
    ridge: float = 1e-2
    margin: float = 0.0
    ridge_gain: bool = False


def real_surface_planes(scene, vlm, max_distance: float = 0.1):
    """The real surface in front of each start VLM face: `(points (T, 3), normals (T, 3),
    found (T,) bool)`. A ray from the face centroid along its normal that meets a scene
    face of the same object id within `max_distance` gives the plane; otherwise the
    nearest scene face of that id (by centroid) whose normal agrees; otherwise none. A
    plane that the start face already lies partly in front of is moved forward to the
    face's front-most corner (the prior then keeps it from moving further forward)."""
    c = np.asarray(vlm.centroids, np.float64)
    n = np.asarray(vlm.normals, np.float64)
    ids = np.asarray(vlm.ids)
    t, prim = scene.ray_caster.intersect(c - 1e-6 * n, n)
    hit = (prim >= 0) & (t <= max_distance)
    safe = np.maximum(prim, 0)
    hit &= scene.ids[safe] == ids
    pts = np.where(hit[:, None], c + np.where(hit, t, 0)[:, None] * n, 0.0)
    nrm = np.where(hit[:, None], scene.normals[safe], 0.0)
    found = hit.copy()
    sc = scene.triangles.mean(1)
    for k in np.flatnonzero(~hit):
        cand = np.flatnonzero((scene.ids == ids[k]) & (scene.normals @ n[k] > 0.9))
        if len(cand) == 0:
            continue
        j = cand[np.argmin(np.linalg.norm(sc[cand] - c[k], axis=1))]
        pts[k], nrm[k], found[k] = scene.triangles[j, 0], scene.normals[j], True
    # orient the real normal towards the VLM's emitting side
    flip = np.sum(nrm * n, 1) < 0
    nrm[flip] *= -1
    # a start face already in front of its plane (a decimated or merged face, whose plane
    # came from the nearest parallel scene face) may not move further forward: its plane
    # moves up to its front-most corner, so the start itself costs nothing
    tri = np.asarray(vlm.triangles, np.float64)
    ahead = np.max(np.einsum("tkj,tj->tk", tri - pts[:, None, :], nrm), axis=1)
    shift = np.where(found, np.maximum(ahead, 0.0), 0.0)
    pts = pts + shift[:, None] * nrm
    return pts.astype(np.float32), nrm.astype(np.float32), found


def face_neighbours(faces: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """`(P, 2)` pairs of faces of one object that share an edge."""
    faces = np.asarray(faces)
    edges = {}
    pairs = set()
    for t, f in enumerate(faces):
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            key = (min(a, b), max(a, b))
            for u in edges.get(key, ()):
                if ids[u] == ids[t]:
                    pairs.add((u, t))
            edges.setdefault(key, []).append(t)
    return np.array(sorted(pairs), np.int32).reshape(-1, 2)


def behind_residuals(triangles, plane_points, plane_normals, found, margin=0.0):
    """`(T, 3)`: how far each face corner is in front of its real surface (`>= 0`)."""
    s = jnp.einsum("tkj,tj->tk", triangles - plane_points[:, None, :], plane_normals)
    return jnp.where(found[:, None], jnp.maximum(s + margin, 0.0), 0.0) / BEHIND_LENGTH


def _scaled_normals(triangles):
    return jnp.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])


def area_residuals(triangles, start_areas):
    """`(T,)`: relative area lost, `relu(1 - area / start_area)`."""
    sn = _scaled_normals(triangles)
    a2 = jnp.sum(sn * sn, -1)
    area = 0.5 * jnp.sqrt(jnp.maximum(a2, 1e-30))
    return jnp.maximum(1.0 - area / jnp.maximum(start_areas, 1e-12), 0.0)


def normal_residuals(triangles, start_normals):
    """`(T,)`: `1 - n . n_start` (0 = unchanged orientation, 2 = flipped)."""
    sn = _scaled_normals(triangles)
    norm = jnp.sqrt(jnp.maximum(jnp.sum(sn * sn, -1), 1e-30))
    return 1.0 - jnp.sum(sn * start_normals, -1) / norm


def smoothness_residuals(colors, pairs):
    """`(P, 3)`: colour differences of neighbouring faces."""
    if pairs.shape[0] == 0:
        return jnp.zeros((0, 3), colors.dtype)
    return colors[pairs[:, 0]] - colors[pairs[:, 1]]


def ridge_residuals(colors, start_colors):
    """`(T, 3)`: colour change from the start."""
    return colors - start_colors
