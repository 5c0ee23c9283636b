"""The scene BVH of the GL renderer's exact indirect shadows (`render._bvh`): its flat
layout holds every triangle once inside nested boxes, and a traversal of that layout as
`shaders/scene_rays.glsl` does it finds the same occlusions as testing every triangle."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from render._bvh import STACK_SIZE, build_bvh


def _soup(rng, n, size=0.05):
    centres = rng.uniform(0.0, 1.0, (n, 1, 3))
    return centres + rng.normal(0.0, size, (n, 3, 3))


def _check_layout(nodes, order, depth, tri):
    """Every triangle in exactly one leaf, inside the leaf's box; every child box inside
    its parent's; returns the number of nodes reached."""
    nd = nodes.reshape(-1, 2, 4).astype(np.float64)
    seen = np.zeros(len(tri), int)
    reached, stack = 0, [(0, 1)]
    while stack:
        node, d = stack.pop()
        reached += 1
        assert d <= depth
        lo, hi = nd[node, 0, :3], nd[node, 1, :3]
        w = nd[node, 1, 3]
        if w > 0:
            first, count = int(nd[node, 0, 3]), int(w)
            pts = tri[order[first:first + count]].reshape(-1, 3)
            assert np.all(pts >= lo) and np.all(pts <= hi)
            seen[first:first + count] += 1
            continue
        assert w in (-1.0, -2.0, -3.0)
        for child in (node + 1, int(nd[node, 0, 3])):
            assert np.all(nd[child, 0, :3] >= lo) and np.all(nd[child, 1, :3] <= hi)
            stack.append((child, d + 1))
    assert np.all(seen == 1)
    assert np.array_equal(np.sort(order), np.arange(len(tri)))
    return reached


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
    """`vlm_ray_occluded` of scene_rays.glsl in numpy (same layout, stack and order)."""
    nd = nodes.reshape(-1, 2, 4).astype(np.float64)
    inv_d = np.where(d >= 0, 1.0, -1.0) / np.maximum(np.abs(d), 1e-20)

    def enters(node):
        t0, t1 = (nd[node, 0, :3] - o) * inv_d, (nd[node, 1, :3] - o) * inv_d
        t_in = max(np.minimum(t0, t1).max(), 0.0)
        t_out = min(np.maximum(t0, t1).min(), tmax)
        return t_in <= t_out

    if not enters(0):
        return False
    stack, node = [], 0
    while True:
        w = nd[node, 1, 3]
        if w > 0:
            first = int(nd[node, 0, 3])
            if _hits(tri_sorted[first:first + int(w)], o, d, tmax).any():
                return True
        else:
            axis = int(-w) - 1
            near, far = node + 1, int(nd[node, 0, 3])
            if d[axis] < 0:
                near, far = far, near
            a, b = enters(near), enters(far)
            assert len(stack) < STACK_SIZE
            if a:
                if b:
                    stack.append(far)
                node = near
                continue
            if b:
                node = far
                continue
        if not stack:
            return False
        node = stack.pop()


def test_layout_and_traversal_match_brute_force(rng):
    tri = _soup(rng, 3000)
    nodes, order, depth = build_bvh(tri, progress=False)
    assert nodes.dtype == np.float32 and nodes.shape[1] == 4
    assert 2 * _check_layout(nodes, order, depth, tri) == len(nodes)
    assert np.log2(3000 / 4) <= depth <= STACK_SIZE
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
    assert nodes.shape == (2, 4) and nodes[1, 3] == 0 and len(order) == 0
    with pytest.raises(vlmfit.VlmfitError, match="NaN") as exc:
        build_bvh(np.full((2, 3, 3), np.nan))
    assert "\n" not in str(exc.value)


def test_progress_callback(rng):
    calls = []
    build_bvh(_soup(rng, 200), progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (200, 200)
    assert all(a <= b for (a, _), (b, _) in zip(calls, calls[1:]))
