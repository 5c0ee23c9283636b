"""Ray casting against scene triangles: embree (via embreex) when available.

Falls back to trimesh's pure-numpy intersector (much slower) and says why, following
trimesh's own optional-backend pattern.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

try:
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    EMBREE_ERROR = None
except ImportError as _exc:  # pragma: no cover - exercised only without embreex
    EMBREE_ERROR = _exc


class RayCaster:
    """Closest-hit and occlusion queries over a triangle soup.

    **Arguments:** `triangles (T, 3, 3)` float, metres.

    Coordinates are shifted to the bounds' minimum before going to float32 embree, so
    precision does not depend on where the scene sits in the world.
    """

    def __init__(self, triangles: np.ndarray):
        tri = np.asarray(triangles, np.float64)
        self.num_triangles = len(tri)
        self.origin = tri.reshape(-1, 3).min(0)
        verts = (tri.reshape(-1, 3) - self.origin).astype(np.float32)
        faces = np.arange(len(verts), dtype=np.int32).reshape(-1, 3)
        if EMBREE_ERROR is None:
            self._scene = rtcore_scene.EmbreeScene()
            TriangleMesh(scene=self._scene, vertices=verts, indices=faces)
            self.backend = "embree"
        else:
            import trimesh

            log.warning("embreex unavailable (%s); using trimesh's slow ray_triangle",
                        EMBREE_ERROR)
            self._mesh = trimesh.Trimesh(verts, faces, process=False)
            self._slow = trimesh.ray.ray_triangle.RayMeshIntersector(self._mesh)
            self.backend = "trimesh"

    def intersect(self, origins, directions):
        """Closest hits.

        **Arguments:** `origins (M, 3)`, `directions (M, 3)` unit.

        **Returns:** `(t (M,) float32, prim (M,) int32)`; `prim == -1` and `t == inf`
        where the ray misses.
        """
        o = (np.asarray(origins, np.float64) - self.origin).astype(np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        if len(o) == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int32)
        if self.backend == "embree":
            r = self._scene.run(o, d, output=1)
            prim = np.where(r["geomID"] >= 0, r["primID"], -1).astype(np.int32)
            t = np.where(prim >= 0, r["tfar"], np.inf).astype(np.float32)
            return t, prim
        idx_tri, idx_ray, loc = self._slow.intersects_id(o, d, multiple_hits=False,
                                                         return_locations=True)
        prim = np.full(len(o), -1, np.int32)
        t = np.full(len(o), np.inf, np.float32)
        prim[idx_ray] = idx_tri
        t[idx_ray] = np.einsum("ij,ij->i", loc - o[idx_ray], d[idx_ray])
        return t, prim

    def occluded(self, origins, directions, tmax):
        """`(M,)` bool: does anything lie on the ray between 0 and `tmax (M,)`?"""
        o = (np.asarray(origins, np.float64) - self.origin).astype(np.float32)
        d = np.ascontiguousarray(directions, np.float32)
        tmax = np.ascontiguousarray(np.broadcast_to(tmax, (len(o),)), np.float32)
        if len(o) == 0:
            return np.zeros(0, bool)
        if self.backend == "embree":
            r = self._scene.run(o, d, dists=tmax.copy(), query="OCCLUDED")
            return np.asarray(r) >= 0
        t, _ = self.intersect(origins, directions)
        return t < tmax
