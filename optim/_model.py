"""The differentiable VLM image at receiver samples, with a structured Jacobian.

The indirect light at receiver `x` (albedo `rho`, object id `i`) is
`I(x) = rho * sum_t F(x, t) * colors_t * E_t / pi` (vlmfit phase 1 over the model's
face samples, a `quadrature` lattice or per-face orders (:class:`RaggedPhase1`), with
fixed shadow visibility, then phase 2 with id exclusion; exclusion by visibility gives
the receivers an id no face has): the same model as :func:`vlmfit.vlm_radiance` +
:func:`vlmfit.shade_indirect`.

`F(x, t)` and `E_t` depend only on the 9 vertex coordinates of face `t`. So instead of
letting JAX push one tangent per parameter through the form-factor kernel (hundreds of
passes when a solver materialises the Jacobian), :func:`vlm_indirect` has a
`jax.custom_jvp` that evaluates `dF/d(triangle)` and `dE/d(triangle)` once, with 9
coordinate tangents shared by all faces, and contracts them with any tangent of the
vertices and colours. Forward-mode, reverse-mode (JAX transposes the linear tangent
map), `jax.linearize` and vmapped materialisation all use it. Tangents of the receiver
data and the lights are ignored (they are constants of the fit).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from vlmfit.internal import face_irradiance as vlmfit_face_irradiance
from vlmfit.internal import form_factor_components, lights_irradiance, ragged_samples, unit_normals


class Receivers(eqx.Module):
    """Receiver samples of one view: `points (N, 3)`, `normals (N, 3)`, `albedo (N, 3)`,
    `ids (N,)` int32."""

    points: jax.Array
    normals: jax.Array
    albedo: jax.Array
    ids: jax.Array


class RaggedPhase1(eqx.Module):
    """Phase-1 samples of per-face lattice orders (:meth:`vlmfit.ShadingModel.phase1_orders`,
    fixed between refreshes like the shadow rays) with their light visibility: `face
    (S,)` int32 and `bary (S, 3)` float32 (:func:`vlmfit._visibility.face_samples.ragged_samples`),
    `inv_count (T,)` float32 (1 / samples of each face), `visibility (S, L)` in [0, 1].
    Arrays, not static data: other orders after a refresh need no new trace."""

    face: jax.Array
    bary: jax.Array
    inv_count: jax.Array
    visibility: jax.Array

    @classmethod
    def of(cls, orders, visibility=None, num_lights: int = 0):
        """From `orders (T,)` and `visibility (S, L)` (`None`: all lit)."""
        face, bary = ragged_samples(orders)
        t = len(orders)
        count = np.bincount(face, minlength=t).astype(np.float32)
        vis = (np.ones((len(face), num_lights), np.float32) if visibility is None
               else np.asarray(visibility, np.float32))
        return cls(jnp.asarray(face, jnp.int32), jnp.asarray(bary, jnp.float32),
                   jnp.asarray(1.0 / np.maximum(count, 1.0)), jnp.asarray(vis))


def face_irradiance(tri, lights, visibility, quadrature: int = 1):
    """Phase-1 irradiance `(T, 3)` of faces `tri (T, 3, 3)`: :func:`vlmfit.internal.face_irradiance`
    (mean over `quadrature^2` lattice samples per face; 1 = the centroid) with the
    normals of the (moving) vertices. `visibility`: `None`, `(T, L)` or `(T, S, L)`, or a
    :class:`RaggedPhase1` (its samples instead of `quadrature`'s)."""
    if isinstance(visibility, RaggedPhase1):
        r = visibility
        q = jnp.einsum("sv,svk->sk", r.bary.astype(tri.dtype), tri[r.face])
        e = lights_irradiance(lights, q, unit_normals(tri)[r.face], r.visibility)
        total = jax.ops.segment_sum(e, r.face, num_segments=tri.shape[0])
        return total * r.inv_count[:, None]
    return vlmfit_face_irradiance(tri, unit_normals(tri), lights, visibility, quadrature)


def _form_factors(tri, rec: Receivers, vlm_ids, occlusion=None):
    p = tuple(rec.points[:, k : k + 1] for k in range(3))
    n = tuple(rec.normals[:, k : k + 1] for k in range(3))
    a, b, c = (tuple(tri[None, :, v, k] for k in range(3)) for v in range(3))
    f = form_factor_components(p, n, a, b, c)
    f = jnp.where(rec.ids[:, None] != vlm_ids[None, :], f, 0.0)
    return f if occlusion is None else f * occlusion


_BASIS = jnp.eye(9, dtype=jnp.float32).reshape(9, 3, 3)


def _coordinate_jvp(fn, tri):
    """`fn(tri)` and its derivative with respect to each of the 9 coordinates of every
    triangle at once (valid because output column `t` depends on `tri[t]` only):
    returns `(value, d)` with `d` stacked on a new leading axis of size 9."""
    def one(e):
        return jax.jvp(fn, (tri,), (jnp.broadcast_to(e, tri.shape),))

    val, d = jax.vmap(one, out_axes=(None, 0))(_BASIS.astype(tri.dtype))
    return val, d


def _segments_apply(f, rads, segments):
    """`(N, 3)`: rows of each view's segment times that view's radiance `(T, 3)`."""
    return jnp.concatenate([f[a:b] @ r for (a, b), r in zip(segments, rads)])


def vlm_indirect_plain(vertices, colors, faces, vlm_ids, rec: Receivers, lights, visibility,
                       occlusion, segments, quadrature=1):
    """Indirect light `(N, 3)` at the receivers of several views from a VLM.

    **Arguments:**

    - `vertices (V, 3)`, `colors (T, 3)`, `faces (T, 3)` int, `vlm_ids (T,)` int.
    - `rec`: :class:`Receivers` of all views, concatenated.
    - `lights`: per view, a tuple of real lights; `visibility`: per view a `(T, L)`
      fixed shadow visibility (or `None`).
    - `occlusion`: `None` or `(N, T)` indirect-shadow factors of all views' receivers
      (fixed: its tangent is ignored).
    - `segments`: static tuple of `(start, end)` receiver rows per view.
    - `quadrature`: static phase-1 lattice order (`visibility` then `(T, S, L)`).

    **Returns:** `(N, 3)` outgoing radiance, W/m^2/sr. Differentiable in `vertices` and
    `colors`: :func:`vlm_indirect` by its structured JVP (see the module docstring), this
    function by plain autodiff (the tests' reference for the JVP).
    """
    tri = vertices[faces]
    f = _form_factors(tri, rec, vlm_ids, occlusion)
    rads = [colors * face_irradiance(tri, lt, v, quadrature) / math.pi
            for lt, v in zip(lights, visibility)]
    return rec.albedo * _segments_apply(f, rads, segments)


# the same function with the structured JVP below
vlm_indirect = jax.custom_jvp(vlm_indirect_plain, nondiff_argnums=(8, 9))


@vlm_indirect.defjvp
def _vlm_indirect_jvp(segments, quadrature, primals, tangents):
    vertices, colors, faces, vlm_ids, rec, lights, visibility, occlusion = primals
    dv, dc = tangents[0], tangents[1]
    tri = vertices[faces]
    f, df = _coordinate_jvp(lambda t: _form_factors(t, rec, vlm_ids, occlusion), tri)
    dtri = dv[faces].reshape(-1, 9)  # (T, 9)
    df_t = jnp.einsum("knt,tk->nt", df, dtri)
    rads, drads = [], []
    for lt, v in zip(lights, visibility):
        e, de = _coordinate_jvp(
            lambda t, lt=lt, v=v: face_irradiance(t, lt, v, quadrature), tri)
        de_t = jnp.einsum("ktc,tk->tc", de, dtri)
        rads.append(colors * e / math.pi)
        drads.append((dc * e + colors * de_t) / math.pi)
    out = rec.albedo * _segments_apply(f, rads, segments)
    dout = rec.albedo * (_segments_apply(df_t, rads, segments)
                         + _segments_apply(f, drads, segments))
    return out, dout


def color_design(vertices, faces, vlm_ids, rec: Receivers, lights, visibility,
                 occlusion=None, quadrature: int = 1):
    """The linear map from colours to the image for fixed geometry (one view):
    `A (N, 3, T)` with `I[n, c] = sum_t A[n, c, t] * colors[t, c]`."""
    tri = vertices[faces]
    e = face_irradiance(tri, lights, visibility, quadrature)
    f = _form_factors(tri, rec, vlm_ids, occlusion)
    return rec.albedo[:, :, None] * f[:, None, :] * (e.T / math.pi)[None, :, :]
