"""Making VLMs from scene geometry (subtractive creation, seed 3.7) and by hand.

:func:`vlm_from_scene` copies scene faces (optionally subdivided), moves them `offset`
metres behind the real surface along the face normals (seed 3.4), carries object ids
and sets colours to the albedo. :func:`cornell_vlm` is the hand-made VLM for the
embedded Cornell box (additive creation): a few triangles per wall and block face.
"""

from __future__ import annotations

import numpy as np

from ._errors import VlmfitError
from ._vlm import VLM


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
    lattice (:func:`vlmfit._face_samples.lattice_barycentrics` order, orientation kept).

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
                   light_ratio: float = 0.25) -> VLM:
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
      light's irradiance varies fastest (:func:`vlmfit.light_orders`). A face gets the
      larger of this order and `max_edge`'s.
    - `light_ratio`: cell size over distance to the light for `lights` (0.25: the
      irradiance changes by about 50% across a cell at most).

    **Returns:** a :class:`VLM`, vertices welded within each object.
    """
    mask = np.ones(scene.num_triangles, bool) if mask is None else np.asarray(mask, bool)
    if not mask.any():
        raise VlmfitError("vlm_from_scene: the mask selects no faces")
    tri = scene.triangles[mask].astype(np.float64)
    tri = tri - offset * scene.normals[mask][:, None, :]
    n = 4 ** int(subdivisions)
    tri = subdivide_triangles(tri, subdivisions)
    cols = scene.albedo if colors is None else np.asarray(colors, np.float32)
    cols = np.repeat(cols[mask], n, axis=0)
    ids = np.repeat(scene.ids[mask], n)
    if max_edge is not None or lights is not None:
        from ._face_samples import face_orders, light_orders

        orders = np.ones(len(tri), np.int64)
        if max_edge is not None:
            orders = face_orders(tri, float(max_edge), 1, 64)
        if lights is not None:
            orders = np.maximum(orders, light_orders(tri, tuple(lights), light_ratio, 64))
        tri, parent = lattice_subdivide(tri, orders)
        cols, ids = cols[parent], ids[parent]
    verts, faces = weld(tri, ids)
    return VLM(vertices=verts, faces=faces, colors=cols, ids=ids)


def cornell_vlm(scene=None, offset: float = 0.01) -> VLM:
    """The hand-made Cornell-box VLM: each wall as 8 triangles (its two triangles split
    at the edge midpoints), each visible block face as 2; 1 cm behind the real surfaces;
    colours = albedo. 60 triangles in all (block bottoms, which face the floor, get none)."""
    from ._cornell import cornell_box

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
