"""The scene: real geometry that is seen, shaded and ray-cast.

A :class:`Scene` is plain data (numpy, float32 positions in metres, Y up): it is the
receiver of indirect light and the occluder for shadow and reference rays, never
differentiated. Triangles are oriented so that their front, the side of
`(b - a) x (c - a)`, is the visible side.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._scene.camera import Camera


@dataclasses.dataclass(frozen=True, eq=False)
class Scene:
    """Triangle soup with per-face albedo and object ids.

    **Fields:**

    - `triangles`: `(T, 3, 3)` float32 vertex positions, metres.
    - `albedo`: `(T, 3)` float32 linear RGB diffuse reflectance in `[0, 1]`.
    - `ids`: `(T,)` int32 object id per face, indexes `names`.
    - `names`: tuple of object names, one per id.
    - `camera`: the default :class:`Camera`.
    - `lights`: tuple of default real lights.
    - `source`: where the scene came from ("cornell" or a path).
    """

    triangles: np.ndarray
    albedo: np.ndarray
    ids: np.ndarray
    names: tuple[str, ...]
    camera: Camera
    lights: tuple
    source: str = ""

    def __post_init__(self):
        tri = np.ascontiguousarray(self.triangles, np.float32)
        alb = np.ascontiguousarray(self.albedo, np.float32)
        ids = np.ascontiguousarray(self.ids)
        if tri.ndim != 3 or tri.shape[1:] != (3, 3) or tri.shape[0] == 0:
            raise VlmfitError(f"scene {self.source!r} has no triangles (shape {tri.shape})")
        if alb.shape != (tri.shape[0], 3):
            raise VlmfitError(f"scene albedo has shape {alb.shape}, expected ({tri.shape[0]}, 3)")
        if ids.shape != (tri.shape[0],) or not np.issubdtype(ids.dtype, np.integer):
            raise VlmfitError("scene ids must be one integer per triangle")
        if not np.all(np.isfinite(tri)):
            raise VlmfitError(f"scene {self.source!r} has non-finite vertex positions")
        if ids.min() < 0 or ids.max() >= len(self.names):
            raise VlmfitError(f"scene ids must lie in [0, {len(self.names)}), got "
                              f"[{ids.min()}, {ids.max()}]")
        object.__setattr__(self, "triangles", tri)
        object.__setattr__(self, "albedo", alb)
        object.__setattr__(self, "ids", ids.astype(np.int32))
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "lights", tuple(self.lights))

    @property
    def num_triangles(self) -> int:
        return int(self.triangles.shape[0])

    @cached_property
    def normals(self) -> np.ndarray:
        """`(T, 3)` unit face normals (front side); zero for degenerate faces."""
        t = self.triangles.astype(np.float64)
        nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        return (nrm / np.where(length > 0, length, 1.0)).astype(np.float32)

    @cached_property
    def areas(self) -> np.ndarray:
        """`(T,)` triangle areas, m^2."""
        t = self.triangles.astype(np.float64)
        return (0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]),
                                     axis=1)).astype(np.float32)

    @property
    def bounds(self) -> np.ndarray:
        """`(2, 3)` axis-aligned bounds (min, max)."""
        v = self.triangles.reshape(-1, 3)
        return np.stack([v.min(0), v.max(0)])

    @cached_property
    def ray_caster(self):
        """A :class:`vlmfit.internal.RayCaster` over this scene (built on first use)."""
        from vlmfit._visibility.raycast import RayCaster

        return RayCaster(self.triangles)

    def object_mask(self, name: str) -> np.ndarray:
        """`(T,)` bool mask of the faces of object `name`."""
        if name not in self.names:
            raise VlmfitError(f"scene has no object {name!r}; objects: {', '.join(self.names)}")
        return self.ids == self.names.index(name)

    def subset(self, mask: np.ndarray) -> Scene:
        """A scene with only the faces where `mask (T,)` is true (ids and names kept)."""
        return dataclasses.replace(self, triangles=self.triangles[mask],
                                   albedo=self.albedo[mask], ids=self.ids[mask])
