"""Hand-derived partial derivatives of the clipped form factor (reverse pass of `_kernel`).

For one receiver-triangle pair, :func:`vertex_partials` returns `w * d total / d r_v` for
the three vertices `v = a, b, c` (`r_v = v - x`), where `total` is the kernel's signed
sum of edge and horizon terms (`F = -total / (2 pi)` where the pair is lit) and `w` a
per-pair weight (`-1 / (2 pi)` or 0 gives `dF / dv`). It is the kernel's own forward
sweep followed by its adjoint sweep written out by hand, with the same guards:

- edge `(i, j)`: `E = m * inv * theta`, `m = n . (r_i x r_j)`, `inv = |r_i x r_j|^-1`,
  `theta = atan2(lam |r_i x r_j|, se)` with `lam`, `se` from the horizon clip
  (`t = h_i / (h_i - h_j)`, `h = n . r`);
- horizon: `n_len * atan2(n . (X x Y), n_len X . Y)`, `X`, `Y` the exit and entry points
  `r_i + t (r_j - r_i)` of the clipped boundary.

The receiver's partials follow from invariances of `F` rather than a second sweep:
translation (`dF/dx = -sum_v dF/dv`), rotation (`n x dF/dn = -sum_v r_v x dF/dr_v`) and
degree-1 homogeneity in `n` (`n . dF/dn = F`, with `|n|` differentiated too), see
:func:`receiver_partials`.
"""

from __future__ import annotations

import jax.numpy as jnp

from vlmfit._formfactor.kernel import (
    _TINY_CROSS,
    _TINY_HEIGHT,
    _atan2_nonneg,
    _cross,
    _dot,
    _recip,
    _rsqrt,
    _select,
    _sub,
)

_EDGES = ((0, 1), (1, 2), (2, 0))


def _axpy(acc, s, u):
    """`acc + s * u` for 3-tuples."""
    return tuple(acc[k] + s * u[k] for k in range(3))


def _guarded_recip(x, ok):
    return jnp.where(ok, _recip(jnp.where(ok, x, 1.0)), 0.0)


def vertex_partials(p, n, n_len, a, b, c, w):
    """`w * d total / d v` for `v = a, b, c`: three 3-tuples of the broadcast shape.

    **Arguments:** `p`, `n`, `a`, `b`, `c`: 3-tuples of arrays (receiver, its normal, the
    vertices), `n_len = |n|`, `w` the weight of each pair (0 where the pair is unlit).
    """
    r = (_sub(a, p), _sub(b, p), _sub(c, p))
    h = tuple(_dot(n, ri) for ri in r)
    above = tuple(hi > 0.0 for hi in h)
    sq = tuple(_dot(ri, ri) for ri in r)

    # Horizon clip of every edge: where the boundary leaves (X) and re-enters (Y).
    clip = []
    exit_pt = (0.0, 0.0, 0.0)
    entry_pt = (0.0, 0.0, 0.0)
    clipped = False
    for i, j in _EDGES:
        den = h[i] - h[j]
        ok_t = (above[i] != above[j]) & (jnp.abs(den) > _TINY_HEIGHT)
        inv_den = _guarded_recip(den, ok_t)
        t = jnp.where(ok_t, h[i] * inv_den, 0.5)
        leaves = above[i] & ~above[j]
        enters = ~above[i] & above[j]
        d_ij = _sub(r[j], r[i])
        x_ij = _axpy(r[i], t, d_ij)
        exit_pt = _select(leaves, x_ij, exit_pt)
        entry_pt = _select(enters, x_ij, entry_pt)
        clipped = clipped | leaves
        clip.append((ok_t, inv_den, t, leaves, enters, d_ij))

    # Horizon term H = n_len * atan2(m_h, n_len d_h): adjoints of X and Y.
    xy = _cross(exit_pt, entry_pt)
    m_h = _dot(n, xy)
    z_h = n_len * _dot(exit_pt, entry_pt)
    r2_h = m_h * m_h + z_h * z_h
    ok_h = clipped & (r2_h > 1e-30)
    coef = w * n_len * _guarded_recip(r2_h, ok_h)
    gm_h = coef * z_h  # d/d m_h
    gd_h = -coef * m_h * n_len  # d/d (X . Y)
    g_exit = _axpy(tuple(gm_h * v for v in _cross(entry_pt, n)), gd_h, entry_pt)
    g_entry = _axpy(tuple(gm_h * v for v in _cross(n, exit_pt)), gd_h, exit_pt)

    g = [(0.0, 0.0, 0.0)] * 3
    for (i, j), (ok_t, inv_den, t, leaves, enters, d_ij) in zip(_EDGES, clip):
        s = 1.0 - t
        cr = _cross(r[i], r[j])
        q = _dot(cr, cr)
        m = _dot(n, cr)
        dij = _dot(r[i], r[j])
        ok = q > _TINY_CROSS * sq[i] * sq[j] + 1e-38
        inv = _rsqrt(jnp.where(ok, q, 1.0))
        both = above[i] & above[j]
        lam = jnp.where(above[i], jnp.where(above[j], 1.0, t), s)
        se = jnp.where(above[i], jnp.where(above[j], dij, s * sq[i] + t * dij),
                       s * dij + t * sq[j])
        y = lam * (q * inv)
        angle = _atan2_nonneg(y, se)
        wl = jnp.where(ok & (above[i] | above[j]), w, 0.0)
        # E = m * inv * angle, angle = atan2(y, se), y = lam * q * inv
        g_m = wl * inv * angle
        g_ang = wl * m * inv
        r2 = se * se + y * y
        ir2 = _guarded_recip(r2, r2 > 1e-30)
        g_y = g_ang * se * ir2
        g_se = -g_ang * y * ir2
        g_lam = g_y * q * inv
        g_inv = wl * m * angle + g_y * lam * q
        g_q = g_y * lam * inv - 0.5 * g_inv * inv * inv * inv
        # se and lam by clip case (both above: lam = 1, se = dij)
        g_d = jnp.where(both, g_se, jnp.where(leaves, g_se * t, jnp.where(enters, g_se * s, 0.0)))
        g_sqi = jnp.where(leaves, g_se * s, 0.0)
        g_sqj = jnp.where(enters, g_se * t, 0.0)
        g_t = jnp.where(leaves, g_se * (dij - sq[i]) + g_lam,
                        jnp.where(enters, g_se * (sq[j] - dij) - g_lam, 0.0))
        # the clip point x_ij = r_i + t (r_j - r_i) is X (leaves) or Y (enters)
        g_x = tuple(jnp.where(leaves, ge, jnp.where(enters, gy, 0.0))
                    for ge, gy in zip(g_exit, g_entry))
        g_t = jnp.where(ok_t, g_t + _dot(g_x, d_ij), 0.0)
        # t = h_i / (h_i - h_j)
        g_hi = -g_t * h[j] * inv_den * inv_den
        g_hj = g_t * h[i] * inv_den * inv_den
        # cr = r_i x r_j feeds m and q
        g_cr = _axpy(tuple(g_m * v for v in n), 2.0 * g_q, cr)
        gi = _axpy(_axpy(_axpy(_cross(r[j], g_cr), g_d, r[j]), 2.0 * g_sqi, r[i]), g_hi, n)
        gj = _axpy(_axpy(_axpy(_cross(g_cr, r[i]), g_d, r[i]), 2.0 * g_sqj, r[j]), g_hj, n)
        gi = _axpy(gi, s, g_x)
        gj = _axpy(gj, t, g_x)
        g[i] = _axpy(g[i], 1.0, gi)
        g[j] = _axpy(g[j], 1.0, gj)
    return tuple(g)


def receiver_partials(p, n, f, a, b, c, ga, gb, gc):
    """`(dF/dx, dF/dn)` of a pair from its value `f` and vertex partials `g_v = dF/dv`.

    Translation invariance gives `dF/dx = -sum_v g_v`; rotation invariance
    `n x dF/dn = -sum_v r_v x g_v`; homogeneity of degree 1 in `n` (the horizon term
    carries `|n|`) `n . dF/dn = F`, so `dF/dn = (F n + n x sum_v r_v x g_v) / |n|^2`
    (0 for a zero normal).
    """
    gp = tuple(-(ga[k] + gb[k] + gc[k]) for k in range(3))
    rot = (0.0, 0.0, 0.0)
    for v, gv in ((a, ga), (b, gb), (c, gc)):
        rot = _axpy(rot, 1.0, _cross(_sub(v, p), gv))
    nn = _dot(n, n)
    inv_nn = _guarded_recip(nn, nn > 1e-30)
    side = _cross(n, rot)
    gn = tuple((f * n[k] + side[k]) * inv_nn for k in range(3))
    return gp, gn
