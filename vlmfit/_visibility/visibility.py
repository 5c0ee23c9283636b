"""Shadow rays: real-light visibility for receivers and for VLM faces.

A VLM face sits slightly *behind* the real surface it stands for (seed 3.4), so a
shadow ray from its centroid would hit that very surface. :func:`vlm_light_visibility`
therefore shoots from the corresponding real surface point: it casts a ray from the
centroid (or from each quadrature sample, :mod:`vlmfit._visibility.face_samples`) along the face
normal and, if it meets a scene face of the same object id within `max_offset`, starts
the shadow ray there (lifted by `eps`).

:func:`vlm_occlusion` is the optional *indirect shadow* term (not in the seed, whose
VLM light passes through walls): the fraction of a face's surface points that a
receiver sees, which phase 2 multiplies into the form factor. It casts N x T x S rays;
:func:`vlm_occlusion_pairs` casts them only for given pairs (a grid's candidate lists:
N x K x S), which is what scales to real scenes.

For faces metres across (a 2,000-face VLM of a level), one ray or a fixed lattice per face
is a coarse estimate of how much of the face a receiver sees; both functions take
`orders (T,)`, a lattice order per face (samples that grow with the face,
:meth:`vlmfit.ShadingModel.occlusion_orders`), and `weighting="form_factor"`, which
weights each sample by its point-to-point form-factor kernel `cos_r cos_e / r^2` as seen
from the receiver (the part of a face near the receiver, and above its horizon, is the
part that carries its light).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._scene.lights import DirectionalLight
from vlmfit._shading.render_memory import face_slice, phase1_face_blocks, samples_per_face
from vlmfit._visibility.face_samples import (
    SHADOW_EPS,
    ragged_samples,
    ragged_surface_points,
    surface_points,
)
from vlmfit._visibility.occlusion_pairs import (
    PAIRS_PER_BLOCK,
    columns,
    pair_form_factors,
    split_pairs,
)

WEIGHTINGS = ("uniform", "form_factor")


def shadow_ray_visibility(caster, origins, lights, eps: float = SHADOW_EPS, dtype=np.float64):
    """`(N, L)` float32 in {0, 1}: is light `l` unoccluded from `origins (N, 3)`?

    One occlusion ray per origin and light, stopped `eps` short of a positional light
    (directional lights: unbounded). `dtype` is the precision of the ray set-up (the
    reference renderer uses float32 for speed; embree itself is float32)."""
    origins = np.asarray(origins, dtype)
    out = np.ones((len(origins), len(lights)), np.float32)
    for k, light in enumerate(lights):
        if isinstance(light, DirectionalLight):
            d = np.broadcast_to(-np.asarray(light.direction, dtype), origins.shape)
            tmax = np.full(len(origins), 1e30, dtype)
        else:
            d = np.asarray(light.position, dtype)[None] - origins
            dist = np.linalg.norm(d, axis=1)
            d = d / np.maximum(dist, 1e-30)[:, None]
            tmax = np.maximum(dist - eps, 0.0)
        out[:, k] = ~caster.occluded(origins, d, tmax)
    return out


def light_visibility(scene, points, normals, lights, eps: float = SHADOW_EPS):
    """`(N, L)` float32 in {0, 1}: is light `l` visible from receiver `n`?

    `points (N, 3)` and `normals (N, 3)` (facing the side being shaded): each shadow
    ray starts `eps` metres off the surface."""
    p = np.asarray(points, np.float64) + eps * np.asarray(normals, np.float64)
    return shadow_ray_visibility(scene.ray_caster, p, lights, eps)


def vlm_surface_points(scene, vlm, max_offset: float = 0.05, eps: float = SHADOW_EPS):
    """Where each VLM face's shadow rays start: `(T, 3)` float64.

    The real surface point in front of the face's centroid (a scene face of the same
    object id, hit within `max_offset` metres along the face normal) lifted by `eps`;
    the centroid lifted by `eps` where no such surface is found. (Order 1 of
    :func:`vlmfit._visibility.face_samples.surface_points`.)"""
    return surface_points(scene, vlm, 1, max_offset, eps)[:, 0]


def vlm_light_visibility(scene, vlm, lights, max_offset: float = 0.05,
                         eps: float = SHADOW_EPS, quadrature: int = 1, orders=None,
                         face_block: int | None = None):
    """Real-light visibility of VLM faces, from the real surface points in front of them.

    `quadrature = 1`: `(T, L)` float32 in {0, 1}, does light `l` reach face `t` (at its
    centroid)? `quadrature = m > 1`: `(T, m^2, L)`, one shadow ray per lattice sample
    of the face (:mod:`vlmfit._visibility.face_samples`). Feed either to
    :func:`vlmfit.vlm_radiance` as `visibility` (with the same `quadrature`).
    `orders (T,)`: a lattice order per face instead: `(S_total, L)`, one row per sample
    of :func:`vlmfit._visibility.face_samples.ragged_samples` (give `vlm_radiance` the same
    `orders`).

    The faces are cast `face_block` at a time (default: as many as the render budget's
    ray batch holds, :func:`vlmfit._shading.render_memory.phase1_face_blocks`), so only the
    result grows with the VLM."""
    t_all = vlm.num_faces
    orders = None if orders is None else np.asarray(orders)
    if face_block is None:
        face_block = phase1_face_blocks(t_all, samples_per_face(quadrature, orders),
                                        lights=len(lights))
    if t_all > face_block:
        parts = [vlm_light_visibility(scene, face_slice(vlm, a, min(a + face_block, t_all)),
                                      lights, max_offset, eps, quadrature,
                                      None if orders is None
                                      else orders[a:min(a + face_block, t_all)],
                                      face_block=t_all)
                 for a in range(0, t_all, face_block)]
        return np.concatenate(parts)
    if orders is not None:
        starts = ragged_surface_points(scene, vlm, orders, max_offset, eps)
        return shadow_ray_visibility(scene.ray_caster, starts, lights, eps)
    starts = surface_points(scene, vlm, quadrature, max_offset, eps)
    t, s = starts.shape[:2]
    vis = shadow_ray_visibility(scene.ray_caster, starts.reshape(-1, 3), lights, eps)
    vis = vis.reshape(t, s, len(lights))
    return vis[:, 0] if quadrature == 1 else vis


def vlm_occlusion(scene, vlm, points, normals, quadrature: int = 1,
                  max_offset: float = 0.05, eps: float = SHADOW_EPS,
                  ray_budget: int = 1 << 22, progress=None, orders=None,
                  weighting: str = "uniform", slack: float = 0.0,
                  keep: float | None = None, importance=None,
                  coarse: int | None = None, face_range: tuple[int, int] | None = None,
                  samples=None) -> np.ndarray:
    """Indirect shadows: `(N, T)` float32 in `[0, 1]`, the fraction of face `t`'s
    `quadrature^2` surface points (:func:`vlmfit._visibility.face_samples.surface_points`) that
    receiver `n` sees unoccluded.

    One ray per (receiver, face sample) from `points + eps * normals` towards the sample,
    stopped `eps` short of it. A receiver behind a face's plane gets 1 without a ray (the
    form factor that shading multiplies in is zero there). `points, normals (N, 3)`;
    memory is bounded by `ray_budget` rays at a time. `progress(done, total)`: an
    optional callback in receivers, after each batch of about `ray_budget` rays.

    `orders (T,)` ints (a lattice order per face, e.g.
    :meth:`vlmfit.ShadingModel.occlusion_orders`; `quadrature` is then ignored) and/or
    `weighting="form_factor"` (each sample weighted by `cos_r cos_e / r^2`, see the module
    docstring), `slack` (metres), `keep`, `importance`, `coarse`: the estimator of
    :func:`vlm_occlusion_pairs` over every face.

    `face_range = (a, b)`: faces `a:b` only, `(N, b - a)` (not with `keep`, which ranks a
    receiver's pairs over all its faces); `samples`: the faces' sample points from
    :func:`occlusion_samples` with the same arguments, to cast blocks of receivers and
    faces (what :func:`vlmfit.render_view` does) without recomputing them."""
    t_all = vlm.num_faces
    a, b = (0, t_all) if face_range is None else (int(face_range[0]), int(face_range[1]))
    if not 0 <= a <= b <= t_all:
        raise VlmfitError(f"vlm_occlusion: face_range must be 0 <= a <= b <= {t_all}, "
                          f"got {face_range!r}")
    if orders is not None or weighting != "uniform" or slack or keep is not None or coarse:
        if keep is not None and (a, b) != (0, t_all):
            raise VlmfitError("vlm_occlusion: occlusion keep ranks each receiver's pairs "
                              "over all faces; it takes no face_range")
        faces = np.broadcast_to(np.arange(a, b), (len(np.asarray(points)), b - a))
        return vlm_occlusion_pairs(scene, vlm, points, normals, faces, quadrature, max_offset,
                                   eps, ray_budget, progress, orders, weighting, slack, keep,
                                   importance, coarse, samples=samples)
    p = np.asarray(points, np.float64) + eps * np.asarray(normals, np.float64)
    q = (surface_points(scene, vlm, quadrature, max_offset, eps) if samples is None
         else samples.uniform)  # (T, S, 3)
    q = q[a:b]
    t_faces, s = q.shape[:2]
    n_faces = np.asarray(vlm.normals, np.float64)[a:b]
    out = np.ones((p.shape[0], t_faces), np.float32)
    if p.shape[0] == 0 or t_faces == 0:
        return out
    qf = q.reshape(-1, 3)
    nf = np.repeat(n_faces, s, axis=0)
    rows = max(1, ray_budget // qf.shape[0])
    for base in range(0, p.shape[0], rows):
        pc = p[base:base + rows]
        d = qf[None, :, :] - pc[:, None, :]  # (c, T*S, 3)
        front = np.einsum("csk,sk->cs", d, nf) < 0  # receiver on the emitting side
        o = np.broadcast_to(pc[:, None, :], d.shape)[front]
        dd = d[front]
        dist = np.linalg.norm(dd, axis=1)
        vis = np.ones(front.shape, np.float32)
        if dd.shape[0]:
            occ = scene.ray_caster.occluded(o, dd / np.maximum(dist, 1e-30)[:, None],
                                            np.maximum(dist - eps, 0.0))
            vis[front] = ~occ
        out[base:base + rows] = vis.reshape(pc.shape[0], t_faces, s).mean(axis=2)
        if progress is not None:
            progress(min(base + rows, p.shape[0]), p.shape[0])
    return out


def vlm_occlusion_pairs(scene, vlm, points, normals, faces, quadrature: int = 1,
                        max_offset: float = 0.05, eps: float = SHADOW_EPS,
                        ray_budget: int = 1 << 22, progress=None, orders=None,
                        weighting: str = "uniform", slack: float = 0.0,
                        keep: float | None = None, importance=None,
                        coarse: int | None = None, samples=None) -> np.ndarray:
    """Indirect shadows for chosen pairs only: `(N, K)` float32 in `[0, 1]`, the fraction
    of face `faces[n, k]`'s `quadrature^2` surface points that receiver `n` sees.

    `faces (N, K)` int: VLM face indices per receiver, e.g. a grid's candidate lists
    (`grid.query(points)`); entries outside `[0, T)` (the grid's sentinel `T`) get 0
    without a ray. Rays as :func:`vlm_occlusion` (N x K x S of them, not N x T x S); a
    receiver behind a face's plane gets 1 without a ray. `progress(done, total)`: an
    optional callback in receivers, after each batch of about `ray_budget` rays.

    `orders (T,)`: a lattice order per face instead of `quadrature` (then pair `(n, k)`
    casts `orders[faces[n, k]]^2` rays); `weighting`: `"uniform"` (every sample counts
    the same) or `"form_factor"` (sample `s` counts `max(0, cos_r) max(0, cos_e) / r^2`
    from the receiver; a pair whose samples all weigh 0 gets 1, its form factor being 0);
    `slack` (metres, >= 0): each ray stops that much short of its sample, so geometry
    within `slack` of a face (the real surface that a simplified face cuts through or
    floats in front of) does not shadow it.

    `keep` in `(0, 1]` (`None`: every pair gets the full estimator): only each
    receiver's pairs of largest unoccluded form factor, until they sum to `keep` of its
    total, get the estimator above; its other pairs with a form factor > 0 get one
    uniform ray to the face's centroid sample (stopped `slack` short), and pairs of form
    factor 0 get 1 without a ray (:mod:`vlmfit._visibility.occlusion_pairs`). `importance (T,)` >= 0
    (with `keep`; e.g. the faces' phase-1 radiance summed over channels, what
    :func:`vlmfit.render_view` passes): pairs are ranked by `F * importance[face]`
    instead of `F` alone, and pairs of weight 0 (a dark face) get 1 without a ray.

    `coarse = c` (an integer >= 2, or `None`): a pair of at least `2c` samples first casts
    every `c`-th of them; only if those disagree (some seen, some not) does it cast the
    others, which otherwise take the value they agree on.

    `samples`: the faces' sample points from :func:`occlusion_samples` with the same
    arguments (computed here if `None`)."""
    p = np.asarray(points, np.float64) + eps * np.asarray(normals, np.float64)
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[0] != p.shape[0]:
        raise VlmfitError(f"vlm_occlusion_pairs: faces must be (N, K) with N = {p.shape[0]} "
                          f"receivers, got shape {faces.shape}")
    if weighting not in WEIGHTINGS:
        raise VlmfitError(f"occlusion weighting must be one of {', '.join(WEIGHTINGS)}, "
                          f"got {weighting!r}")
    if not (np.isfinite(slack) and slack >= 0):
        raise VlmfitError(f"occlusion slack must be a finite number of metres >= 0, got "
                          f"{slack!r}")
    if keep is not None and not (isinstance(keep, (int, float)) and 0 < keep <= 1):
        raise VlmfitError(f"occlusion keep must be a fraction in (0, 1], got {keep!r}")
    if coarse is not None and not (isinstance(coarse, (int, np.integer))
                                   and not isinstance(coarse, bool) and coarse >= 2):
        raise VlmfitError(f"occlusion coarse must be None or an integer >= 2, got {coarse!r}")
    if keep is not None:
        if orders is None:
            orders = np.full(vlm.num_faces, quadrature, np.int64)
        if importance is not None:
            importance = np.asarray(importance, np.float64)
            if importance.shape != (vlm.num_faces,) or not np.all(importance >= 0):
                raise VlmfitError(f"occlusion importance must be {vlm.num_faces} finite "
                                  f"numbers >= 0, got shape {importance.shape}")
        return _kept_pairs(scene, vlm, np.asarray(points, np.float64), p,
                           np.asarray(normals, np.float64), faces,
                           np.asarray(orders, np.int64), weighting == "form_factor",
                           max_offset, eps, eps + float(slack), float(keep), ray_budget,
                           progress, importance, coarse,
                           None if samples is None else (samples.full, samples.tail))
    if orders is not None or weighting != "uniform" or slack or coarse:
        if orders is None:
            orders = np.full(vlm.num_faces, quadrature, np.int64)
        return _ragged_pairs(scene, vlm, p, np.asarray(normals, np.float64), faces,
                             np.asarray(orders, np.int64), weighting == "form_factor",
                             max_offset, eps, eps + float(slack), ray_budget, progress,
                             None if samples is None else samples.full, coarse=coarse)
    q = (surface_points(scene, vlm, quadrature, max_offset, eps) if samples is None
         else samples.uniform)  # (T, S, 3)
    t_faces, s = q.shape[:2]
    n_faces = np.asarray(vlm.normals, np.float64)
    valid = (faces >= 0) & (faces < t_faces)
    out = np.where(valid, 1.0, 0.0).astype(np.float32)
    if p.shape[0] == 0 or t_faces == 0 or faces.shape[1] == 0:
        return out
    k = faces.shape[1]
    rows = max(1, ray_budget // (k * s))
    for base in range(0, p.shape[0], rows):
        f = faces[base:base + rows]
        ok = valid[base:base + rows]
        fs = np.where(ok, f, 0)
        pc = p[base:base + rows]
        qq = q[fs]  # (c, K, S, 3)
        d = qq - pc[:, None, None, :]
        front = (np.einsum("cksj,ckj->cks", d, n_faces[fs]) < 0) & ok[:, :, None]
        vis = np.ones(front.shape, np.float32)
        if front.any():
            o = np.broadcast_to(pc[:, None, None, :], d.shape)[front]
            dd = d[front]
            dist = np.linalg.norm(dd, axis=1)
            occ = scene.ray_caster.occluded(o, dd / np.maximum(dist, 1e-30)[:, None],
                                            np.maximum(dist - eps, 0.0))
            vis[front] = ~occ
        out[base:base + rows] = np.where(ok, vis.mean(axis=2), 0.0)
        if progress is not None:
            progress(min(base + rows, p.shape[0]), p.shape[0])
    return out


@dataclasses.dataclass(frozen=True)
class OcclusionSamples:
    """The indirect-shadow targets of a VLM's faces, computed once for many calls:
    `uniform (T, S, 3)` (a lattice of order `quadrature` on every face), or `full` (the
    per-face `orders`' samples) and, with `keep`, `tail` (one per face), each as
    `(q (S_total, 3), count (T,), first (T,))`."""

    uniform: np.ndarray | None = None
    full: tuple | None = None
    tail: tuple | None = None


def occlusion_samples(scene, vlm, quadrature: int = 1, max_offset: float = 0.05,
                      eps: float = SHADOW_EPS, orders=None, weighting: str = "uniform",
                      slack: float = 0.0, keep: float | None = None,
                      coarse: int | None = None) -> OcclusionSamples:
    """The sample points (on the real surfaces) that :func:`vlm_occlusion` and
    :func:`vlm_occlusion_pairs` with these arguments cast their rays to, for their
    `samples` argument."""
    ragged = orders is not None or weighting != "uniform" or slack or coarse
    if keep is None and not ragged:
        return OcclusionSamples(uniform=surface_points(scene, vlm, quadrature, max_offset, eps))
    if orders is None:
        orders = np.full(vlm.num_faces, quadrature, np.int64)
    orders = np.asarray(orders, np.int64)
    _check_orders(vlm, orders)
    full = _face_samples(scene, vlm, orders, max_offset, eps)
    tail = (_face_samples(scene, vlm, np.ones(vlm.num_faces, np.int64), max_offset, eps)
            if keep is not None else None)
    return OcclusionSamples(full=full, tail=tail)


def _check_orders(vlm, orders):
    if orders.shape != (vlm.num_faces,) or np.any(orders < 1):
        raise VlmfitError(f"occlusion orders must be {vlm.num_faces} integers >= 1, got "
                          f"shape {orders.shape}")


def _face_samples(scene, vlm, orders, max_offset, eps):
    """`(q (S_total, 3), count (T,), first (T,))`: every face's occlusion samples (their
    real surface points), contiguous per face, and where each face's run starts."""
    face_of, _ = ragged_samples(orders)  # samples contiguous per face, in face order
    q = ragged_surface_points(scene, vlm, orders, max_offset, eps)
    count = np.bincount(face_of, minlength=vlm.num_faces)
    first = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    return q, count, first


def _ragged_pairs(scene, vlm, p, rn, faces, orders, weighted, max_offset, eps, stop,
                  ray_budget, progress, samples=None, coarse=None):
    """:func:`vlm_occlusion_pairs` with a lattice order per face (`orders (T,)`) and
    optional form-factor weights; `p (N, 3)` are the lifted receivers, `rn (N, 3)` their
    normals; rays stop `stop` metres short of their samples. `samples`: the faces'
    :func:`_face_samples` for these orders, if already computed; `coarse`: see
    :func:`vlm_occlusion_pairs`."""
    t_faces = vlm.num_faces
    _check_orders(vlm, orders)
    valid = (faces >= 0) & (faces < t_faces)
    out = np.where(valid, 1.0, 0.0).astype(np.float32)
    if p.shape[0] == 0 or t_faces == 0 or faces.shape[1] == 0:
        return out
    q, count, first = samples or _face_samples(scene, vlm, orders, max_offset, eps)
    n_faces = np.asarray(vlm.normals, np.float64)
    fs = np.where(valid, faces, 0)
    per_row = np.where(valid, count[fs], 0).sum(1)  # rays per receiver (at most)
    base = 0
    while base < p.shape[0]:
        # rows until about ray_budget rays
        end = max(base + 1, int(np.searchsorted(np.cumsum(per_row[base:]), ray_budget)) + base)
        end = min(end, p.shape[0])
        _ragged_rows(scene, p, rn, fs, valid, count, first, q, n_faces, weighted, stop,
                     base, end, out, coarse)
        base = end
        if progress is not None:
            progress(base, p.shape[0])
    return out


def _kept_pairs(scene, vlm, raw, p, rn, faces, orders, weighted, max_offset, eps, stop,
                keep, ray_budget, progress, importance=None, coarse=None, samples=None):
    """:func:`vlm_occlusion_pairs` with `keep` (see there): blocks of receivers, each's
    pairs ranked by form factor, times `importance (T,)` of the face if given
    (:func:`vlmfit._visibility.occlusion_pairs.split_pairs`); the full pairs through
    :func:`_ragged_pairs` with `orders`, the tail with one ray each."""
    t_faces = vlm.num_faces
    _check_orders(vlm, orders)
    valid = (faces >= 0) & (faces < t_faces)
    out = np.where(valid, 1.0, 0.0).astype(np.float32)
    n, k = faces.shape
    if n == 0 or t_faces == 0 or k == 0:
        return out
    ones = np.ones(t_faces, np.int64)
    full_s, tail_s = samples or (_face_samples(scene, vlm, orders, max_offset, eps),
                                 _face_samples(scene, vlm, ones, max_offset, eps))
    tri = np.asarray(vlm.triangles)
    rows = max(1, PAIRS_PER_BLOCK // k)
    for a in range(0, n, rows):
        b = min(a + rows, n)
        f = faces[a:b]
        ff = pair_form_factors(raw[a:b], rn[a:b], tri, f, rows)
        if importance is not None:
            ff = ff * np.where((f >= 0) & (f < t_faces), importance[np.clip(f, 0, t_faces - 1)],
                               0.0)
        order, n_full, n_pos = split_pairs(ff, keep)
        blk = out[a:b]
        for start, stop_col, ords, smp, w, c in ((np.zeros_like(n_full), n_full, orders,
                                                  full_s, weighted, coarse),
                                                 (n_full, n_pos, ones, tail_s, False, None)):
            cols, ok = columns(order, start, stop_col)
            if not ok.any():
                continue
            sel = np.where(ok, np.take_along_axis(f, cols, axis=1), t_faces)
            vals = _ragged_pairs(scene, vlm, p[a:b], rn[a:b], sel, ords, w, max_offset, eps,
                                 stop, ray_budget, None, smp, c)
            r = np.broadcast_to(np.arange(b - a)[:, None], cols.shape)
            blk[r[ok], cols[ok]] = vals[ok]
        if progress is not None:
            progress(b, n)
    return out


def _ragged_rows(scene, p, rn, fs, valid, count, first, q, n_faces, weighted, stop, a, b,
                 out, coarse=None):
    """Fill `out[a:b]` (see :func:`_ragged_pairs`): one ray per sample of each valid pair
    on the face's emitting side (a sample the receiver is behind counts as seen, as in
    :func:`vlm_occlusion`); with `weighted`, only the samples of weight > 0 (the others
    count for nothing either way). `coarse = c`: a pair of at least `2c` samples casts
    every `c`-th first and the others only if those disagree (else it takes the value
    the first ones agree on)."""
    f = fs[a:b]
    row = np.broadcast_to(np.arange(a, b)[:, None], f.shape)
    pair = np.flatnonzero(valid[a:b].ravel())
    pr, pf = row.ravel()[pair], f.ravel()[pair]  # (P,) valid pairs
    reps = count[pf]
    total = int(reps.sum())
    if total == 0:
        return
    ray_pair = np.repeat(np.arange(len(pf)), reps)
    within = np.arange(total) - np.repeat(np.cumsum(reps) - reps, reps)  # place in pair
    samp = first[pf][ray_pair] + within
    num = np.zeros(len(pf))
    den = np.zeros(len(pf))

    def trace(idx):
        """Cast rays `idx` (into `ray_pair`); add their weights to `num`, `den`; return
        `(cast, seen)` of those rays."""
        rp = ray_pair[idx]
        o = p[pr[rp]]
        d = q[samp[idx]] - o
        dn = np.einsum("sj,sj->s", d, n_faces[pf[rp]])
        dist = np.sqrt(np.einsum("sj,sj->s", d, d))
        if weighted:
            dr = np.einsum("sj,sj->s", d, rn[pr[rp]])
            # cos_r cos_e / r^2 = (d.n_r) (-d.n_e) / r^4
            w = np.maximum(dr, 0.0) * np.maximum(-dn, 0.0) / np.maximum(dist, 1e-6) ** 4
            cast = w > 0
        else:
            w = np.ones(len(idx))
            cast = dn < 0
        seen = np.ones(len(idx), bool)
        if cast.any():
            dc = dist[cast]
            seen[cast] = ~scene.ray_caster.occluded(o[cast], d[cast]
                                                    / np.maximum(dc, 1e-30)[:, None],
                                                    np.maximum(dc - stop, 0.0))
        num[:] += np.bincount(rp, w * seen, minlength=len(pf))
        den[:] += np.bincount(rp, w, minlength=len(pf))
        return rp, cast, seen

    if coarse:
        big = reps >= 2 * coarse
        rp, cast, seen = trace(np.flatnonzero(~big[ray_pair] | (within % coarse == 0)))
        n_cast = np.bincount(rp[cast], minlength=len(pf))
        n_occ = np.bincount(rp[cast], ~seen[cast], minlength=len(pf))
        mixed = big & (((n_occ > 0) & (n_occ < n_cast)) | (n_cast == 0))
        trace(np.flatnonzero(mixed[ray_pair] & (within % coarse != 0)))
        agreed = big & ~mixed
    else:
        trace(np.arange(total))
        agreed = np.zeros(len(pf), bool)
    frac = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)
    if coarse:
        frac = np.where(agreed, (n_occ == 0).astype(np.float64), frac)
    blk = out[a:b].reshape(-1)
    blk[pair] = frac.astype(np.float32)
    out[a:b] = blk.reshape(f.shape)
