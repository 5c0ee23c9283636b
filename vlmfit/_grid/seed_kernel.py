"""The seed grid builder's kernel on a subset of cells, compiled ahead: for benchmarks.

At 100^3 cells x 100k lights the seed builder (every cell tests every light) takes
minutes, so a benchmark times its kernel on the grid's first cells and scales by the
cell count; the per-cell work is the same for every cell.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from vlmfit._grid.build import light_params, seed_args, seed_jit


def seed_grid_kernel(vlm, resolution, capacity: int, range: float,  # noqa: A002
                     bounds, max_pairs: int | None = None):
    """The seed builder's kernel over the first cells of a grid, compiled and ready.

    **Arguments:** `vlm`, `resolution (nx, ny, nz)`, `capacity`, `range` and
    `bounds ((3,), (3,))` as for :func:`vlmfit.build_grid(method="seed")`;
    `max_pairs`: at most this many (cell, light) tests (whole chunks of cells, at least
    one chunk); `None`: every cell.

    **Returns:** `(run, cells, setup_seconds)`: `run()` runs the compiled kernel over the
    first `cells` cells on light parameters prepared once (blocking; the kernel's lists
    and counts as numpy), and `cells` is how many cells it covers (a multiple of the kernel's
    chunk, capped at the grid's cells; the last chunk may be padding), and
    `setup_seconds` the measured time of the per-build setup (light parameters to the
    device) that `run` leaves out.
    """
    res = tuple(int(v) for v in resolution)
    lo = np.asarray(bounds[0], np.float32)
    h = ((np.asarray(bounds[1], np.float32) - lo) / np.asarray(res, np.float32)).astype(
        np.float32)
    num_cells = int(np.prod(res))
    t0 = time.perf_counter()
    params = light_params(vlm, float(range))
    jax.block_until_ready(seed_args(params, lo, h, res, capacity)[0])
    setup = time.perf_counter() - t0
    chunk, n_chunks = seed_args(params, lo, h, res, capacity)[5:7]
    if max_pairs is not None:
        n_chunks = min(n_chunks, max(1, int(max_pairs // (chunk * max(vlm.num_faces, 1)))))
    # the light parameters are set up once per build, not per cell: outside `run`, so an
    # extrapolation from a subset of cells scales the kernel alone
    args = seed_args(params, lo, h, res, capacity, chunk, n_chunks)
    compiled = seed_jit.lower(*args).compile()

    def run():
        out_cells, out_counts = jax.block_until_ready(compiled(*args[:3]))
        return np.asarray(out_cells), np.asarray(out_counts)

    return run, min(num_cells, chunk * n_chunks), setup
