"""Which faces of a generated start VLM make a training view's error: per-face blame.

For the start VLM of `vlmfit generate --budget N` (the `large` model) on training view
`--view K` of `experiments/views/SCENE_train.json`, every `--stride`-th pixel of each
axis: the per-pair matrix `C[p, f] = albedo_p F_pf V_pf` (exact form factors, one-sided,
the large model's indirect shadows for every pair), so that the start image is
`C @ P` with `P (T,)` the faces' phase-1 radiance (luminance). Each face `f` is also
given `X_f`, its cluster's exact area-weighted mean radiance under the view's light
(every <= 1 m clustering cell split into 4 x 4 sub-cells, one shadow ray each). Rows:

- `start`: `C @ P` (and the saved start it reproduces, if `--targets-root` has it);
- `exact radiance`: `C @ X`, every face emitting its cluster's exact mean: what is left
  is the merged geometry and phase 2;
- `exact radiance on the top k`: only the `k` faces whose own phase-1 error costs most
  (first-order squared-error gain) take `X`.

Then the top faces: `P`, `X`, their ratio, area, centroid, normal, the objects of the
cluster's cells, its widest gap (:func:`optim.widest_gap`, metres), the
distances of the merged triangle's centroid and of the cells to the light.

    python -m experiments.studies.face_blame --scene sponza --view 2 [--budget 2000]
        [--stride 2] [--top 10] [--max-gap 2] [--targets-root DIR] [--out out/face_blame]

`--max-gap inf` blames the start without the gap split. Writes
`OUT/face_blame_SCENE_K.csv` (the top faces) atomically and prints both tables.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES
from ._clusters import (
    cell_areas,
    generated_start,
)
from ._gather import (
    log,
    saved_target,
)


def exact_cluster_radiance(scene, cells, albedo, labels, lights, n):
    """`(n,)` luminance radiance (W/m^2/sr) of each cluster: the area-weighted mean over
    its cells split 4 x 4, each sub-cell at its centroid with one shadow ray."""
    import vlmfit
    from optim import cell_radiance

    sub, sp = vlmfit.internal.lattice_subdivide(np.asarray(cells, np.float64),
                                       np.full(len(cells), 4))
    r = cell_radiance(scene, sub, np.asarray(albedo, np.float64)[sp], lights)[:, 0]
    area = cell_areas(sub)
    return np.bincount(labels[sp], area * r, n) / np.maximum(
        np.bincount(labels[sp], area, n), 1e-30)


def pair_matrix(scene, vlm, view, stride, model):
    """`(C (N, T) float64, pixel indices (N,))` of the module docstring."""
    import vlmfit

    gb = vlmfit.render_gbuffer(scene, view.camera)
    p, n, a, _ = gb.covered()
    pix = np.flatnonzero(gb.coverage)
    yy, xx = np.unravel_index(pix, (view.camera.height, view.camera.width))
    sel = (yy % stride == 0) & (xx % stride == 0)
    p, n, a, pix = p[sel], n[sel], a[sel], pix[sel]
    tri = np.asarray(vlm.triangles, np.float64)
    ff = np.asarray(vlmfit.form_factor(p.astype(np.float32), n.astype(np.float32),
                                       tri.astype(np.float32)), np.float64)
    # one-sided: a receiver behind a face's plane gets nothing from it
    front = ((p[:, None, :] - tri.mean(1)[None]) * np.asarray(vlm.normals)[None]).sum(-1) > 0
    kw = dict(model.occlusion_kwargs(vlm.triangles), keep=None, coarse=None)
    occ = np.asarray(vlmfit.vlm_occlusion(scene, vlm, p, n, **kw), np.float64)
    return np.asarray(a, np.float64).mean(1)[:, None] * ff * front * occ, pix


def run(key, view_k, budget, stride, top, max_gap, targets_root):
    import optim
    import vlmfit
    from optim import widest_gap

    scene = SCENES[key].load()
    train = SCENES[key].load_views("train")
    view = train[view_k]
    model = vlmfit.LARGE_FACE_MODEL
    t0 = time.perf_counter()
    vlm, vis, cells, parent, labels = generated_start(scene, train, budget, max_gap)
    t_faces = vlm.num_faces
    p1 = np.asarray(vlmfit.vlm_face_radiance(scene, vlm, view.lights, True, model.quadrature,
                                             model.phase1_orders(vlm.triangles)),
                    np.float64).mean(1)
    alb = scene.albedo[vis][parent]
    exact = exact_cluster_radiance(scene, cells, alb, labels, view.lights, t_faces)
    log(f"{key}: start and cluster radiance in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    c, pix = pair_matrix(scene, vlm, view, stride, model)
    log(f"  {len(pix)} pixels x {t_faces} faces in {time.perf_counter() - t0:.1f} s")
    ref = saved_target(targets_root, key, view_k)
    if ref is None:
        ref = optim.render_references(scene, [view], spp=256, seed=view_k)[0][0]
    tgt = np.asarray(ref, np.float64).reshape(-1, 3).mean(1)[pix]
    img = c @ p1
    res = img - tgt
    delta = c * (p1 - exact)[None]
    gain = (res ** 2).sum() - ((res[:, None] - delta) ** 2).sum(0)
    order = np.argsort(-gain)
    rows = [("start (C @ phase 1)", img), ("exact radiance (C @ X)", c @ exact)]
    for k in (1, 2, 4, 10, 50):
        q = p1.copy()
        q[order[:k]] = exact[order[:k]]
        rows.append((f"exact radiance on the top {k}", c @ q))
    print(f"{key} training view {view_k}, {len(pix)} pixels (every {stride}th), "
          f"max_gap {max_gap:g}:")
    for name, x in rows:
        print(f"  {name:32} rel L2 {optim.relative_l2(x, tgt):.3f}  "
              f"energy {x.sum() / tgt.sum():.2f}")
    tri = np.asarray(vlm.triangles, np.float64)
    area = cell_areas(tri)
    light = (np.asarray(vlmfit.internal.light_position(view.lights[0]), np.float64)
             if view.lights else np.zeros(3))
    cen = np.asarray(cells, np.float64).mean(1)
    carea = cell_areas(cells)
    out = []
    se = max(float((res ** 2).sum()), 1e-30)
    for rank, f in enumerate(order[:top]):
        m = labels == f
        objs = sorted({scene.names[i] for i in scene.ids[vis][parent[m]]})
        out.append({
            "scene": key, "view": view_k, "max_gap": max_gap, "rank": rank, "face": int(f),
            "se_share": float(gain[f] / se), "phase1": float(p1[f]),
            "exact": float(exact[f]), "ratio": float(p1[f] / max(exact[f], 1e-12)),
            "area_m2": float(area[f]),
            "centroid": " ".join(f"{x:.2f}" for x in tri[f].mean(0)),
            "normal": " ".join(f"{x:.2f}" for x in np.asarray(vlm.normals)[f]),
            "objects": " ".join(objs), "cells": int(m.sum()),
            "gap_m": widest_gap(cen[m], carea[m])[0],
            "face_to_light_m": float(np.linalg.norm(tri[f].mean(0) - light)),
            "cells_to_light_m": float(np.min(np.linalg.norm(cen[m] - light, axis=1)))})
    print(f"  {'rank':>4} {'face':>5} {'share':>6} {'P':>7} {'X':>7} {'P/X':>5} {'area':>5} "
          f"{'gap':>5} {'tri-L':>5} {'cell-L':>6}  objects")
    for r in out:
        print(f"  {r['rank']:4d} {r['face']:5d} {r['se_share']:6.3f} {r['phase1']:7.3f} "
              f"{r['exact']:7.3f} {r['ratio']:5.2f} {r['area_m2']:5.2f} {r['gap_m']:5.2f} "
              f"{r['face_to_light_m']:5.2f} {r['cells_to_light_m']:6.2f}  {r['objects']}")
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="sponza", choices=sorted(SCENES))
    p.add_argument("--view", type=int, default=2, help="training view to blame")
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--stride", type=int, default=2)
    p.add_argument("--top", type=int, default=10)
    p.add_argument("--max-gap", type=float, default=None,
                   help="the clustering's gap split in metres (default MAX_GAP; inf: off)")
    p.add_argument("--targets-root", default=None,
                   help="folder holding SCENE_large/target_K.exr (the command's references)")
    p.add_argument("--out", default="out/face_blame")
    a = p.parse_args(argv)
    from optim import MAX_GAP

    gap = MAX_GAP if a.max_gap is None else a.max_gap
    rows = run(a.scene, a.view, a.budget, a.stride, a.top, gap, a.targets_root)
    write_records(os.path.join(a.out, f"face_blame_{a.scene}_{a.view}.csv"), rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
