"""What the cluster studies share: generation's clusters of the scene's cells
(`footprints`, cells of at most `SPLIT` metres) and the start VLM made from them
(`start_from_clusters`, `generated_start`), the cells as a piecewise-constant radiance
table for the gather (`ClusterTable`, `cell_units`, `bound_cell_labels`) and the judged
view's set-up (`judged_setup`)."""

from __future__ import annotations

import time

import numpy as np

from ._gather import EXACT_SPACING, MAX_ORDER, FaceSamples, Phase1Table, log

SPLIT = 1.0  # metres: the cells that clusters are made of


class ClusterTable:
    """Looks up a ray hit's cluster's area-weighted mean radiance, expressed per unit of
    the hit face's own albedo (the gather multiplies by it). The units clustered are the
    cells of `cells` (a :class:`Phase1Table`: each scene face split into lattice cells
    of at most `SPLIT` metres, each with its exact mean irradiance); `labels (C,)`, one
    cluster per cell."""

    def __init__(self, cells: Phase1Table, face_of_cell, cell_area, albedo, labels):
        alb = np.asarray(albedo, np.float64)[face_of_cell]  # (C, 3)
        rad = alb * cells.e
        # label -1: a cell that no VLM face stands for (emits nothing)
        has = labels >= 0
        lab = np.maximum(labels, 0)
        n = int(lab.max()) + 1
        w = np.bincount(lab, cell_area * has, n)
        mean = np.stack([np.bincount(lab, cell_area * has * rad[:, c], n) for c in range(3)],
                        1)
        mean /= np.maximum(w, 1e-30)[:, None]
        self.cells = cells
        self.e = np.where((alb > 1e-6) & has[:, None], mean[lab] / np.maximum(alb, 1e-6), 0.0)
        # cells with zero albedo in a channel cannot carry their cluster's light there
        self.lost = float((cell_area[:, None] * (alb <= 1e-6)).sum() / (3 * cell_area.sum()))
        self.mean_radiance = mean / np.pi  # (N, 3) W/m^2/sr: each cluster's albedo E / pi

    @classmethod
    def from_radiance(cls, cells: Phase1Table, face_of_cell, cell_area, albedo, labels,
                      radiance):
        """The table whose cluster `k` emits `radiance[k] (N, 3)` W/m^2/sr (e.g. a VLM
        face's phase 1) instead of its exact mean; label -1 emits nothing."""
        out = cls(cells, face_of_cell, cell_area, albedo, labels)
        alb = np.asarray(albedo, np.float64)[face_of_cell]
        rad = np.asarray(radiance, np.float64)[np.maximum(labels, 0)] * np.pi
        out.e = np.where((alb > 1e-6) & (labels >= 0)[:, None],
                         rad / np.maximum(alb, 1e-6), 0.0)
        return out

    def lookup(self, faces, u, v):
        from vlmfit.internal import lattice_cell

        m = self.cells.sub[faces]
        cell = np.where(m > 1, lattice_cell(u, v, m), 0)
        return self.e[self.cells.offset[faces] + cell]


def cell_units(scene, fine: FaceSamples, sub):
    """The clustering units: every face's lattice cells. Returns `(cells, face_of_cell
    (C,), area (C,), centroid (C, 3))`; a cell's centroid is the mean of its phase-1
    samples (its face's centroid where it holds none)."""
    from vlmfit.internal import lattice_cell

    tri = scene.triangles.astype(np.float64)
    cells = Phase1Table(fine, sub)
    count = int((cells.sub ** 2).sum())
    face_of_cell = np.repeat(np.arange(len(tri)), cells.sub ** 2)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    cell_area = area[face_of_cell] / cells.sub[face_of_cell] ** 2
    pts = np.einsum("sv,svk->sk", fine.bary, tri[fine.face])
    idx = cells.offset[fine.face] + lattice_cell(fine.bary[:, 0], fine.bary[:, 1],
                                                 cells.sub[fine.face])
    cnt = np.bincount(idx, minlength=count)
    cen = np.stack([np.bincount(idx, pts[:, c], count) for c in range(3)], 1)
    cen = np.where(cnt[:, None] > 0, cen / np.maximum(cnt, 1)[:, None],
                   tri.mean(1)[face_of_cell])
    return cells, face_of_cell, cell_area, cen


def judged_setup(scene, held, label):
    """For judged view `held`: `(gbuffer, tables, rows, cell units)`, the exact and split
    phase-1 tables under its lights, the reference / every-face / split rows, and
    :func:`cell_units` `(cells, face_of_cell, cell_area, centroids)`."""
    from vlmfit import render_gbuffer
    from vlmfit.internal import face_orders

    gb = render_gbuffer(scene, held.camera)
    t0 = time.perf_counter()
    fine = FaceSamples(scene, held.lights,
                       face_orders(scene.triangles, EXACT_SPACING, 1, MAX_ORDER))
    one = np.ones(scene.num_triangles, np.int64)
    tables = {"exact": Phase1Table(fine, one)}
    units = cell_units(scene, fine, face_orders(scene.triangles, SPLIT, 1, MAX_ORDER))
    tables["split"] = units[0]
    log(f"{label}: phase 1 and {len(units[2])} cells of <= {SPLIT:g} m in "
        f"{time.perf_counter() - t0:.1f} s")
    rows = {"reference": ("ref", False, None), "every face": ("exact", False, None),
            f"every face split to {SPLIT:g} m": ("split", False, None)}
    return gb, tables, rows, units


def bound_cell_labels(cells_table, vis, parent, labels):
    """`(C_bound,)` int: `labels (C,)` of the cells of :func:`optim.footprint_cells` of
    the faces `scene.triangles[vis]` (`parent (C,)` into `vis`, sorted) as labels of the
    bound's cells `cells_table` (same lattice orders), -1 for cells of other faces."""
    out = np.full(int((cells_table.sub ** 2).sum()), -1, np.int64)
    # the cells of visible face vis[p] are contiguous, in lattice order, in both lists
    start = cells_table.offset[vis][parent]
    rank = np.arange(len(parent)) - np.searchsorted(parent, parent)
    out[start + rank] = labels
    return out


def footprints(scene, train, budget, **kw):
    """Generation's clusters for the `train` views: `(vis, cells, parent, labels)`
    (:func:`optim.radiance_footprints` of the visible faces `scene.triangles[vis]`, with
    its keyword arguments `kw`)."""
    import optim

    vis = np.flatnonzero(optim.visible_faces(scene, train))
    lights = tuple(lt for v in train for lt in v.lights)
    cells, parent, labels = optim.radiance_footprints(
        scene, scene.triangles[vis], scene.albedo[vis], lights, budget, SPLIT, **kw)
    return vis, cells, parent, labels


def start_from_clusters(scene, train, vis, cells, parent, labels, offset,
                        orientations=None):
    """The start VLM of `vlmfit generate` from these clusters (face `k` = cluster `k`:
    :func:`optim.merge_clusters`, `orientations` rotations tried, `None`: its default),
    `offset` metres behind the surface."""
    import optim

    lights = tuple(lt for v in train for lt in v.lights)
    kw = {} if orientations is None else {"orientations": orientations}
    tri, ids, alb = optim.merge_clusters(cells, scene.ids[vis][parent],
                                         scene.albedo[vis][parent], labels, **kw)
    return optim.start_from_faces(scene, tri, ids, alb, lights, len(tri),
                                  offset=offset).with_names(scene.names)


def generated_start(scene, train, budget, max_gap):
    """The start VLM of `vlmfit generate` for `train` views with the clustering's
    `max_gap` (metres, `inf`: no gap split): `(vlm, vis, cells, parent, labels)`
    (:func:`footprints` and :func:`start_from_clusters`, 1 cm behind)."""
    vis, cells, parent, labels = footprints(scene, train, budget, max_gap=max_gap)
    vlm = start_from_clusters(scene, train, vis, cells, parent, labels, offset=0.01)
    return vlm, vis, cells, parent, labels


def cell_areas(cells):
    """`(M,)` areas of triangles `cells (M, 3, 3)`."""
    c = np.asarray(cells, np.float64)
    return 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
