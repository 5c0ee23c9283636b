"""The fitting problem: training views, targets, residuals and priors.

A :class:`FitProblem` holds, per training view (a camera, its real lights, a target
indirect image and an optional weight image), a fixed seeded random subset of the
covered pixels with their G-buffer samples (pixel centres). Its residual vector is

    r = [ sqrt(w) * (I_vlm - target) / S ,  sqrt(prior weights) * prior residuals ]

where `I_vlm` is the VLM's indirect light at the samples (:func:`optim._model.vlm_indirect`,
phase 1 with shadow visibility held fixed), `w` the pixel weight (optionally divided by
`(target + eps)^2`, "relative" weighting, so dark regions count) and `S` normalises the
data term so that `0.5 * |r_data|^2 = 0.5 * (weighted relative L2)^2` at the samples.

Visibility (vlmfit.internal.vlm_light_visibility, `(T, L)` per view) is a fixed input of the
residual (outside the gradient); :meth:`FitProblem.refresh` recomputes it (and rebuilds a
grid, if one is used) when vertices have moved more than `refresh_tolerance` metres.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import vlmfit
from vlmfit import VlmfitError
from vlmfit.internal import no_shared_id

from ._model import RaggedPhase1, Receivers, color_design, face_irradiance, vlm_indirect
from ._params import Parameterisation
from ._priors import (
    Priors,
    area_residuals,
    behind_residuals,
    face_neighbours,
    normal_residuals,
    real_surface_planes,
    ridge_residuals,
    smoothness_residuals,
)


def receiver_ids(model, vlm_ids, ids):
    """The receivers' ids `ids (N,)` for phase 2's id test: as given for exclusion by id,
    one that no VLM face (`vlm_ids`) has for exclusion by visibility."""
    if model.exclusion == "visibility":
        return np.full_like(np.asarray(ids), no_shared_id(vlm_ids))
    return np.asarray(ids)


@dataclasses.dataclass(frozen=True, eq=False)
class TrainingView:
    """A camera, its real lights, the target indirect image `(H, W, 3)` (linear RGB) and
    an optional weight `(H, W)` or `(H, W, 3)` (>= 0; a mask is a 0/1 weight)."""

    camera: vlmfit.Camera
    lights: tuple
    target: np.ndarray
    weight: np.ndarray | None = None
    name: str = ""


class ProblemData(eqx.Module):
    """All views' samples concatenated: `receivers`, `target (N, 3)`, `sqrt_weight (N, 3)`
    (includes the normalisation `1 / S`), `lights` (per view)."""

    receivers: Receivers
    target: jax.Array
    sqrt_weight: jax.Array
    lights: tuple


def check_target(k, view: TrainingView):
    """Validate a view's target and weight; raise one-line :class:`VlmfitError`."""
    t = np.asarray(view.target)
    h, w = view.camera.height, view.camera.width
    label = view.name or f"view {k}"
    if t.ndim != 3 or t.shape[:2] != (h, w) or t.shape[2] != 3:
        raise VlmfitError(f"target of {label}: expected ({h}, {w}, 3), got {t.shape}")
    wt = None if view.weight is None else np.asarray(view.weight, np.float32)
    if wt is not None:
        if wt.ndim == 3 and wt.shape[2] == 1:
            wt = wt[..., 0]
        if wt.shape not in ((h, w), (h, w, 3)):
            raise VlmfitError(f"weight of {label}: expected ({h}, {w}) or ({h}, {w}, 3), "
                              f"got {wt.shape}")
        if not np.all(np.isfinite(wt)) or np.any(wt < 0):
            raise VlmfitError(f"weight of {label}: must be finite and >= 0")
    used = np.ones((h, w), bool) if wt is None else (wt.reshape(h, w, -1).max(-1) > 0)
    bad = ~np.isfinite(t).all(-1) & used
    if bad.any():
        y, x = np.argwhere(bad)[0]
        raise VlmfitError(f"target of {label}: {int(bad.sum())} non-finite pixels "
                          f"(first at row {y}, column {x})")
    return np.where(np.isfinite(t), t, 0.0).astype(np.float32), wt


_color_design = eqx.filter_jit(color_design)


class FitProblem:
    """Residuals of a VLM against target images of several views.

    **Arguments:**

    - `scene`: the :class:`vlmfit.Scene` (G-buffers, shadow rays, real surfaces).
    - `param`: the :class:`Parameterisation` (holds the start VLM).
    - `views`: sequence of :class:`TrainingView`.
    - `priors`: :class:`Priors` weights.
    - `pixels_per_view`: size of the fixed random pixel subset per view (all covered
      pixels if larger).
    - `relative`: divide the pixel weights by `(target + eps * mean target)^2`.
    - `eps`: see `relative`.
    - `exclude_edges`: drop pixels at object edges (pixel-centre G-buffer vs filtered
      targets differ there).
    - `shadows`: shadow rays in phase 1.
    - `model`: the :class:`vlmfit.ShadingModel` (or its name): phase-1 quadrature,
      indirect shadows and the exclusion (by id, or by visibility: no receiver skips a
      face by its id); `None` = the model the start VLM records (`VLM.model`), else the
      seed's. Its shadow rays (phase 1 per face
      sample, receivers to face samples) are fixed inputs, recomputed by :meth:`refresh`,
      and so are a `phase1_spacing` model's per-face phase-1 orders (those of the
      geometry at the last refresh, :class:`optim._model.RaggedPhase1`).
    - `refresh_tolerance`: metres a vertex may move before visibility is recomputed.
    - `grid_builder`: optional `vlm -> Grid` (e.g. `functools.partial(vlmfit.build_grid,
      resolution=..., capacity=..., range=..., bounds=...)`); then phase 2 uses the grid
      (plain autodiff) and the grid is rebuilt in :meth:`refresh` and every
      `grid_every` steps.
    - `seed`: pixel subset seed.
    - `defer_fixed_inputs`: cast no shadow rays in the constructor; the first
      :meth:`refresh` computes them (a sharded fit refreshes a copy holding one
      process's rows, :func:`optim.sharded_fit_problem`).
    - `gbuffers`: the views' pixel-centre G-buffers if already cast (default: cast here).
    """

    # phase-1 shadow rays (a sharded fit splits them over processes)
    light_visibility = staticmethod(vlmfit.internal.vlm_light_visibility)

    def __init__(self, scene, param: Parameterisation, views, priors: Priors = Priors(),
                 pixels_per_view: int = 1024, relative: bool = False, eps: float = 0.05,
                 exclude_edges: bool = True, shadows: bool = True,
                 refresh_tolerance: float = 0.01, grid_builder=None, grid_every: int = 10,
                 seed: int = 0, model=None, defer_fixed_inputs: bool = False,
                 gbuffers=None):
        if not views:
            raise VlmfitError("a fit needs at least one training view")
        self.scene = scene
        self.param = param
        self.priors = priors
        self.shadows = shadows
        self.model = vlmfit.model_of(param.start, model)
        self.refresh_tolerance = float(refresh_tolerance)
        self.grid_builder = grid_builder
        self.grid_every = int(grid_every)
        self.relative = relative
        self.views = list(views)
        rng = np.random.default_rng(seed)
        start = param.start
        start.validate("start VLM", len(scene.names))
        self.gbuffers, self.pixel_index = [], []
        raw = []
        for k, view in enumerate(self.views):
            target, wt = check_target(k, view)
            gb = vlmfit.render_gbuffer(scene, view.camera) if gbuffers is None else gbuffers[k]
            h, w = gb.height, gb.width
            wimg = np.ones((h, w, 3), np.float32) if wt is None else \
                np.broadcast_to(wt.reshape(h, w, -1), (h, w, 3)).astype(np.float32)
            ok = gb.coverage.reshape(h, w) & (wimg.max(-1) > 0)
            if exclude_edges:
                ok &= ~gb.edge_mask()
            idx = np.flatnonzero(ok.ravel())
            if len(idx) == 0:
                raise VlmfitError(f"{view.name or f'view {k}'}: no covered pixel has weight")
            if len(idx) > pixels_per_view:
                idx = np.sort(rng.choice(idx, pixels_per_view, replace=False))
            t = target.reshape(-1, 3)[idx]
            wv = wimg.reshape(-1, 3)[idx]
            if relative:
                wv = wv / (t + eps * max(float(target.mean()), 1e-12)) ** 2
            raw.append((gb, idx, t, wv))
            self.gbuffers.append(gb)
            self.pixel_index.append(idx)
        norm = sum(float(np.sum(wv * t * t)) for _, _, t, wv in raw)
        if not norm > 0:
            raise VlmfitError("the targets are zero where the weights are non-zero")
        self.data_scale = 1.0 / np.sqrt(norm)
        segments, start_row = [], 0
        for gb, idx, _, _ in raw:
            segments.append((start_row, start_row + len(idx)))
            start_row += len(idx)
        self.segments = tuple(segments)
        cat = np.concatenate
        rec = Receivers(jnp.asarray(cat([gb.position[idx] for gb, idx, _, _ in raw])),
                        jnp.asarray(cat([gb.normal[idx] for gb, idx, _, _ in raw])),
                        jnp.asarray(cat([gb.albedo[idx] for gb, idx, _, _ in raw])),
                        jnp.asarray(receiver_ids(self.model, start.ids,
                                                 cat([gb.ids[idx] for gb, idx, _, _ in raw]))))
        self.data = ProblemData(
            rec, jnp.asarray(cat([t for _, _, t, _ in raw])),
            jnp.asarray(cat([np.sqrt(wv) for _, _, _, wv in raw]) * self.data_scale,
                        jnp.float32),
            tuple(tuple(v.lights) for v in self.views))
        # priors' fixed inputs, from the start geometry
        pp, pn, found = real_surface_planes(scene, start)
        self._planes = (jnp.asarray(pp), jnp.asarray(pn), jnp.asarray(found))
        self._start_areas = jnp.asarray(start.areas)
        self._start_normals = jnp.asarray(start.normals)
        self._pairs = jnp.asarray(face_neighbours(np.asarray(start.faces),
                                                  np.asarray(start.ids)))
        # what the colour ridge pulls towards (optim.fit_colors_linear may rescale it)
        self.ridge_anchor = jnp.asarray(start.colors)
        self.num_data = int(self.data.target.size)
        self.steps_since_grid = 0
        if not defer_fixed_inputs:
            self.refresh(param.init(), force=True)

    # -- fixed inputs outside the gradient ------------------------------------------
    def refresh(self, params, force: bool = False) -> bool:
        """Recompute shadow visibility (and rebuild the grid) if a vertex moved more than
        `refresh_tolerance` since the last time, or if `force`. Returns whether it did."""
        verts = np.asarray(self.param.vertices(params))
        if not force:
            moved = float(np.max(np.linalg.norm(verts - self._vis_vertices, axis=1)))
            if moved <= self.refresh_tolerance:
                return False
        vlm = self.param.numpy_vlm(params)
        q = self.model.quadrature
        orders = self.model.phase1_orders(vlm.triangles)
        vis = []
        for v in self.views:
            if orders is not None:
                lit = (self.light_visibility(self.scene, vlm, v.lights, orders=orders)
                       if self.shadows and v.lights else None)
                vis.append(RaggedPhase1.of(orders, lit, len(v.lights)))
            elif self.shadows and v.lights:
                vis.append(jnp.asarray(self.light_visibility(self.scene, vlm, v.lights,
                                                             quadrature=q)))
            else:
                vis.append(None)
        self.visibility = tuple(vis)
        self.occlusion = None
        if self.model.indirect_shadows:
            rec = self.data.receivers
            self.occlusion = jnp.asarray(vlmfit.vlm_occlusion(
                self.scene, vlm, np.asarray(rec.points), np.asarray(rec.normals),
                **self.model.occlusion_kwargs(vlm.triangles)))
        self.grid = None if self.grid_builder is None else self.grid_builder(vlm)
        self.steps_since_grid = 0
        self._vis_vertices = verts
        return True

    def tick(self, params) -> bool:
        """Call once per solver step: refresh on tolerance, or rebuild the grid every
        `grid_every` steps. Returns whether the fixed inputs changed."""
        self.steps_since_grid += 1
        if self.refresh(params):
            return True
        if self.grid_builder is not None and self.steps_since_grid >= self.grid_every:
            self.grid = self.grid_builder(self.param.numpy_vlm(params))
            self.steps_since_grid = 0
            return True
        return False

    @property
    def args(self):
        """The dynamic inputs of :meth:`residuals`: `(data, visibility, grid, occlusion)`."""
        return (self.data, self.visibility, self.grid, self.occlusion)

    # -- residuals ------------------------------------------------------------------------
    def images(self, params, args):
        """VLM indirect light `(N, 3)` at all views' samples (rows by `segments`)."""
        data, vis, grid, occ = args
        vlm = self.param.vlm(params)
        rec = data.receivers
        q = self.model.quadrature
        if grid is None:
            return vlm_indirect(vlm.vertices, vlm.colors, vlm.faces, vlm.ids, rec,
                                data.lights, vis, occ, self.segments, q)
        out = []
        for (a, b), lt, v in zip(self.segments, data.lights, vis):
            rad = (vlm.colors * face_irradiance(vlm.triangles, lt, v) / np.pi
                   if isinstance(v, RaggedPhase1) else vlmfit.vlm_radiance(vlm, lt, v, q))
            out.append(vlmfit.shade_indirect(rec.points[a:b], rec.normals[a:b],
                                             rec.albedo[a:b], rec.ids[a:b], vlm, rad,
                                             grid=grid,
                                             occlusion=None if occ is None else occ[a:b]))
        return jnp.concatenate(out)

    def data_residuals(self, params, args):
        data = args[0]
        return (data.sqrt_weight * (self.images(params, args) - data.target)).ravel()

    def prior_residuals(self, params):
        p = self.priors
        vlm = self.param.vlm(params)
        parts = []
        if self.param.positions != "frozen":
            tri = vlm.triangles
            if p.behind > 0:
                parts.append(np.sqrt(p.behind) * behind_residuals(tri, *self._planes,
                                                                  margin=p.margin).ravel())
            if p.area > 0:
                parts.append(np.sqrt(p.area) * area_residuals(tri, self._start_areas))
            if p.normal > 0:
                parts.append(np.sqrt(p.normal) * normal_residuals(tri, self._start_normals))
        if self.param.colors:
            if p.smooth > 0:
                parts.append(np.sqrt(p.smooth)
                             * smoothness_residuals(vlm.colors, self._pairs).ravel())
            if p.ridge > 0:
                parts.append(np.sqrt(p.ridge)
                             * ridge_residuals(vlm.colors, self.ridge_anchor).ravel())
        if not parts:
            return jnp.zeros((0,), jnp.float32)
        return jnp.concatenate(parts)

    def residuals(self, params, args):
        """The full residual vector (data, then priors)."""
        return jnp.concatenate([self.data_residuals(params, args),
                                self.prior_residuals(params)])

    def loss(self, params, args):
        """`0.5 * |residuals|^2`."""
        r = self.residuals(params, args)
        return 0.5 * jnp.sum(r * r)

    def loss_terms(self, params, args):
        """`(data loss, prior loss)`, each `0.5 * |r|^2`."""
        d = self.data_residuals(params, args)
        q = self.prior_residuals(params)
        return 0.5 * jnp.sum(d * d), 0.5 * jnp.sum(q * q)

    # -- colours as a linear problem ----------------------------------------------------
    def color_design(self, params):
        """For the current geometry and visibility: `A (N, 3, T)` and `b (N, 3)` such that
        the data residuals are `einsum("nct,tc->nc", A, colors) - b`."""
        vlm = self.param.numpy_vlm(params)
        d = self.data
        rows_a = []
        for (a, b), lt, v in zip(self.segments, d.lights, self.visibility):
            rec = jax.tree_util.tree_map(lambda x, a=a, b=b: x[a:b], d.receivers)
            occ = None if self.occlusion is None else self.occlusion[a:b]
            rows_a.append(np.asarray(_color_design(jnp.asarray(vlm.vertices),
                                                   jnp.asarray(vlm.faces),
                                                   jnp.asarray(vlm.ids), rec, lt, v, occ,
                                                   self.model.quadrature)))
        w = np.asarray(d.sqrt_weight)
        return np.concatenate(rows_a) * w[:, :, None], w * np.asarray(d.target)
