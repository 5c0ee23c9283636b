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
- The gradient: see :func:`_default_grad_mode` (XLA CPU emits one backward loop per
  output coordinate, each recomputing the pair: ~13x the forward's work).

Every division and square root is guarded by the double-where idiom, so values and
gradients stay finite for points on the triangle's plane, on an edge or a vertex,
edge-on and zero-area triangles, and triangles crossing or below the horizon.
"""

from __future__ import annotations

import math
import os

import jax
import jax.numpy as jnp

_INV_2PI = 1.0 / (2.0 * math.pi)
_HALF_PI = 0.5 * math.pi
# Below these (metres^2 x metres^2 and metres), the sine of an edge's angle and the
# horizon crossing are treated as degenerate; the term they guard vanishes there.
_TINY_CROSS = 1e-24
_TINY_HEIGHT = 1e-12

# atan(t) = t * P(t^2) on [0, 1]: minimax-weighted fit, max error 4e-8 (1.3e-7 in f32).
_ATAN_COEF = (
    0.9999993354510336,
    -0.33329860288074475,
    0.19946560107609826,
    -0.13908602414790047,
    0.0964212944376376,
    -0.05591142016988283,
    0.021862342748786734,
    -0.004054400575642328,
)


def _dot(u, v):
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


def _cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _sub(u, v):
    return (u[0] - v[0], u[1] - v[1], u[2] - v[2])


def _select(cond, u, v):
    return tuple(jnp.where(cond, ui, vi) for ui, vi in zip(u, v))


@jax.custom_jvp
def _recip(x):
    """`1 / x` for normal floats `x != 0` (float32: 2.5 ulp, from mul/add/bit ops).

    XLA's CPU fusion pass will not duplicate a division into several consumers and
    splits the kernel at every one; a Newton iteration from a bit-trick guess is plain
    arithmetic and fuses. Three steps from the guess reach float32 precision."""
    if x.dtype != jnp.float32:
        return 1.0 / x
    i = jax.lax.bitcast_convert_type(x, jnp.int32)
    r = jax.lax.bitcast_convert_type(jnp.int32(0x7EF311C3) - i, x.dtype)
    for _ in range(3):
        r = r * (2.0 - x * r)
    return r


@_recip.defjvp
def _recip_jvp(primals, tangents):
    r = _recip(primals[0])
    return r, -r * r * tangents[0]


@jax.custom_jvp
def _rsqrt(x):
    """`1 / sqrt(x)` for normal floats `x > 0` (float32: 2.5 ulp, mul/add/bit ops)."""
    if x.dtype != jnp.float32:
        return jax.lax.rsqrt(x)
    i = jax.lax.bitcast_convert_type(x, jnp.int32)
    y = jax.lax.bitcast_convert_type(jnp.int32(0x5F375A86) - (i >> 1), x.dtype)
    for _ in range(3):
        y = y * (1.5 - 0.5 * x * y * y)
    return y


@_rsqrt.defjvp
def _rsqrt_jvp(primals, tangents):
    y = _rsqrt(primals[0])
    return y, -0.5 * y * y * y * tangents[0]


def _atan_poly(y, x):
    """`atan2(y, x)` in `[0, pi]` for `y >= 0` (exact `arctan2` beyond float32)."""
    if y.dtype != jnp.float32:
        return jnp.arctan2(y, x)
    ax = jnp.abs(x)
    hi = jnp.maximum(y, ax)
    lo = jnp.minimum(y, ax)
    t = lo * _recip(jnp.where(hi > 1e-30, hi, 1.0))
    z = t * t
    p = jnp.asarray(_ATAN_COEF[-1], t.dtype)
    for coef in _ATAN_COEF[-2::-1]:
        p = p * z + coef
    r = t * p
    r = jnp.where(y > ax, _HALF_PI - r, r)
    return jnp.where(x < 0.0, math.pi - r, r)


def _atan2_tangent(y, x, dy, dx):
    r2 = x * x + y * y
    ok = r2 > 1e-30
    return jnp.where(ok, (x * dy - y * dx) * _recip(jnp.where(ok, r2, 1.0)), 0.0)


@jax.custom_jvp
def _atan2_nonneg(y, x):
    """`atan2(y, x)` for `y >= 0` (float32 polynomial, finite derivative at 0, 0)."""
    return _atan_poly(y, x)


@jax.custom_jvp
def _atan2(y, x):
    """`atan2(y, x)` (float32 polynomial, finite derivative at the origin)."""
    r = _atan_poly(jnp.abs(y), x)
    return jnp.where(y < 0.0, -r, r)


@_atan2_nonneg.defjvp
def _atan2_nonneg_jvp(primals, tangents):
    (y, x), (dy, dx) = primals, tangents
    return _atan2_nonneg(y, x), _atan2_tangent(y, x, dy, dx)


@_atan2.defjvp
def _atan2_jvp(primals, tangents):
    (y, x), (dy, dx) = primals, tangents
    return _atan2(y, x), _atan2_tangent(y, x, dy, dx)


def _kernel(p, n, n_len, a, b, c, tri_n):
    """Form factor from SoA tuples; `n_len = |n|`, `tri_n = (b - a) x (c - a)`."""
    r = (_sub(a, p), _sub(b, p), _sub(c, p))
    front = _dot(r[0], tri_n) < 0.0  # x lies on the emitting side of the plane
    h = tuple(_dot(n, ri) for ri in r)
    above = tuple(hi > 0.0 for hi in h)
    sq = tuple(_dot(ri, ri) for ri in r)

    total = 0.0
    exit_pt = (0.0, 0.0, 0.0)
    entry_pt = (0.0, 0.0, 0.0)
    clipped = False
    for i, j in ((0, 1), (1, 2), (2, 0)):
        cr = _cross(r[i], r[j])
        q = _dot(cr, cr)
        m = _dot(n, cr)
        dij = _dot(r[i], r[j])
        ok = q > _TINY_CROSS * sq[i] * sq[j] + 1e-38
        inv = _rsqrt(jnp.where(ok, q, 1.0))
        # Clip: s = r_i + sigma (r_j - r_i), e = r_i + tau (r_j - r_i).
        crosses = above[i] != above[j]
        den = h[i] - h[j]
        ok_t = crosses & (jnp.abs(den) > _TINY_HEIGHT)
        t = jnp.where(ok_t, h[i] * _recip(jnp.where(ok_t, den, 1.0)), 0.5)
        s = 1.0 - t
        lam = jnp.where(above[i], jnp.where(above[j], 1.0, t), s)
        se = jnp.where(above[i], jnp.where(above[j], dij, s * sq[i] + t * dij),
                       s * dij + t * sq[j])
        angle = _atan2_nonneg(lam * (q * inv), se)
        live = ok & (above[i] | above[j])
        total = total + jnp.where(live, m * inv * angle, 0.0)
        leaves = above[i] & ~above[j]
        enters = ~above[i] & above[j]
        x_ij = tuple(r[i][k] + t * (r[j][k] - r[i][k]) for k in range(3))
        exit_pt = _select(leaves, x_ij, exit_pt)
        entry_pt = _select(enters, x_ij, entry_pt)
        clipped = clipped | leaves
    # The closing segment lies in the horizon plane: its cross product is parallel to n.
    m_h = _dot(n, _cross(exit_pt, entry_pt))
    d_h = _dot(exit_pt, entry_pt)
    total = total + jnp.where(clipped, n_len * _atan2(m_h, n_len * d_h), 0.0)
    # where, not maximum: the JVP of maximum divides (its tie rule), which XLA will not fuse
    return jnp.where(front & (total < 0.0), -total * _INV_2PI, 0.0)


def _norm(n):
    """`|n|` (0 for a zero vector, finite gradient); fusible (no `sqrt`)."""
    q = _dot(n, n)
    ok = q > 1e-30
    qs = jnp.where(ok, q, 1.0)
    return jnp.where(ok, qs * _rsqrt(qs), 0.0)


def form_factor_components(p, n, a, b, c):
    """Form factor on structure-of-arrays inputs that broadcast against each other.

    **Arguments:** `p`, `n`, `a`, `b`, `c`: each a 3-tuple `(x, y, z)` of arrays, the
    receiving points, their unit normals and the triangles' vertices. Any shapes that
    broadcast together, e.g. `(N, 1)` receivers against `(1, T)` triangles.

    **Returns:** the form factor, an array of the broadcast shape, `>= 0`.
    """
    tri_n = _cross(_sub(b, a), _sub(c, a))
    return _kernel(p, n, _norm(n), a, b, c, tri_n)


def _split(x, axis_shape):
    x = jnp.asarray(x)
    return tuple(x[..., k].reshape(axis_shape) for k in range(3))


def _dense_inputs(points, normals, triangles):
    n_pts, n_tri = points.shape[0], triangles.shape[0]
    p = _split(points, (n_pts, 1))
    n = _split(normals, (n_pts, 1))
    tri = tuple(_split(triangles[:, v], (1, n_tri)) for v in range(3))
    return p, n, tri


def _dense_forward(points, normals, triangles):
    p, n, (a, b, c) = _dense_inputs(points, normals, triangles)
    n_len = _norm(n)  # per point, outside the pair loop
    return _kernel(p, n, n_len, a, b, c, _cross(_sub(b, a), _sub(c, a)))


def _sum_tuple(x, y):
    return tuple(xi + yi for xi, yi in zip(x, y))


@jax.custom_vjp
def _dense_fused(points, normals, triangles):
    return _dense_forward(points, normals, triangles)


def _dense_fused_fwd(points, normals, triangles):
    return _dense_forward(points, normals, triangles), (points, normals, triangles)


def _dense_fused_bwd(res, g):
    """Recompute each pair and contract its partials with `g` in two variadic reductions
    (over triangles for the receivers, over receivers for the triangles): every pair's
    partials are computed inside one fused loop and never stored."""
    points, normals, triangles = res
    shape = g.shape
    p, n, tri = _dense_inputs(points, normals, triangles)
    n_len = _norm(n)
    grid = lambda u: tuple(jnp.broadcast_to(ui, shape) for ui in u)  # noqa: E731
    p, n = grid(p), grid(n)
    n_len = jnp.broadcast_to(n_len, shape)
    a, b, c = (grid(v) for v in tri)

    def pair(n, n_len, a, b, c):
        return _kernel(p, n, n_len, a, b, c, _cross(_sub(b, a), _sub(c, a)))

    _, vjp = jax.vjp(pair, n, n_len, a, b, c)
    gn, gl, ga, gb, gc = vjp(g)
    gp = tuple(-(ga[k] + gb[k] + gc[k]) for k in range(3))  # F depends on p via v - p
    zero = jnp.zeros((), g.dtype)
    g_tri = jax.lax.reduce(ga + gb + gc, (zero,) * 9, _sum_tuple, (0,))
    g_pt = jax.lax.reduce(gp + gn + (gl,), (zero,) * 7, _sum_tuple, (1,))
    g_points = jnp.stack(g_pt[0:3], axis=-1)
    _, norm_vjp = jax.vjp(lambda nn: _norm(_split(nn, (nn.shape[0],))), normals)
    g_normals = jnp.stack(g_pt[3:6], axis=-1) + norm_vjp(g_pt[6])[0]
    g_triangles = jnp.stack(g_tri, axis=-1).reshape(triangles.shape)
    return g_points, g_normals, g_triangles


_dense_fused.defvjp(_dense_fused_fwd, _dense_fused_bwd)



@jax.custom_vjp
def _dense_recompute(points, normals, triangles):
    return _dense_forward(points, normals, triangles)


def _dense_recompute_fwd(points, normals, triangles):
    return _dense_forward(points, normals, triangles), (points, normals, triangles)


def _dense_recompute_bwd(res, g):
    """JAX's reverse mode of the recomputed kernel w.r.t. all three inputs.

    Saving only the inputs costs one more forward evaluation, and asking for every
    cotangent keeps XLA's fusion of the backward intact: when only the triangles need a
    gradient, XLA CPU otherwise splits the backward into ~100 unfused loops (3x slower).
    """
    _, vjp = jax.vjp(_dense_forward, *res)
    g_points, g_normals, g_triangles = vjp(g)
    # Keep the receivers' cotangent alive (XLA does not fold a float `0 * x`).
    keep = jnp.zeros((), g.dtype) * jnp.sum(g_points)
    return g_points, g_normals, g_triangles + keep


_dense_recompute.defvjp(_dense_recompute_fwd, _dense_recompute_bwd)


def _default_grad_mode() -> str:
    """How `form_factor` is differentiated (environment `VLMFIT_FF_GRAD` overrides).

    - `"recompute"` (default): a custom VJP that saves only the inputs and runs JAX's
      reverse mode of the kernel w.r.t. all of them (the receivers' cotangent kept
      alive). XLA CPU splits the backward into one loop per output (9 vertex
      coordinates), each recomputing the pair; without the receivers' cotangent it
      splits it much further (~100 unfused loops, 2-3x slower), which is what a fit
      that differentiates only the VLM would otherwise get.
    - `"autodiff"`: plain JAX reverse mode of the fused kernel.
    - `"fused"`: the pair's partials are computed once per pair inside two variadic
      reductions (`_dense_fused`). XLA CPU's default (MLIR) fusion emitters emit
      reduction fusions as scalar loops, so this is faster only with the legacy
      emitters (`XLA_FLAGS=--xla_cpu_use_fusion_emitters=false`): ~2.5x there, ~0.5x
      otherwise; it is picked automatically when that flag is set.
    """
    mode = os.environ.get("VLMFIT_FF_GRAD", "")
    if mode in ("autodiff", "fused", "recompute"):
        return mode
    flags = os.environ.get("XLA_FLAGS", "").replace(" ", "").lower()
    legacy = ("--xla_cpu_use_fusion_emitters=false" in flags
              or "--xla_cpu_use_fusion_emitters=0" in flags)
    return "fused" if legacy else "recompute"


_GRAD_MODE = _default_grad_mode()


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
    if _GRAD_MODE == "fused":
        return _dense_fused(points, normals, triangles)
    if _GRAD_MODE == "recompute":
        return _dense_recompute(points, normals, triangles)
    return _dense_forward(points, normals, triangles)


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
