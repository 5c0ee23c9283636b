"""One-bounce diffuse reference renderer (Monte Carlo, embree ray casting).

The image holds exactly the light that reached a receiver after *one* diffuse bounce off
a scene surface, with full visibility: what a VLM should reproduce. For each G-buffer
sample `x` (pixel centres by default, as the VLM model; `supersample=k` for `k x k`
jittered samples per pixel) with albedo `rho(x)` and camera-facing normal `n`:

    L_ind(x) = rho(x) / pi * integral L_hit(w) cos(w, n) dw
             ~ rho(x) * mean_i L_hit(w_i)            (w_i cosine-distributed: pdf cancels)

    L_hit = rho(y) / pi * E(y)                       (y = closest hit of the ray x -> w_i)

where `E(y)` is the real lights' irradiance at `y` with shadow rays
(:func:`vlmfit.internal.lights_irradiance` with visibility from the hit point lifted by `eps`).
Rays that escape contribute nothing.

**Back faces.** Scene triangles are one-sided diffuse reflectors, as in Mitsuba's
`diffuse` BSDF: a hemisphere ray that hits the *back* of a triangle stops there (it is
occluded) and brings back no light. The receivers themselves use the G-buffer's
camera-facing normal, as :func:`vlmfit.render_view` does; the scenes are oriented with
their fronts visible, so this only matters for bad geometry.

**Samples.** Directions per G-buffer sample come from rank-1 (Fibonacci-type) lattices
`(i / m, frac(i * g))`, `g` the golden ratio's fractional part, each with a random
toroidal shift (Cranley-Patterson rotation: every point is uniform, so the
estimator is unbiased, and the set is low-discrepancy); `sampler="random"` draws
independent uniforms instead. The uniforms are mapped by `r = sqrt(u1)`, `phi = 2 pi u2`
to the cosine-weighted hemisphere. All random numbers are a counter-based hash of
`(seed, G-buffer sample, sample index)`, so a result does not depend on the batch size or
the number of threads.

**Error estimate.** `stderr` is the per-pixel standard error of `indirect`. For the
lattice it comes from `replicates` (default 4) independently shifted lattices per
G-buffer sample (randomised QMC: the spread of the replicates' means; the i.i.d. formula
would overstate the lattice's error about thirtyfold in the Cornell box at 4,096 spp).
It has `replicates - 1` degrees of freedom per pixel: noisy pixel by pixel, unbiased
over an image. For `"random"` it is the usual sample-variance estimate.

Rays are cast in batches of about `batch_rays` hemisphere rays through embree, batches
spread over `threads` worker threads (embree and numpy release the GIL).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._scene.lights import lights_irradiance
from vlmfit._shading.shading import shade_direct
from vlmfit._visibility.gbuffer import GBuffer, render_gbuffer
from vlmfit._visibility.visibility import SHADOW_EPS, light_visibility, shadow_ray_visibility

SAMPLERS = ("lattice", "random")
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GAMMA = np.uint64(0x9E3779B97F4A7C15)


@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceResult:
    """A one-bounce reference rendering.

    **Fields:**

    - `indirect`: `(H, W, 3)` float32 one-bounce diffuse radiance, W/m^2/sr.
    - `direct`: `(H, W, 3)` float32 direct radiance from the real lights (shadowed).
    - `gbuffer`: the :class:`GBuffer` the receivers came from.
    - `stderr`: `(H, W, 3)` float32 standard error of `indirect` per pixel (NaN where
      fewer than 2 samples per G-buffer sample were taken).
    - `spp`: hemisphere samples per pixel actually taken (a multiple of the G-buffer's
      samples per pixel).
    - `rays`: rays cast in all (hemisphere + shadow rays of the bounce, not the G-buffer's
      or the direct image's).
    - `seconds`: wall time of the Monte Carlo part.
    """

    indirect: np.ndarray
    direct: np.ndarray
    gbuffer: GBuffer
    stderr: np.ndarray
    spp: int
    rays: int
    seconds: float

    @property
    def combined(self) -> np.ndarray:
        """`direct + indirect`, `(H, W, 3)`."""
        return self.direct + self.indirect

    @property
    def rays_per_second(self) -> float:
        return self.rays / max(self.seconds, 1e-12)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(30))
    x = x * _M1
    x = x ^ (x >> np.uint64(27))
    x = x * _M2
    return x ^ (x >> np.uint64(31))


def _uniform(key: np.ndarray) -> np.ndarray:
    """Uniform float64 in [0, 1) from uint64 keys (53 random bits)."""
    return (_mix(key) >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def _keys(seed: int, sample: np.ndarray, index: np.ndarray, dim: int) -> np.ndarray:
    """Counter-based keys for `(seed, G-buffer sample, sample index, dimension)`."""
    with np.errstate(over="ignore"):
        k = _mix(np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * _GAMMA + np.uint64(dim + 1))
        k = _mix(k ^ (sample.astype(np.uint64) * _GAMMA))
        return k ^ (index.astype(np.uint64) * _M2)


def hemisphere_uniforms(seed: int, samples: np.ndarray, n: int, sampler: str = "lattice",
                        replicates: int = 1):
    """`(u1, u2)`, each `(len(samples), n)` float in [0, 1): the 2-D points of the
    hemisphere directions of G-buffer samples `samples (B,)` (int), `n` per sample.

    `"lattice"`: `replicates` independently shifted lattices of `n // replicates` points
    each (`n` a multiple of `replicates`), sample `i` in replicate `i // (n // replicates)`.
    `"random"`: independent uniforms."""
    samples = np.asarray(samples, np.int64)
    i = np.arange(n, dtype=np.int64)
    with np.errstate(over="ignore"):
        if sampler == "lattice":
            if n % replicates:
                raise VlmfitError(f"n = {n} is not a multiple of replicates = {replicates}")
            m = n // replicates
            rep, j = i // m, i % m
            reps = np.arange(replicates, dtype=np.int64)[None, :]
            s1 = _uniform(_keys(seed, samples[:, None], reps, 0)).astype(np.float32)[:, rep]
            s2 = _uniform(_keys(seed, samples[:, None], reps, 1)).astype(np.float32)[:, rep]
            u1 = s1 + (j / m).astype(np.float32)[None, :]
            u1 -= np.floor(u1)
            u2 = s2 + np.mod(j * _GOLDEN, 1.0).astype(np.float32)[None, :]
            u2 -= np.floor(u2)
            # float32 rounding may give exactly 1.0: keep [0, 1)
            np.minimum(u1, np.float32(1.0 - 2.0**-24), out=u1)
            np.minimum(u2, np.float32(1.0 - 2.0**-24), out=u2)
        elif sampler == "random":
            s = samples[:, None]
            u1 = _uniform(_keys(seed, s, i[None, :], 2))
            u2 = _uniform(_keys(seed, s, i[None, :], 3))
        else:
            raise VlmfitError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    return u1, u2


def cosine_directions(normals: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Cosine-weighted directions about unit `normals (B, 3)` from uniforms `(B, n)`:
    `(B, n, 3)` float32 unit vectors (the orthonormal basis of Duff et al. 2017)."""
    nz = np.asarray(normals, np.float32)
    x, y, z = nz[:, 0:1], nz[:, 1:2], nz[:, 2:3]
    sign = np.where(z >= 0, np.float32(1), np.float32(-1))
    a = -1.0 / (sign + z)
    b = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], -1)  # (B, 1, 3)
    bt = np.stack([b, sign + y * y * a, -y], -1)
    u1 = u1.astype(np.float32)
    r = np.sqrt(u1)
    phi = (2.0 * np.pi * u2).astype(np.float32)
    lx = (r * np.cos(phi))[..., None]
    ly = (r * np.sin(phi))[..., None]
    lz = np.sqrt(np.maximum(np.float32(0), 1.0 - u1))[..., None]
    return t * lx + bt * ly + nz[:, None, :] * lz


def _shadow_visibility(caster, points, normals, lights, eps):
    """`(N, L)` float32 visibility from `points` lifted by `eps` along `normals`."""
    return shadow_ray_visibility(caster, points + eps * normals, lights, eps, np.float32)


_IRRADIANCE_CHUNK = 1 << 17  # hit points per irradiance call (fixed: compiles once)
_irradiance_jit = jax.jit(lights_irradiance)


class _Bounce:
    """The per-batch work: hemisphere rays, closest hits, shadow rays, hit radiance."""

    def __init__(self, scene, lights, n, seed, sampler, eps, pad_to, replicates):
        self.replicates = replicates
        self.scene = scene
        self.caster = scene.ray_caster
        self.lights = tuple(lights)
        self.n = n
        self.seed = seed
        self.sampler = sampler
        self.eps = eps
        self.pad_to = pad_to
        self.normals = scene.normals.astype(np.float32)
        self.albedo = scene.albedo.astype(np.float32)

    def irradiance(self, p, nrm, vis):
        """:func:`lights_irradiance` in fixed-size padded chunks (one compilation per
        process and kind of light set)."""
        m = len(p)
        if m == 0 or not self.lights:
            return np.zeros((m, 3), np.float32)
        size = self.pad_to
        out = np.empty((m, 3), np.float32)
        for s in range(0, m, size):
            e = min(s + size, m)
            pad = size - (e - s)
            args = [np.pad(a[s:e], ((0, pad), (0, 0))) for a in (p, nrm, vis)]
            out[s:e] = np.asarray(_irradiance_jit(self.lights, *args))[: e - s]
        return out

    def __call__(self, samples, points, normals):
        """Per G-buffer sample, of the per-ray term `L_hit` (before the receiver's
        albedo): the sum over its `n` rays `(B, 3)`, the sum of squares `(B, 3)`, the sums
        per replicate `(B, R, 3)`; and the number of rays cast."""
        b = len(samples)
        u1, u2 = hemisphere_uniforms(self.seed, samples, self.n, self.sampler,
                                     self.replicates)
        d = cosine_directions(normals, u1, u2).reshape(-1, 3)
        o = np.repeat((points + self.eps * normals).astype(np.float32), self.n, axis=0)
        t, prim = self.caster.intersect(o, d)
        hit = prim >= 0
        safe = np.maximum(prim, 0)
        hn = self.normals[safe]
        front = hit & (np.einsum("ij,ij->i", hn, d) < 0.0)
        idx = np.flatnonzero(front)
        hp = o[idx] + t[idx, None] * d[idx]
        hn = hn[idx]
        vis = _shadow_visibility(self.caster, hp, hn, self.lights, self.eps)
        e = self.irradiance(hp, hn, vis)
        radiance = self.albedo[safe[idx]] * e / np.float32(np.pi)
        rays = len(o) + len(idx) * len(self.lights)
        # sums over the rays of each (G-buffer sample, replicate); missed rays add 0
        groups = b * self.replicates
        group = idx // (self.n // self.replicates)
        rep = np.stack([np.bincount(group, radiance[:, c], groups) for c in range(3)], -1)
        rep = rep.reshape(b, self.replicates, 3)
        sq = None
        if self.replicates == 1:  # the i.i.d. estimate (conservative for a lattice)
            owner = idx // self.n
            sq = np.stack([np.bincount(owner, np.square(radiance[:, c], dtype=np.float64), b)
                           for c in range(3)], -1)
        return rep.sum(1), sq, rep, rays


def render_reference(scene, camera, lights=None, spp: int = 256, seed: int = 0,
                     progress=None, supersample: int = 1, sampler: str = "lattice",
                     replicates: int = 4, gbuffer: GBuffer | None = None,
                     batch_rays: int = 1 << 21, threads: int | None = None,
                     eps: float = SHADOW_EPS) -> ReferenceResult:
    """Render the one-bounce diffuse reference of a view (see the module docstring).

    **Arguments:**

    - `scene`: the :class:`Scene` (receivers, reflectors and occluders).
    - `camera`: the view's :class:`Camera`.
    - `lights`: real lights (default: the scene's).
    - `spp`: hemisphere samples per pixel, at least 1. They are split over the pixel's
      `k * k` G-buffer samples and, for the lattice, into `replicates` shifted lattices,
      so `spp` is rounded up to a multiple of `k * k * replicates` (see `result.spp`).
    - `seed`: seed of the directions (and of the G-buffer jitter).
    - `progress`: optional callback `progress(done, total)` in hemisphere rays, called
      from the calling thread after each batch.
    - `supersample`: `k` for `k x k` jittered G-buffer samples per pixel (1 = centres).
    - `sampler`: `"lattice"` (shifted rank-1 lattices, default) or `"random"`.
    - `replicates`: independently shifted lattices per G-buffer sample (lattice only; at
      most the samples per G-buffer sample); their spread gives `stderr` (with 1, the
      i.i.d. formula, which overstates a lattice's error).
    - `gbuffer`: reuse a G-buffer from :func:`render_gbuffer` (then `supersample` is
      ignored).
    - `batch_rays`: hemisphere rays per embree call (memory: about 150 bytes each,
      per thread).
    - `threads`: worker threads (default: the CPUs this process may use).
    - `eps`: metres to lift ray origins off surfaces.

    **Returns:** a :class:`ReferenceResult`.
    """
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp < 1:
        raise VlmfitError(f"spp must be an integer of at least 1, got {spp!r}")
    if sampler not in SAMPLERS:
        raise VlmfitError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    if int(replicates) < 1:
        raise VlmfitError(f"replicates must be at least 1, got {replicates!r}")
    lights = tuple(scene.lights if lights is None else lights)
    gb = render_gbuffer(scene, camera, supersample, seed=seed) if gbuffer is None else gbuffer
    n = -(-int(spp) // gb.spp)
    reps = min(int(replicates), n) if sampler == "lattice" else 1
    n = -(-n // reps) * reps
    cov = np.flatnonzero(gb.coverage)
    pts = gb.position[cov].astype(np.float32)
    nrm = gb.normal[cov].astype(np.float32)
    per_batch = max(1, int(batch_rays) // n)
    threads = threads or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                          else os.cpu_count() or 1)
    bounce = _Bounce(scene, lights, n, int(seed), sampler, float(eps),
                     pad_to=_IRRADIANCE_CHUNK, replicates=reps)
    total = len(cov) * n
    starts = list(range(0, len(cov), per_batch))

    def work(s):
        e = min(s + per_batch, len(cov))
        return bounce(cov[s:e], pts[s:e], nrm[s:e])

    t0 = time.perf_counter()
    sums = np.zeros((len(cov), 3))
    sqs = np.zeros((len(cov), 3))
    rep_sums = np.zeros((len(cov), reps, 3))
    rays = 0
    done = 0
    if progress is not None:
        progress(0, total)
    with ThreadPoolExecutor(max(1, int(threads))) as pool:
        for s, (sm, sq, rs, r) in zip(starts, pool.map(work, starts)):
            e = s + len(sm)
            sums[s:e], rep_sums[s:e] = sm, rs
            if sq is not None:
                sqs[s:e] = sq
            rays += r
            done += len(sm) * n
            if progress is not None:
                progress(done, total)
    seconds = time.perf_counter() - t0

    alb = gb.albedo[cov].astype(np.float64)
    mean = sums / n
    ind = alb * mean
    if sampler == "lattice" and reps > 1:
        # randomised QMC: the spread of the independent replicates' means
        rep_mean = rep_sums / (n // reps)
        var = ((rep_mean - mean[:, None]) ** 2).sum(1) / (reps * (reps - 1))
    elif n > 1:
        var = np.maximum(sqs / n - mean * mean, 0.0) / (n - 1)
    else:
        var = np.full_like(ind, np.nan)
    m = len(gb.coverage)
    ind_full = np.zeros((m, 3))
    var_full = np.zeros((m, 3))
    ind_full[cov] = ind
    var_full[cov] = alb * alb * var
    indirect = gb.resolve(ind_full)
    # variance of the pixel mean over its G-buffer samples (uncovered ones are constant 0)
    stderr = np.sqrt(var_full.reshape(gb.height, gb.width, gb.spp, 3).sum(2)) / gb.spp

    if lights and len(cov):
        vis = light_visibility(scene, pts, nrm, lights, eps)
        d = np.asarray(shade_direct(jnp.asarray(pts), jnp.asarray(nrm),
                                    jnp.asarray(gb.albedo[cov]), lights, vis))
    else:
        d = np.zeros((len(cov), 3), np.float32)
    direct = gb.resolve(gb.scatter(d))
    return ReferenceResult(indirect.astype(np.float32), direct.astype(np.float32), gb,
                           stderr.astype(np.float32), n * gb.spp, int(rays), seconds)
