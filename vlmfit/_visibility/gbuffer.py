"""G-buffers by ray casting through a pinhole camera.

A :class:`GBuffer` holds `S = spp` samples per pixel in flat arrays of length
`M = H * W * S` (pixel-major, row 0 at the top): world position, shading normal facing
the camera, albedo, object id and coverage. Shade the samples, then
:meth:`GBuffer.resolve` averages them into an `(H, W, C)` image (uncovered samples are
black background).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._scene.camera import Camera


@dataclasses.dataclass(frozen=True, eq=False)
class GBuffer:
    """Per-sample surface attributes of a view.

    **Fields:** `position (M, 3)`, `normal (M, 3)` unit facing the camera, `albedo (M, 3)`,
    `ids (M,)` int32 (-1 where uncovered), `coverage (M,)` bool, `prim (M,)` int32 scene
    face (-1 where uncovered), `height`, `width`, `spp` (samples per pixel)."""

    position: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    ids: np.ndarray
    coverage: np.ndarray
    prim: np.ndarray
    height: int
    width: int
    spp: int = 1

    def resolve(self, values: np.ndarray) -> np.ndarray:
        """Average per-sample `values (M, C)` into an `(H, W, C)` float32 image."""
        v = np.asarray(values, np.float32)
        v = np.where(self.coverage[:, None], v, 0.0)
        return v.reshape(self.height, self.width, self.spp, -1).mean(axis=2)

    @property
    def pixel_coverage(self) -> np.ndarray:
        """`(H, W)` fraction of covered samples per pixel."""
        return self.coverage.reshape(self.height, self.width, self.spp).mean(axis=2)

    def covered(self):
        """`(position, normal, albedo, ids)` of the covered samples only."""
        m = self.coverage
        return self.position[m], self.normal[m], self.albedo[m], self.ids[m]

    def scatter(self, values: np.ndarray) -> np.ndarray:
        """Put values of the covered samples back to `(M, C)` (zeros elsewhere)."""
        values = np.asarray(values, np.float32)
        out = np.zeros((len(self.coverage),) + values.shape[1:], np.float32)
        out[self.coverage] = values
        return out

    def edge_mask(self, radius: int = 1) -> np.ndarray:
        """`(H, W)` bool: pixels within `radius` pixels of an object-id change or of the
        background (where pixel-centre and filtered renderers legitimately differ)."""
        ids = self.ids.reshape(self.height, self.width, self.spp)[:, :, 0]
        edge = np.zeros(ids.shape, bool)
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                sh = np.roll(np.roll(ids, dy, 0), dx, 1)
                edge |= sh != ids
        edge[:radius] = edge[-radius:] = True
        edge[:, :radius] = edge[:, -radius:] = True
        return edge | (ids < 0)


def render_gbuffer(scene, camera: Camera, supersample: int = 1, seed: int = 0,
                   rows: tuple[int, int] | None = None) -> GBuffer:
    """Ray-cast a G-buffer.

    **Arguments:**

    - `scene`: the :class:`Scene`.
    - `camera`: the view's :class:`Camera`.
    - `supersample`: `k` for `k x k` jittered (stratified) samples per pixel; 1 samples
      pixel centres.
    - `seed`: jitter seed.
    - `rows`: `(start, stop)`: cast only these image rows (row 0 at the top); the others
      are left uncovered. Their samples equal the whole G-buffer's (a process's share of
      a view, :func:`vlmfit.internal.shared_gbuffer`).
    """
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) \
            or supersample < 1:
        raise VlmfitError(f"supersample must be a positive integer, got {supersample!r}")
    k = int(supersample)
    h, w = camera.height, camera.width
    y0, y1 = (0, h) if rows is None else (int(rows[0]), int(rows[1]))
    if not 0 <= y0 <= y1 <= h:
        raise VlmfitError(f"rows must lie within 0..{h} in order, got {rows!r}")
    if k == 1:
        o, d = camera.rays()
    else:
        rng = np.random.default_rng(seed)
        sy, sx = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        strata = np.stack([sx.ravel(), sy.ravel()], -1)  # (k*k, 2)
        jitter = (strata[None, None] + rng.random((h, w, k * k, 2))) / k
        os_, ds_ = [], []
        for s in range(k * k):
            o_s, d_s = camera.rays(jitter[:, :, s])
            os_.append(o_s)
            ds_.append(d_s)
        o = np.stack(os_, 1).reshape(-1, 3)
        d = np.stack(ds_, 1).reshape(-1, 3)
    if (y0, y1) == (0, h):
        t, prim = scene.ray_caster.intersect(o, d)
    else:  # samples are pixel-major, so a band of rows is one slice
        a, b = y0 * w * k * k, y1 * w * k * k
        t = np.full(len(o), np.inf, np.float32)
        prim = np.full(len(o), -1, np.int32)
        t[a:b], prim[a:b] = scene.ray_caster.intersect(o[a:b], d[a:b])
    hit = prim >= 0
    safe = np.maximum(prim, 0)
    pos = np.where(hit[:, None], o + np.where(hit, t, 0.0)[:, None] * d, 0.0)
    nrm = scene.normals[safe].astype(np.float64)
    nrm = np.where((np.einsum("ij,ij->i", nrm, d) > 0)[:, None], -nrm, nrm)
    nrm = np.where(hit[:, None], nrm, 0.0)
    alb = np.where(hit[:, None], scene.albedo[safe], 0.0)
    ids = np.where(hit, scene.ids[safe], -1)
    return GBuffer(pos.astype(np.float32), nrm.astype(np.float32), alb.astype(np.float32),
                   ids.astype(np.int32), hit, prim.astype(np.int32), h, w, k * k)
