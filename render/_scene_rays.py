"""Exact indirect shadows for small scenes: the scene's triangles in an SSBO, traced by
`shaders/scene_rays.glsl` in the lighting pass.

The shadowed model's visibility `V_t(p)` is, in JAX (:func:`vlmfit.vlm_occlusion`), one
embree occlusion ray per (receiver, face sample). With :class:`render.Renderer`'s
`vlm_shadow_method="exact"` the lighting pass casts those same rays, for every (pixel,
face, sample), against the scene's triangles through a one-level BVH (boxes of
`CLUSTER` triangles of one object, each box slab-tested, its triangles only when the
ray enters it): no hemicube pass and no atlas memory, and a cost per pixel that grows
with `faces x samples x boxes`. `"hemicube"` uses distance maps
(:mod:`render._hemicubes`), for scenes too large for that loop; `"auto"` picks exact up
to `EXACT_MAX_TRIANGLES` scene triangles.
"""

from __future__ import annotations

import numpy as np

from vlmfit import VlmfitError

from ._gl import f4, set_uniform
from ._hemicubes import lighting_defines

EXACT_MAX_TRIANGLES = 256  # "auto" uses exact rays up to this many scene triangles
SCENE_BINDING, BOX_BINDING = 8, 9
CLUSTER = 4  # triangles per bounding box of the one-level BVH
METHODS = ("auto", "exact", "hemicube")


def resolve_method(method: str, num_triangles: int) -> str:
    """`"exact"` or `"hemicube"` for `method` (`"auto"`: exact up to
    `EXACT_MAX_TRIANGLES` scene triangles, hemicubes beyond)."""
    if method not in METHODS:
        raise VlmfitError(f"renderer: vlm_shadow_method must be one of {', '.join(METHODS)}, "
                          f"got {method!r}")
    if method == "auto":
        return "exact" if num_triangles <= EXACT_MAX_TRIANGLES else "hemicube"
    return method


def shadow_defines(method: str) -> dict:
    """The lighting pass's `#define`s for indirect shadows by `method` (resolved)."""
    if method == "exact":
        return {"VLM_INDIRECT_SHADOWS": 1, "VLM_SCENE_RAYS": 1, "VLM_EXACT_SHADOWS": 1}
    return lighting_defines()


def scene_ray_rows(triangles, ids=None, cluster: int = CLUSTER):
    """The SSBOs of the exact rays.

    **Arguments:** `triangles (N, 3, 3)` metres; `ids (N,)` object ids (clusters never
    mix objects; default: one object); `cluster`, triangles per box.

    **Returns:** `(rows (3 N, 4), boxes (2 C, 4), origin (3,))` float32 rows (layouts in
    `shaders/scene_rays.glsl`; triangles reordered by object, then along the object's
    longest axis, so that each box's triangles are contiguous) and the origin, the
    triangles' minimum corner in float64 (as :class:`vlmfit.RayCaster` shifts them).
    """
    tri = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    ids = np.zeros(len(tri), np.int64) if ids is None else np.asarray(ids, np.int64)
    origin = tri.reshape(-1, 3).min(0) if len(tri) else np.zeros(3)
    v = (tri - origin).astype(np.float32)
    centre = v.mean(1)
    order, spans = [], []
    for obj in np.unique(ids):
        idx = np.flatnonzero(ids == obj)
        axis = int(np.argmax(np.ptp(centre[idx], axis=0)))
        idx = idx[np.argsort(centre[idx, axis], kind="stable")]
        for k in range(0, len(idx), cluster):
            spans.append((len(order) + k, min(cluster, len(idx) - k)))
        order += idx.tolist()
    v = v[np.asarray(order, np.int64)] if order else v
    rows = np.zeros((max(len(tri), 1), 3, 4), np.float32)
    rows[: len(tri), 0, :3] = v[:, 0]
    rows[: len(tri), 1, :3] = v[:, 1] - v[:, 0]
    rows[: len(tri), 2, :3] = v[:, 2] - v[:, 0]
    boxes = np.zeros((max(len(spans), 1), 2, 4), np.float32)
    pad = 1e-5 + 1e-6 * float(np.abs(v).max(initial=0.0))  # boxes only ever too large
    for c, (first, count) in enumerate(spans):
        pts = v[first:first + count].reshape(-1, 3)
        boxes[c, 0, :3], boxes[c, 0, 3] = pts.min(0) - pad, first
        boxes[c, 1, :3], boxes[c, 1, 3] = pts.max(0) + pad, count
    return rows.reshape(-1, 4), boxes.reshape(-1, 4), origin


class SceneRays:
    """The scene-triangle SSBO of the exact indirect shadows.

    **Arguments:** `objects`, the owner's :class:`render._gl.GLObjects`; `triangles`,
    the scene's `(N, 3, 3)` positions, metres; `ids`, their `(N,)` object ids.
    """

    def __init__(self, objects, triangles, ids=None):
        rows, boxes, self.origin = scene_ray_rows(triangles, ids)
        self.num_boxes = 0 if len(triangles) == 0 else len(boxes) // 2
        self.buffer = objects.write(objects.buffer(rows.nbytes), rows)
        self.boxes = objects.write(objects.buffer(boxes.nbytes), boxes)

    def bind(self, prog):
        """Bind the SSBOs (bindings 8, 9) and set `prog`'s uniforms."""
        self.buffer.bind_to_storage_buffer(SCENE_BINDING)
        self.boxes.bind_to_storage_buffer(BOX_BINDING)
        set_uniform(prog, "num_scene_boxes", self.num_boxes)
        set_uniform(prog, "scene_origin", tuple(float(x) for x in f4(self.origin)))
