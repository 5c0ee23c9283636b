"""Semi-automatic VLM generation (subtractive creation, seed 3.7) and the budget search.

:func:`generate_vlm`: from a scene, keep the faces that any training camera sees or any
training light reaches (ray-cast at a few points per face), then reach exactly the
triangle budget. Too many faces: by default the faces are split into cells of at most
1 m and the cells clustered where the one-bounce radiance varies, under the training
lights and the midpoints of every pair of them (:mod:`optim._footprint`; small faces
where a light's hot spot or a shadow edge falls, large ones where the light is smooth),
one planar face per cluster (:mod:`optim._cluster`; a face standing for several objects
has id -1 and excludes no receiver); or (`footprints="geometry"`) per-object quadric
decimation (fast-simplification; it drops materials, so ids and albedo are carried per
object here), followed, where that stays above the budget, by clustering across objects
by position, normal and albedo. Too few faces: conforming
longest-edge bisection of the highest-priority faces when there are too few (the
Cornell box has 30 such faces: 'simplifying' it to 64 means refining it). Priority is
`area * ((E_centroid / mean) ** energy_power + variation * range(E) / mean)`, summed
over the training lights, with `range(E)` the spread of the unshadowed irradiance over
the face: faces that a light's hot spot falls on are refined first, because a
constant-radiance face cannot represent the hot spot. The mesh is then moved `offset`
metres behind the surface along the face normals, welded per object, with the albedo
as colours.

:func:`render_references` renders the targets with the project's reference renderer
(:func:`vlmfit.render_reference`). :func:`generate` = references, start VLM, colours by
bounded linear least squares, then a nonlinear fit of positions and colours.
:func:`optim.search_budget` (:mod:`optim._search`) finds the smallest budget meeting a
held-out tolerance.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

import vlmfit
from vlmfit import VLM, VlmfitError
from vlmfit.internal import weld

from ._cluster import MERGED_ID, cluster_faces, face_features, merge_clusters
from ._evaluate import DEFAULT_MODEL, evaluate_vlm
from ._fit import fit
from ._footprint import radiance_footprints
from ._params import Parameterisation
from ._priors import Priors
from ._problem import FitProblem, TrainingView

log = logging.getLogger(__name__)

_BARY = np.array([[1 / 3, 1 / 3], [0.1, 0.1], [0.8, 0.1], [0.1, 0.8], [0.45, 0.1],
                  [0.1, 0.45], [0.45, 0.45], [0.25, 0.6], [0.6, 0.25], [0.2, 0.2]])


def _bar(total: int, desc: str, progress, unit: str):
    """A tqdm bar (with ETA); `progress=None` shows it only on a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False,
                disable=None if progress is None else not progress)


def check_views(scene, views, max_rays: int = 4096, label: str = "training view") -> None:
    """Raise a one-line :class:`VlmfitError` unless there is a view, some view has a
    light, and every view's camera sees a scene face (primary rays at up to `max_rays`
    evenly spread pixels). `label` names the views in the message."""
    if not views:
        raise VlmfitError(f"generation needs at least one {label}")
    if not any(len(v.lights) for v in views):
        raise VlmfitError(f"no {label} has a light: the VLM is lit by the views' lights "
                          "(add a light to the views JSON)")
    for k, v in enumerate(views):
        o, d = v.camera.rays()
        step = max(1, len(o) // max_rays)
        _, prim = scene.ray_caster.intersect(o[::step], d[::step])
        if not np.any(np.asarray(prim) >= 0):
            raise VlmfitError(f"{label} {k}: the camera sees no scene face "
                              f"(eye {np.round(np.asarray(v.camera.eye), 3).tolist()})")


def visible_faces(scene, views, eps: float = 1e-4, progress=False) -> np.ndarray:
    """`(T_scene,)` bool: faces that some view's camera sees or some view's light reaches
    (front side, unoccluded) at one of a few points on the face. `progress`: a bar over
    the cameras and lights (`None`: on a terminal only)."""
    tri = scene.triangles.astype(np.float64)
    n = scene.normals.astype(np.float64)
    u, v = _BARY[:, 0], _BARY[:, 1]
    pts = (tri[:, None, 0] * (1 - u - v)[None, :, None] + tri[:, None, 1] * u[None, :, None]
           + tri[:, None, 2] * v[None, :, None])  # (T, S, 3)
    p = (pts + eps * n[:, None, :]).reshape(-1, 3)
    nn = np.repeat(n, len(u), axis=0)
    seen = np.zeros(len(p), bool)
    targets = []
    for view in views:
        targets.append(np.asarray(view.camera.eye, np.float64))
        for light in view.lights:
            targets.append(np.asarray(vlmfit.internal.light_position(light), np.float64))
    with _bar(len(targets), "visible faces", progress, "eye/light") as bar:
        for q in targets:
            d = q[None] - p
            dist = np.linalg.norm(d, axis=1)
            d /= np.maximum(dist, 1e-30)[:, None]
            front = np.sum(d * nn, 1) > 0
            todo = front & ~seen
            if todo.any():
                occ = scene.ray_caster.occluded(p[todo], d[todo],
                                                np.maximum(dist[todo] - eps, 0))
                seen[np.flatnonzero(todo)[~occ]] = True
            bar.update(1)
    return seen.reshape(len(tri), len(u)).any(1)


_VARIATION_ORDER = 3  # lattice samples (plus the vertices) for the irradiance range
# refinement weight of the irradiance range: the demo's held-out error is lowest near 1
# (0.7 and 1.5 are close behind; 0, no range term, is clearly worse)
DEFAULT_VARIATION = 1.0


def _face_irradiance_samples(tri, lights):
    """`(E (T, S), E_mean (T,))`: the unshadowed irradiance (mean over lights) at each
    face's 3 vertices and order-3 lattice samples, and its mean over the lattice samples.

    Refinement priority (see the module docstring): `area * ((E_mean / mean) ** power
    + variation * (max E - min E) / mean + 1e-3)`, `mean` = the mean of `E_mean` over the
    current faces: large where a light's hot spot falls on a face (a constant-radiance
    face cannot represent it)."""
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    lattice = vlmfit.internal.sample_barycentrics(_VARIATION_ORDER)
    bary = np.concatenate([np.eye(3), np.asarray(lattice, np.float64)])
    pts = np.einsum("sv,tvk->tsk", bary, tri)  # (T, S, 3)
    s = pts.shape[1]
    e = np.asarray(vlmfit.internal.lights_irradiance(
        lights, pts.reshape(-1, 3).astype(np.float32),
        np.repeat(nrm, s, axis=0).astype(np.float32))).mean(1).reshape(len(tri), s)
    e = np.maximum(e, 0.0)
    return e, e[:, 3:].mean(1)


def refine(tri, ids, albedo, budget, lights=(), energy_power: float = 0.0,
           variation: float = 0.0, progress=False):
    """Longest-edge bisection until `budget` faces: the highest `area * priority` face is
    split at its longest edge's midpoint, together with the face of the same object
    that shares that edge (so the mesh stays conforming), if the budget allows.
    Faces of :data:`MERGED_ID` (soup) are split alone. `progress`: a tqdm bar."""
    tri = [t for t in np.asarray(tri, np.float64)]
    ids = list(ids)
    albedo = list(albedo)

    def key(t):
        return tuple(np.round(t, 7))

    # per-face cache: area, centroid irradiance and irradiance range (only split faces
    # are re-evaluated; the normalisation is the mean over the current faces, see
    # :func:`_face_irradiance_samples`)
    use_e = bool(lights) and (energy_power != 0 or variation != 0)

    def face_terms(faces):
        arr = np.array(faces)
        area = 0.5 * np.linalg.norm(np.cross(arr[:, 1] - arr[:, 0], arr[:, 2] - arr[:, 0]),
                                    axis=1)
        if not use_e:
            return area, np.zeros(len(arr)), np.zeros(len(arr))
        e, cen = _face_irradiance_samples(arr, lights)
        return area, cen, e.max(1) - e.min(1)

    area_c, cen_c, rng_c = (list(x) for x in face_terms(tri))
    bar = _bar(budget, "refine", progress, "face")
    bar.update(len(tri))
    while len(tri) < budget:
        area = np.asarray(area_c)
        if use_e:
            cen, rng = np.asarray(cen_c), np.asarray(rng_c)
            mean = max(float(cen.mean()), 1e-30)
            p = (cen / mean) ** energy_power if energy_power != 0 else np.ones(len(cen))
            if variation:
                p = p + variation * rng / mean
            pr = area * (p + 1e-3)
        else:
            pr = area
        k = int(np.argmax(pr))
        t = tri[k]
        lens = [np.linalg.norm(t[(i + 1) % 3] - t[i]) for i in range(3)]
        i = int(np.argmax(lens))
        a, b = key(t[i]), key(t[(i + 1) % 3])
        m = 0.5 * (t[i] + t[(i + 1) % 3])
        partner = None
        if len(tri) + 2 <= budget and ids[k] != MERGED_ID:
            for j, s in enumerate(tri):
                if j == k or ids[j] != ids[k]:
                    continue
                keys = [key(s[q]) for q in range(3)]
                for q in range(3):
                    if keys[q] == b and keys[(q + 1) % 3] == a:
                        partner = (j, q)
                        break
                if partner:
                    break
        new = []
        for idx, e in [(k, i)] + ([partner] if partner else []):
            s = tri[idx]
            p0, p1, p2 = s[e], s[(e + 1) % 3], s[(e + 2) % 3]
            new.append((idx, np.stack([p0, m, p2]), np.stack([m, p1, p2])))
        changed = []
        for idx, t1, t2 in new:
            tri[idx] = t1
            tri.append(t2)
            ids.append(ids[idx])
            albedo.append(albedo[idx])
            for lst in (area_c, cen_c, rng_c):
                lst.append(0.0)
            changed += [idx, len(tri) - 1]
        for j, a_, c_, r_ in zip(changed, *face_terms([tri[j] for j in changed])):
            area_c[j], cen_c[j], rng_c[j] = float(a_), float(c_), float(r_)
        bar.update(len(tri) - bar.n)
    bar.close()
    return np.array(tri), np.array(ids, np.int32), np.array(albedo, np.float32)


def _iter_bar(objs, want, desc, progress):
    with _bar(len(objs), desc, progress, "object") as bar:
        for w in want:
            yield w
            bar.update(1)


def decimate(tri, ids, albedo, budget, progress=False):
    """Per object quadric decimation (fast-simplification) to about `budget` faces in all,
    shared by area (at least 2 per object). Albedo: the object's area-weighted mean.
    The result can exceed `budget` (the minimum per object; meshes that decimation
    cannot reduce). `progress`: a tqdm bar over the objects."""
    import fast_simplification

    tri = np.asarray(tri, np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    objs = np.unique(ids)
    share = np.array([area[ids == o].sum() for o in objs])
    want = np.maximum(2, np.floor(budget * share / share.sum())).astype(int)
    out_t, out_i, out_a = [], [], []
    for o, w in zip(objs, _iter_bar(objs, want, "decimate", progress)):
        sel = ids == o
        verts, faces = weld(tri[sel], ids[sel])
        alb = np.average(albedo[sel], axis=0, weights=area[sel] + 1e-12)
        if sel.sum() > w:
            red = 1.0 - w / sel.sum()
            v2, f2 = fast_simplification.simplify(verts.astype(np.float32), faces, red)
            t = np.asarray(v2, np.float64)[np.asarray(f2)]
        else:
            t = tri[sel]
        out_t.append(t)
        out_i.append(np.full(len(t), o, np.int32))
        out_a.append(np.tile(alb, (len(t), 1)))
    return np.concatenate(out_t), np.concatenate(out_i), np.concatenate(out_a).astype(np.float32)


FOOTPRINTS = ("radiance", "geometry")  # the rules of :func:`reduce_faces`


def _check_footprints(footprints) -> None:
    if footprints not in FOOTPRINTS:
        raise VlmfitError(f"footprints must be one of {', '.join(FOOTPRINTS)}, "
                          f"got {footprints!r}")


def reduce_faces(scene, tri, ids, albedo, lights, budget: int, footprints: str = "radiance",
                 progress=None):
    """Faces `tri (T, 3, 3)` (ids `(T,)`, albedo `(T, 3)`) of `scene` reduced to exactly
    `min(budget, ...)` faces: `(tri, ids, albedo)`.

    `footprints="radiance"` (the default): the faces are split into cells of at most
    1 m and clustered where the radiance under the training `lights` and their pairwise
    midpoints varies (:mod:`optim._footprint`), one planar face per cluster (exactly
    `budget` faces whenever `T > budget`). `"geometry"`: per-object quadric decimation,
    then, where that stays above `budget`, clustering by position, normal and albedo
    (:func:`decimate`, :func:`optim.cluster_faces`). `progress`: tqdm bars."""
    _check_footprints(footprints)
    if footprints == "geometry" and len(tri) > budget:
        tri, ids, albedo = decimate(tri, ids, albedo, budget, progress=progress)
    if len(tri) <= budget:
        return tri, ids, albedo
    with _bar(budget, "clusters", progress, "face") as bar:
        def tick(done, total):
            bar.n = done
            if done % 256 == 0 or done == total:
                bar.refresh()

        if footprints == "radiance":
            cells, parent, labels = radiance_footprints(scene, tri, albedo, lights, budget,
                                                        progress=tick)
            return merge_clusters(cells, np.asarray(ids)[parent],
                                  np.asarray(albedo)[parent], labels)
        area, feat = face_features(tri, albedo)
        return merge_clusters(tri, ids, albedo, cluster_faces(area, feat, budget, progress=tick))


def generate_vlm(scene, views, budget: int, offset: float = 0.01,
                 energy_power: float = 0.0, variation: float = DEFAULT_VARIATION,
                 footprints: str = "radiance", progress=None) -> VLM:
    """A start VLM of exactly `budget` faces from the faces of `scene` that the `views`
    see or light (see the module docstring), for any `budget >= 1`.

    More visible faces than `budget`: :func:`reduce_faces` with `footprints` (default
    `"radiance"`: 1 m cells of the visible faces clustered where the one-bounce radiance
    under the training lights and their pairwise midpoints varies; `"geometry"`:
    per-object decimation, then clustering by position, normal and albedo), exactly
    `budget` faces, one planar face per cluster. Self-exclusion: a face from a single
    object keeps its id (that object's receivers skip it); a face standing for several
    objects has id :data:`optim.MERGED_ID` (-1) and excludes no receiver. Fewer faces
    than `budget`: refinement to exactly `budget`. `progress`: tqdm bars with ETA for
    the long loops (`None`: on a terminal only). Raises a one-line
    :class:`VlmfitError` for a budget below 1, views without lights or a view whose
    camera sees no face (:func:`check_views`)."""
    if isinstance(budget, bool) or int(budget) != budget or budget < 1:
        raise VlmfitError(f"budget must be a whole number of faces >= 1, got {budget}")
    budget = int(budget)
    _check_footprints(footprints)
    check_views(scene, views)
    keep = visible_faces(scene, views, progress=progress)
    if not keep.any():
        raise VlmfitError("no scene face is seen by a training camera or lit by a light")
    tri = scene.triangles[keep].astype(np.float64)
    ids = scene.ids[keep]
    alb = scene.albedo[keep]
    lights = tuple(light for v in views for light in v.lights)
    return start_from_faces(scene, tri, ids, alb, lights, budget, offset, energy_power,
                            variation, footprints, progress)


def start_from_faces(scene, tri, ids, albedo, lights, budget: int, offset: float = 0.01,
                     energy_power: float = 0.0, variation: float = DEFAULT_VARIATION,
                     footprints: str = "radiance", progress=None) -> VLM:
    """The steps of :func:`generate_vlm` after the visible faces `tri (T, 3, 3)` (ids,
    albedo) are known: :func:`reduce_faces` or :func:`refine` to exactly `budget`, moved
    `offset` metres behind the surface, welded per object."""
    _check_footprints(footprints)
    if len(tri) > budget:
        tri, ids, albedo = reduce_faces(scene, tri, ids, albedo, lights, budget, footprints,
                                        progress=progress)
    if len(tri) < budget:
        tri, ids, albedo = refine(tri, ids, albedo, budget, lights, energy_power, variation,
                                  progress=progress)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    tri = tri - offset * nrm[:, None, :]
    verts, faces = weld(tri, ids)
    return VLM(verts, faces, albedo, ids).validate("generated VLM", len(scene.names))


def render_references(scene, views, spp: int = 256, seed: int = 0, progress=None,
                      render=None):
    """Reference indirect images of `views` with `render` (default
    :func:`vlmfit.render_reference`; same arguments): `(images, stderrs)`, lists of
    `(H, W, 3)`. View `k` uses seed `seed + k`."""
    render = vlmfit.render_reference if render is None else render
    images, errs = [], []
    for k, v in enumerate(views):
        r = render(scene, v.camera, v.lights, spp=spp, seed=seed + k)
        images.append(np.asarray(r.indirect, np.float32))
        errs.append(np.asarray(r.stderr, np.float32))
        if progress is not None:
            progress(k + 1, len(views))
    return images, errs


@dataclasses.dataclass
class GenerateResult:
    """`start` and fitted `vlm`, the `fit` result, held-out rows for both (if held-out
    views were given) and timings in seconds."""

    start: VLM
    vlm: VLM
    fit: object
    heldout_start: list
    heldout_fit: list
    times: dict


def default_problem(scene, start, train_views, targets, positions="free",
                    pixels_per_view=256, priors=None, relative=False, seed=0,
                    model=DEFAULT_MODEL):
    """The problem :func:`generate` fits (also used by the experiments); `model`: the
    :class:`vlmfit.ShadingModel` (default: the shadowed one)."""
    param = Parameterisation(start, positions=positions)
    tv = [TrainingView(v.camera, v.lights, t) for v, t in zip(train_views, targets)]
    return FitProblem(scene, param, tv, priors=priors or Priors(),
                      pixels_per_view=pixels_per_view, relative=relative, seed=seed,
                      model=model)


def generate(scene, train_views, budget: int, targets=None, heldout_views=(),
             heldout_refs=None, spp: int = 256, solver: str = "bfgs", max_steps: int = 100,
             positions: str = "free", pixels_per_view: int = 256, priors=None,
             colors_linear: bool = True, callback=None, offset: float = 0.01,
             energy_power: float = 0.0, seed: int = 0, model=DEFAULT_MODEL,
             **fit_kwargs) -> GenerateResult:
    """Generate and fit a VLM of `budget` faces (see the module docstring).

    `targets`: training reference images (rendered with `spp` if `None`);
    `heldout_refs`: reference images for `heldout_views` (rendered if `None`)."""
    times = {}
    t0 = time.perf_counter()
    if targets is None:
        targets, _ = render_references(scene, train_views, spp=spp, seed=seed)
    if heldout_views and heldout_refs is None:
        heldout_refs, _ = render_references(scene, heldout_views, spp=spp, seed=seed + 1000)
    times["references_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    start = generate_vlm(scene, train_views, budget, offset=offset, energy_power=energy_power)
    prob = default_problem(scene, start, train_views, targets, positions, pixels_per_view,
                           priors, seed=seed, model=model)
    res = fit(prob, solver=solver, max_steps=max_steps, callback=callback,
              colors_linear=colors_linear, **fit_kwargs)
    times["fit_s"] = time.perf_counter() - t0
    hs, hf = [], []
    if heldout_views:
        hs, _ = evaluate_vlm(scene, start, heldout_views, heldout_refs, model=model)
        hf, _ = evaluate_vlm(scene, res.vlm, heldout_views, heldout_refs, model=model)
    return GenerateResult(start, res.vlm, res, hs, hf, times)
