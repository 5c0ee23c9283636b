"""Pair kernel of the clipped form factor (see :mod:`vlmfit._formfactor.form_factor`): float32-cheap
`atan2`, `rsqrt` and reciprocals that XLA CPU fuses, and the structure-of-arrays kernel.

All functions take 3-tuples `(x, y, z)` of arrays that broadcast against each other.
"""

from __future__ import annotations

import math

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
