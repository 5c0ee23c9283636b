"""The Virtual Light Mesh: a triangle mesh whose faces are one-sided diffuse lights.

A :class:`VLM` is an equinox Module (a JAX pytree): `vertices` and `colors` are the
differentiable leaves; `faces` and `ids` are integer leaves. Differentiate with
`eqx.filter_grad` (which skips integer leaves), or close over faces and ids and
`jax.grad` a function of `vertices`/`colors`.

Face `(a, b, c)` emits on the side of `(b - a) x (c - a)`. `colors` is the seed's
*light colour*: HDR linear RGB that plays the reflectance of the virtual light (phase 1
gives it radiance `colors * E / pi`); it may exceed 1. `ids[t]` is the object id of the
real geometry face `t` stands for: receivers with the same id ignore it (seed 3.4).
`names` (static, optional) names the objects: `names[i]` is the scene's name of object
id `i` (`Scene.names`), so an artist can pick an object by name; `()` when unknown.
`model` (static, optional) is the :class:`vlmfit.ShadingModel` the VLM was generated,
fitted or edited under (its files record it); renderers and evaluations that are not
given a model use it. `None` when unknown.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from vlmfit._errors import VlmfitError

MERGED_ID = -1  # the object id of a face that stands for several objects: excludes nothing


def unit_normals(triangles):
    """`(T, 3)` unit emitting-side normals of `triangles (T, 3, 3)` (`(b - a) x (c - a)`
    normalised); zero for degenerate faces, with finite gradients (double where)."""
    t = triangles
    n = jnp.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n2 = jnp.sum(n * n, axis=-1, keepdims=True)
    ok = n2 > 1e-30
    return jnp.where(ok, n / jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)


class VLM(eqx.Module):
    """A Virtual Light Mesh.

    **Arguments:**

    - `vertices`: `(V, 3)` float positions, metres.
    - `faces`: `(T, 3)` int vertex indices.
    - `colors`: `(T, 3)` float HDR linear RGB light colour per face.
    - `ids`: `(T,)` int object id per face.
    - `names`: optional tuple of object names indexed by id (`()`: unknown).
    - `model`: optional :class:`vlmfit.ShadingModel` the VLM belongs to (`None`: unknown).
    """

    vertices: jnp.ndarray
    faces: jnp.ndarray
    colors: jnp.ndarray
    ids: jnp.ndarray
    names: tuple = eqx.field(static=True, default=())
    model: object = eqx.field(static=True, default=None)

    def __init__(self, vertices, faces, colors, ids, names=(), model=None):
        self.vertices = jnp.asarray(vertices, jnp.float32)
        self.faces = jnp.asarray(faces, jnp.int32)
        self.colors = jnp.asarray(colors, jnp.float32)
        self.ids = jnp.asarray(ids, jnp.int32)
        self.names = tuple(str(n) for n in (names or ()))
        # a ShadingModel (checked by its fields: this module sits below _shading_model)
        if model is not None and not all(hasattr(model, f) for f in ("to_dict", "quadrature",
                                                                      "indirect_shadows")):
            raise VlmfitError(f"VLM model must be a vlmfit.ShadingModel or None, got "
                              f"{model!r}")
        self.model = model

    def __check_init__(self):
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise VlmfitError(f"VLM vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise VlmfitError(f"VLM faces must be (T, 3), got {self.faces.shape}")
        t = self.faces.shape[0]
        if self.colors.shape != (t, 3):
            raise VlmfitError(f"VLM colors must be ({t}, 3), got {self.colors.shape}")
        if self.ids.shape != (t,):
            raise VlmfitError(f"VLM ids must be ({t},), got {self.ids.shape}")
        if len(set(self.names)) != len(self.names):
            raise VlmfitError(f"VLM object names must be distinct, got {list(self.names)}")

    def with_names(self, names) -> VLM:
        """This VLM with object names `names` (indexed by id, e.g. `Scene.names`)."""
        return VLM(self.vertices, self.faces, self.colors, self.ids, names, self.model)

    def with_colors(self, colors) -> VLM:
        """This VLM with face colours `colors (T, 3)` (names and model kept)."""
        return VLM(self.vertices, self.faces, colors, self.ids, self.names, self.model)

    def with_model(self, model) -> VLM:
        """This VLM recording shading model `model` (a :class:`vlmfit.ShadingModel`, or
        `None`: unknown; `vlmfit.shading_model(name)` makes one from a name)."""
        return VLM(self.vertices, self.faces, self.colors, self.ids, self.names, model)

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def triangles(self):
        """`(T, 3, 3)` vertex positions per face."""
        return self.vertices[self.faces]

    @property
    def centroids(self):
        """`(T, 3)` face centroids."""
        return jnp.mean(self.triangles, axis=1)

    @property
    def scaled_normals(self):
        """`(T, 3)` `(b - a) x (c - a)`: twice the area times the unit normal."""
        t = self.triangles
        return jnp.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    @property
    def normals(self):
        """`(T, 3)` unit emitting-side normals; zero for degenerate faces (finite grads)."""
        return unit_normals(self.triangles)

    @property
    def areas(self):
        """`(T,)` face areas, m^2."""
        n = self.scaled_normals
        n2 = jnp.sum(n * n, axis=-1)
        ok = n2 > 1e-30
        return jnp.where(ok, 0.5 * jnp.sqrt(jnp.where(ok, n2, 1.0)), 0.0)

    def validate(self, source: str = "VLM", num_objects: int | None = None) -> VLM:
        """Check values (outside jit): finite vertices and colours, faces in range, at
        least one face, non-negative colours, ids in `[-1, num_objects)` if given (-1: a
        face that stands for several objects and excludes no receiver), a name for every
        id when the VLM has names.
        Raises :class:`VlmfitError` with one line naming `source`; returns `self`."""
        v = np.asarray(self.vertices)
        f = np.asarray(self.faces)
        c = np.asarray(self.colors)
        i = np.asarray(self.ids)
        if f.shape[0] == 0:
            raise VlmfitError(f"{source}: the VLM has no faces")
        if not np.all(np.isfinite(v)):
            bad = int(np.argwhere(~np.isfinite(v).all(1))[0, 0])
            raise VlmfitError(f"{source}: vertex {bad} is not finite ({v[bad].tolist()})")
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise VlmfitError(f"{source}: face indices must lie in [0, {v.shape[0]}), got "
                              f"[{f.min()}, {f.max()}]")
        if not np.all(np.isfinite(c)):
            raise VlmfitError(f"{source}: face colours are not finite")
        if np.any(c < 0):
            raise VlmfitError(f"{source}: face colours must be non-negative")
        if i.min() < MERGED_ID or (num_objects is not None and i.max() >= num_objects):
            hi = "" if num_objects is None else f", the scene has {num_objects} objects"
            raise VlmfitError(f"{source}: object ids out of range [{i.min()}, {i.max()}]{hi}")
        if self.names and i.max() >= len(self.names):
            raise VlmfitError(f"{source}: object id {i.max()} has no name (the VLM names "
                              f"{len(self.names)} objects)")
        return self
