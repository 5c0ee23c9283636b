"""Radiance-driven footprints: which scene surfaces one VLM face stands for.

A VLM face re-emits one radiance, so its footprint should be small where the one-bounce
radiance varies and large where it is smooth, including under lights that the training
views do not have. The rule here, chosen only from the training views' lights and the
geometry:

1. **Cells.** The visible scene faces are split into the cells of their lattices of
   order `ceil(longest edge / cell_size)` (:func:`vlmfit.internal.lattice_subdivide`), so a large
   floor is not one indivisible unit.
2. **Anticipated lights.** The training lights plus the midpoint of every pair of
   positional training lights (:func:`anticipated_lights`): light positions inside the
   region the training lights span, where a new light is likely to be.
3. **Radiance per cell and light.** `luminance(albedo) * E_l / pi` at each cell's
   centroid, shadowed by one ray per light (:func:`cell_radiance`).
4. **Clusters.** :func:`optim.radiance_clusters`: top-down splits of the cluster whose
   radiance varies most (area-weighted squared deviation from its mean, each light
   normalised to mean 1, summed over lights) plus a geometric spread term (weight 0.3),
   along the feature axis that lowers that cost most; a cluster whose cells lie in pieces
   more than :data:`optim._cluster.MAX_GAP` apart is split at that gap first (its one
   triangle would bridge the gap in mid-air).
"""

from __future__ import annotations

import itertools

import jax
import numpy as np

import vlmfit

CELL_SIZE = 1.0  # metres: the longest edge of a clustering cell
# share of the radiance variation that each anticipated (midpoint) light counts for,
# against 1 for a training light (chosen with GEOMETRY_WEIGHT)
MIDPOINT_WEIGHT = 1.0


def anticipated_lights(lights) -> tuple:
    """The training `lights` and, for every pair of positional ones (point and spot
    lights), a point light at their midpoint with their mean intensity (W/sr)."""
    lights = tuple(lights)
    pos = [lt for lt in lights if not isinstance(lt, vlmfit.DirectionalLight)]
    extra = tuple(
        vlmfit.PointLight(0.5 * (np.asarray(a.position, np.float64)
                                 + np.asarray(b.position, np.float64)),
                          0.5 * (np.asarray(a.intensity, np.float64)
                                 + np.asarray(b.intensity, np.float64)))
        for a, b in itertools.combinations(pos, 2))
    return lights + extra


def footprint_cells(tri, cell_size: float = CELL_SIZE):
    """`(cells (C, 3, 3) float64, parent (C,) int64)`: triangles `tri (T, 3, 3)` metres
    split into the cells of their order-`ceil(longest edge / cell_size)` lattices
    (order 1..64)."""
    orders = vlmfit.internal.face_orders(tri, cell_size, 1, 64)
    return vlmfit.internal.lattice_subdivide(np.asarray(tri, np.float64), orders)


def cell_radiance(scene, cells, albedo, lights, chunk: int = 1 << 17) -> np.ndarray:
    """`(C, L)` float64 one-bounce radiance (W/m^2/sr, luminance = mean of RGB) of each
    cell `cells (C, 3, 3)` of albedo `albedo (C, 3)` under each light separately, at its
    centroid, shadowed by one ray per light against `scene`."""
    cells = np.asarray(cells, np.float64)
    nrm = np.cross(cells[:, 1] - cells[:, 0], cells[:, 2] - cells[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    cen = cells.mean(1)
    lum = np.asarray(albedo, np.float64).mean(1)
    out = np.zeros((len(cells), len(lights)))
    chunk = min(chunk, max(len(cells), 1))
    for s in range(0, len(cells), chunk):
        e = min(s + chunk, len(cells))
        vis = vlmfit.internal.shadow_ray_visibility(scene.ray_caster,
                                           cen[s:e] + vlmfit.internal.SHADOW_EPS * nrm[s:e], lights)
        # every call has the chunk's shape (the last one padded): one compilation
        pad = chunk - (e - s)
        p = np.pad(cen[s:e], ((0, pad), (0, 0))).astype(np.float32)
        q = np.pad(nrm[s:e], ((0, pad), (0, 0))).astype(np.float32)
        v = np.pad(vis, ((0, pad), (0, 0)))
        for k, light in enumerate(lights):
            irr = _irradiance((light,), p, q, v[:, k:k + 1])
            out[s:e, k] = np.asarray(irr, np.float64)[: e - s].mean(1)
    return np.maximum(out, 0.0) * lum[:, None] / np.pi


@jax.jit
def _irradiance(lights, points, normals, visibility):
    return vlmfit.internal.lights_irradiance(lights, points, normals, visibility)


def radiance_footprints(scene, tri, albedo, lights, budget: int, cell_size: float = CELL_SIZE,
                        geometry: float | None = None, combine: str = "sum",
                        anticipate: bool = True, midpoint_weight: float = MIDPOINT_WEIGHT,
                        planarity: float | None = None, max_gap: float | None = None,
                        progress=None):
    """The footprints of the module docstring for faces `tri (T, 3, 3)` (metres) of albedo
    `albedo (T, 3)` of `scene`, lit by the training `lights`.

    Returns `(cells (C, 3, 3), parent (C,), labels (C,))`: the cells, the face of `tri`
    each belongs to, and exactly `min(budget, C)` clusters. `anticipate=False` uses the
    training lights alone; `planarity`: :func:`optim.radiance_clusters`' planarity weight
    (default :data:`PLANARITY_WEIGHT`); `max_gap`: its gap split over the cells'
    centroids (metres, default :data:`optim._cluster.MAX_GAP`; `float("inf")`: off).
    `progress(done, total)` as :func:`optim.radiance_clusters`."""
    from ._cluster import (
        GEOMETRY_WEIGHT,
        MAX_GAP,
        PLANARITY_WEIGHT,
        face_features,
        radiance_clusters,
    )

    cells, parent = footprint_cells(tri, cell_size)
    alb = np.asarray(albedo, np.float64)[parent]
    lights = tuple(lights)
    lts = anticipated_lights(lights) if anticipate else lights
    rad = cell_radiance(scene, cells, alb, lts)
    area, feat = face_features(cells, alb)
    weights = np.where(np.arange(len(lts)) < len(lights), 1.0, float(midpoint_weight))
    labels = radiance_clusters(area, feat, rad, budget,
                               GEOMETRY_WEIGHT if geometry is None else geometry, combine,
                               weights, progress=progress,
                               planarity=PLANARITY_WEIGHT if planarity is None else planarity,
                               positions=np.asarray(cells, np.float64).mean(1),
                               max_gap=MAX_GAP if max_gap is None else max_gap)
    return cells, parent, labels
