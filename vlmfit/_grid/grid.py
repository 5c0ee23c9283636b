"""The candidate grid (seed chapter 4): a uniform 3D grid whose cells list the VLM faces
that may light points inside them.

A :class:`Grid` holds `cells (nx*ny*nz, capacity) int32`: cell `(ix, iy, iz)` is row
`(ix * ny + iy) * nz + iz`; each row lists face indices in decreasing priority (see
:mod:`vlmfit._grid.build`), padded with the sentinel `num_faces` (a face that emits
nothing in :func:`vlmfit.shade_indirect`). :meth:`Grid.query` maps points to their
cell's row (points outside the bounds, beyond a tolerance of `BOUNDS_TOL` x the
largest extent, get only sentinels) and is pure JAX, so it runs
inside `jit`. Memory is `cells x capacity x 4` bytes (:attr:`Grid.memory_bytes`).

Static and dynamic parts (seed 4.3): :func:`combine_grids` joins grids built for the
parts of `vlmfit.internal.concat_vlms([static_vlm, dynamic_vlm])`; its query concatenates the
parts' lists with the dynamic indices offset, so only the dynamic grid is rebuilt per
frame.

Accuracy: the candidate test is a heuristic (a face outside a cell's list may still
light it). :func:`grid_energy_loss` measures the share of the dense indirect light that
a grid leaves out at sample points; :func:`suggest_grid` walks `range` and `capacity`
and returns the smallest pair under a tolerance.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._grid import build as gb
from vlmfit._shading.model import no_shared_id

logger = logging.getLogger(__name__)

# Below this many cell x face tests the fast method runs the brute-force kernel: same
# lists, less compilation.
SMALL_PAIRS = 1 << 22

# Points at most this fraction of the grid's largest extent outside its bounds are
# clamped into the edge cells by `Grid.cell_index` (float32 rounding of points on the
# bounds' faces, e.g. the outermost walls of a scene with `bounds=scene.bounds`).
BOUNDS_TOL = 1e-4


class Grid(eqx.Module):
    """A uniform candidate grid over `bounds`.

    **Fields:**

    - `cells`: `(nx*ny*nz, capacity)` int32 face indices, highest priority first,
      `sentinel` in empty slots.
    - `counts`: `(nx*ny*nz,)` int32 number of candidates of each cell before truncation
      to `capacity`.
    - `bounds`: `(2, 3)` float32 min and max corner, metres.
    - `resolution`, `capacity`, `sentinel` (= the VLM's `num_faces`), `range`, `method`:
      static.
    - `num_overflow` (cells with more candidates than `capacity`), `max_count` (worst
      candidate count), `total_candidates` (sum of counts), `build_seconds`: Python
      numbers (pytree leaves, so same-shaped grids share one structure).
    """

    cells: jnp.ndarray
    counts: jnp.ndarray
    bounds: jnp.ndarray
    resolution: tuple = eqx.field(static=True)
    capacity: int = eqx.field(static=True)
    sentinel: int = eqx.field(static=True)
    range: float = eqx.field(static=True, default=2.5)
    method: str = eqx.field(static=True, default="fast")
    # statistics: plain Python numbers, not static, so that grids rebuilt per frame
    # share one pytree structure (no recompilation of jitted code that takes a grid)
    num_overflow: int = 0
    max_count: int = 0
    total_candidates: int = 0
    build_seconds: float = 0.0

    @property
    def num_cells(self) -> int:
        return int(np.prod(self.resolution))

    @property
    def memory_bytes(self) -> int:
        """Size of the cell lists: cells x capacity x 4 bytes."""
        return self.num_cells * int(self.capacity) * 4

    @property
    def cell_size(self):
        return (self.bounds[1] - self.bounds[0]) / jnp.asarray(self.resolution, jnp.float32)

    def cell_index(self, points):
        """`(N,)` int32 row of each point's cell, `-1` outside the bounds (or non-finite).

        Points within `BOUNDS_TOL` x the largest extent outside the bounds (e.g. receivers
        on a scene's outermost walls with `bounds=scene.bounds`, a rounding error out)
        belong to the edge cells."""
        p = jnp.asarray(points, jnp.float32)
        lo, hi = self.bounds[0], self.bounds[1]
        res = jnp.asarray(self.resolution, jnp.int32)
        f = jnp.floor((p - lo) / self.cell_size)
        tol = jnp.float32(BOUNDS_TOL) * jnp.max(hi - lo)
        inside = jnp.all((p >= lo - tol) & (p <= hi + tol), axis=-1)
        ijk = jnp.clip(jnp.where(inside[:, None], f, 0.0).astype(jnp.int32), 0, res - 1)
        lin = (ijk[:, 0] * self.resolution[1] + ijk[:, 1]) * self.resolution[2] + ijk[:, 2]
        return jnp.where(inside, lin, -1)

    def query(self, points):
        """`(N, 3)` points -> `(N, capacity)` int32 candidate face indices (sentinel in
        empty slots; only sentinels for points outside the bounds beyond `BOUNDS_TOL`,
        see :meth:`cell_index`). Pure JAX."""
        lin = self.cell_index(points)
        rows = self.cells[jnp.maximum(lin, 0)]
        return jnp.where((lin >= 0)[:, None], rows, jnp.int32(self.sentinel))

    def truncate(self, capacity: int) -> Grid:
        """The grid a build with a smaller `capacity` gives (lists are priority-sorted)."""
        capacity = int(capacity)
        if capacity > self.capacity:
            raise VlmfitError(f"Grid.truncate: capacity {capacity} exceeds {self.capacity}")
        counts = np.asarray(self.counts)
        return dataclasses.replace(
            self, cells=self.cells[:, :capacity], capacity=capacity,
            num_overflow=int((counts > capacity).sum()))

    def stats(self) -> dict:
        """Overflow statistics and memory as a plain dict."""
        return dict(resolution=tuple(self.resolution), capacity=int(self.capacity),
                    range=float(self.range), method=self.method,
                    num_cells=self.num_cells, num_overflow=int(self.num_overflow),
                    max_count=int(self.max_count),
                    total_candidates=int(self.total_candidates),
                    memory_bytes=self.memory_bytes, build_seconds=float(self.build_seconds))


class CombinedGrid(eqx.Module):
    """Several grids queried together (seed 4.3): the query concatenates the parts'
    lists; part `i`'s face indices are offset by the faces of the parts before it, and
    every part's sentinel becomes the combined `sentinel` (the total face count)."""

    parts: tuple
    offsets: tuple = eqx.field(static=True)
    sentinel: int = eqx.field(static=True)

    @property
    def capacity(self) -> int:
        return int(sum(g.capacity for g in self.parts))

    @property
    def memory_bytes(self) -> int:
        return int(sum(g.memory_bytes for g in self.parts))

    @property
    def num_overflow(self) -> int:
        return int(sum(g.num_overflow for g in self.parts))

    @property
    def max_count(self) -> int:
        return int(max(g.max_count for g in self.parts))

    @property
    def total_candidates(self) -> int:
        return int(sum(g.total_candidates for g in self.parts))

    def query(self, points):
        """`(N, 3)` -> `(N, capacity)` int32 indices into the combined VLM."""
        out = []
        for g, off in zip(self.parts, self.offsets):
            idx = g.query(points)
            out.append(jnp.where(idx == g.sentinel, jnp.int32(self.sentinel),
                                 idx + jnp.int32(off)))
        return jnp.concatenate(out, axis=1)

    def replace_part(self, i: int, grid) -> CombinedGrid:
        """A copy with part `i` rebuilt (same face count), e.g. the dynamic grid."""
        if grid.sentinel != self.parts[i].sentinel:
            raise VlmfitError(f"CombinedGrid.replace_part: part {i} had "
                              f"{self.parts[i].sentinel} faces, the new grid "
                              f"{grid.sentinel}")
        parts = list(self.parts)
        parts[i] = grid
        return CombinedGrid(tuple(parts), self.offsets, self.sentinel)


def combine_grids(*grids) -> CombinedGrid:
    """Join grids built for VLMs that :func:`vlmfit.internal.concat_vlms` joins in the same order
    (e.g. `combine_grids(static_grid, dynamic_grid)` for
    `concat_vlms([static_vlm, dynamic_vlm])`). Only the dynamic grid needs rebuilding
    when the dynamic VLM moves (:meth:`CombinedGrid.replace_part`)."""
    if len(grids) == 1 and isinstance(grids[0], (list, tuple)):
        grids = tuple(grids[0])
    if not grids:
        raise VlmfitError("combine_grids: no grids")
    parts = []
    for g in grids:
        parts.extend(g.parts if isinstance(g, CombinedGrid) else [g])
    offsets, total = [], 0
    for g in parts:
        offsets.append(total)
        total += int(g.sentinel)
    return CombinedGrid(tuple(parts), tuple(offsets), total)


def default_bounds(vlm, pad: float = 1e-3):
    """The VLM's vertex bounds padded by `pad` x the largest extent (plus 1 um)."""
    v = np.asarray(vlm.vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    m = pad * float((hi - lo).max()) + 1e-6
    return np.stack([lo - m, hi + m]).astype(np.float32)


def build_grid(vlm, resolution=(32, 32, 32), capacity: int = 32, range: float = 2.5,  # noqa: A002
               method: str = "fast", bounds=None, radiance=None, tile=None,
               progress=None) -> Grid:
    """Build the candidate grid of a VLM (seed 4.2).

    **Arguments:**

    - `vlm`: the :class:`VLM`.
    - `resolution`: `(nx, ny, nz)` cells per axis (an int means the same on each axis).
    - `capacity`: slots per cell.
    - `range`: the active hemisphere's radius in units of each face's farthest-vertex
      distance from its centroid.
    - `method`: `"fast"` (tiled scatter, pruning) or `"seed"` (every cell tests every
      face). Same lists either way; `"fast"` runs the brute-force kernel on small
      problems (cells x faces <= `SMALL_PAIRS`) unless `tile` is given.
    - `bounds`: `(2, 3)` min/max corners (e.g. `scene.bounds`); default the VLM's bounds,
      slightly padded. Queries of points on the bounds' faces (or a rounding error
      outside, up to `BOUNDS_TOL` x the largest extent) get the edge cells' lists.
    - `radiance`: optional `(T, 3)` face radiance; its largest channel weights the
      overflow priority (default: the face colours).
    - `tile`: the fast builder's tile edge in cells (default
      :func:`vlmfit._grid.build.default_tile`: 8 from `cbrt(cells) = 95`, 6 from 70,
      else `2 + cbrt(cells) / 25` rounded, in [2, 4]); even tiles add a level of
      subtiles of `tile / 2` cells.
    - `progress`: optional `progress(done, total)` callback in build steps (the fast
      builder's stages and list-selection batches, whose number is known only after
      the first stages, so `total` may grow; the seed builder: one step).

    **Returns:** a :class:`Grid`. A cell with more candidates than `capacity` keeps the
    highest-priority ones (an upper bound of their contribution, ties to the lower
    index); overflow is logged as a warning and recorded on the grid.
    """
    if isinstance(resolution, (int, np.integer)):
        resolution = (int(resolution),) * 3
    resolution = tuple(int(v) for v in resolution)
    if len(resolution) != 3 or min(resolution) < 1:
        raise VlmfitError(f"build_grid: resolution must be 3 positive ints, got {resolution}")
    capacity = int(capacity)
    if capacity < 1:
        raise VlmfitError(f"build_grid: capacity must be >= 1, got {capacity}")
    if not (float(range) > 0):
        raise VlmfitError(f"build_grid: range must be > 0, got {range}")
    if method not in ("fast", "seed"):
        raise VlmfitError(f"build_grid: method must be 'fast' or 'seed', got {method!r}")
    bounds = default_bounds(vlm) if bounds is None else np.asarray(bounds, np.float32)
    if bounds.shape != (2, 3) or not np.all(bounds[1] > bounds[0]):
        raise VlmfitError(f"build_grid: bounds must be (2, 3) with max > min, got {bounds}")
    t0 = time.perf_counter()
    params = gb.light_params(vlm, float(range), radiance)
    lo = bounds[0]
    h = ((bounds[1] - bounds[0]) / np.asarray(resolution, np.float32)).astype(np.float32)
    small = np.prod(resolution) * vlm.num_faces <= SMALL_PAIRS and tile is None
    sentinel = vlm.num_faces
    if progress is not None:
        progress(0, 1)
    if method == "seed" or small:
        cells, counts = gb.build_seed(params, lo, h, resolution, capacity, empty=sentinel)
        done = 1
    else:
        # aligned lists, which jax.device_put takes without a copy
        steps = []

        def tick(d, t):
            steps[:] = [t]
            if progress is not None:
                progress(d, t)

        cells, counts = gb.build_fast(params, lo, h, resolution, capacity, tile=tile,
                                      empty=sentinel, progress=tick)
        done = steps[0] if steps else 1
    if progress is not None:  # skipped stages: the build is done
        progress(done, done)
    seconds = time.perf_counter() - t0
    num_overflow = int((counts > capacity).sum())
    max_count = int(counts.max()) if counts.size else 0
    if num_overflow:
        logger.warning("build_grid: %d of %d cells have more than %d candidates (worst %d); "
                       "kept the highest-priority ones", num_overflow, counts.size, capacity,
                       max_count)
    # device_put copies at most once (jnp.asarray can copy twice), and not at all for the
    # fast builder's aligned lists
    return Grid(cells=jax.device_put(cells), counts=jax.device_put(counts.astype(np.int32)),
                bounds=jnp.asarray(bounds), resolution=resolution, capacity=capacity,
                sentinel=int(sentinel), range=float(range), method=method,
                num_overflow=num_overflow, max_count=max_count,
                total_candidates=int(counts.astype(np.int64).sum()), build_seconds=seconds)


# ----------------------------------------------------------------------------------
# accuracy


@dataclasses.dataclass(frozen=True)
class GridLoss:
    """What a grid leaves out at sample points.

    - `relative`: `1 - sum(E_grid) / sum(E_dense)` over points and channels, where `E`
      is the indirect radiance with unit albedo (the energy share of the omitted lights).
    - `per_point`: `(N,)` the same per point (0 where the dense light is 0).
    - `worst`: the largest per-point loss.
    """

    relative: float
    per_point: np.ndarray
    worst: float


def _dense_energy(vlm, points, normals, radiance, ids):
    from vlmfit._shading.shading import shade_indirect

    ones = jnp.ones((points.shape[0], 3), jnp.float32)
    return np.asarray(shade_indirect(points, normals, ones, ids, vlm, radiance))


def grid_energy_loss(vlm, grid, points, normals, radiance=None, ids=None,
                     _dense=None) -> GridLoss:
    """Energy share of the faces the grid leaves out, relative to dense shading.

    **Arguments:** `vlm`; `grid` (a :class:`Grid` or :class:`CombinedGrid`); `points`,
    `normals`: `(N, 3)` sample receivers; `radiance`: optional `(T, 3)` face radiance
    (default: the face colours, i.e. unit irradiance on every face); `ids`: optional
    `(N,)` receiver ids for the id exclusion (default: none excluded).

    **Returns:** a :class:`GridLoss`.
    """
    from vlmfit._shading.shading import shade_indirect

    points = jnp.asarray(points, jnp.float32)
    normals = jnp.asarray(normals, jnp.float32)
    radiance = vlm.colors if radiance is None else jnp.asarray(radiance, jnp.float32)
    if ids is None:  # an id no VLM face has (merged faces have -1): nothing excluded
        ids = jnp.full((points.shape[0],), no_shared_id(vlm.ids), jnp.int32)
    ids = jnp.asarray(ids)
    dense = _dense_energy(vlm, points, normals, radiance, ids) if _dense is None else _dense
    ones = jnp.ones((points.shape[0], 3), jnp.float32)
    got = np.asarray(shade_indirect(points, normals, ones, ids, vlm, radiance, grid=grid))
    d = dense.astype(np.float64).sum(1)
    g = got.astype(np.float64).sum(1)
    total = d.sum()
    rel = float(max(total - g.sum(), 0.0) / total) if total > 0 else 0.0
    per = np.where(d > 0, np.clip((d - g) / np.where(d > 0, d, 1.0), 0.0, 1.0), 0.0)
    return GridLoss(relative=rel, per_point=per, worst=float(per.max()) if per.size else 0.0)


@dataclasses.dataclass(frozen=True)
class GridSuggestion:
    """Result of :func:`suggest_grid`: the chosen `range` and `capacity` (None when no
    walked pair meets the tolerance), its `loss`, the chosen `grid`, and `curve`: one
    dict per walked pair (`range, capacity, loss, worst, num_overflow, max_count`)."""

    range: float | None
    capacity: int | None
    loss: float | None
    grid: Grid | None
    curve: list


def suggest_grid(vlm, points, normals, tolerance: float = 0.01, resolution=(32, 32, 32),
                 ranges=(1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0),
                 capacities=(4, 8, 16, 32, 64, 128), radiance=None, ids=None, bounds=None,
                 method: str = "fast") -> GridSuggestion:
    """The smallest `capacity` (then the smallest `range`) whose grid loses at most
    `tolerance` of the dense indirect energy at the sample points
    (:func:`grid_energy_loss`): "model no more than the scene needs".

    For each range, one grid is built with the largest capacity; smaller capacities are
    its truncations (lists are priority-sorted, so a truncation equals a build with
    that capacity). Returns a :class:`GridSuggestion` with the walked curve.
    """
    points = jnp.asarray(points, jnp.float32)
    normals = jnp.asarray(normals, jnp.float32)
    rad = vlm.colors if radiance is None else jnp.asarray(radiance, jnp.float32)
    ids_j = jnp.asarray(ids) if ids is not None else jnp.full(
        (points.shape[0],), no_shared_id(vlm.ids), jnp.int32)  # nothing excluded
    dense = _dense_energy(vlm, points, normals, rad, ids_j)
    caps = sorted(int(c) for c in capacities)
    curve, best = [], None
    for r in sorted(float(x) for x in ranges):
        full = build_grid(vlm, resolution, capacity=caps[-1], range=r, method=method,
                          bounds=bounds, radiance=radiance)
        for cap in caps:
            g = full.truncate(cap)
            loss = grid_energy_loss(vlm, g, points, normals, rad, ids_j, _dense=dense)
            curve.append(dict(range=r, capacity=cap, loss=loss.relative, worst=loss.worst,
                              num_overflow=g.num_overflow, max_count=g.max_count))
            if loss.relative <= tolerance and (best is None or (cap, r) < best[:2]):
                best = (cap, r, loss.relative, g)
    if best is None:
        return GridSuggestion(None, None, None, None, curve)
    return GridSuggestion(range=best[1], capacity=best[0], loss=best[2], grid=best[3],
                          curve=curve)
