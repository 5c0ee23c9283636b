"""Making VLMs from scene geometry (subtractive creation, seed 3.7) and by hand.

:func:`vlm_from_scene` copies scene faces (optionally subdivided), moves them `offset`
metres behind the real surface along the face normals (seed 3.4), carries object ids
and sets colours to the albedo. :func:`cornell_vlm` is the hand-made VLM for the
embedded Cornell box (additive creation): a few triangles per wall and block face.
"""

from __future__ import annotations

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._vlm.vlm import VLM

CORNER_INSET = 0.01  # barycentric inset of the corner samples of variation_split


def subdivide_triangles(tri: np.ndarray, levels: int) -> np.ndarray:
    """Split each triangle into `4**levels` by edge midpoints; `(T, 3, 3)` to
    `(T * 4**levels, 3, 3)`, orientation kept, children of a face kept together."""
    tri = np.asarray(tri, np.float64)
    for _ in range(int(levels)):
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.stack([np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c),
                                                   (ab, bc, ca))], 1).reshape(-1, 3, 3)
    return tri


def lattice_subdivide(tri: np.ndarray, orders) -> tuple[np.ndarray, np.ndarray]:
    """Split triangle `t` into the `orders[t]^2` congruent cells of its order-`orders[t]`
    lattice (:func:`vlmfit._visibility.face_samples.lattice_barycentrics` order, orientation kept).

    Returns `(children (sum orders^2, 3, 3) float64, parent (sum orders^2,) int64)`,
    the children of a face contiguous and in face order."""
    tri = np.asarray(tri, np.float64)
    orders = np.broadcast_to(np.asarray(orders, np.int64), (len(tri),))
    out, parent = [], []
    for m in np.unique(orders):
        idx = np.flatnonzero(orders == m)
        cells = []  # (u, v) lattice coordinates of each cell's corners, in lattice order
        for i in range(m):
            for j in range(m - i):
                cells.append(((i, j), (i + 1, j), (i, j + 1)))
                if i + j <= m - 2:
                    cells.append(((i + 1, j), (i + 1, j + 1), (i, j + 1)))
        uv = np.asarray(cells, np.float64) / m  # (m^2, 3, 2)
        w = np.concatenate([uv, 1.0 - uv.sum(-1, keepdims=True)], -1)  # (m^2, 3, 3)
        out.append(np.einsum("cjv,tvk->tcjk", w, tri[idx]).reshape(-1, 3, 3))
        parent.append(np.repeat(idx, len(cells)))
    if not out:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64)
    children, parent = np.concatenate(out), np.concatenate(parent)
    order = np.argsort(parent, kind="stable")
    return children[order], parent[order]


def weld(tri: np.ndarray, ids: np.ndarray, decimals: int = 7):
    """Index a triangle soup: vertices shared only by faces of the same id.

    Returns `(vertices (V, 3) float32, faces (T, 3) int32)`."""
    tri = np.asarray(tri, np.float64)
    keys = np.concatenate([np.round(tri.reshape(-1, 3), decimals),
                           np.repeat(np.asarray(ids), 3)[:, None].astype(np.float64)], 1)
    uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3).astype(np.int32)
    # use exact (unrounded) positions of the first occurrence
    first = np.zeros(len(uniq), np.int64)
    first[inverse[::-1]] = np.arange(len(inverse))[::-1]
    verts = tri.reshape(-1, 3)[first].astype(np.float32)
    return verts, faces


def vlm_from_scene(scene, subdivisions: int = 0, offset: float = 0.01, mask=None,
                   colors=None, max_edge: float | None = None, lights=None,
                   light_ratio: float = 0.25, variation: float | None = None,
                   max_faces: int | None = None, variation_levels: int = 4,
                   variation_order: int = 3) -> VLM:
    """A VLM that copies the scene's faces.

    **Arguments:**

    - `scene`: the :class:`Scene`.
    - `subdivisions`: midpoint subdivision levels per face (`4**levels` children).
    - `offset`: metres to move each face behind its real surface (along -normal).
    - `mask`: optional `(T_scene,)` bool, which scene faces to copy.
    - `colors`: optional `(T_scene, 3)` light colours (default: the albedo).
    - `max_edge`: optional metres: after `subdivisions`, a face whose longest edge
      exceeds it is split into the `m^2` cells of its order-`m` lattice, `m = ceil(longest
      edge / max_edge)` (at most 64), so large faces get their own radiance per cell.
    - `lights`: optional real lights: faces near a point light are split too, into the
      cells of the lattice of order `ceil(longest edge / (light_ratio * d))` (`d`: the
      face's distance to the nearest point light, metres; at most 64), where a point
      light's irradiance varies fastest (:func:`vlmfit.internal.light_orders`). A face gets the
      larger of this order and `max_edge`'s.
    - `light_ratio`: cell size over distance to the light for `lights` (0.25: the
      irradiance changes by about 50% across a cell at most).
    - `variation`: optional threshold (needs `lights`): after the splits above, a face
      whose shadowed irradiance from `lights` (luminance, at its corners and the centroids
      of its order-`variation_order` lattice, on the real surface) has a range over its mean
      above `variation` is split at its edge midpoints into 4, and so on for the
      children, `variation_levels` times at most: shadow edges and hot spots of the
      lights get small faces (:func:`variation_split`). Faces that no sample sees lit are
      not split.
    - `max_faces`: optional cap on the number of faces of the result: the variation
      splits that would exceed it are not made (at each level the faces of largest
      `range x area` are split first); the other splits alone must fit in it.
    - `variation_levels`, `variation_order`: see `variation`.

    **Returns:** a :class:`VLM`, vertices welded within each object.
    """
    mask = np.ones(scene.num_triangles, bool) if mask is None else np.asarray(mask, bool)
    if not mask.any():
        raise VlmfitError("vlm_from_scene: the mask selects no faces")
    if variation is not None and lights is None:
        raise VlmfitError("vlm_from_scene: variation needs the lights")
    if max_faces is not None and (isinstance(max_faces, bool) or int(max_faces) != max_faces
                                  or max_faces < 1):
        raise VlmfitError(f"vlm_from_scene: max_faces must be a positive integer, "
                          f"got {max_faces!r}")
    # split the real surface, then move the pieces behind it (splitting commutes with
    # the move, and the variation split samples the lights on the real surface)
    tri = scene.triangles[mask].astype(np.float64)
    nrm = scene.normals[mask].astype(np.float64)
    n = 4 ** int(subdivisions)
    tri = subdivide_triangles(tri, subdivisions)
    nrm = np.repeat(nrm, n, axis=0)
    cols = scene.albedo if colors is None else np.asarray(colors, np.float32)
    cols = np.repeat(cols[mask], n, axis=0)
    ids = np.repeat(scene.ids[mask], n)
    if max_edge is not None or lights is not None:
        from vlmfit._visibility.face_samples import face_orders, light_orders

        orders = np.ones(len(tri), np.int64)
        if max_edge is not None:
            orders = face_orders(tri, float(max_edge), 1, 64)
        if lights is not None:  # distances to the moved faces
            moved = tri - offset * nrm[:, None, :]
            orders = np.maximum(orders, light_orders(moved, tuple(lights), light_ratio, 64))
        tri, parent = lattice_subdivide(tri, orders)
        cols, ids, nrm = cols[parent], ids[parent], nrm[parent]
    if max_faces is not None and len(tri) > max_faces:
        raise VlmfitError(f"vlm_from_scene: the size and light splits alone give {len(tri)} "
                          f"faces, over max_faces = {max_faces}")
    if variation is not None:
        tri, parent = variation_split(scene, tri, nrm, tuple(lights), variation, max_faces,
                                      variation_levels, variation_order)
        cols, ids, nrm = cols[parent], ids[parent], nrm[parent]
    tri = tri - offset * nrm[:, None, :]
    verts, faces = weld(tri, ids)
    return VLM(vertices=verts, faces=faces, colors=cols, ids=ids)


def variation_split(scene, tri, normals, lights, threshold: float, max_faces=None,
                    levels: int = 4, order: int = 3):
    """Split faces where the lights' shadowed irradiance varies across them.

    **Arguments:**

    - `scene`: the :class:`Scene` (its ray caster shadows the samples).
    - `tri (T, 3, 3)`: faces on the real surface, metres; `normals (T, 3)` their unit
      normals (the side the samples are lifted to and lit on).
    - `lights`: the real lights.
    - `threshold`: a face is split when `(max - min) / mean` of the irradiance luminance
      at its samples (the centroids of its order-`order` lattice and its corners moved 1%
      towards the centroid) exceeds it (a face with mean 0 is not split).
    - `max_faces`: optional cap on the number of faces returned; at each level the faces
      of largest `(max - min) x area` are split first, and a split that would exceed
      the cap is not made.
    - `levels`: how many times a face may be split again (each split: 4 children at
      the edge midpoints).
    - `order`: lattice order of the samples per face.

    **Returns:** `(faces (T', 3, 3) float64, parent (T',) int64)`, the children of a face
    contiguous and in face order (a face not split is its own only child).
    """
    from vlmfit._visibility.face_samples import lattice_barycentrics

    threshold = float(threshold)
    if not threshold > 0 or not np.isfinite(threshold):
        raise VlmfitError(f"variation threshold must be a positive number, got {threshold!r}")
    if isinstance(levels, bool) or int(levels) != levels or levels < 0:
        raise VlmfitError(f"variation levels must be a non-negative integer, got {levels!r}")
    if isinstance(order, bool) or int(order) != order or order < 2:
        raise VlmfitError(f"variation sample order must be an integer >= 2, got {order!r}")
    tri = np.asarray(tri, np.float64)
    normals = np.asarray(normals, np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3) or normals.shape != (len(tri), 3):
        raise VlmfitError(f"variation_split: faces (T, 3, 3) and normals (T, 3) expected, got "
                          f"{tri.shape} and {normals.shape}")
    if not (np.isfinite(tri).all() and np.isfinite(normals).all()):
        raise VlmfitError("variation_split: faces or normals are not finite")
    if not lights:
        raise VlmfitError("variation_split: no lights to sample")
    cap = np.inf if max_faces is None else int(max_faces)
    # the lattice's centroids and the corners pulled 1% inwards: a straight shadow edge
    # that crosses a face separates its corners, wherever it crosses
    d = CORNER_INSET
    corners = np.array([[1 - 2 * d, d, d], [d, 1 - 2 * d, d], [d, d, 1 - 2 * d]])
    bary = np.concatenate([lattice_barycentrics(int(order)), corners])
    parent = np.arange(len(tri))
    active = np.ones(len(tri), bool)  # faces that may still be split
    for _ in range(int(levels)):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        spread = _irradiance_spread(scene, tri[idx], normals[idx], lights, bary)
        split = spread[:, 0] > threshold * spread[:, 1]
        room = (cap - len(tri)) // 3
        if room <= 0:
            break
        if split.sum() > room:  # the cap: the largest absolute variations first
            area = 0.5 * np.linalg.norm(np.cross(tri[idx, 1] - tri[idx, 0],
                                                 tri[idx, 2] - tri[idx, 0]), axis=1)
            key = np.where(split, (spread[:, 0] * area), -1.0)
            keep = np.argsort(-key, kind="stable")[:int(room)]
            split = np.zeros_like(split)
            split[keep] = True
        if not split.any():
            break
        chosen = idx[split]
        children = subdivide_triangles(tri[chosen], 1)
        rest = np.setdiff1d(np.arange(len(tri)), chosen)
        tri = np.concatenate([tri[rest], children])
        normals = np.concatenate([normals[rest], np.repeat(normals[chosen], 4, 0)])
        parent = np.concatenate([parent[rest], np.repeat(parent[chosen], 4)])
        active = np.concatenate([np.zeros(len(rest), bool), np.ones(len(children), bool)])
    order_ = np.argsort(parent, kind="stable")
    return tri[order_], parent[order_]


def _irradiance_spread(scene, tri, normals, lights, bary, chunk: int = 1 << 18):
    """`(T, 2)`: range (max - min) and mean of the shadowed irradiance luminance at the
    points `bary (S, 3)` of each face `tri (T, 3, 3)` (lifted by the shadow epsilon)."""
    from vlmfit._scene.lights import lights_irradiance
    from vlmfit._visibility.face_samples import SHADOW_EPS
    from vlmfit._visibility.visibility import shadow_ray_visibility

    s = len(bary)
    pts = np.einsum("sv,tvk->tsk", bary, tri).reshape(-1, 3)
    nrm = np.repeat(normals, s, axis=0)
    lum = np.empty(len(pts))
    for a in range(0, len(pts), chunk):
        b = min(a + chunk, len(pts))
        vis = shadow_ray_visibility(scene.ray_caster, pts[a:b] + SHADOW_EPS * nrm[a:b], lights)
        # padded to one of two widths: few shapes, so few compilations of the irradiance
        width = 4096 if b - a <= 4096 else chunk
        pad = ((0, width - (b - a)), (0, 0))
        e = lights_irradiance(lights, np.pad(pts[a:b], pad).astype(np.float32),
                              np.pad(nrm[a:b], pad).astype(np.float32), np.pad(vis, pad))
        lum[a:b] = np.asarray(e, np.float64)[:b - a] @ np.array([0.2126, 0.7152, 0.0722])
    lum = lum.reshape(len(tri), s)
    return np.stack([lum.max(1) - lum.min(1), lum.mean(1)], 1)


def cornell_vlm(scene=None, offset: float = 0.01) -> VLM:
    """The hand-made Cornell-box VLM: each wall as 8 triangles (its two triangles split
    at the edge midpoints), each visible block face as 2; 1 cm behind the real surfaces;
    colours = albedo. 60 triangles in all (block bottoms, which face the floor, get none)."""
    from vlmfit._scene.cornell import cornell_box

    scene = cornell_box() if scene is None else scene
    walls = np.isin(np.array(scene.names)[scene.ids],
                    ["floor", "ceiling", "back_wall", "red_wall", "green_wall"])
    facing_down = scene.normals[:, 1] < -0.99
    blocks = ~walls & ~facing_down
    a = vlm_from_scene(scene, subdivisions=1, offset=offset, mask=walls)
    b = vlm_from_scene(scene, subdivisions=0, offset=offset, mask=blocks)
    return concat_vlms([a, b])


def concat_vlms(vlms) -> VLM:
    """Join several VLMs into one (faces re-indexed)."""
    verts, faces, cols, ids = [], [], [], []
    base = 0
    for v in vlms:
        verts.append(np.asarray(v.vertices))
        faces.append(np.asarray(v.faces) + base)
        cols.append(np.asarray(v.colors))
        ids.append(np.asarray(v.ids))
        base += len(verts[-1])
    return VLM(vertices=np.concatenate(verts), faces=np.concatenate(faces),
               colors=np.concatenate(cols), ids=np.concatenate(ids))
