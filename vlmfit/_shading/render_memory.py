"""The memory budget of a render: how :func:`vlmfit.render_view` cuts phase 2 (and the
indirect shadows it multiplies in) into blocks of receivers x faces, and phase 1 into
blocks of faces, so that a VLM of any size renders in bounded memory.

What grows with the problem, per block:

- **receiver-face pairs**: a block of `R` receivers x `F` faces holds its indirect-shadow
  factors (float32, in numpy, as a device array and as the padded copy that phase 2's
  row chunks read) and phase 2's form factors of a row chunk (float32; XLA's compiled
  memory analysis of the dense chunk gives 4 bytes of temporaries per pair),
  :data:`PAIR_BYTES` per pair; with a grid, `F` is its capacity `K` and a pair also
  gathers the candidate's triangle and radiance (:data:`GRID_PAIR_BYTES`);
- **rays in flight**: the shadow-ray set-up (origins, directions, lengths in float64, the
  float32 copies embree takes, masks and indices), :data:`RAY_BYTES` per ray; the
  batches of :func:`vlmfit.vlm_occlusion` and of phase 1's shadow rays hold
  `ray_budget` rays at a time.

Half the budget goes to the pairs, half to the rays. A block spans all faces (as many
receivers as fit) when at least :data:`MIN_BLOCK_ROWS` receivers of every face fit, else
the faces are split into equal blocks that hold that many receivers; receivers are split
into equal blocks too. Models whose indirect shadows rank each receiver's pairs over all
its faces (`occlusion_keep`) keep whole rows, and a render whose single row does not fit
is refused before any work.

The budget: `VLMFIT_RENDER_MEMORY` (bytes, or with a `K`/`M`/`G` suffix) if set, else
the smaller of :data:`RENDER_MEMORY_CAP` and :data:`RENDER_MEMORY_FRACTION` of the
available memory (:func:`available_memory`). The cap: larger blocks are no faster (the
work per pair is the same, and a block of 1 GiB holds tens of millions of pairs); it
keeps a dense 600,000-face Sponza VLM's 96 x 54 render under 4 GB resident
(`docs/decisions.md`).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from vlmfit._errors import VlmfitError

RENDER_MEMORY_ENV = "VLMFIT_RENDER_MEMORY"
RENDER_MEMORY_CAP = 1 << 30  # bytes of blocks at a time, at most
RENDER_MEMORY_FRACTION = 0.25  # of the available memory, when that is less
PAIR_BYTES = 16  # a dense pair: 3 float32 copies of its occlusion + its form factor
GRID_PAIR_BYTES = 64  # a grid slot: + its index, gathered triangle (36 B) and radiance
RAY_BYTES = 256  # a ray in flight (set-up in float64, embree's float32 copies, masks)
MAX_RAY_BATCH = 1 << 22  # rays per batch, at most (vlm_occlusion's default ray_budget)
MIN_BLOCK_ROWS = 64  # receivers per block before faces are split


def parse_bytes(text: str, what: str = RENDER_MEMORY_ENV) -> int:
    """`"8G"`, `"512M"`, `"4096"` -> bytes (`K`/`M`/`G`: powers of 1024)."""
    text = str(text).strip().upper()
    scale = {"K": 2**10, "M": 2**20, "G": 2**30}.get(text[-1:], 1)
    num = text[:-1] if text[-1:] in "KMG" else text
    try:
        value = int(float(num) * scale)
    except ValueError:
        raise VlmfitError(f"{what}={text!r}: expected bytes, e.g. 8G") from None
    if value <= 0:
        raise VlmfitError(f"{what}={text!r}: expected a positive number of bytes")
    return value


def available_memory() -> int | None:
    """Bytes this process may still allocate: the smaller of `MemAvailable` in
    `/proc/meminfo` and the cgroup limit less its usage (`/sys/fs/cgroup/memory.max`);
    `VLMFIT_MEMORY_LIMIT` (bytes, or with a `K`/`M`/`G` suffix) overrides both. `None`
    when unknown (not Linux)."""
    env = os.environ.get("VLMFIT_MEMORY_LIMIT")
    if env:
        return parse_bytes(env, "VLMFIT_MEMORY_LIMIT")
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            lim = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            cur = int(f.read().strip())
        if lim != "max":
            free = int(lim) - cur
            avail = free if avail is None else min(avail, free)
    except (OSError, ValueError):
        pass
    return avail


def render_memory_budget() -> int:
    """Bytes a render's blocks may hold at a time (see the module docstring)."""
    env = os.environ.get(RENDER_MEMORY_ENV)
    if env:
        return parse_bytes(env)
    avail = available_memory()
    if avail is None:
        return RENDER_MEMORY_CAP
    return max(1, min(RENDER_MEMORY_CAP, int(RENDER_MEMORY_FRACTION * avail)))


def _size(n: float) -> str:
    """Bytes in the largest unit (up to GiB) that keeps a digit before the point."""
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} bytes"


@dataclasses.dataclass(frozen=True)
class RenderBlocks:
    """How a render is cut: `receivers` N into blocks of `rows`, the `width` W pair
    columns of a receiver (`T` faces, or a grid's capacity `K`) into blocks of `columns`
    (`columns == width` unless faces are split), `ray_budget` rays per batch, `budget`
    the bytes it was planned for."""

    receivers: int
    width: int
    rows: int
    columns: int
    ray_budget: int
    budget: int

    @property
    def row_blocks(self) -> int:
        return max(1, -(-self.receivers // self.rows))

    @property
    def column_blocks(self) -> int:
        return max(1, -(-self.width // self.columns))

    @property
    def count(self) -> int:
        """Blocks in all."""
        return self.row_blocks * self.column_blocks

    def row_ranges(self):
        """`(start, stop)` of each block of receivers."""
        return [(a, min(a + self.rows, self.receivers))
                for a in range(0, max(self.receivers, 1), self.rows)]

    def column_ranges(self):
        """`(start, stop)` of each block of pair columns (faces)."""
        return [(a, min(a + self.columns, self.width))
                for a in range(0, max(self.width, 1), self.columns)]


def plan_blocks(receivers: int, faces: int, capacity: int | None = None,
                whole_rows: bool = False, budget: int | None = None) -> RenderBlocks:
    """The blocks of phase 2 for `receivers` N and `faces` T (with a grid of `capacity`
    K: a receiver's pairs are its K slots, never split), under `budget` bytes (default
    :func:`render_memory_budget`). `whole_rows`: a block holds all of a receiver's pairs
    (the `occlusion_keep` estimator ranks them together).

    Raises a one-line :class:`VlmfitError` when not even one receiver's pairs (or one
    pair and one ray) fit in the budget."""
    budget = render_memory_budget() if budget is None else int(budget)
    n = max(int(receivers), 0)
    grid = capacity is not None
    width = max(int(capacity if grid else faces), 1)
    per_pair = GRID_PAIR_BYTES if grid else PAIR_BYTES
    pair_budget = budget // 2
    ray_budget = min(MAX_RAY_BATCH, (budget - pair_budget) // RAY_BYTES)
    pairs = pair_budget // per_pair
    must = width if (grid or whole_rows) else 1  # pairs that cannot be split
    if pairs < must or ray_budget < 1:
        what = (f"one receiver's {width:,} grid slots" if grid else
                f"one receiver's {width:,} faces (its indirect shadows rank them together)"
                if whole_rows else "one receiver-face pair")
        raise VlmfitError(
            f"this render cannot be cut small enough: {what} need "
            f"{_size(2 * must * per_pair)} of working memory but the render budget is "
            f"{_size(budget)}: raise {RENDER_MEMORY_ENV}, or use "
            + ("a grid of fewer candidates (--capacity)" if grid else
               "fewer faces or a model without occlusion_keep" if whole_rows else
               "a larger budget"))
    columns = width
    if not (grid or whole_rows) and pairs < width * min(n, MIN_BLOCK_ROWS):
        # split the faces into equal blocks of at least MIN_BLOCK_ROWS receivers each
        split = -(-width * min(n, MIN_BLOCK_ROWS) // pairs)
        columns = -(-width // split)
    rows = max(1, min(pairs // columns, n))
    rows = -(-max(n, 1) // -(-max(n, 1) // rows))  # equal blocks: the last is not a sliver
    return RenderBlocks(n, width, rows, columns, int(ray_budget), budget)


def samples_per_face(quadrature: int = 1, orders=None) -> float:
    """Phase-1 samples per face on average: `quadrature^2`, or the mean `order^2` of
    per-face lattice `orders (T,)`."""
    if orders is None or not len(orders):
        return float(quadrature) ** 2
    return float(np.mean(np.asarray(orders, np.float64) ** 2))


def phase1_face_blocks(faces: int, samples_per_face: float, budget: int | None = None,
                       lights: int = 1) -> int:
    """Faces per block of phase 1 (surface points and shadow rays of their samples): as
    many as keep `samples_per_face` rays each (times the lights) within the ray half of
    the budget."""
    budget = render_memory_budget() if budget is None else int(budget)
    rays = max(1, min(MAX_RAY_BATCH, (budget - budget // 2) // RAY_BYTES))
    per_face = max(samples_per_face, 1.0) * max(int(lights), 1)
    return max(1, min(int(faces), int(rays // per_face))) if faces else 1


def face_slice(vlm, start: int, stop: int):
    """The VLM of faces `start:stop` of `vlm` (the same vertices): a block of faces for
    phase 1 or phase 2."""
    from vlmfit._vlm.vlm import VLM

    return VLM(vlm.vertices, vlm.faces[start:stop], vlm.colors[start:stop],
               vlm.ids[start:stop], vlm.names)
