"""The fast builder's build context (what every stage of one build reads) and small
helpers its stages share."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import logging
import math
import resource
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from vlmfit._grid.build._lights import device_params
from vlmfit._grid.build._nodes import MARGIN_REL

logger = logging.getLogger("vlmfit._grid.build")


def node_grid(res, edge) -> tuple:
    """Nodes per axis of the grid of nodes of `edge` cells over `res` cells (the last
    node of an axis may reach past the grid)."""
    return tuple(-(-int(res[a]) // int(edge)) for a in range(3))


@dataclasses.dataclass(frozen=True, eq=False)
class BuildContext:
    """One fast build's fixed inputs.

    - `res`: `(nx, ny, nz)` cells; `lo`, `h`: `(3,)` float32 numpy, the grid's min
      corner and cell size (metres); `lo_dev`, `h_dev`: the same on the device.
    - `capacity`: slots per cell.
    - `tile`: the tile edge in cells; `sub`: the subtile edge (`tile / 2` for even
      tiles; odd tiles have no second level: `sub = tile`, one subtile per tile).
    - `margin`: the conservative node tests' safety margin (metres).
    - `params`: the light parameters (numpy, :func:`light_params`); `lights`: the same
      on the device with the null light at index `num_lights` (:func:`device_params`).
    - `host`: the host worker threads (compaction and row sorts; numpy releases the GIL,
      so they run while the main thread dispatches the next JAX batches).
    - `empty`: the value of unused list slots.
    - `clock`: the debug log of the stages' times, and the build's progress.
    - `scratch`: the host workers' sort buffers (:class:`SortScratch`).
    """

    res: tuple
    lo: np.ndarray
    h: np.ndarray
    lo_dev: jax.Array
    h_dev: jax.Array
    capacity: int
    tile: int
    sub: int
    margin: float
    params: dict
    lights: dict
    host: concurrent.futures.Executor
    empty: int
    clock: StageClock
    scratch: SortScratch

    @classmethod
    def create(cls, params, lo, h, res, capacity, tile, host, empty,
               progress=None) -> BuildContext:
        tile = int(tile)
        return cls(res=tuple(int(v) for v in res), lo=lo, h=h,
                   lo_dev=jnp.asarray(lo, jnp.float32), h_dev=jnp.asarray(h, jnp.float32),
                   capacity=int(capacity), tile=tile,
                   sub=tile // 2 if tile % 2 == 0 else tile,
                   margin=float(MARGIN_REL * np.max(h)), params=params,
                   lights=device_params(params), host=host, empty=empty,
                   clock=StageClock(progress, FAST_STAGES), scratch=SortScratch())

    @property
    def num_lights(self) -> int:
        """`T`, also the index of the null light."""
        return int(self.params["c"].shape[0])

    @property
    def num_cells(self) -> int:
        return int(np.prod(self.res))

    @property
    def ntiles(self) -> tuple:
        return node_grid(self.res, self.tile)

    @property
    def num_tiles(self) -> int:
        return int(np.prod(self.ntiles))


class SortScratch(threading.local):
    """Per-thread uint64 buffers for :func:`sort_rows`, grown by powers of two and kept
    until the object goes (one per build: the build's host workers reuse their own)."""

    def __init__(self):
        self.buf = np.empty(0, np.uint64)

    def get(self, shape) -> np.ndarray:
        """A C-contiguous uint64 array of `shape` in this thread's buffer (valid until
        this thread's next call)."""
        size = int(np.prod(shape))
        if self.buf.size < size:
            self.buf = np.empty(1 << max(int(size - 1).bit_length(), 10), np.uint64)
        return self.buf[:size].reshape(shape)


FAST_STAGES = 7  # the fast builder's ticks: pairs ... select-count (some may be skipped)


class StageClock:
    """Debug log (`logging.DEBUG` on `vlmfit._grid.build`) of each stage of one build:
    wall and CPU time since the previous stage, and what `info()` returns (evaluated
    only when debug logging is on: it may scan large arrays).

    Also the build's progress: `progress(done, total)` (optional) after each stage and
    each batch of the list selection, in steps; `total` starts at `stages` and grows by
    the selection's batches once they are known (:meth:`add_steps`)."""

    def __init__(self, progress=None, stages: int = 0):
        self._last = self._now()
        self._progress = progress
        self.done = 0
        self.total = int(stages)

    def add_steps(self, n: int) -> None:
        """`n` more steps to come (the selection's batches)."""
        self.total += int(n)

    def step(self, n: int = 1) -> None:
        """`n` steps done: report progress."""
        self.done = min(self.done + int(n), self.total)
        if self._progress is not None:
            self._progress(self.done, self.total)

    @staticmethod
    def _now():
        ru = resource.getrusage(resource.RUSAGE_SELF)
        return time.perf_counter(), ru.ru_utime + ru.ru_stime

    def tick(self, what, info=None):
        self.step()
        if not logger.isEnabledFor(logging.DEBUG):
            return
        info = info() if info is not None else ()
        now = self._now()
        logger.debug("%s %.3f s cpu %.3f %s", what, now[0] - self._last[0],
                     now[1] - self._last[1], info)
        self._last = now


def pow2(x, lo=1):
    """The smallest power of two `>= max(x, 1)`, at least `lo`."""
    return int(max(lo, 1 << int(math.ceil(math.log2(max(int(x), 1))))))


def pow2_array(x):
    """Elementwise smallest power of two `>= max(x, 1)` (int64 numpy)."""
    x = np.maximum(np.asarray(x), 1)
    return 1 << np.ceil(np.log2(x)).astype(np.int64)


def aligned_full(shape, value, dtype, align=64):
    """`np.full(shape, value, dtype)` whose data starts on an `align`-byte boundary."""
    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    raw = np.empty(size + align, np.uint8)
    off = -raw.ctypes.data % align
    out = raw[off:off + size].view(dtype).reshape(shape)
    out.fill(value)
    return out
