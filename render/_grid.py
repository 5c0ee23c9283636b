"""The candidate grid's layout for the GPU: flat candidate lists and the cell query.

The shader's `vlm_grid_cell` (shaders/irradiance.glsl) mirrors `vlmfit.Grid.query`:
cell `floor((p - lo) / cell_size)` clamped to the resolution, flattened x-major
(`(ix * ny + iy) * nz + iz`); each cell has `capacity` slots, a slot `>= num_faces`
(the sentinel) is empty.
"""

from __future__ import annotations

import numpy as np

from vlmfit import VlmfitError


def grid_layout(grid, num_faces: int) -> dict:
    """`{"candidates": (cells * K,) int32, "resolution": (3,), "lo": (3,), "cell_size": (3,),
    "capacity": K}` for a :class:`vlmfit.Grid` built for a VLM of `num_faces` faces."""
    cells = np.asarray(grid.cells, np.int32)
    res = np.asarray(grid.resolution, np.int64).reshape(3)
    lo, hi = (np.asarray(b, np.float64) for b in np.asarray(grid.bounds, np.float64))
    if cells.ndim != 2 or cells.shape[0] != int(np.prod(res)):
        raise VlmfitError(f"grid: cells must be ({int(np.prod(res))}, K), got {cells.shape}")
    if int(grid.sentinel) != num_faces:
        raise VlmfitError(f"grid: sentinel {int(grid.sentinel)} does not match the VLM's "
                          f"{num_faces} faces (built for another VLM?)")
    return {"candidates": np.ascontiguousarray(cells.reshape(-1)), "resolution": res,
            "lo": lo, "cell_size": (hi - lo) / res, "capacity": int(cells.shape[1])}
