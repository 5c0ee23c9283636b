"""Exact indirect shadows: the scene's triangles and their BVH in SSBOs, traced by
`shaders/scene_rays.glsl` in the lighting pass.

The shadowed model's visibility `V_t(p)` is, in JAX (:func:`vlmfit.vlm_occlusion`), one
embree occlusion ray per (receiver, face sample). With :class:`render.Renderer`'s
`vlm_shadow_method="exact"` (and `"auto"`, the default) the lighting pass casts those
same rays, for every (pixel, face or grid candidate, sample), against the scene's
triangles through a SAH BVH built on the host (:mod:`render._bvh`) and walked without a
stack (skip links): no hemicube pass and no atlas memory, a cost per ray that grows with
the log of the scene's size. `"hemicube"` uses distance maps instead (:mod:`render._hemicubes`).
"""

from __future__ import annotations

import hashlib

import numpy as np

from vlmfit import VlmfitError

from ._bvh import LEAF_SIZE, build_bvh
from ._gl import f4, set_uniform
from ._hemicubes import lighting_defines

SCENE_BINDING, NODE_BINDING = 8, 9
METHODS = ("auto", "exact", "hemicube")


def resolve_method(method: str, num_triangles: int) -> str:
    """`"exact"` or `"hemicube"` for `method` (`"auto"`: exact, for any
    `num_triangles`; the argument stays for callers that pick by scene size)."""
    if method not in METHODS:
        raise VlmfitError(f"renderer: vlm_shadow_method must be one of {', '.join(METHODS)}, "
                          f"got {method!r}")
    if method == "auto":
        return "exact"
    return method


def shadow_defines(method: str) -> dict:
    """The lighting pass's `#define`s for indirect shadows by `method` (resolved)."""
    if method == "exact":
        return {"VLM_INDIRECT_SHADOWS": 1, "VLM_SCENE_RAYS": 1, "VLM_EXACT_SHADOWS": 1}
    return lighting_defines()


_CACHE: dict = {}  # triangle-bytes digest -> scene_ray_rows' result (last few scenes)
_CACHE_SIZE = 4


def scene_ray_rows(triangles, leaf_size: int = LEAF_SIZE, progress=None):
    """The SSBOs of the exact rays: the scene's triangles and their BVH
    (:func:`render._bvh.build_bvh`).

    **Arguments:** `triangles (N, 3, 3)` metres; `leaf_size`, triangles per BVH leaf;
    `progress`, as for `build_bvh` (a build over a second reports on stderr).

    **Returns:** `(rows (3 N, 4), nodes (2 M, 4), origin (3,), depth)`: float32 rows
    (layouts in `shaders/scene_rays.glsl`; triangles in the BVH's leaf order), the
    origin, the triangles' minimum corner in float64 (as :class:`vlmfit.internal.RayCaster`
    shifts them), and the BVH's depth. Kept for the last few scenes (a renderer per
    view of one scene builds once).
    """
    tri = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    key = (hashlib.blake2b(tri.tobytes(), digest_size=16).hexdigest(), int(leaf_size))
    if key in _CACHE:
        return _CACHE[key]
    origin = tri.reshape(-1, 3).min(0) if len(tri) else np.zeros(3)
    v = (tri - origin).astype(np.float32)
    nodes, order, depth = build_bvh(v, leaf_size, progress)
    v = v[order]
    rows = np.zeros((max(len(tri), 1), 3, 4), np.float32)
    rows[: len(tri), 0, :3] = v[:, 0]
    rows[: len(tri), 1, :3] = v[:, 1] - v[:, 0]
    rows[: len(tri), 2, :3] = v[:, 2] - v[:, 0]
    out = (rows.reshape(-1, 4), nodes, origin, depth)
    while len(_CACHE) >= _CACHE_SIZE:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = out
    return out


class SceneRays:
    """The scene-triangle and BVH SSBOs of the exact indirect shadows.

    **Arguments:** `objects`, the owner's :class:`render._gl.GLObjects`; `triangles`,
    the scene's `(N, 3, 3)` positions, metres.
    """

    def __init__(self, objects, triangles):
        rows, nodes, self.origin, self.depth = scene_ray_rows(triangles)
        self.num_nodes = 0 if len(triangles) == 0 else len(nodes) // 2
        self.buffer = objects.write(objects.buffer(rows.nbytes), rows)
        self.nodes = objects.write(objects.buffer(nodes.nbytes), nodes)

    def bind(self, prog):
        """Bind the SSBOs (bindings 8, 9) and set `prog`'s uniforms."""
        self.buffer.bind_to_storage_buffer(SCENE_BINDING)
        self.nodes.bind_to_storage_buffer(NODE_BINDING)
        set_uniform(prog, "num_scene_nodes", self.num_nodes)
        set_uniform(prog, "scene_origin", tuple(float(x) for x in f4(self.origin)))
