"""A bounding volume hierarchy over triangles, built on the host in numpy and flattened
for a stackless traversal in GLSL (`shaders/scene_rays.glsl`).

Top-down, each node split where the surface area heuristic (SAH) is lowest over a full
sweep of the triangles sorted by centroid along each axis (exact sweep, not binned);
nodes of at most `leaf_size` triangles are leaves. Below `SAH_DEPTH` levels (rare: long
degenerate chains) a node is split at the median instead, so the depth stays bounded
(`MAX_DEPTH`).

Flat layout for a stackless traversal, 32 bytes per node in depth-first order (a
node's left child is the next node), as the shader's `struct { vec3 lo; int skip; vec3
hi; int code; }` (std430):

- `lo`, `hi`: the node's box (float32, padded so it only ever errs larger);
- `skip`: the node to visit when the ray misses this one or has finished its subtree
  (the next node after the subtree; `M`, the node count, ends the traversal);
- `code`: `-1` for an inner node; for a leaf `(first << 3) | count`, its triangles
  `[first, first + count)` of the reordered triangles (`1 <= count <= 7`).

:func:`build_bvh` returns the nodes as a `(2 M, 4)` float32 array whose `w` column holds
the int32 bit patterns of `skip` and `code` (`nodes.view(np.int32)[:, 3]`).
"""

from __future__ import annotations

import time

import numpy as np

from vlmfit import VlmfitError

LEAF_SIZE = 4
MAX_DEPTH = 64  # the most levels of a tree (SAH_DEPTH + log2(N / leaf) stays below)
SAH_DEPTH = 40  # deeper nodes split at the median (depth <= 40 + log2(N))
SAH_MIN = 12  # nodes of fewer triangles split at the median (cheaper to build, near-equal)
MAX_TRIANGLES = 1 << 28  # a leaf's code holds first << 3 in an int32
MAX_LEAF = 7  # a leaf's count takes the code's low 3 bits
PROGRESS_AFTER_S = 1.0  # builds longer than this report their progress


def _sah_split(lo, hi, cen):
    """`(axis, order, k)`: split `order` (the node's triangles sorted along `axis`) into
    `[:k]` and `[k:]` where the SAH cost `A_left n_left + A_right n_right` is lowest.
    `lo, hi, cen (n, 3)` float64: triangle boxes and centroids."""
    n = len(cen)
    best = (np.inf, 0, None, n // 2)
    for axis in range(3):
        order = np.argsort(cen[:, axis], kind="stable")
        l_lo = np.minimum.accumulate(lo[order], axis=0)[:-1]
        l_hi = np.maximum.accumulate(hi[order], axis=0)[:-1]
        r_lo = np.minimum.accumulate(lo[order][::-1], axis=0)[::-1][1:]
        r_hi = np.maximum.accumulate(hi[order][::-1], axis=0)[::-1][1:]
        el, er = l_hi - l_lo, r_hi - r_lo
        al = el[:, 0] * el[:, 1] + el[:, 1] * el[:, 2] + el[:, 2] * el[:, 0]
        ar = er[:, 0] * er[:, 1] + er[:, 1] * er[:, 2] + er[:, 2] * er[:, 0]
        k = np.arange(1, n)
        cost = al * k + ar * (n - k)
        j = int(np.argmin(cost))
        if cost[j] < best[0]:
            best = (float(cost[j]), axis, order, j + 1)
    _, axis, order, k = best
    if order is None:  # every cost NaN (cannot happen for finite input); median split
        order = np.argsort(cen[:, 0], kind="stable")
    return axis, order, k


def _median_split(cen):
    axis = int(np.argmax(np.ptp(cen, axis=0)))
    order = np.argsort(cen[:, axis], kind="stable")
    return axis, order, len(cen) // 2


def build_bvh(triangles, leaf_size: int = LEAF_SIZE, progress=None):
    """Build the flat BVH of `triangles`.

    **Arguments:** `triangles (N, 3, 3)` positions (any consistent unit; float32 boxes
    are padded outward); `leaf_size`, the most triangles per leaf; `progress`: `None`
    (report on stderr through tqdm once the build has taken over `PROGRESS_AFTER_S`),
    `False` (never), or a callable `progress(done, total)` in triangles placed in leaves.

    **Returns:** `(nodes (2 M, 4) float32, order (N,) int64, depth)`: the rows described
    in the module docstring, the permutation of the triangles that the leaves index
    (`triangles[order]`), and the tree's depth (root alone = 1). An empty input gives
    one empty leaf (count 0; the shader then tests nothing).
    """
    tri = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    n = len(tri)
    if n >= MAX_TRIANGLES:
        raise VlmfitError(f"bvh: at most {MAX_TRIANGLES - 1} triangles, got {n}")
    if not np.all(np.isfinite(tri)):
        raise VlmfitError("bvh: the triangles hold NaN or infinite coordinates")
    if not 1 <= int(leaf_size) <= MAX_LEAF:
        raise VlmfitError(f"bvh: leaf_size must be in 1..{MAX_LEAF}, got {leaf_size}")
    if n == 0:
        return _pack(np.zeros((2, 4)), np.zeros(1, np.int32), np.zeros(1, np.int32)), \
            np.zeros(0, np.int64), 1
    lo, hi, cen = tri.min(1), tri.max(1), tri.mean(1)
    pad = 1e-6 * float(np.abs(tri).max()) + 1e-7
    rows, order = [], np.empty(n, np.int64)
    placed, depth_max = 0, 1
    # stack entries: (triangle indices, depth, parent node whose right child this is)
    stack = [(np.arange(n), 1, -1)]
    start, bar = time.perf_counter(), None
    while stack:
        idx, depth, parent = stack.pop()
        node = len(rows) // 2
        if parent >= 0:
            rows[2 * parent][3] = node
        box_lo = lo[idx].min(0) - pad
        box_hi = hi[idx].max(0) + pad
        depth_max = max(depth_max, depth)
        if len(idx) <= leaf_size:
            rows += [[*box_lo, placed], [*box_hi, len(idx)]]
            order[placed:placed + len(idx)] = idx
            placed += len(idx)
            if progress is None and bar is None and \
                    time.perf_counter() - start > PROGRESS_AFTER_S:
                from tqdm import tqdm

                bar = tqdm(total=n, desc="bvh", unit="tri", initial=placed - len(idx))
            if bar is not None:
                bar.update(len(idx))
            elif callable(progress):
                progress(placed, n)
            continue
        if depth < SAH_DEPTH and len(idx) >= SAH_MIN:
            axis, perm, k = _sah_split(lo[idx], hi[idx], cen[idx])
        else:
            axis, perm, k = _median_split(cen[idx])
        rows += [[*box_lo, -1.0], [*box_hi, -(axis + 1.0)]]
        stack.append((idx[perm[k:]], depth + 1, node))  # right: popped after the left
        stack.append((idx[perm[:k]], depth + 1, -1))
    if bar is not None:
        bar.close()
    if depth_max > MAX_DEPTH:  # cannot happen: SAH_DEPTH + log2(N / leaf) < 64
        raise VlmfitError(f"bvh: depth {depth_max} exceeds {MAX_DEPTH} levels")
    rows = np.asarray(rows, np.float64)
    m = len(rows) // 2
    inner = rows[1::2, 3] < 0
    right = rows[0::2, 3].astype(np.int64)
    skip = np.empty(m, np.int64)
    skip[0] = m
    for i in np.flatnonzero(inner):  # parents come before their children
        skip[i + 1] = right[i]
        skip[right[i]] = skip[i]
    code = np.where(inner, -1, (right << 3) | rows[1::2, 3].astype(np.int64))
    return _pack(rows, skip, code), order, depth_max


def _pack(rows, skip, code):
    """`(2 M, 4)` float32 rows: boxes from `rows`, int32 bits of `skip` and `code` in w."""
    out = np.asarray(rows, np.float32).copy()
    bits = out.view(np.int32)
    bits[0::2, 3] = skip
    bits[1::2, 3] = code
    return out
