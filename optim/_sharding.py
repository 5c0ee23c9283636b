"""A fit over a device mesh: receivers sharded, VLM parameters replicated.

:class:`ShardedProblem` wraps a :class:`FitProblem` and offers the interface
:func:`optim.fit` uses (`args`, `residuals`, `loss`, `refresh`, `tick`, `color_design`,
`param`), so the fit loop runs unchanged. Each view's sample rows are padded to a
multiple of the mesh's `D` shards and split into `D` equal blocks; device `d` holds
block `d` of every view, so inside `jax.shard_map` a shard is a small problem with the
same views (segments of `ceil(n_k / D)` rows each). Padding rows copy the view's first
receiver and have weight 0: their residuals are exactly 0 and their gradients finite.

The per-shard data loss is reduced by `psum` over :data:`vlmfit.internal.RECEIVER_AXIS`; the
priors (functions of the replicated parameters) are added once outside. Opaque custom
calls (the form factor's C++ derivative kernel) therefore run inside every shard.

Several processes (:func:`vlmfit.initialize_distributed`): each process does only its
share of the host work (:func:`sharded_fit_problem`). It ray-casts its band of every
view's G-buffer rows (:func:`vlmfit.internal.shared_gbuffer`; the bands are all-gathered, so
every process picks the same pixels), the indirect shadow rays (`vlm_occlusion`,
`receivers x faces x samples`, the bulk) of its own rows of the sharded arrays only,
and the phase-1 shadow rays of its share of the VLM faces
(:func:`vlmfit.internal.shared_light_visibility`, all-gathered: every shard needs every face's
radiance). :func:`shared_references` path-traces each process's band of the
references' rows. Parameters, losses and the fitted VLM are the same on all processes.
"""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

import vlmfit
from vlmfit import VlmfitError
from vlmfit.internal import RECEIVER_AXIS

from ._generate import render_references
from ._model import Receivers
from ._problem import FitProblem, ProblemData

_ROW = PartitionSpec(RECEIVER_AXIS)
_ALL = PartitionSpec()


def sharded_fit_problem(scene, param, views, mesh=None, **kwargs) -> ShardedProblem:
    """A :class:`ShardedProblem` built from :class:`FitProblem`'s arguments (`kwargs`),
    each process casting its share of the G-buffer rows and of the phase-1 rays and the
    indirect shadow rays of its own rows (a collective: every process calls it alike).
    `mesh`: default :func:`vlmfit.receiver_mesh` (all devices of all processes)."""
    gbuffers = [vlmfit.internal.shared_gbuffer(scene, v.camera) for v in views]
    return ShardedProblem(FitProblem(scene, param, views, defer_fixed_inputs=True,
                                     gbuffers=gbuffers, **kwargs), mesh)


def shared_references(scene, views, spp: int = 256, seed: int = 0, progress=None):
    """:func:`optim.render_references` (same arguments and result on every process) with
    each process path-tracing its band of every view's rows
    (:func:`vlmfit.internal.shared_reference`; a collective)."""
    return render_references(scene, views, spp=spp, seed=seed, progress=progress,
                             render=vlmfit.internal.shared_reference)


class ShardedProblem:
    """:class:`FitProblem` residuals with the receivers split over a device mesh.

    **Arguments:**

    - `problem`: the :class:`FitProblem` (every process builds the same one).
    - `mesh`: a 1-D mesh with axis :data:`vlmfit.internal.RECEIVER_AXIS`
      (:func:`vlmfit.receiver_mesh`; default: all devices).

    Attributes not defined here (`scene`, `param`, `priors`, `segments`, ...) are the
    wrapped problem's. Loss and gradient equal the wrapped problem's (same sums, in
    another order); the residual vector holds the same values plus zeros for padding,
    in the sharded row order (:meth:`original_order` maps rows back).
    """

    def __init__(self, problem: FitProblem, mesh=None):
        self.problem = problem
        self.mesh = vlmfit.receiver_mesh() if mesh is None else mesh
        if RECEIVER_AXIS not in self.mesh.shape or len(self.mesh.shape) != 1:
            raise VlmfitError(f"a sharded fit needs a 1-D mesh with axis {RECEIVER_AXIS!r}, "
                              f"got {dict(self.mesh.shape)}")
        d = vlmfit.internal.mesh_size(self.mesh)
        counts = [b - a for a, b in problem.segments]
        self.block = tuple(-(-n // d) for n in counts)  # rows per shard and view
        per_shard = sum(self.block)
        self.num_rows = d * per_shard
        source = np.empty(self.num_rows, np.int64)  # global row -> problem row
        valid = np.zeros(self.num_rows, bool)
        row = 0
        for dev in range(d):
            for (a, _), n, c in zip(problem.segments, counts, self.block):
                j = dev * c + np.arange(c)
                source[row:row + c] = np.where(j < n, a + j, a)
                valid[row:row + c] = j < n
                row += c
        self.source, self.valid = source, valid
        self.shard_segments = tuple(
            (int(s), int(s + c)) for s, c in zip(np.cumsum((0,) + self.block[:-1]), self.block))
        self.rows = vlmfit.internal.process_rows(self.num_rows, self.mesh)
        lo, hi = self.rows
        self.local = self._rows_problem(source[lo:hi], valid[lo:hi])
        # the problem a shard sees inside shard_map: the same views, the shard's rows
        self._shard_view = copy.copy(problem)
        self._shard_view.segments = self.shard_segments
        self.refresh(problem.param.init(), force=True)

    def __getattr__(self, name):
        if name == "problem":  # not set yet (copy / unpickle)
            raise AttributeError(name)
        return getattr(self.problem, name)

    def _rows_problem(self, rows, valid):
        """A shallow copy of the problem holding `rows` of its data (weight 0 where not
        `valid`): the process's share, whose refresh casts shadow rays for those rows."""
        p = copy.copy(self.problem)
        p.__dict__.pop("_fit_jit_cache", None)
        p.light_visibility = vlmfit.internal.shared_light_visibility
        d = self.problem.data
        take = lambda x: jnp.asarray(np.asarray(x)[rows])  # noqa: E731
        sw = np.asarray(d.sqrt_weight)[rows] * valid[:, None]
        p.data = ProblemData(jax.tree_util.tree_map(take, d.receivers), take(d.target),
                             jnp.asarray(sw, jnp.float32), d.lights)
        return p

    # -- fixed inputs -------------------------------------------------------------------
    def refresh(self, params, force: bool = False) -> bool:
        """:meth:`FitProblem.refresh` with this process's rows; returns whether the fixed
        inputs changed."""
        changed = self.local.refresh(params, force)
        if changed or not hasattr(self, "_args"):
            self._build_args()
        return changed

    def tick(self, params) -> bool:
        """:meth:`FitProblem.tick` with this process's rows."""
        changed = self.local.tick(params)
        if changed:
            self._build_args()
        return changed

    def _build_args(self):
        loc = self.local
        rows = lambda x: vlmfit.internal.global_rows(np.asarray(x), self.num_rows, self.mesh)  # noqa: E731
        d = loc.data
        rec = jax.tree_util.tree_map(rows, d.receivers)
        data = ProblemData(rec, rows(d.target), rows(d.sqrt_weight), d.lights)
        occ = None if loc.occlusion is None else rows(loc.occlusion)
        self._args = (data, loc.visibility, loc.grid, occ)

    @property
    def visibility(self):
        return self.local.visibility

    @property
    def occlusion(self):
        """This process's rows of the indirect-shadow factors."""
        return self.local.occlusion

    @property
    def grid(self):
        return self.local.grid

    @property
    def args(self):
        """`(data, visibility, grid, occlusion)`: data rows and occlusion as row-sharded
        global arrays, the rest replicated."""
        return self._args

    # -- residuals ----------------------------------------------------------------------
    def _sharded(self, per_shard, out_spec):
        """`fn(params, args)` that runs `per_shard(params, shard_args)` on every shard."""

        def body(params, points, normals, albedo, ids, target, sw, lights, vis, grid, occ):
            data = ProblemData(Receivers(points, normals, albedo, ids), target, sw, lights)
            return per_shard(params, (data, vis, grid, occ))

        def fn(params, args):
            data, vis, grid, occ = args
            r = data.receivers
            specs = (_ALL, _ROW, _ROW, _ROW, _ROW, _ROW, _ROW, _ALL, _ALL, _ALL,
                     _ROW if occ is not None else _ALL)
            sharded = vlmfit.internal.shard_map(body, mesh=self.mesh, in_specs=specs,
                                                out_specs=out_spec)
            return sharded(
                params, r.points, r.normals, r.albedo, r.ids, data.target, data.sqrt_weight,
                data.lights, vis, grid, occ)

        return fn

    def images(self, params, args):
        """VLM indirect light `(num_rows, 3)` in the sharded row order (padding rows
        included; :meth:`original_order` gives the problem's rows)."""
        return self._sharded(self._shard_view.images, _ROW)(params, args)

    def data_residuals(self, params, args):
        """`(num_rows * 3,)` weighted data residuals (zeros at padding rows)."""
        return self._sharded(self._shard_view.data_residuals, _ROW)(params, args)

    def prior_residuals(self, params):
        return self.problem.prior_residuals(params)

    def residuals(self, params, args):
        """Data residuals (sharded row order), then the priors."""
        return jnp.concatenate([self.data_residuals(params, args),
                                self.prior_residuals(params)])

    def _data_loss(self, params, args):
        def per_shard(params, shard_args):
            r = self._shard_view.data_residuals(params, shard_args)
            return jax.lax.psum(0.5 * jnp.sum(r * r), RECEIVER_AXIS)

        return self._sharded(per_shard, _ALL)(params, args)

    def loss(self, params, args):
        """`0.5 * |residuals|^2`: the shards' data losses summed by `psum`, plus the
        priors."""
        q = self.prior_residuals(params)
        return self._data_loss(params, args) + 0.5 * jnp.sum(q * q)

    def loss_terms(self, params, args):
        """`(data loss, prior loss)`, each `0.5 * |r|^2`."""
        q = self.prior_residuals(params)
        return self._data_loss(params, args), 0.5 * jnp.sum(q * q)

    def original_order(self, rows) -> np.ndarray:
        """Rows `(num_rows, ...)` in the sharded order (a global array is gathered) ->
        `(N, ...)` in the wrapped problem's order (padding dropped)."""
        x = vlmfit.internal.gather_rows(rows)
        out = np.empty((len(np.asarray(self.problem.data.target)),) + x.shape[1:], x.dtype)
        out[self.source[self.valid]] = x[self.valid]
        return out

    # -- colours as a linear problem ----------------------------------------------------
    def color_design(self, params):
        """:meth:`FitProblem.color_design` over all rows (padding rows are zero), each
        process computing its own rows; the same `(A, b)` on every process."""
        loc = copy.copy(self.local)
        shards = (self.rows[1] - self.rows[0]) // sum(self.block)
        loc.segments = tuple((s * sum(self.block) + a, s * sum(self.block) + b)
                             for s in range(shards) for a, b in self.shard_segments)
        loc.data = ProblemData(loc.data.receivers, loc.data.target, loc.data.sqrt_weight,
                               tuple(loc.data.lights) * shards)
        loc.visibility = tuple(loc.visibility) * shards
        a, b = loc.color_design(params)
        if jax.process_count() == 1:
            return a, b
        from jax.experimental import multihost_utils

        return (np.asarray(multihost_utils.process_allgather(a, tiled=True)),
                np.asarray(multihost_utils.process_allgather(b, tiled=True)))


def check_same_everywhere(value: int, what: str) -> None:
    """Raise a one-line :class:`VlmfitError` unless every process passes the same
    integer `value` (e.g. whether its resume checkpoint exists)."""
    if jax.process_count() == 1:
        return
    from jax.experimental import multihost_utils

    seen = np.asarray(multihost_utils.process_allgather(np.asarray([int(value)]))).ravel()
    if np.any(seen != seen[0]):
        raise VlmfitError(f"{what} differs between processes ({seen.tolist()}); put the "
                          "output folder on a file system all hosts share")
