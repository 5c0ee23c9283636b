"""What the real-scene studies share: per-face shadowed irradiance tables, the paired
hemisphere gather reference (`gather`, the same rays for every row), the VLM's indirect
light sampled by its occlusion rays or dense (`sampled_indirect`, `dense_indirect`),
strided G-buffers and the relative-L2 metrics, and a training reference saved by `vlmfit
generate` (`saved_target`) or rendered once and cached (`cached_references`)."""

from __future__ import annotations

import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

EXACT_SPACING = 0.2  # metres between phase-1 samples of the "exact" face means
MAX_ORDER = 64  # the largest per-face lattice order


def log(msg):
    """A progress line on stderr (the tables go to stdout)."""
    print(msg, file=sys.stderr, flush=True)


class FaceSamples:
    """Shadowed irradiance `e (S, 3)` at the per-face lattices of order `orders (T,)`
    (`face (S,)`, `bary (S, 3)`), on the real surface lifted by the shadow epsilon."""

    def __init__(self, scene, lights, orders):
        from vlmfit.internal import SHADOW_EPS, ragged_samples, shadow_ray_visibility

        self.face, self.bary = ragged_samples(orders)
        tri = scene.triangles.astype(np.float64)
        pts = np.einsum("sv,svk->sk", self.bary, tri[self.face])
        nrm = scene.normals[self.face].astype(np.float64)
        vis = shadow_ray_visibility(scene.ray_caster, pts + SHADOW_EPS * nrm, lights)
        self.e = irradiance(lights, pts, nrm, vis).astype(np.float64)


class Phase1Table:
    """Per-(sub-)face mean irradiance of a scene's faces: face `t` is split into the
    `sub[t]^2` cells of its order-`sub[t]` lattice; each cell's irradiance is the mean of
    the samples of `samples` (a :class:`FaceSamples`) inside it (the face's mean where a
    cell holds none)."""

    def __init__(self, samples, sub):
        from vlmfit.internal import lattice_cell

        self.sub = np.asarray(sub, np.int64)
        face, bary, e = samples.face, samples.bary, samples.e
        t = len(self.sub)
        self.offset = np.concatenate([[0], np.cumsum(self.sub ** 2)[:-1]])
        cell = self.offset[face] + lattice_cell(bary[:, 0], bary[:, 1], self.sub[face])
        size = int((self.sub ** 2).sum())
        cnt = np.bincount(cell, minlength=size)
        tot = np.stack([np.bincount(cell, e[:, c], size) for c in range(3)], 1)
        fcnt = np.bincount(face, minlength=t)
        fmean = np.stack([np.bincount(face, e[:, c], t) for c in range(3)], 1) \
            / np.maximum(fcnt, 1)[:, None]
        owner = np.repeat(np.arange(t), self.sub ** 2)
        self.e = np.where(cnt[:, None] > 0, tot / np.maximum(cnt, 1)[:, None], fmean[owner])
        self.samples = len(face)

    def lookup(self, faces, u, v):
        from vlmfit.internal import lattice_cell

        m = self.sub[faces]
        cell = np.where(m > 1, lattice_cell(u, v, m), 0)
        return self.e[self.offset[faces] + cell]


def irradiance(lights, pts, nrm, vis, chunk=1 << 17):
    """`(P, 3)` float32: the irradiance of `lights` at points `pts (P, 3)` with normals
    `nrm (P, 3)` and visibility `vis (P, L)`, in chunks of `chunk` points."""
    import vlmfit

    out = np.empty((len(pts), 3), np.float32)
    for s in range(0, len(pts), chunk):
        e = min(s + chunk, len(pts))
        out[s:e] = np.asarray(vlmfit.internal.lights_irradiance(lights, pts[s:e].astype(np.float32),
                                                       nrm[s:e].astype(np.float32),
                                                       vis[s:e]))
    return out


def barycentric(tri, p):
    """`(u, v)` of points `p (H, 3)` in triangles `tri (H, 3, 3)` (point = u a + v b +
    (1 - u - v) c, as the lattice)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e0, e1, d = a - c, b - c, p - c
    d00 = np.einsum("ij,ij->i", e0, e0)
    d01 = np.einsum("ij,ij->i", e0, e1)
    d11 = np.einsum("ij,ij->i", e1, e1)
    d20 = np.einsum("ij,ij->i", d, e0)
    d21 = np.einsum("ij,ij->i", d, e1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-30, den, 1.0)
    return (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den


def gather(scene, gb, lights, tables, rows, spp, seed=7, batch_rays=1 << 20, threads=2):
    """Paired hemisphere gathering: `{row: (H, W, 3)}` and the reference's noise.

    `rows`: `{name: (table name or "ref", exclusion by id, face mask or None)}`."""
    from tqdm import tqdm

    from vlmfit.internal import (
        SHADOW_EPS,
        cosine_directions,
        hemisphere_uniforms,
        shadow_ray_visibility,
    )

    reps = 4
    n = -(-spp // reps) * reps
    cov = np.flatnonzero(gb.coverage)
    pts = gb.position[cov].astype(np.float64)
    nrm = gb.normal[cov].astype(np.float64)
    rid = gb.ids[cov]
    tri = scene.triangles.astype(np.float64)
    snrm = scene.normals.astype(np.float64)
    alb = scene.albedo.astype(np.float64)
    per_batch = max(1, batch_rays // n)
    starts = list(range(0, len(cov), per_batch))

    def work(s):
        e = min(s + per_batch, len(cov))
        b = e - s
        u1, u2 = hemisphere_uniforms(seed, cov[s:e], n, "lattice", reps)
        d = cosine_directions(nrm[s:e], u1, u2).reshape(-1, 3).astype(np.float64)
        o = np.repeat(pts[s:e] + SHADOW_EPS * nrm[s:e], n, axis=0)
        t, prim = scene.ray_caster.intersect(o, d)
        safe = np.maximum(prim, 0)
        front = (prim >= 0) & (np.einsum("ij,ij->i", snrm[safe], d) < 0)
        idx = np.flatnonzero(front)
        f = prim[idx]
        hp = o[idx] + t[idx, None] * d[idx]
        owner = idx // n
        u, v = barycentric(tri[f], hp)
        vals = {}
        for name, (table, by_id, mask) in rows.items():
            if table == "ref":
                vis = shadow_ray_visibility(scene.ray_caster, hp + SHADOW_EPS * snrm[f],
                                            lights)
                rad = irradiance(lights, hp, snrm[f], vis).astype(np.float64)
            else:
                rad = tables[table].lookup(f, u, v)
            rad = alb[f] * rad / math.pi
            keep = np.ones(len(f), bool)
            if by_id:
                keep &= scene.ids[f] != rid[s:e][owner]
            if mask is not None:
                keep &= mask[f]
            rad = rad * keep[:, None]
            if table == "ref":  # per replicate, for the noise estimate
                group = owner * reps + (idx % n) // (n // reps)
                vals[name + "/rep"] = np.stack(
                    [np.bincount(group, rad[:, c], b * reps) for c in range(3)], 1
                ).reshape(b, reps, 3)
            vals[name] = np.stack([np.bincount(owner, rad[:, c], b) for c in range(3)], 1)
        return s, e, vals

    sums = {}
    with ThreadPoolExecutor(threads) as pool, tqdm(total=len(cov), desc="gather",
                                                   unit="px", file=sys.stderr) as bar:
        for s, e, vals in pool.map(work, starts):
            for k, x in vals.items():
                if k not in sums:
                    sums[k] = np.zeros((len(cov),) + x.shape[1:])
                sums[k][s:e] = x
            bar.update(e - s)
    ralb = gb.albedo[cov].astype(np.float64)
    out = {}
    for name in rows:
        full = np.zeros((len(gb.coverage), 3))
        full[cov] = ralb * sums[name] / n
        out[name] = gb.resolve(full).astype(np.float64)
    noise = {}
    for name in rows:
        if name + "/rep" in sums:
            rep_mean = sums[name + "/rep"] / (n // reps)
            mean = sums[name][:, None] / n
            var = ((rep_mean - mean) ** 2).sum(1) / (reps * (reps - 1)) * ralb ** 2
            noise[name] = float(np.sqrt(var.sum()) / max(np.linalg.norm(out[name]), 1e-30))
    return out, noise, n


def strided(gb, stride):
    """The G-buffer of every `stride`-th pixel (rows and columns), as a smaller view."""
    import dataclasses

    h, w = gb.height, gb.width
    r = np.arange(stride // 2, h, stride)
    c = np.arange(stride // 2, w, stride)
    pix = (r[:, None] * w + c[None, :]).reshape(-1)
    take = (pix[:, None] * gb.spp + np.arange(gb.spp)[None, :]).reshape(-1)
    return dataclasses.replace(gb, position=gb.position[take], normal=gb.normal[take],
                               albedo=gb.albedo[take], ids=gb.ids[take],
                               coverage=gb.coverage[take], prim=gb.prim[take],
                               height=len(r), width=len(c)), (slice(stride // 2, None, stride),
                                                              slice(stride // 2, None, stride))


def occlusion_chunks(scene, vlm, p, n, quadrature=1, rows=16):
    """:func:`vlmfit.vlm_occlusion` in receiver chunks, with progress."""
    from tqdm import tqdm

    from vlmfit import vlm_occlusion

    out = np.empty((len(p), vlm.num_faces), np.float32)
    for s in tqdm(range(0, len(p), rows), desc=f"occlusion ({vlm.num_faces} faces)",
                  file=sys.stderr, unit="chunk"):
        out[s:s + rows] = vlm_occlusion(scene, vlm, p[s:s + rows], n[s:s + rows], quadrature)
    return out


def sampled_indirect(scene, vlm, radiance, gb, top=0, tail=2048, seed=0, chunk=64):
    """Phase 2 of the project's model with indirect shadows (`shade_indirect` with
    `vlm_occlusion`, no id exclusion) on every covered sample of `gb`, with occlusion
    rays for a subset of pairs: `(H, W, 3)` float64 and the number of rays.

    Per receiver, the `top` faces of largest unoccluded contribution `F L` (luminance)
    get their exact visibility ray; the other faces' shadowed sum is estimated from
    `tail` stratified samples drawn in proportion to `F L` (unbiased: each sample stands
    for `sum(F L) / tail` of the rest, so a face with a share `> 1 / tail` gets about
    `tail * share` rays). With `top >= T` it is the dense model exactly."""
    import jax
    from tqdm import tqdm

    from vlmfit import form_factor, vlm_occlusion_pairs

    p, n, a, _ = gb.covered()
    rad = np.asarray(radiance, np.float64)
    lum = rad.sum(1)
    tri = vlm.triangles
    t_faces = vlm.num_faces
    k = min(top, t_faces)
    s_tail = tail if t_faces > k else 0
    ff = jax.jit(form_factor)
    picks = np.zeros((len(p), k + s_tail), np.int64)
    weight = np.zeros((len(p), k + s_tail, 3))
    rng = np.random.default_rng(seed)
    for s in tqdm(range(0, len(p), chunk), desc=f"form factors ({t_faces} faces)",
                  unit="chunk", file=sys.stderr):
        e = min(s + chunk, len(p))
        pc = np.zeros((chunk, 3), np.float32)
        nc = np.zeros((chunk, 3), np.float32)
        nc[:, 1] = 1.0
        pc[:e - s], nc[:e - s] = p[s:e], n[s:e]
        f = np.asarray(ff(pc, nc, tri))[:e - s]  # (c, T) float32
        w = f * lum[None].astype(np.float32)
        if k:
            idx = np.argpartition(-w, k - 1, axis=1)[:, :k] if k < t_faces else \
                np.broadcast_to(np.arange(t_faces), (e - s, t_faces))
            picks[s:e, :k] = idx
            weight[s:e, :k] = np.take_along_axis(f, idx, 1)[..., None] * rad[idx]
            np.put_along_axis(w, idx, 0.0, 1)
        if not s_tail:
            continue
        cdf = np.cumsum(w, axis=1, dtype=np.float64)
        total = cdf[:, -1]
        u = (rng.random((e - s, s_tail)) + np.arange(s_tail)) / s_tail * total[:, None]
        for r in range(e - s):
            if total[r] <= 0:
                continue
            j = np.minimum(np.searchsorted(cdf[r], u[r]), t_faces - 1)
            picks[s + r, k:] = j
            weight[s + r, k:] = total[r] / s_tail * rad[j] / np.maximum(lum[j], 1e-30)[:, None]
    bar = tqdm(total=len(p), desc="occlusion rays", unit="px", file=sys.stderr)

    def progress(done, total):
        bar.update(done - bar.n)

    occ = vlm_occlusion_pairs(scene, vlm, p, n, picks, progress=progress)
    bar.close()
    ind = a * (weight * occ[..., None]).sum(1)
    return gb.resolve(gb.scatter(ind)).astype(np.float64), int(picks.size)


def dense_indirect(scene, vlm, radiance, gb):
    """The same model with every pair's ray (`vlm_occlusion`): `(H, W, 3)` float64."""
    from vlmfit import shade_indirect
    from vlmfit.internal import no_shared_id

    p, n, a, ids = gb.covered()
    occ = occlusion_chunks(scene, vlm, p, n)
    v = np.asarray(shade_indirect(p, n, a, np.full_like(ids, no_shared_id(vlm.ids)), vlm,
                                  radiance, occlusion=occ))
    return gb.resolve(gb.scatter(v)).astype(np.float64)


def metrics(img, ref):
    err = float(np.linalg.norm(img - ref) / max(np.linalg.norm(ref), 1e-30))
    return err, float(img.sum() / max(ref.sum(), 1e-30))


def saved_target(targets_root, key, k):
    """Training view `k`'s reference saved under `targets_root/KEY_large/target_K.exr`
    (a `vlmfit generate` output folder), or `None`."""
    import vlmfit

    if not targets_root:
        return None
    path = os.path.join(targets_root, f"{key}_large", f"target_{k}.exr")
    return vlmfit.read_image(path) if os.path.isfile(path) else None


def cached_references(scene, views, spp, seed, path):
    """`(images, stderrs)` of `views` at `spp` (view k: seed `seed + k`), cached at
    `path`."""
    import optim
    import vlmfit

    if os.path.exists(path):
        z = np.load(path)
        return list(z["images"]), list(z["errs"])
    t0 = time.perf_counter()
    im, er = optim.render_references(scene, views, spp=spp, seed=seed)
    with vlmfit.internal.atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, images=np.stack(im), errs=np.stack(er))
    noise = [float(np.linalg.norm(e) / np.linalg.norm(t)) for t, e in zip(im, er)]
    print(f"references {os.path.basename(path)}: {time.perf_counter() - t0:.1f} s, "
          f"relative noise {np.round(noise, 4).tolist()}", file=sys.stderr, flush=True)
    return im, er
