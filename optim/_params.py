"""The fit's parameterisation: which VLM quantities move, and how.

A :class:`Parameterisation` turns a dict of free parameter arrays (the pytree the
solvers see) into a :class:`vlmfit.VLM`:

- **Colours** are `softplus(raw)` per face and channel, so they stay `>= 0` for any raw
  value (softplus is smooth, `> 0` everywhere and near the identity for large
  colours; `raw` starts at `inverse_softplus(start colour)`, so the start VLM is
  reproduced to float precision). Frozen faces keep their start colour exactly.
- **Positions** are either free (`(V, 3)` displacements, `positions="free"`), or move
  only along the start per-vertex normal (`(V,)` scalars, `positions="normal"`), or are
  frozen (`positions="frozen"`: no position parameters at all). Vertices of frozen
  objects are multiplied by a zero mask, so they stay exactly at the start.

Displacements are measured in metres divided by `position_scale` (default 0.05 m) so
the colour and position parameters have comparable magnitudes for first-order solvers.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit import VLM, VlmfitError

POSITION_MODES = ("free", "normal", "frozen")


def softplus(x):
    """`log(1 + exp(x))`, computed stably; `> 0` for all finite `x`."""
    return jax.nn.softplus(x)


def inverse_softplus(y, floor: float = 1e-6):
    """Inverse of :func:`softplus` for `y > 0` (values below `floor` are raised to it):
    `y + log(-expm1(-y))`. numpy in, numpy out (float64 inside)."""
    y = np.maximum(np.asarray(y, np.float64), floor)
    return (y + np.log(-np.expm1(-y))).astype(np.float32)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals `(V, 3)` (zero for unused vertices)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, f[:, k], fn)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(norm > 0, out / np.maximum(norm, 1e-30), 0.0).astype(np.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Parameterisation:
    """Maps free parameters to a VLM.

    **Arguments:**

    - `start`: the start :class:`vlmfit.VLM`.
    - `positions`: `"free"`, `"normal"` or `"frozen"`.
    - `colors`: fit colours (`False` freezes them all).
    - `frozen_objects`: object ids whose faces (colours) and vertices (positions) stay
      at the start.
    - `free_objects`: if not empty, only the faces of these object ids move (every
      other face, and every vertex one of them uses, stays at the start; an artist's
      edit of some objects). An id in both lists is frozen.
    - `position_scale`: metres per unit of position parameter.
    """

    start: VLM
    positions: str = "free"
    colors: bool = True
    frozen_objects: tuple = ()
    free_objects: tuple = ()
    position_scale: float = 0.05

    def __post_init__(self):
        if self.positions not in POSITION_MODES:
            raise VlmfitError(f"positions must be one of {POSITION_MODES}, "
                              f"got {self.positions!r}")
        if not self.colors and self.positions == "frozen":
            raise VlmfitError("nothing to fit: colours and positions are both frozen")
        ids = np.asarray(self.start.ids)
        faces = np.asarray(self.start.faces)
        frozen_face = np.isin(ids, np.asarray(self.frozen_objects, np.int64))
        if len(self.free_objects):
            frozen_face |= ~np.isin(ids, np.asarray(self.free_objects, np.int64))
        if frozen_face.all():
            raise VlmfitError(f"nothing to fit: no VLM face has a free object id "
                              f"(free {list(self.free_objects)}, frozen "
                              f"{list(self.frozen_objects)})")
        vmask = np.ones(self.start.vertices.shape[0], np.float32)
        vmask[np.unique(faces[frozen_face])] = 0.0
        object.__setattr__(self, "_face_free", ~frozen_face)
        object.__setattr__(self, "_vertex_mask", vmask)
        object.__setattr__(self, "_vertex_normals",
                           vertex_normals(self.start.vertices, faces))

    # -- the free parameters ---------------------------------------------------------
    def init(self) -> dict:
        """The parameters that reproduce the start VLM: a dict with `"colors"` (raw,
        `(T, 3)`) and/or `"positions"` (`(V, 3)` or `(V,)` zeros)."""
        p = {}
        if self.colors:
            p["colors"] = jnp.asarray(inverse_softplus(np.asarray(self.start.colors)))
        if self.positions == "free":
            p["positions"] = jnp.zeros(self.start.vertices.shape, jnp.float32)
        elif self.positions == "normal":
            p["positions"] = jnp.zeros(self.start.vertices.shape[0], jnp.float32)
        return p

    def params_from_vlm(self, vlm: VLM) -> dict:
        """Parameters that give `vlm`'s colours (and vertices, mode "free"; mode
        "normal" projects the displacement onto the vertex normal)."""
        p = {}
        if self.colors:
            p["colors"] = jnp.asarray(inverse_softplus(np.asarray(vlm.colors)))
        d = (np.asarray(vlm.vertices, np.float64) - np.asarray(self.start.vertices))
        d /= self.position_scale
        if self.positions == "free":
            p["positions"] = jnp.asarray(d, jnp.float32)
        elif self.positions == "normal":
            p["positions"] = jnp.asarray(np.sum(d * self._vertex_normals, 1), jnp.float32)
        return p

    # -- the VLM they stand for ---------------------------------------------------------
    def face_colors(self, params: dict):
        """`(T, 3)` colours `>= 0`."""
        c0 = jnp.asarray(self.start.colors)
        if not self.colors:
            return c0
        return jnp.where(jnp.asarray(self._face_free)[:, None], softplus(params["colors"]), c0)

    def vertices(self, params: dict):
        """`(V, 3)` vertex positions, metres."""
        v0 = jnp.asarray(self.start.vertices)
        if self.positions == "frozen":
            return v0
        mask = jnp.asarray(self._vertex_mask)
        s = params["positions"] * self.position_scale
        if self.positions == "normal":
            d = s[:, None] * jnp.asarray(self._vertex_normals)
        else:
            d = s
        return v0 + mask[:, None] * d

    def vlm(self, params: dict) -> VLM:
        """The :class:`vlmfit.VLM` for `params` (differentiable in them)."""
        return VLM(self.vertices(params), self.start.faces, self.face_colors(params),
                   self.start.ids, names=self.start.names, model=self.start.model)

    def numpy_vlm(self, params: dict) -> VLM:
        """As :meth:`vlm`, evaluated to concrete arrays (outside jit)."""
        v = np.asarray(self.vertices(params))
        c = np.maximum(np.asarray(self.face_colors(params)), 0.0)
        return VLM(v, np.asarray(self.start.faces), c, np.asarray(self.start.ids),
                   names=self.start.names, model=self.start.model)
