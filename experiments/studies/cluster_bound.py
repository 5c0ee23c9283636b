"""How few VLM faces can a real scene have? The piecewise-constant bound per cluster.

A VLM face has one radiance. If the scene's faces are grouped into `N` clusters and each
cluster re-emits the exact area-weighted mean of its faces' one-bounce radiance
`albedo E / pi` (for the judged view's own light: as if colours and phase 1 were
perfect), with exact visibility and no exclusion, what remains is the error of
representing the radiance by `N` constants. No VLM of `N` faces whose footprints are
these clusters does better under that light, whatever its fit: it is a lower bound of
the held-out error at budget `N` (for clusters of this shape), independent of the
shading model's approximations (form factor, occlusion, offset).

Clusters: :func:`optim.cluster_faces` over the ≤ 1 m cells of every scene face
(position, normal and albedo features, as generation uses); variants: position-heavy
features, clusters energy-weighted by the radiance under the *other* views' lights, and
that radiance as an extra feature (the judged light never chooses a cluster). Rays:
the paired hemisphere gather of :mod:`experiments.studies._gather` (same rays for
every row; a ray that hits face `f` brings back `f`'s cluster's mean radiance).

    python -m experiments.studies.cluster_bound [--scenes sponza] [--views 0 1] [--spp 1024]
        [--size 96 54] [--budgets 250 500 1000 2000 4000 8000 16000 32000]
        [--out out/cluster_bound]

With `--train-file T.json --views-file H.json` (one scene) the footprints are chosen
from T's cameras and lights only and the bound is judged on each view of H (its camera
and light, at `--size` unless `--native-size`); rows: today's generator footprints
(per-object decimation, then clustering by position, normal and albedo; cells join the
nearest decimated face of their object), the radiance-driven footprints of
:func:`optim.radiance_footprints` and their variants (:data:`RULES`, `--rules`), and the
dense rows. Cells of faces that no training camera sees and no training light reaches
have no VLM face (they emit nothing). For example, the goal's held-out view:

    python -m experiments.studies.cluster_bound --scenes sponza \
        --train-file experiments/views/sponza_train.json \
        --views-file experiments/views/sponza_heldout.json --budgets 2000

Writes `OUT/cluster_bound.csv` and `OUT/cluster_bound.png` (error against N per view),
atomically, and prints the table.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES, make_views
from ._clusters import (
    SPLIT,
    ClusterTable,
    bound_cell_labels,
    judged_setup,
)
from ._gather import (
    EXACT_SPACING,
    MAX_ORDER,
    FaceSamples,
    Phase1Table,
    gather,
    log,
    metrics,
)

BUDGETS = (250, 500, 1000, 2000, 4000, 8000, 16000, 32000)


def _features(scene, face_of_cell, cell_area, cen, **weights):
    """`optim.face_features` of the cells: small triangles at their centroids that keep
    their face's normal, so position, normal and albedo weigh as in generation."""
    import optim

    tri = scene.triangles.astype(np.float64)[face_of_cell]
    tri = tri - tri.mean(1, keepdims=True) + cen[:, None]
    _, feat = optim.face_features(tri, scene.albedo[face_of_cell], **weights)
    return cell_area, feat


def run(key, view, spp, size, budgets):
    import optim
    from vlmfit.internal import face_orders

    spec = SCENES[key].cameras
    scene = SCENES[key].load()
    views = make_views(scene, spec, *size)
    held = views[view]
    gb, tables, rows, (cells, face_of_cell, cell_area, cen) = judged_setup(
        scene, held, f"{key} view {view}")
    features = {
        "generation's features": _features(scene, face_of_cell, cell_area, cen),
        # normals and albedo count a tenth as much against position as in generation
        "position-heavy features": _features(scene, face_of_cell, cell_area, cen,
                                             normal_weight=0.01, albedo_weight=0.005)}
    # footprints that follow the light: the radiance of every cell under the *other*
    # views' lights (the judged light is never used to choose clusters)
    train = tuple(light for k, v in enumerate(views) if k != view for light in v.lights)
    lit = Phase1Table(FaceSamples(scene, train, face_orders(scene.triangles, EXACT_SPACING, 1,
                                                            MAX_ORDER)), cells.sub)
    rad = (np.asarray(scene.albedo, np.float64)[face_of_cell] * lit.e).mean(1)
    rel = rad / max(float(np.average(rad, weights=cell_area)), 1e-30)
    a0, f0 = features["generation's features"]
    features["energy-weighted (training lights)"] = (cell_area * (rel + 0.05), f0)
    features["radiance feature (training lights)"] = (
        a0, np.concatenate([f0, 0.1 * np.log1p(rel)[:, None]], 1))
    lost = {}
    for fname, (a, feat) in features.items():
        for n in budgets:
            if n >= len(a):
                continue
            t0 = time.perf_counter()
            labels = optim.cluster_faces(a, feat, n)
            name = f"{fname}, {n} clusters"
            tables[name] = ClusterTable(cells, face_of_cell, cell_area, scene.albedo, labels)
            lost[name] = tables[name].lost
            rows[name] = (name, False, None)
            log(f"  {name}: clustered in {time.perf_counter() - t0:.1f} s")
    imgs, noise, nrays = gather(scene, gb, held.lights, tables, rows, spp)
    ref = imgs["reference"]
    out = []
    for name in rows:
        if name == "reference":
            continue
        err, energy = metrics(imgs[name], ref)
        fname, _, n = name.rpartition(", ")
        faces = int(n.split()[0]) if fname else (
            scene.num_triangles if name == "every face" else len(cell_area))
        out.append({"scene": key, "view": view, "features": fname or name,
                    "clusters": faces, "rel_l2": err, "energy": energy,
                    "noise": noise["reference"], "zero_albedo_area": lost.get(name, 0.0),
                    "spp": nrays})
    return out


# footprint rules of :func:`optim.radiance_footprints` compared by :func:`run_files`:
# name -> keyword arguments (`power`: the radiance is raised to it before clustering)
RULES = {
    "radiance rule (default: geometry 0.3, midpoints 1)": {},
    "radiance rule, geometry 0.1, midpoints 0.5": {"geometry": 0.1, "midpoint_weight": 0.5},
    "radiance rule, training lights only": {"anticipate": False},
    "radiance rule, max over lights": {"combine": "max"},
    "radiance rule, sqrt radiance": {"power": 0.5},
    "radiance rule, geometry 0.1, midpoints 1": {"geometry": 0.1, "midpoint_weight": 1.0},
    "radiance rule, geometry 1, midpoints 1": {"geometry": 1.0, "midpoint_weight": 1.0},
    "radiance rule, geometry 0.03, midpoints 1": {"geometry": 0.03, "midpoint_weight": 1.0},
    "radiance rule, geometry 0.3, midpoints 0.25": {"geometry": 0.3, "midpoint_weight": 0.25},
    "radiance rule, geometry 0.3, midpoints 0.5": {"geometry": 0.3, "midpoint_weight": 0.5},
}


def _resized(view, size):
    import vlmfit

    c = view.camera
    if size is None:
        return view
    return vlmfit.View(vlmfit.Camera(c.eye, c.target, c.up, c.fov_y, *size), view.lights)


def generator_labels(scene, train, budget, face_of_cell, cen):
    """Today's generation footprints (:func:`optim.generate_vlm` before this rule:
    per-object decimation of the visible faces, then clustering by position, normal and
    albedo) as labels of the bound's cells: each cell of a visible face joins the
    decimated face of its object whose centroid is nearest (decimation keeps no
    correspondence); other cells get -1 (no VLM face)."""
    from scipy.spatial import cKDTree

    import optim
    from optim import decimate

    keep = optim.visible_faces(scene, train)
    tri, ids, alb = decimate(scene.triangles[keep].astype(np.float64), scene.ids[keep],
                             scene.albedo[keep], budget)
    if len(tri) > budget:
        area, feat = optim.face_features(tri, alb)
        lab = optim.cluster_faces(area, feat, budget)
    else:
        lab = np.arange(len(tri))
    out = np.full(len(face_of_cell), -1, np.int64)
    cell_obj = scene.ids[face_of_cell]
    vis = keep[face_of_cell]
    dcen = tri.mean(1)
    for o in np.unique(ids):
        mine = np.flatnonzero(ids == o)
        sel = np.flatnonzero(vis & (cell_obj == o))
        if len(sel):
            _, j = cKDTree(dcen[mine]).query(cen[sel])
            out[sel] = lab[mine[j]]
    return out, len(np.unique(lab))


def rule_labels(scene, train, budget, cells_table, **kw):
    """:func:`optim.radiance_footprints` of the visible faces as labels of the bound's
    cells (the same lattice cells: orders from the same spacing), -1 for cells of faces
    that no training camera sees and no training light reaches."""
    import optim

    power = kw.pop("power", 1.0)
    keep = optim.visible_faces(scene, train)
    lights = tuple(lt for v in train for lt in v.lights)
    vis = np.flatnonzero(keep)
    if power != 1.0:
        cells, parent = optim.footprint_cells(scene.triangles[vis], SPLIT)
        alb = np.asarray(scene.albedo, np.float64)[vis][parent]
        anticipate = kw.get("anticipate", True)
        lts = optim.anticipated_lights(lights) if anticipate else lights
        rad = optim.cell_radiance(scene, cells, alb, lts) ** power
        area, feat = optim.face_features(cells, alb)
        weights = np.where(np.arange(len(lts)) < len(lights), 1.0,
                           kw.get("midpoint_weight", optim.MIDPOINT_WEIGHT))
        lab = optim.radiance_clusters(area, feat, rad, budget,
                                         kw.get("geometry", optim.GEOMETRY_WEIGHT),
                                         kw.get("combine", "sum"), weights)
    else:
        _, parent, lab = optim.radiance_footprints(scene, scene.triangles[vis],
                                                   scene.albedo[vis], lights, budget,
                                                   SPLIT, **kw)
    return bound_cell_labels(cells_table, vis, parent, lab)


def run_files(key, train, judged, spp, size, budgets, rules):
    """The bound on each `judged` view (its own camera and light), footprints chosen from
    the `train` views (their cameras' visibility and their lights only). Rows: today's
    generator footprints, the `rules` (names of :data:`RULES`) and the dense rows."""

    scene = SCENES[key].load()
    out = []
    for vi, held in enumerate(judged):
        held = _resized(held, size)
        gb, tables, rows, (cells, face_of_cell, cell_area, cen) = judged_setup(
            scene, held, f"{key} judged view {vi}")
        meta = {}
        for n in budgets:
            t0 = time.perf_counter()
            lab, got = generator_labels(scene, train, n, face_of_cell, cen)
            name = f"generator (decimate + cluster), {n} clusters"
            tables[name] = ClusterTable(cells, face_of_cell, cell_area, scene.albedo, lab)
            rows[name] = (name, False, None)
            meta[name] = got
            log(f"  {name}: {got} faces in {time.perf_counter() - t0:.1f} s")
            for rname in rules:
                t0 = time.perf_counter()
                lab = rule_labels(scene, train, n, cells, **dict(RULES[rname]))
                name = f"{rname}, {n} clusters"
                tables[name] = ClusterTable(cells, face_of_cell, cell_area, scene.albedo, lab)
                rows[name] = (name, False, None)
                meta[name] = int(lab.max()) + 1
                log(f"  {name}: {time.perf_counter() - t0:.1f} s")
        imgs, noise, nrays = gather(scene, gb, held.lights, tables, rows, spp)
        ref = imgs["reference"]
        for name in rows:
            if name == "reference":
                continue
            err, energy = metrics(imgs[name], ref)
            fname, _, _ = name.rpartition(", ")
            faces = meta.get(name, scene.num_triangles if name == "every face"
                             else len(cell_area))
            out.append({"scene": key, "view": vi, "features": fname or name,
                        "clusters": faces, "rel_l2": err, "energy": energy,
                        "noise": noise["reference"], "spp": nrays,
                        "size": f"{held.camera.width}x{held.camera.height}"})
    return out


def write(out_dir, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import vlmfit

    write_records(os.path.join(out_dir, "cluster_bound.csv"), rows)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    keys = sorted({(r["scene"], r["view"], r["features"]) for r in rows
                   if not r["features"].startswith("every face")})
    for s, v, fname in keys:
        pts = sorted((r["clusters"], r["rel_l2"]) for r in rows
                     if (r["scene"], r["view"], r["features"]) == (s, v, fname))
        ax.plot(*zip(*pts), marker="o", label=f"{s} view {v}, {fname}")
    ax.axhline(0.15, color="grey", ls="--", lw=0.8, label="issue 22's goal (0.15)")
    ax.set_xscale("log")
    ax.set_xlabel("VLM faces (clusters)")
    ax.set_ylabel("rel. L2, piecewise-constant bound")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with vlmfit.internal.atomic_path(os.path.join(out_dir, "cluster_bound.png")) as tmp:
        fig.savefig(tmp, format="png", dpi=120)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=["sponza"], choices=sorted(SCENES))
    p.add_argument("--views", nargs="+", type=int, default=[0, 1])
    p.add_argument("--spp", type=int, default=1024)
    p.add_argument("--size", nargs=2, type=int, default=(96, 54))
    p.add_argument("--budgets", nargs="+", type=int, default=list(BUDGETS))
    p.add_argument("--out", default="out/cluster_bound")
    p.add_argument("--train-file", help="views JSON whose cameras and lights choose the "
                   "footprints (with --views-file; one scene)")
    p.add_argument("--views-file", help="views JSON of the judged (held-out) views")
    p.add_argument("--native-size", action="store_true",
                   help="judge --views-file views at their own resolution, not --size")
    p.add_argument("--rules", nargs="*", default=list(RULES), choices=list(RULES),
                   help="footprint rules compared with --train-file")
    a = p.parse_args(argv)
    rows = []
    if bool(a.train_file) != bool(a.views_file):
        p.error("--train-file and --views-file go together")
    if a.train_file:
        import vlmfit

        if len(a.scenes) != 1:
            p.error("--train-file takes one scene (--scenes KEY)")
        rows = run_files(a.scenes[0], vlmfit.load_views(a.train_file),
                         vlmfit.load_views(a.views_file), a.spp,
                         None if a.native_size else tuple(a.size), a.budgets, a.rules)
    for key in a.scenes if not a.train_file else ():
        for v in a.views:
            rows += run(key, v, a.spp, a.size, a.budgets)
    print(f"{'scene':8} {'view':>4} {'features':28} {'faces':>7} {'rel L2':>7} {'energy':>6}")
    for r in rows:
        print(f"{r['scene']:8} {r['view']:4d} {r['features']:28} {r['clusters']:7d} "
              f"{r['rel_l2']:7.3f} {r['energy']:6.2f}")
    print(f"reference noise: {', '.join(f'{r:.3f}' for r in sorted({x['noise'] for x in rows}))}")
    write(a.out, rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
