"""Conservative tests of a light against a *node* of the fast builder (a tile or a
subtile: a box of whole cells), and the packed word that carries their outcome.

:func:`node_bounds` runs the exact test with a slightly inflated half ball (a miss there
is a miss in every cell), marks nodes whose corners lie in a slightly shrunk one as
*full* (every cell is a candidate), and bounds the priority over the node's cells
(`lb <= P <= ub`). :func:`pack_bounds` packs that into one uint32 word per (light,
node), the bounds rounded outwards to bfloat16, so they stay bounds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._grid.build._exact import (
    cell_boxes,
    clip,
    halfball_box,
    plane_heights,
    priority,
    split3,
)

# relative safety factors of the conservative node tests (in units of the largest cell
# edge) and of the priority bounds
MARGIN_REL = 1e-4
_PRIO_REL = 1e-5


def node_bounds(c, n, big_r, w, area, r, blo, bhi, h3, margin):
    """Conservative classification of a light against a node (a box `[blo, bhi]` made of
    whole cells of size `h3`): `(hit, full, lb, ub)`. `hit` False: no cell of the node
    meets the half ball (tested with a slightly inflated one); `full`: every cell of
    the node lies inside it (tested with a slightly shrunk one); `lb <= P <= ub` for the
    priority `P` of any cell of the node. Arguments broadcast (3-tuples for vectors)."""
    # inflated half ball (contains the true one): centre c - m n, radius R + m
    c_in = tuple(c[a] - margin * n[a] for a in range(3))
    hit, _ = halfball_box(c_in, n, big_r + 2 * margin, blo, bhi)
    # shrunk half ball (contained in the true one): centre c + m n, radius R - 2m
    c_out = tuple(c[a] + margin * n[a] for a in range(3))
    rs = big_r - 3 * margin
    full = rs > 0
    for corner in range(8):
        x = tuple(bhi[a] if (corner >> a) & 1 else blo[a] for a in range(3))
        u = tuple(x[a] - c_out[a] for a in range(3))
        dd = u[0] * u[0] + u[1] * u[1] + u[2] * u[2]
        full = full & (dd <= rs * rs) & (n[0] * u[0] + n[1] * u[1] + n[2] * u[2] >= 0)
    far2 = 0.0
    for a in range(3):
        # the largest, over the node's cells, of the distance to the cell's closest
        # point: per axis the extreme cell's near face (cells form a product)
        far_a = jnp.maximum(jnp.maximum(c[a] - (blo[a] + h3[a]), (bhi[a] - h3[a]) - c[a]), 0.0)
        far2 = far2 + far_a * far_a
    # bounds on the priority of any cell of the node, with a relative safety factor
    d2_true = 0.0
    for a in range(3):
        da = clip(c[a], blo[a], bhi[a]) - c[a]
        d2_true = d2_true + da * da
    zmin_t, zmax_t = plane_heights(c, n, blo, bhi)
    ub = priority(w, area, r, d2_true, zmin_t, zmax_t) * (1 + _PRIO_REL) + 1e-30
    # for the lower bound: the largest cell z_min and the smallest cell z_max over the
    # node (per axis at the extreme cells; the cells form a product)
    zmin_far, zmax_near = 0.0, 0.0
    for a in range(3):
        first_hi, last_lo = blo[a] + h3[a], bhi[a] - h3[a]
        pos = n[a] >= 0
        zmin_far = zmin_far + n[a] * (jnp.where(pos, last_lo, first_hi) - c[a])
        zmax_near = zmax_near + n[a] * (jnp.where(pos, first_hi, last_lo) - c[a])
    s_far = jnp.maximum(jnp.sqrt(far2) - r, zmin_far)
    lb = priority(w, area, r, jnp.square(jnp.maximum(s_far + r, 0.0)), s_far,
                  zmax_near) * (1 - _PRIO_REL)
    return hit, full, lb, ub


def pack_bounds(hit, lb, ub, flag_lb, flag_ub):
    """One uint32 word per (light, node) of :func:`node_bounds`' outputs: bits 30-16 hold
    `lb` rounded down and bits 14-0 `ub` rounded up to bfloat16 (both are >= 0, so the
    upper 16 bits of their float32 bits order them; the rounding keeps them bounds),
    bits 31 and 15 the flags; 0 for misses (`ub > 0` for a hit, so a hit's word is
    never 0). One output rather than four: XLA CPU evaluates each output of an
    elementwise kernel in a loop of its own and materialises what they share, so four
    outputs cost the kernel several times what one word does."""
    ubits = jax.lax.bitcast_convert_type(ub, jnp.uint32)
    lbits = jax.lax.bitcast_convert_type(jnp.maximum(lb, 0.0), jnp.uint32)
    u16 = jnp.minimum((ubits + jnp.uint32(0xFFFF)) >> 16, jnp.uint32(0x7F80))  # <= +inf
    word = ((lbits >> 16) << 16) | u16
    word = word | jnp.where(flag_lb, jnp.uint32(1 << 31), jnp.uint32(0))
    word = word | jnp.where(flag_ub, jnp.uint32(1 << 15), jnp.uint32(0))
    return jnp.where(hit, word, jnp.uint32(0))


def bound_fields(word):
    """The fields of :func:`pack_bounds` words (numpy or JAX uint32 arrays): `(lb16,
    ub16, flag_lb, flag_ub)` with `lb16, ub16` int32, the upper 16 bits of the bounds'
    float32 bits (non-negative, so they order the bounds as the floats do)."""
    lb16 = ((word >> 16) & 0x7FFF).astype(np.int32)
    ub16 = (word & 0x7FFF).astype(np.int32)
    return lb16, ub16, (word >> 31) != 0, (word & (1 << 15)) != 0


def bf16_value(bits16):
    """float32 value (numpy) of the bfloat16 bits `bits16 >= 0` of :func:`bound_fields`."""
    return (np.asarray(bits16).astype(np.uint32) << np.uint32(16)).view(np.float32)


def unpack_bounds(word):
    """numpy inverse of :func:`pack_bounds` for hits: `(lb, ub, flag_lb, flag_ub)`, with
    `lb, ub` float32 (bfloat16 values)."""
    lb16, ub16, flag_lb, flag_ub = bound_fields(np.asarray(word, np.uint32))
    return bf16_value(lb16), bf16_value(ub16), flag_lb, flag_ub


def in_front(c, n, big_r, blo, bhi, margin):
    """Does the box `[blo, bhi]` lie wholly in front of the light's plane, by a margin
    far above float32 rounding? Then the exact test of each of its cells is its ball
    test (:func:`ball_box`). The rounding of `n . (p - c)` grows with `|p - c| <= R`:
    hence the term in `R` (about 10x the float32 bound on it)."""
    return plane_heights(c, n, blo, bhi)[0] >= margin + 4e-6 * big_r


def node_box(nijk, lo, h, res, edge):
    """Box of the grid cells of node `nijk` (3-tuple of int arrays, in units of `edge`
    cells), clipped to the grid."""
    cmin = tuple(nijk[a] * edge for a in range(3))
    cmax = tuple(jnp.minimum((nijk[a] + 1) * edge, res[a]) - 1 for a in range(3))
    lo3, h3 = split3(lo), split3(h)
    blo, _ = cell_boxes(cmin, lo3, h3)
    _, bhi = cell_boxes(cmax, lo3, h3)
    return blo, bhi
