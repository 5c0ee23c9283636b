"""Start VLMs with and without the gap split of the clustering, on training views.

`vlmfit generate --budget N` clusters the <= 1 m cells of the visible faces
(:func:`optim.radiance_footprints`) and makes one planar triangle per cluster. A cluster
whose cells lie in pieces far apart (on Sponza: the same object on both sides of the
atrium) gets a triangle that bridges the gap in mid-air; its phase-1 samples find no
surface and sample the lights there, next to a light high in the atrium. The gap split
(:data:`optim.MAX_GAP`) splits such clusters first. This script measures the
unfitted start of `vlmfit generate` (the `large` model) per `--gaps` value (metres,
`inf` = off) on every training view of `experiments/views/SCENE_train.json` against
256-spp references (the command's own: seed `k` for view `k`, or read from
`--targets-root DIR`: `DIR/SCENE_large/target_K.exr`), and counts the clusters left with
a gap over 2 m.
`--heldout` adds the held-out view (judge with it only after choosing on the training
views).

    python -m experiments.studies.gap_split [--scenes sponza sibenik conference] [--gaps inf 2]
        [--budget 2000] [--targets-root DIR] [--heldout] [--out out/gap_split]

Writes `OUT/gap_split.csv` atomically and prints the table.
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


def gapped(labels, cells, limit=2.0):
    """How many clusters of `cells` still leave a gap wider than `limit` metres."""
    from optim import widest_gap

    centroids, areas = np.asarray(cells, np.float64).mean(1), cell_areas(cells)
    order = np.argsort(labels, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(labels[order])) + 1)
    return sum(widest_gap(centroids[g], areas[g])[0] > limit for g in groups)


def run(key, gaps, budget, targets_root, heldout):
    import optim
    import vlmfit

    scene = SCENES[key].load()
    train = SCENES[key].load_views("train")
    views = list(train)
    names = [f"train {k}" for k in range(len(train))]
    t0 = time.perf_counter()
    refs = [saved_target(targets_root, key, k) for k in range(len(train))]
    if any(r is None for r in refs):
        refs, _ = optim.render_references(scene, train, spp=256, seed=0)
    if heldout:
        held = SCENES[key].load_views("heldout")
        # generate's held-out references: seed 1000, optim.heldout_samples(256) spp
        hr, _ = optim.render_references(scene, held, spp=optim.heldout_samples(256),
                                        seed=1000)
        views += list(held)
        refs = list(refs) + list(hr)
        names += [f"held-out {k}" for k in range(len(held))]
    log(f"{key}: references in {time.perf_counter() - t0:.1f} s")
    rows = []
    for gap in gaps:
        t0 = time.perf_counter()
        vlm, _, cells, _, labels = generated_start(scene, train, budget, gap)
        gen_s = time.perf_counter() - t0
        left = gapped(labels, cells)
        t0 = time.perf_counter()
        for name, view, ref in zip(names, views, refs):
            img = np.asarray(vlmfit.render_view(scene, vlm, view.camera, view.lights,
                                                indirect_only=True,
                                                model=vlmfit.LARGE_FACE_MODEL).indirect)
            rows.append({"scene": key, "max_gap": gap, "view": name,
                         "start_rel_l2": optim.relative_l2(img, ref),
                         "energy": float(img.sum() / max(float(ref.sum()), 1e-30)),
                         "faces": vlm.num_faces, "gapped_2m": left,
                         "generation_s": gen_s})
            log(f"  {key} gap {gap:g} {name}: {rows[-1]['start_rel_l2']:.3f} "
                f"(energy {rows[-1]['energy']:.2f})")
        log(f"  {key} gap {gap:g}: {left} clusters with a gap over 2 m, generation "
            f"{gen_s:.1f} s, renders "
            f"{time.perf_counter() - t0:.1f} s")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=["sponza", "sibenik", "conference"],
                   choices=sorted(SCENES))
    p.add_argument("--gaps", nargs="+", type=float, default=[float("inf"), 2.0])
    p.add_argument("--budget", type=int, default=2000)
    p.add_argument("--targets-root", default=None,
                   help="folder holding SCENE_large/target_K.exr (the command's references)")
    p.add_argument("--heldout", action="store_true")
    p.add_argument("--out", default="out/gap_split")
    a = p.parse_args(argv)
    rows = []
    for key in a.scenes:
        rows += run(key, a.gaps, a.budget, a.targets_root, a.heldout)
    print(f"{'scene':10} {'gap':>5} {'view':12} {'start':>6} {'energy':>6} {'gapped':>6}")
    for r in rows:
        print(f"{r['scene']:10} {r['max_gap']:5g} {r['view']:12} {r['start_rel_l2']:6.3f} "
              f"{r['energy']:6.2f} {r['gapped_2m']:6d}")
    write_records(os.path.join(a.out, "gap_split.csv"), rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
