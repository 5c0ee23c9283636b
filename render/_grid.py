"""The candidate grid's layout for the GPU: flat candidate lists and the cell query.

The shader's `vlm_grid_cell` (shaders/irradiance.glsl) mirrors `vlmfit.Grid.cell_index`:
points outside `bounds` (beyond `BOUNDS_TOL` x the largest extent) get no
candidates; inside, cell `floor((p - lo) / cell_size)`
(float32, `cell_size = (hi - lo) / resolution`) clamped to the resolution, rows
x-major (`(ix * ny + iy) * nz + iz`). Each row has `capacity` slots; a slot `>=
num_faces` (the sentinel) is empty. A :class:`vlmfit.internal.CombinedGrid` whose parts share
bounds and resolution is flattened into one list per cell (indices offset per part).
"""

from __future__ import annotations

import numpy as np

from vlmfit import VlmfitError
from vlmfit.internal import BOUNDS_TOL


def _rows(grid):
    """`(cells, K)` int32 rows, `(2, 3)` float32 bounds, resolution of a grid."""
    if hasattr(grid, "parts"):  # CombinedGrid
        rows, ref = [], None
        for g, off in zip(grid.parts, grid.offsets):
            cells, bounds, res = _rows(g)
            if ref is None:
                ref = (bounds, res)
            elif res != ref[1] or not np.array_equal(bounds, ref[0]):
                raise VlmfitError("renderer: a combined grid's parts must share bounds and "
                                  "resolution on the GPU")
            rows.append(np.where(cells == g.sentinel, grid.sentinel, cells + off))
        return np.concatenate(rows, 1).astype(np.int32), ref[0], ref[1]
    return (np.asarray(grid.cells, np.int32), np.asarray(grid.bounds, np.float32),
            tuple(int(x) for x in grid.resolution))


def grid_layout(grid, num_faces: int) -> dict:
    """`{"candidates": (cells * K,) int32, "resolution": (3,), "lo", "hi", "cell_size":
    (3,) float32, "tol": float, "capacity": K}` for a :class:`vlmfit.Grid` (or a
    :class:`vlmfit.internal.CombinedGrid`) built for a VLM of `num_faces` faces."""
    if int(grid.sentinel) != num_faces:
        raise VlmfitError(f"renderer: grid sentinel {int(grid.sentinel)} does not match the "
                          f"VLM's {num_faces} faces (built for another VLM?)")
    cells, bounds, res = _rows(grid)
    if cells.ndim != 2 or cells.shape[0] != int(np.prod(res)):
        raise VlmfitError(f"renderer: grid cells must be ({int(np.prod(res))}, K), got "
                          f"{cells.shape}")
    lo, hi = bounds[0], bounds[1]
    cell_size = ((hi - lo) / np.asarray(res, np.float32)).astype(np.float32)
    tol = np.float32(BOUNDS_TOL) * np.float32((hi - lo).max())
    return {"candidates": np.ascontiguousarray(cells.reshape(-1)),
            "resolution": np.asarray(res), "lo": lo, "hi": hi, "cell_size": cell_size,
            "tol": float(tol), "capacity": int(cells.shape[1])}
