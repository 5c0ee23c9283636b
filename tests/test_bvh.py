"""The scene BVH of the GL renderer's exact indirect shadows (`render._bvh`): its flat
layout holds every triangle once inside nested boxes with skip links past each subtree,
and the stackless walk of that layout as `shaders/scene_rays.glsl` does it finds the same
occlusions as testing every triangle."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from render._bvh import MAX_DEPTH, build_bvh


def _soup(rng, n, size=0.05):
    centres = rng.uniform(0.0, 1.0, (n, 1, 3))
    return centres + rng.normal(0.0, size, (n, 3, 3))


def _fields(nodes):
    """`(lo (M, 3), hi (M, 3), skip (M,), code (M,))` of the flat layout."""
    nd = nodes.reshape(-1, 2, 4)
    bits = nodes.view(np.int32).reshape(-1, 2, 4)
    return (nd[:, 0, :3].astype(np.float64), nd[:, 1, :3].astype(np.float64),
            bits[:, 0, 3], bits[:, 1, 3])


def _check_layout(nodes, order, depth, tri):
    """Every triangle in exactly one leaf, inside the leaf's box; every child box inside
    its parent's; each node's skip is the node after its subtree; returns the number of
    nodes reached from the root."""
    lo, hi, skip, code = _fields(nodes)
    m = len(lo)
    seen = np.zeros(len(tri), int)

    def walk(node, d):  # returns the node after the subtree
        assert d <= depth
        if code[node] >= 0:
            first, count = int(code[node]) >> 3, int(code[node]) & 7
            assert count >= 1
            pts = tri[order[first:first + count]].reshape(-1, 3)
            assert np.all(pts >= lo[node]) and np.all(pts <= hi[node])
            seen[first:first + count] += 1
            end = node + 1
        else:
            assert code[node] == -1
            right = walk(node + 1, d + 1)
            end = walk(right, d + 1)
            for child in (node + 1, right):
                assert np.all(lo[child] >= lo[node]) and np.all(hi[child] <= hi[node])
        assert skip[node] == end
        return end

    assert walk(0, 1) == m
    assert np.all(seen == 1)
    assert np.array_equal(np.sort(order), np.arange(len(tri)))
    return m


def _hits(tri, o, d, tmax):
    """Moller-Trumbore of one ray against triangles `tri (n, 3, 3)`, as the shader."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, pv)
    ok = np.abs(det) >= 1e-20
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - v0
    u = np.einsum("ij,ij->i", tv, pv) * inv
    qv = np.cross(tv, e1)
    v = (qv @ d) * inv
    t = np.einsum("ij,ij->i", e2, qv) * inv
    return ok & (u >= 0) & (u <= 1) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < tmax)


def _traverse(nodes, tri_sorted, o, d, tmax):
    """`vlm_ray_occluded` of scene_rays.glsl in numpy (same layout and walk)."""
    lo, hi, skip, code = _fields(nodes)
    inv_d = np.where(d >= 0, 1.0, -1.0) / np.maximum(np.abs(d), 1e-20)
    node = 0
    while node < len(lo):
        t0, t1 = (lo[node] - o) * inv_d, (hi[node] - o) * inv_d
        if max(np.minimum(t0, t1).max(), 0.0) > min(np.maximum(t0, t1).min(), tmax):
            node = skip[node]
            continue
        if code[node] < 0:
            node += 1
            continue
        first, count = int(code[node]) >> 3, int(code[node]) & 7
        if _hits(tri_sorted[first:first + count], o, d, tmax).any():
            return True
        node = skip[node]
    return False


def test_layout_and_traversal_match_brute_force(rng):
    tri = _soup(rng, 3000)
    nodes, order, depth = build_bvh(tri, progress=False)
    assert nodes.dtype == np.float32 and nodes.shape[1] == 4
    assert 2 * _check_layout(nodes, order, depth, tri) == len(nodes)
    assert _check_layout(nodes, order, depth, tri) > 1000
    assert np.log2(3000 / 4) <= depth <= MAX_DEPTH
    ts = tri[order]
    hits = 0
    for _ in range(300):
        o = rng.uniform(-0.2, 1.2, 3)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        tmax = float(rng.uniform(0.1, 2.0))
        want = bool(_hits(tri, o, d, tmax).any())
        assert _traverse(nodes, ts, o, d, tmax) == want
        hits += want
    assert 30 < hits < 270  # both outcomes exercised


def test_degenerate_inputs(rng):
    # every centroid equal (a fan of slivers), one triangle, and none
    fan = np.zeros((40, 3, 3))
    fan[:, 1] = rng.normal(size=(40, 3))
    fan[:, 2] = -fan[:, 1]
    for tri in (fan, fan[:1]):
        nodes, order, depth = build_bvh(tri, progress=False)
        _check_layout(nodes, order, depth, tri)
    nodes, order, depth = build_bvh(np.zeros((0, 3, 3)), progress=False)
    assert nodes.shape == (2, 4) and len(order) == 0
    with pytest.raises(vlmfit.VlmfitError, match="NaN") as exc:
        build_bvh(np.full((2, 3, 3), np.nan))
    assert "\n" not in str(exc.value)
    with pytest.raises(vlmfit.VlmfitError, match="leaf_size"):
        build_bvh(fan, leaf_size=8)


def test_progress_callback(rng):
    calls = []
    build_bvh(_soup(rng, 200), progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (200, 200)
    assert all(a <= b for (a, _), (b, _) in zip(calls, calls[1:]))
