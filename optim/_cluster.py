"""Cross-object face clustering: reach any triangle budget by merging faces.

:func:`cluster_faces` splits `T` faces into exactly `N <= T` clusters by a top-down
area-weighted k-d split of a feature vector (centroid position over the scene's
diagonal, normal times `normal_weight`, albedo times `albedo_weight`): the cluster with
the largest area-weighted squared spread is split at the area-weighted mean of its
widest feature axis, until there are `N` clusters. :func:`radiance_clusters` splits
by where the radiance under given lights varies instead (generation's default
footprints, :mod:`optim._footprint`; pieces further apart than :data:`MAX_GAP` are
split first). :func:`merge_clusters` makes one planar triangle per cluster
(a cluster of one face keeps that face as it is).

Self-exclusion: a face from a single object keeps that object's id (receivers of that
object skip it); a face that stands for several objects gets :data:`MERGED_ID` (-1),
which no receiver has, so it excludes nothing.
"""

from __future__ import annotations

import heapq

import numpy as np

from vlmfit import MERGED_ID

# feature weights: a unit of normal difference (about 60 degrees) counts like a tenth
# of the scene's diagonal; albedo differences count like a twentieth per unit
NORMAL_WEIGHT = 0.1
ALBEDO_WEIGHT = 0.05

# the unit-circumradius equilateral triangle (centroid 0) and its per-axis variance as a
# uniform area distribution: R^2 / 8
_UNIT_TRI = np.array([[np.cos(a), np.sin(a)] for a in np.radians([90.0, 210.0, 330.0])])
_UNIT_VAR = 1.0 / 8.0


def face_features(tri, albedo, normal_weight: float = NORMAL_WEIGHT,
                  albedo_weight: float = ALBEDO_WEIGHT):
    """`(areas (T,), features (T, 9))` of triangles `(T, 3, 3)` metres and albedo
    `(T, 3)`: centroid / diagonal, unit normal * `normal_weight`, albedo *
    `albedo_weight`."""
    tri = np.asarray(tri, np.float64)
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cr, axis=1)
    n = cr / np.maximum(area2, 1e-30)[:, None]
    c = tri.mean(1)
    diag = max(float(np.linalg.norm(c.max(0) - c.min(0))), 1e-9)
    feat = np.concatenate([c / diag, normal_weight * n,
                           albedo_weight * np.asarray(albedo, np.float64)], 1)
    return 0.5 * area2, feat


def _spread(w, f):
    """Area-weighted squared spread `sum w |f - mean|^2` and the widest axis."""
    ws = w.sum()
    if len(w) < 2 or ws <= 0:
        return 0.0, 0
    mu = (w[:, None] * f).sum(0) / ws
    var = (w[:, None] * (f - mu) ** 2).sum(0)
    return float(var.sum()), int(np.argmax(var))


def cluster_faces(areas, features, n: int, progress=None) -> np.ndarray:
    """`(T,)` int cluster labels in `[0, min(n, T))`: the top-down split of the module
    docstring. Zero-area faces get a tiny weight so that they still split off.
    `progress(done, total)` is called after each split."""
    areas = np.asarray(areas, np.float64)
    w = np.maximum(areas, 1e-12 * max(float(areas.max(initial=0.0)), 1e-30))
    f = np.asarray(features, np.float64)
    t = len(w)
    n = int(min(max(n, 1), t))
    labels = np.zeros(t, np.int64)
    members = [np.arange(t)]
    s, ax = _spread(w, f)
    # largest spread first; among equal spreads the larger cluster (never a single face)
    heap = [(-s, -t, 0, ax)]
    while len(members) < n:
        _, _, k, ax = heapq.heappop(heap)
        idx = members[k]
        x = f[idx, ax]
        split = float(np.average(x, weights=w[idx]))
        left = x < split
        if left.all() or not left.any():  # all on one value along the widest axis
            order = np.argsort(x, kind="stable")
            left = np.zeros(len(idx), bool)
            left[order[: len(idx) // 2]] = True
        a, b = idx[left], idx[~left]
        members[k] = a
        members.append(b)
        labels[b] = len(members) - 1
        for j, sel in ((k, a), (len(members) - 1, b)):
            s, axj = _spread(w[sel], f[sel])
            heapq.heappush(heap, (-s, -len(sel), j, axj))
        if progress is not None:
            progress(len(members), n)
    return labels


# rotations of each merged triangle tried by :func:`merge_clusters` (chosen on Sponza's
# training view 0 with experiments.merged_ladder: start 0.246 -> 0.242 alone)
MERGE_ORIENTATIONS = 8


def merge_clusters(tri, ids, albedo, labels, orientations: int = MERGE_ORIENTATIONS):
    """One triangle per cluster: `(tri (N, 3, 3), ids (N,), albedo (N, 3))`.

    A cluster of one face keeps it. Otherwise the triangle lies in the cluster's plane
    (through the area-weighted centroid, normal = the area-weighted mean normal, or the
    largest face's where those cancel), has the cluster's area-weighted footprint
    covariance in that plane and the cluster's total area (so it emits the cluster's
    power), and is wound to face the mean normal. `orientations > 1`: of that many
    rotations of the triangle about its centroid (all with that covariance and area),
    the one whose inside holds the most of the faces' area (by their centroids); 1: the
    unrotated one. Albedo: area-weighted mean; id: the object's if all faces share one, else
    :data:`MERGED_ID`."""
    tri = np.asarray(tri, np.float64)
    ids = np.asarray(ids)
    albedo = np.asarray(albedo, np.float64)
    labels = np.asarray(labels)
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    groups = np.split(order, bounds)
    cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cr, axis=1)
    out_t = np.empty((len(groups), 3, 3))
    out_i = np.empty(len(groups), np.int32)
    out_a = np.empty((len(groups), 3))
    for g, idx in enumerate(groups):
        if len(idx) == 1:
            out_t[g], out_i[g], out_a[g] = tri[idx[0]], ids[idx[0]], albedo[idx[0]]
            continue
        a = area[idx]
        wsum = max(float(a.sum()), 1e-30)
        out_a[g] = (a[:, None] * albedo[idx]).sum(0) / wsum if a.sum() > 0 else \
            albedo[idx].mean(0)
        out_i[g] = ids[idx[0]] if np.all(ids[idx] == ids[idx[0]]) else MERGED_ID
        out_t[g] = _fit_triangle(tri[idx], a, cr[idx], orientations)
    return out_t, out_i, out_a.astype(np.float32)


def _fit_triangle(tri, area, cross, orientations: int = 1):
    """The triangle of :func:`merge_clusters` for faces `tri (M, 3, 3)`."""
    n = cross.sum(0)
    if np.linalg.norm(n) < 1e-9 * max(float(np.abs(cross).sum()), 1e-30):
        n = cross[int(np.argmax(area))]
    n = n / max(float(np.linalg.norm(n)), 1e-30)
    wsum = max(float(area.sum()), 1e-30)
    c = (area[:, None] * tri.mean(1)).sum(0) / wsum
    # an in-plane basis
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    # area-weighted second moment of the faces (uniform over each triangle)
    d = tri - c  # (M, 3, 3)
    p = np.stack([d @ e1, d @ e2], -1)  # (M, 3, 2)
    s = p.sum(1)
    m2 = (np.einsum("mvi,mvj->mij", p, p) + np.einsum("mi,mj->mij", s, s)) / 12.0
    cov = (area[:, None, None] * m2).sum(0) / wsum
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 1e-6 * max(float(vals.max()), 1e-30))
    lin = vecs * np.sqrt(vals / _UNIT_VAR)  # maps the unit triangle to the footprint
    q = _UNIT_TRI @ lin.T  # (3, 2)
    if orientations > 1:
        # the unit triangle's covariance is isotropic: every rotation keeps the footprint's
        best = -1.0
        for ang in np.arange(orientations) * (2 * np.pi / 3 / orientations):
            rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
            cand = (_UNIT_TRI @ rot.T) @ lin.T
            inside = _covered(cand, s / 3.0, area)
            if inside > best + 1e-12 * wsum:
                best, q = inside, cand
    e, f = q[1] - q[0], q[2] - q[0]
    tri_area = 0.5 * abs(e[0] * f[1] - e[1] * f[0])
    q *= np.sqrt(wsum / max(tri_area, 1e-30))
    out = c + q[:, :1] * e1 + q[:, 1:] * e2
    if np.dot(np.cross(out[1] - out[0], out[2] - out[0]), n) < 0:
        out = out[[0, 2, 1]]
    return out


def _covered(q, points, weights) -> float:
    """Sum of `weights (M,)` of the 2-D `points (M, 2)` inside the triangle `q (3, 2)`."""
    e = np.roll(q, -1, 0) - q  # edges
    side = e[None, :, 0] * (points[:, None, 1] - q[None, :, 1]) \
        - e[None, :, 1] * (points[:, None, 0] - q[None, :, 0])  # (M, 3)
    inside = np.all(side >= 0, 1) | np.all(side <= 0, 1)
    return float(weights[inside].sum())


# weight of the geometric spread against the radiance variation in
# :func:`radiance_clusters`, both normalised by their value over all faces (0.1 gave a
# slightly lower piecewise-constant bound, experiments.cluster_bound, but worse fitted
# VLMs on held-out views of Sponza and Sibenik)
GEOMETRY_WEIGHT = 0.3
# weight of the out-of-plane spread in :func:`radiance_clusters` (same normalisation);
# off: 30-3000 made the colour-stage start worse on the training view 0 of Sponza
# (0.235 -> 0.306-0.388) and Sibenik (0.198 -> 0.214-0.315), experiments.merged_ladder
PLANARITY_WEIGHT = 0.0
# metres: a cluster whose cells (by centroid) leave an empty gap wider than this along one
# of its principal axes is split at that gap before any other: one planar triangle
# cannot stand for two pieces apart (on Sponza the same object lines both sides of the
# atrium, and the merged triangle of such a pair bridged it in mid-air, next to a light)
MAX_GAP = 2.0
_GAPPED = 1e6  # cost added to a gapped cluster, above any other cluster's cost (<= ~1.3)


class _Moments:
    """Area-weighted sums of one cluster: weight, first and second moments of the
    radiance columns `r` and of the features `f`."""

    __slots__ = ("w", "r1", "r2", "f1", "f2")

    def __init__(self, w, r1, r2, f1, f2):
        self.w, self.r1, self.r2, self.f1, self.f2 = w, r1, r2, f1, f2

    @classmethod
    def of(cls, w, r, f):
        return cls(w.sum(), w @ r, w @ (r * r), w @ f, w @ (f * f))


def _sse(w, s1, s2):
    """Squared deviation from the mean `sum w x^2 - (sum w x)^2 / sum w`, per column
    (broadcasts over leading axes of `s1`, `s2` against `w`)."""
    return np.maximum(s2 - s1 * s1 / np.maximum(w, 1e-300)[..., None], 0.0)


def radiance_clusters(areas, features, radiance, n: int, geometry: float = GEOMETRY_WEIGHT,
                      combine: str = "sum", weights=None, progress=None,
                      planarity: float = 0.0, positions=None,
                      max_gap: float | None = MAX_GAP) -> np.ndarray:
    """`(T,)` int cluster labels in `[0, min(n, T))`: faces grouped so that radiance
    varies little inside a cluster.

    `areas (T,)` m^2, `features (T, D)` (:func:`face_features`), `radiance (T, L)` >= 0:
    each face's radiance under `L` lights (any unit; each column is scaled to an
    area-weighted mean of 1, a dark column is dropped). A cluster's cost is
    `V / V_all + geometry * G / G_all`: `V` its area-weighted squared radiance deviation
    from its mean, summed over lights with `weights (L,)` (default 1;
    `combine="max"`: the largest light's), `G` the
    area-weighted squared spread of its features, `V_all`, `G_all` those of all faces.
    Top-down: the costliest cluster is split at the area-weighted mean of the feature
    axis whose split gives the cheapest pair of halves (by index halves along the widest
    axis where no axis separates it), until there are `n` clusters. `geometry` keeps
    unlit regions from staying one cluster (`radiance` says nothing about them).
    `planarity` adds `planarity * P / G_all`, `P` the area-weighted squared distance of
    the cluster's positions (`features[:, :3]`) from their best-fit plane, so that one
    planar triangle can stand for each cluster. `positions (T, 3)` metres (the faces'
    centroids) with `max_gap` (metres, `None`: off): a cluster whose positions leave an
    empty gap wider than `max_gap` along one of its three principal axes (area-weighted)
    is split at its widest such gap before any cluster without one.
    `progress(done, total)` is called after each split."""
    if combine not in ("sum", "max"):
        raise ValueError(f"combine must be 'sum' or 'max', got {combine!r}")
    areas = np.asarray(areas, np.float64)
    w = np.maximum(areas, 1e-12 * max(float(areas.max(initial=0.0)), 1e-30))
    f = np.asarray(features, np.float64)
    r = np.asarray(radiance, np.float64).reshape(len(w), -1)
    mean = (w @ r) / w.sum()
    lw = np.ones(r.shape[1]) if weights is None else np.asarray(weights, np.float64)
    if lw.shape != (r.shape[1],) or np.any(lw < 0):
        raise ValueError(f"weights must be {r.shape[1]} values >= 0")
    # a weight scales a light's squared deviations: its column by the square root
    r = r[:, mean > 0] * (np.sqrt(lw[mean > 0]) / mean[mean > 0])
    t = len(w)
    n = int(min(max(n, 1), t))
    root = _Moments.of(w, r, f)
    v_all = max(float(_sse(root.w, root.r1, root.r2).sum()), 1e-300)
    g_all = max(float(_sse(root.w, root.f1, root.f2).sum()), 1e-300)
    reduce_v = np.sum if combine == "sum" else np.max
    if positions is not None:
        pos = np.asarray(positions, np.float64)
        if pos.shape != (t, 3):
            raise ValueError(f"positions must be ({t}, 3), got {pos.shape}")
    gap_split = {}  # cluster index -> the left half of its gap split

    def cost(m: _Moments, sel, j):
        v = _sse(m.w, m.r1, m.r2)
        v = float(reduce_v(v, axis=-1)) if v.size else 0.0
        c = v / v_all + geometry * float(_sse(m.w, m.f1, m.f2).sum()) / g_all
        if planarity:
            c += planarity * float(_plane_sse(w[sel], f[sel, :3])[0]) / g_all
        gap_split.pop(j, None)
        if positions is not None and max_gap is not None:
            p = pos[sel]
            # no gap can be wider than the bounding box's diagonal
            if float(np.linalg.norm(p.max(0) - p.min(0))) > max_gap:
                gap, left = widest_gap(p, w[sel])
                if gap > max_gap:
                    gap_split[j] = left
                    c += _GAPPED + gap
        return c

    labels = np.zeros(t, np.int64)
    members = [np.arange(t)]
    heap = [(-cost(root, slice(None), 0), -t, 0)]
    while len(members) < n:
        _, _, k = heapq.heappop(heap)
        idx = members[k]
        left = gap_split.pop(k, None)
        if left is None:
            left = _best_split(w[idx], r[idx], f[idx], v_all, g_all, geometry, combine,
                               planarity)
        a, b = idx[left], idx[~left]
        members[k] = a
        members.append(b)
        labels[b] = len(members) - 1
        for j, sel in ((k, a), (len(members) - 1, b)):
            c = cost(_Moments.of(w[sel], r[sel], f[sel]), sel, j) if len(sel) > 1 else 0.0
            heapq.heappush(heap, (-c, -len(sel), j))
        if progress is not None:
            progress(len(members), n)
    return labels


def widest_gap(positions, weights):
    """`(gap, left)`: the widest empty gap (metres, the same unit as `positions (M, 3)`)
    between consecutive projections of the points on one of their three principal axes
    (of the `weights (M,)`-weighted covariance), and `(M,)` bool, the points on its low
    side. Fewer than 2 points: `(0.0, all False)`."""
    x = np.asarray(positions, np.float64)
    left = np.zeros(len(x), bool)
    if len(x) < 2:
        return 0.0, left
    w = np.asarray(weights, np.float64)
    mu = (w @ x) / max(float(w.sum()), 1e-300)
    d = x - mu
    _, axes = np.linalg.eigh((d.T * w) @ d)
    proj = d @ axes  # (M, 3)
    srt = np.sort(proj, axis=0)
    steps = np.diff(srt, axis=0)  # (M - 1, 3)
    at = np.argmax(steps, axis=0)
    ax = int(np.argmax(steps[at, np.arange(3)]))
    gap = float(steps[at[ax], ax])
    return gap, proj[:, ax] <= srt[at[ax], ax]


_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the scatter matrix's entries


def _plane_sse(w, pos):
    """`(D,)` area-weighted squared distance of points `pos (M, 3)` from their best-fit
    plane, for `D` weightings `w (D, M)` of them: the smallest eigenvalue of each
    weighted scatter matrix (from first and second moments: `w @ ...` products)."""
    w = np.atleast_2d(w)
    ws = np.maximum(w.sum(1), 1e-300)
    m1 = w @ pos  # (D, 3)
    m2 = w @ np.stack([pos[:, i] * pos[:, j] for i, j in _PAIRS], 1)  # (D, 6)
    scatter = np.empty((len(w), 3, 3))
    for k, (i, j) in enumerate(_PAIRS):
        scatter[:, i, j] = scatter[:, j, i] = m2[:, k] - m1[:, i] * m1[:, j] / ws
    return np.maximum(np.linalg.eigvalsh(scatter)[:, 0], 0.0)


def _best_split(w, r, f, v_all, g_all, geometry, combine, planarity=0.0):
    """`(M,)` bool, the left half of :func:`radiance_clusters`' split of one cluster."""
    mu = (w @ f) / w.sum()
    left = f < mu  # (M, D): the split along each feature axis
    wl = w @ left  # (D,)
    ok = (wl > 0) & (left.sum(0) < len(w)) & left.any(0)
    if not ok.any():
        order = np.argsort(f[:, int(np.argmax(_sse(w.sum(), w @ f, w @ (f * f))))],
                           kind="stable")
        out = np.zeros(len(w), bool)
        out[order[: len(w) // 2]] = True
        return out
    wr = w.sum() - wl
    lw = left.T * w  # (D, M)
    rw = (~left).T * w
    total = np.zeros(f.shape[1])
    for side, ws in ((lw, wl), (rw, wr)):
        v = _sse(ws, side @ r, side @ (r * r))  # (D, L)
        v = v.sum(1) if combine == "sum" else v.max(1, initial=0.0)
        g = _sse(ws, side @ f, side @ (f * f)).sum(1)
        total += v / v_all + geometry * g / g_all
        if planarity:
            total += planarity * _plane_sse(side, f[:, :3]) / g_all
    total[~ok] = np.inf
    return left[:, int(np.argmin(total))]
