"""The exact point-to-triangle form factor, clipped at the receiver's horizon.

For a receiving point `x` with unit normal `n` and a triangle `(a, b, c)` that emits on
the side of `(b - a) x (c - a)`, the differential form factor is Lambert's formula
(Baum, Rushmeier and Winget 1989; seed Eq. 3.1)

    F = -1/(2 pi) * sum_edges  n . (theta_ij * (r_i x r_j) / |r_i x r_j|),

over the edges of the triangle clipped to the half space `n . (v - x) >= 0`, with
`r_i = v_i - x` and `theta_ij = atan2(|r_i x r_j|, r_i . r_j)` the angle an edge
subtends. The leading minus makes `F >= 0` for a triangle whose front faces `x`; a
receiver behind the triangle's plane gets `F = 0` (one-sided lights). `pi * L * F` is
the irradiance from a triangle of uniform radiance `L`.

Clipping a triangle by a plane keeps each edge's part above the horizon and adds at
most one closing segment in the horizon plane, from the point where the boundary
leaves the hemisphere to the point where it re-enters. The kernel therefore has a fixed
shape (3 edge terms + 1 horizon term) and vectorises over any broadcast of receivers
and triangles: all-pairs `(N, T)` for dense shading, gathered `(N, K)` for the grid.

How the kernel is made cheap (it is evaluated ~1e9 times per image):

- A clipped edge `s = r_i + sigma (r_j - r_i)`, `e = r_i + tau (r_j - r_i)` has
  `s x e = (tau - sigma) (r_i x r_j)`: the unit vector of the edge term is that of the
  unclipped edge, and only the angle changes. `s . e` is a blend of the dot products
  `r_i . r_i`, `r_i . r_j`, `r_j . r_j`. So one cross product, one `rsqrt` and one
  angle per edge, whether or not it is clipped.
- The closing segment lies in the horizon plane, so its cross product is parallel to
  `n` and its term is `|n| atan2(n . (X x Y), |n| X . Y)`: no square root.
- `atan2` is a float32 minimax polynomial (|error| < 2e-7 rad) with a `custom_jvp`:
  XLA's CPU backend calls scalar `atan2f` from libm, which dominated the run time.
- Reciprocals and `rsqrt` are Newton iterations from a bit-trick guess (float32): XLA
  will not duplicate a `divide`/`sqrt`/`rsqrt` into several consumers, and split the
  kernel into ~15 loops that stored and re-read `(N, T)` intermediates; with plain
  arithmetic the forward is one loop fusion.
- Derivatives: :func:`form_factor_components` has a `custom_jvp` whose rule gets the
  nine vertex partials `dF/dv` of every pair from one hand-derived adjoint sweep
  (:mod:`vlmfit._formfactor.grad`) and the receiver's partials from invariances of
  `F`, then contracts them with the tangents (forward mode, `jax.linearize`, vmapped
  coordinate tangents and, by transposition, reverse mode). :func:`form_factor` has a
  `custom_vjp` whose backward pass returns all cotangents directly. XLA CPU fuses no
  loops with several outputs, so in JAX the nine partials would be nine loops that
  each recompute the pair; on CPU (float32) both rules therefore call a compiled
  kernel (:mod:`vlmfit._formfactor.native`) that computes them in one pass per lit
  pair (pairs with `F = 0` have zero partials and are skipped). Where the kernel was
  built but the computation runs off the CPU, the partials come from the same
  derivation written in JAX (the adjoint sweep); where it was not built (float64, no C++
  compiler, `VLMFIT_NATIVE=0`), derivatives are JAX's autodiff of the kernel (for
  `form_factor` a VJP that recomputes it). The sweep can also be asked for by its mode
  (`native=False` in the private entry points), which the tests do.

Every division and square root is guarded by the double-where idiom, so values and
gradients stay finite for points on the triangle's plane, on an edge or a vertex,
edge-on and zero-area triangles, and triangles crossing or below the horizon.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from vlmfit._formfactor import native as _native
from vlmfit._formfactor.grad import receiver_partials, vertex_partials
from vlmfit._formfactor.kernel import _INV_2PI, _cross, _kernel, _norm, _sub

_SymbolicZero = jax.custom_derivatives.SymbolicZero


def _forward(p, n, a, b, c):
    return _kernel(p, n, _norm(n), a, b, c, _cross(_sub(b, a), _sub(c, a)))


def _use_native(f):
    """Whether the compiled kernel can serve this trace (float32, it builds; used on the
    CPU, chosen per platform at lowering by `platform_dependent`). Asked only when
    differentiating, so the kernel is built on the first derivative, not on import."""
    return f.dtype == jnp.float32 and _native.available()


def _jax_partials(p, n, a, b, c, f):
    w = jnp.where(f > 0.0, -_INV_2PI, 0.0).astype(f.dtype)
    g = vertex_partials(p, n, _norm(n), a, b, c, w)
    return [jnp.broadcast_to(gk, f.shape) for gv in g for gk in gv]


def _native_partials(p, n, a, b, c, f):
    shape = f.shape
    dense = (len(shape) == 2 and all(x.shape == (shape[0], 1) for x in p + n)
             and all(x.shape == (1, shape[1]) for x in a + b + c))
    if dense:
        points = jnp.concatenate(p, axis=1)
        normals = jnp.concatenate(n, axis=1)
        tri9 = jnp.concatenate(a + b + c, axis=0)
        g = _native.dense_partials(points, normals, tri9, f)
    else:
        x15 = jnp.stack([jnp.broadcast_to(x, shape).reshape(-1) for x in p + n + a + b + c])
        g = _native.pairs_partials(x15, f.reshape(-1)).reshape((9,) + shape)
    return [g[k] for k in range(9)]


def _partials(p, n, a, b, c, f, native):
    """`dF/dv` for `v = a, b, c` (3-tuples of arrays of `f`'s shape) from the value `f`:
    the compiled kernel on CPU (`native`), else the JAX adjoint sweep."""
    if native:
        flat = jax.lax.platform_dependent(
            p, n, a, b, c, f, cpu=_native_partials, default=_jax_partials)
    else:
        flat = _jax_partials(p, n, a, b, c, f)
    return tuple(tuple(flat[3 * v:3 * v + 3]) for v in range(3))


def _is_zero(t):
    return isinstance(t, _SymbolicZero)


def _contract(acc, partial, tangent):
    for pk, tk in zip(partial, tangent):
        if not _is_zero(tk):
            acc = pk * tk if acc is None else acc + pk * tk
    return acc


def _instantiate(tangents, primals):
    return tuple(tuple(jnp.zeros_like(x) if _is_zero(t) else t for t, x in zip(tv, pv))
                 for tv, pv in zip(tangents, primals))


@functools.partial(jax.custom_jvp, nondiff_argnums=(5,))
def _form_factor_soa(p, n, a, b, c, mode):
    """The kernel with a custom JVP; `mode` (static): `"auto"` the compiled kernel's
    partials where it serves, else JAX's autodiff; `"sweep"` the JAX adjoint sweep."""
    return _forward(p, n, a, b, c)


def _form_factor_soa_jvp(mode, primals, tangents):
    p, n, a, b, c = primals
    f = _forward(p, n, a, b, c)
    if all(_is_zero(t) for tv in tangents for t in tv):
        return f, jnp.zeros_like(f)
    native = mode == "auto" and _use_native(f)
    if mode == "auto" and not native:
        return jax.jvp(_forward, primals, _instantiate(tangents, primals))
    ga, gb, gc = _partials(p, n, a, b, c, f, native)
    dp, dn, da, db, dc = tangents
    df = None
    for gv, dv in ((ga, da), (gb, db), (gc, dc)):
        df = _contract(df, gv, dv)
    if not all(_is_zero(t) for t in dp + dn):
        gp, gn = receiver_partials(p, n, f, a, b, c, ga, gb, gc)
        df = _contract(_contract(df, gp, dp), gn, dn)
    return f, jnp.broadcast_to(df, f.shape).astype(f.dtype)


_form_factor_soa.defjvp(_form_factor_soa_jvp, symbolic_zeros=True)


def form_factor_components(p, n, a, b, c):
    """Form factor on structure-of-arrays inputs that broadcast against each other.

    **Arguments:** `p`, `n`, `a`, `b`, `c`: each a 3-tuple `(x, y, z)` of arrays, the
    receiving points, their unit normals and the triangles' vertices. Any shapes that
    broadcast together, e.g. `(N, 1)` receivers against `(1, T)` triangles.

    **Returns:** the form factor, an array of the broadcast shape, `>= 0`.
    Differentiable (forward and reverse mode) in every input: float32 on CPU through the
    compiled kernel's partials (custom JVP), otherwise JAX's autodiff of the kernel.
    """
    args = tuple(tuple(jnp.asarray(x) for x in v) for v in (p, n, a, b, c))
    return _form_factor_soa(*args, "auto")


def form_factor_components_autodiff(p, n, a, b, c):
    """:func:`form_factor_components` without the custom derivative (JAX's own autodiff
    of the kernel), for tests and benchmarks."""
    return _forward(p, n, a, b, c)


def _split(x, axis_shape):
    x = jnp.asarray(x)
    return tuple(x[..., k].reshape(axis_shape) for k in range(3))


def _dense_inputs(points, normals, triangles):
    n_pts, n_tri = points.shape[0], triangles.shape[0]
    p = _split(points, (n_pts, 1))
    n = _split(normals, (n_pts, 1))
    tri = tuple(_split(triangles[:, v], (1, n_tri)) for v in range(3))
    return p, n, tri


def _dense_forward(points, normals, triangles, native=True):
    """All pairs through the custom JVP (`native`: the compiled kernel where it serves,
    else the JAX sweep)."""
    p, n, (a, b, c) = _dense_inputs(points, normals, triangles)
    mode = "auto" if native else "sweep"
    return _form_factor_soa(p, n, a, b, c, mode)


def _dense_vjp_jax(points, normals, triangles, f, g):
    """JAX's reverse mode of the kernel w.r.t. all inputs, recomputing it. XLA CPU emits
    one backward loop per output coordinate, each recomputing the pair; asking for every
    cotangent keeps that fusion intact (with only the triangles' cotangent XLA splits
    the backward into ~100 unfused loops, 2-3x slower), so the receivers' cotangent is
    kept alive (XLA does not fold a float `0 * x`)."""
    del f
    g_points, g_normals, g_triangles = jax.vjp(_dense_autodiff, points, normals,
                                               triangles)[1](g)
    keep = jnp.zeros((), g.dtype) * jnp.sum(g_points)
    return g_points, g_normals, g_triangles + keep


def _dense_vjp_sweep(points, normals, triangles, f, g):
    """Reverse mode through the custom JVP with the JAX adjoint sweep (tests, bench)."""
    del f
    fn = functools.partial(_dense_forward, native=False)
    return jax.vjp(fn, points, normals, triangles)[1](g)


def _dense_vjp_native(points, normals, triangles, f, g):
    tri9 = triangles.reshape(-1, 9).T
    gp, gn, gt = _native.dense_vjp(points, normals, tri9, f, g)
    return gp, gn, gt.T.reshape(triangles.shape)


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def _dense(points, normals, triangles, native):
    """All pairs with a custom VJP; `native` (static): see `_dense_bwd`."""
    return _dense_autodiff(points, normals, triangles)


def _dense_fwd(points, normals, triangles, native):
    f = _dense_autodiff(points, normals, triangles)
    return f, (points, normals, triangles, f)


def _dense_bwd(native, res, g):
    """All cotangents in one pass per lit pair (`native=True` and the compiled CPU
    kernel serves), else JAX's recomputing reverse mode; `native=False`: through the
    JAX adjoint sweep."""
    points, normals, triangles, f = res
    if not native:
        return _dense_vjp_sweep(points, normals, triangles, f, g)
    if _use_native(f):
        return jax.lax.platform_dependent(points, normals, triangles, f, g,
                                          cpu=_dense_vjp_native, default=_dense_vjp_jax)
    return _dense_vjp_jax(points, normals, triangles, f, g)


_dense.defvjp(_dense_fwd, _dense_bwd)


def _dense_autodiff(points, normals, triangles):
    """All pairs, JAX's own autodiff of the kernel (the reference for the custom rule)."""
    p, n, (a, b, c) = _dense_inputs(points, normals, triangles)
    return _forward(p, n, a, b, c)


@jax.jit
def form_factor_autodiff(points, normals, triangles):
    """:func:`form_factor` (same values, same shapes) differentiated by JAX's own
    autodiff of the kernel instead of the one-pass rule: the reference that tests and
    benchmarks compare the custom derivatives against."""
    points = jnp.asarray(points)
    return _dense_autodiff(points, jnp.asarray(normals, points.dtype),
                           jnp.asarray(triangles, points.dtype))


def compiled_gradients_available() -> bool:
    """Whether the form factor's derivatives run in the compiled CPU kernel (float32 on
    CPU; built with the system C++ compiler on first use), rather than through JAX's
    autodiff (no compiler, other platforms, or `VLMFIT_NATIVE=0`)."""
    return _native.available()


@jax.jit
def form_factor(points, normals, triangles):
    """Point-to-triangle form factors for all pairs.

    **Arguments:**

    - `points`: `(N, 3)` receiving points, world space (metres).
    - `normals`: `(N, 3)` unit normals of the receivers.
    - `triangles`: `(T, 3, 3)` triangle vertices; a triangle emits on the side of
      `(b - a) x (c - a)`.

    **Returns:** `(N, T)` form factors in `[0, 1]`; `pi * L * F` is the irradiance from a
    triangle of radiance `L`. Differentiable, with finite gradients everywhere.
    """
    points = jnp.asarray(points)
    normals = jnp.asarray(normals, points.dtype)
    triangles = jnp.asarray(triangles, points.dtype)
    return _dense(points, normals, triangles, True)


@jax.jit
def form_factor_pairs(points, normals, triangles):
    """Form factors for matched pairs: `points (..., 3)`, `normals (..., 3)` against
    `triangles (..., 3, 3)` of the same leading shape. Returns `(...)`."""
    points = jnp.asarray(points)
    triangles = jnp.asarray(triangles)
    shape = points.shape[:-1]
    p = _split(points, shape)
    n = _split(normals, shape)
    a = _split(triangles[..., 0, :], shape)
    b = _split(triangles[..., 1, :], shape)
    c = _split(triangles[..., 2, :], shape)
    return form_factor_components(p, n, a, b, c)


def _pairs(points, normals, triangles, native=True):
    """:func:`form_factor_pairs`, unjitted, with `native` as in `_form_factor_soa`."""
    shape = points.shape[:-1]
    args = [_split(x, shape) for x in (points, normals, triangles[..., 0, :],
                                       triangles[..., 1, :], triangles[..., 2, :])]
    return _form_factor_soa(*args, "auto" if native else "sweep")
