"""How a VLM of large faces (a generated 500- or 2,000-face VLM of a level) is best shaded,
term by term.

A generated VLM of a real level has faces metres across (Sponza at 2,000 faces: median
longest edge 1.7 m, 90th percentile 5.8 m, the largest 18 m) and faces merged across
objects (id -1). Each row renders the *unfitted* generated VLM (albedo colours) at a
held-out view with one choice of the model changed, against a one-bounce reference:

- the three named models (`seed`, `shadowed`, `real`);
- the indirect shadows: one ray per receiver-face pair (to the face's real surface point),
  or a lattice per face that grows with the face (`occlusion_spacing` h: order
  `ceil(longest edge / h)`, at most 8), each sample counting the same or weighted by its
  form-factor kernel `cos cos / r^2` from the receiver (`occlusion_weighting`);
- self-exclusion by object id (merged faces exclude nothing) or by visibility;
- the phase-1 spacing (centroid, 0.5 m, 0.25 m);
- the offset of the VLM behind the surface (generation's `offset`);
- a slack: occlusion rays that stop short of the face (`occlusion_slack`).

Every `--stride`-th pixel of the view (rows and columns; 1 = every pixel) is a receiver;
occlusion is exact per pair (every face of the VLM, every sample: no grid, no sampling of
pairs). Error = relative L2 of the indirect image,
energy = its indirect energy over the reference's, noise = the reference's own relative
error (its Monte Carlo stderr).

Views: Sponza trains on `experiments/views/sponza_train.json` and is judged on
`sponza_heldout.json` (camera and light not in training); Sibenik generates from views
0-2 of :data:`experiments.scenes.SCENES` and is judged on its views 3 and 4
(which chose nothing there or here). Outputs `OUT/large_face_terms.csv` (every row) and a
table per case on stdout, written atomically.

    python -m experiments.studies.large_face_terms [--scenes sponza sibenik] [--budgets 2000 500]
        [--size 96 54] [--spp 1024] [--stride 2] [--rows all|core] [--only WORD ...]
        [--out out/large_face_terms]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from ..common import write_records
from ..scenes import SCENES, make_views


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def scene_views(key, width, height):
    """`(scene, training views, held-out views)` of scene `key`, the held-out cameras at
    `width x height`."""
    import dataclasses


    if key == "sponza":
        scene = SCENES["sponza"].load()
        train = SCENES["sponza"].load_views("train")
        held = SCENES["sponza"].load_views("heldout")
    else:
        spec = SCENES[key].cameras
        scene = SCENES[key].load()
        views = make_views(scene, spec, width, height)
        train, held = views[:3], views[3:]
    held = [dataclasses.replace(v, camera=dataclasses.replace(v.camera, width=width,
                                                              height=height))
            for v in held]
    return scene, train, held


# (term, phase-1 spacing or None (centroid) or ("q", m), exclusion, occlusion or None)
# occlusion: (quadrature, spacing or None, weighting[, slack])
REAL = 0.5
CORE_ROWS = [
    ("seed model", None, "id", None),
    ("shadowed model (2x2 phase 1, id, 2x2 occlusion)", ("q", 2), "id", (2, None, "uniform")),
    ("real model (phase 1 0.5 m, visibility, 1 ray per pair)", REAL, "visibility",
     (1, None, "uniform")),
    ("real, occlusion lattice 1 m", REAL, "visibility", (1, 1.0, "uniform")),
    ("real, occlusion lattice 0.5 m", REAL, "visibility", (1, 0.5, "uniform")),
    ("real, occlusion lattice 1 m, form-factor weights", REAL, "visibility",
     (1, 1.0, "form_factor")),
    ("real, occlusion lattice 0.5 m, form-factor weights", REAL, "visibility",
     (1, 0.5, "form_factor")),
]
MORE_ROWS = [
    ("real, 1 ray per pair, id exclusion", REAL, "id", (1, None, "uniform")),
    ("real, occlusion lattice 0.5 m ff, id exclusion", REAL, "id", (1, 0.5, "form_factor")),
    ("real, occlusion lattice 0.5 m ff, centroid phase 1", None, "visibility",
     (1, 0.5, "form_factor")),
    ("real, occlusion lattice 0.5 m ff, phase 1 0.25 m", 0.25, "visibility",
     (1, 0.5, "form_factor")),
    ("phase 1 0.5 m, id exclusion, no occlusion", REAL, "id", None),
    ("phase 1 0.5 m, visibility exclusion, no occlusion", REAL, "visibility", None),
    ("real, 1 ray per pair, slack 0.25 m", REAL, "visibility", (1, None, "uniform", 0.25)),
    ("real, 1 ray per pair, slack 0.5 m", REAL, "visibility", (1, None, "uniform", 0.5)),
    ("real, 1 ray per pair, slack 1 m", REAL, "visibility", (1, None, "uniform", 1.0)),
    ("real, occlusion lattice 1 m ff, slack 0.5 m", REAL, "visibility",
     (1, 1.0, "form_factor", 0.5)),
]
OFFSETS = (0.002, 0.05)  # generation's offset (default 0.01), with the best occlusion row
OFFSET_ROW = ("offset {:g} m: real, occlusion lattice 0.5 m ff", REAL, "visibility",
              (1, 0.5, "form_factor"))


def metrics(img, ref):
    err = float(np.linalg.norm(img - ref) / max(np.linalg.norm(ref), 1e-30))
    return err, float(img.sum() / max(ref.sum(), 1e-30))


class Case:
    """One VLM at one held-out view: the G-buffer, and caches of phase 1 and occlusion."""

    def __init__(self, scene, vlm, view, ref, stride=1):
        import vlmfit

        from ._gather import strided

        self.scene, self.vlm, self.view = scene, vlm, view
        gb = vlmfit.render_gbuffer(scene, view.camera)
        self.gb, sl = strided(gb, stride) if stride > 1 else (gb, (slice(None), slice(None)))
        self.ref = ref[sl]
        self.p, self.n, self.a, self.ids = self.gb.covered()
        self._rad, self._occ = {}, {}

    def radiance(self, phase1):
        import vlmfit

        if phase1 not in self._rad:
            lights = tuple(self.view.lights)
            if phase1 is None:
                r = vlmfit.vlm_face_radiance(self.scene, self.vlm, lights, True, 1)
            elif isinstance(phase1, tuple):
                r = vlmfit.vlm_face_radiance(self.scene, self.vlm, lights, True, phase1[1])
            else:
                orders = vlmfit.ShadingModel(phase1_spacing=phase1).phase1_orders(
                    self.vlm.triangles)
                r = vlmfit.vlm_face_radiance(self.scene, self.vlm, lights, True, 1, orders)
            self._rad[phase1] = r
        return self._rad[phase1]

    def occlusion(self, occ):
        from tqdm import tqdm

        import vlmfit

        if occ is None:
            return None, 0.0, 0
        if occ not in self._occ:
            q, h, weighting, *slack = occ
            model = vlmfit.ShadingModel(quadrature=q, indirect_shadows=True,
                                        occlusion_spacing=h, occlusion_weighting=weighting,
                                        occlusion_slack=slack[0] if slack else 0.0)
            kw = model.occlusion_kwargs(self.vlm.triangles)
            per_face = (np.full(self.vlm.num_faces, q * q) if kw["orders"] is None
                        else kw["orders"] ** 2)
            rays = int(np.sum(per_face)) * len(self.p)
            bar = tqdm(total=len(self.p), desc=f"occlusion {occ}", unit="px", file=sys.stderr)
            t0 = time.perf_counter()
            o = vlmfit.vlm_occlusion(self.scene, self.vlm, self.p, self.n,
                                     progress=lambda d, t: bar.update(d - bar.n), **kw)
            bar.close()
            self._occ[occ] = (o, time.perf_counter() - t0, rays)
        return self._occ[occ]

    def image(self, phase1, exclusion, occ):
        import jax

        import vlmfit

        rid = self.ids if exclusion == "id" else np.full_like(
            self.ids, vlmfit.internal.no_shared_id(self.vlm.ids))
        o, sec, rays = self.occlusion(occ)
        v = np.asarray(jax.jit(vlmfit.shade_indirect)(self.p, self.n, self.a, rid, self.vlm,
                                                      self.radiance(phase1), occlusion=o))
        return self.gb.resolve(self.gb.scatter(v)).astype(np.float64), sec, rays


def run_case(key, budget, offset, k, case, rows_spec, noise, stride):
    out = []
    for term, phase1, excl, occ in rows_spec:
        img, sec, rays = case.image(phase1, excl, occ)
        err, energy = metrics(img, case.ref)
        out.append({"scene": key, "budget": budget, "offset": offset, "view": k,
                    "stride": stride,
                    "term": term, "rel_l2": err, "energy": energy, "noise": noise,
                    "occlusion_rays": rays, "occlusion_s": sec})
        log(f"  {key} {budget} view {k}: {term}: {err:.3f} (energy {energy:.2f}), "
            f"{rays / 1e6:.1f} M rays {sec:.1f} s")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["sponza", "sibenik"])
    ap.add_argument("--budgets", nargs="+", type=int, default=[2000, 500])
    ap.add_argument("--size", nargs=2, type=int, default=[96, 54])
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--stride", type=int, default=2, help="score every N-th pixel")
    ap.add_argument("--rows", choices=["all", "core"], default="all")
    ap.add_argument("--only", nargs="+", help="only the rows whose term contains one of these")
    ap.add_argument("--out", default="out/large_face_terms")
    args = ap.parse_args(argv)

    import optim
    import vlmfit

    vlmfit.enable_compilation_cache()
    os.makedirs(args.out, exist_ok=True)
    records = []
    for key in args.scenes:
        scene, train, held = scene_views(key, *args.size)
        refs = []
        for k, v in enumerate(held):
            t0 = time.perf_counter()
            r = vlmfit.render_reference(scene, v.camera, v.lights, spp=args.spp, seed=500 + k)
            ref = np.asarray(r.indirect, np.float64)
            noise = float(np.linalg.norm(r.stderr) / max(np.linalg.norm(ref), 1e-30))
            refs.append((ref, noise))
            log(f"{key} view {k}: reference {r.spp} spp, noise {noise:.3f}, "
                f"{time.perf_counter() - t0:.1f} s")
        for b_i, budget in enumerate(args.budgets):
            vlm = optim.generate_vlm(scene, train, budget)
            tri = np.asarray(vlm.triangles)
            edge = np.linalg.norm(tri - np.roll(tri, 1, 1), axis=2).max(1)
            log(f"{key} {budget}: {vlm.num_faces} faces, {int(np.sum(vlm.ids == -1))} merged, "
                f"longest edge median {np.median(edge):.2f} m, max {edge.max():.1f} m")
            spec = CORE_ROWS + (MORE_ROWS if args.rows == "all" else [])
            if args.only:
                spec = [r for r in spec if any(w in r[0] for w in args.only)]
            for k, (ref, noise) in enumerate(refs):
                case = Case(scene, vlm, held[k], ref, args.stride)
                records += run_case(key, budget, 0.01, k, case, spec, noise, args.stride)
                del case
                if args.rows == "all" and b_i == 0 and k == 0 and not args.only:
                    for off in OFFSETS:
                        v2 = optim.generate_vlm(scene, train, budget, offset=off)
                        c2 = Case(scene, v2, held[k], ref, args.stride)
                        t, *rest = OFFSET_ROW
                        records += run_case(key, budget, off, k, c2, [(t.format(off), *rest)],
                                            noise, args.stride)
            write_records(os.path.join(args.out, "large_face_terms.csv"), records)
    print_table(records)
    return 0


def print_table(records):
    cases = sorted({(r["scene"], r["budget"], r["view"]) for r in records},
                   key=lambda c: (c[0], -c[1], c[2]))
    terms = list(dict.fromkeys(r["term"] for r in records))
    head = [f"{s} {b} v{v}" for s, b, v in cases]
    print("| term | " + " | ".join(head) + " |")
    print("|---|" + "---|" * len(head))
    for t in terms:
        cells = []
        for c in cases:
            m = [r for r in records if (r["scene"], r["budget"], r["view"]) == c
                 and r["term"] == t]
            cells.append(f"{m[0]['rel_l2']:.3f} / {m[0]['energy']:.2f}" if m else "")
        print(f"| {t} | " + " | ".join(cells) + " |")
    for c in cases:
        m = [r for r in records if (r["scene"], r["budget"], r["view"]) == c]
        print(f"noise {c}: {m[0]['noise']:.3f}")


if __name__ == "__main__":
    sys.exit(main())
