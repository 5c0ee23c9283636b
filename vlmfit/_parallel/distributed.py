"""Many devices and hosts through JAX's own runtime: a 1-D device mesh over receivers.

Receivers (pixels, fit samples) are split along the mesh axis :data:`RECEIVER_AXIS`;
the VLM, its radiance and the grid are replicated. Work runs under `jax.shard_map` with
one shard per device, so opaque custom calls (the form factor's C++ derivative kernel)
run inside every shard unchanged, and sums over receivers are `psum`s. On one device the
mesh has one shard and nothing changes.

Several processes (hosts) join with :func:`initialize_distributed`, which wraps
`jax.distributed.initialize` and reads the standard environment: `JAX_COORDINATOR_ADDRESS`
(`host:port` of process 0), `JAX_NUM_PROCESSES`, `JAX_PROCESS_ID` (or a cluster JAX
detects itself: SLURM, Open MPI, ...). On the CPU the collectives run over gloo. If a
process dies, the others stop `VLMFIT_DISTRIBUTED_TIMEOUT` seconds (default 100) after
its last heartbeat with one line, `error: lost process K of N ...`, and exit status
:data:`LOST_PROCESS_STATUS` (:mod:`vlmfit._parallel.lost_process`).

Rows are laid out so that each device's block is contiguous and the devices of a process
are adjacent in the mesh (`jax.devices()` order), so a process owns one contiguous range
of rows (:func:`process_rows`) and computes only those (ray casting is host work).
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from vlmfit._errors import VlmfitError
from vlmfit._parallel.lost_process import LostProcessWatch

RECEIVER_AXIS = "receivers"
ENV_TIMEOUT = "VLMFIT_DISTRIBUTED_TIMEOUT"



def shard_map(f, *, mesh: Mesh, in_specs, out_specs):
    """`jax.shard_map` (or `jax.experimental.shard_map` on older JAX) without the
    varying-axes check: the form factor's `platform_dependent` derivative (the C++
    kernel on the CPU, JAX elsewhere) has branches the check cannot type alike. Bodies
    here reduce only with `psum` over :data:`RECEIVER_AXIS` into replicated outputs."""
    new = getattr(jax, "shard_map", None)
    if new is not None:
        return new(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    from jax.experimental.shard_map import shard_map as old  # jax < 0.6

    return old(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def distributed_environment() -> dict | None:
    """The standard launch variables as `initialize` arguments (`None` when
    `JAX_COORDINATOR_ADDRESS` is not set): `coordinator_address`, `num_processes`,
    `process_id`."""
    addr = os.environ.get("JAX_COORDINATOR_ADDRESS")
    if not addr:
        return None
    out = {"coordinator_address": addr}
    for key, env in (("num_processes", "JAX_NUM_PROCESSES"), ("process_id", "JAX_PROCESS_ID")):
        raw = os.environ.get(env)
        if raw is None:
            continue
        try:
            out[key] = int(raw)
        except ValueError:
            raise VlmfitError(f"{env} must be an integer, got {raw!r}") from None
    return out


def _timeout() -> int:
    raw = os.environ.get(ENV_TIMEOUT, "100")
    try:
        value = int(float(raw))
    except ValueError:
        raise VlmfitError(f"{ENV_TIMEOUT} must be a number of seconds, got {raw!r}") from None
    if value < 1:
        raise VlmfitError(f"{ENV_TIMEOUT} must be at least 1 second, got {raw!r}")
    return value


def initialize_distributed(coordinator_address: str | None = None,
                           num_processes: int | None = None, process_id: int | None = None,
                           timeout_s: int | None = None) -> int:
    """Join the processes of one computation (call before any other JAX work).

    Arguments left `None` come from :func:`distributed_environment` (else JAX's cluster
    detection). `timeout_s` (default `$VLMFIT_DISTRIBUTED_TIMEOUT` or 100): how long
    process start-up may wait for the others, and how long a silent (dead) process is
    tolerated before every other process writes `error: lost process K of N ...` to
    stderr and exits with :data:`LOST_PROCESS_STATUS` (a collective that fails on the
    way waits for that verdict instead of printing a traceback). A second call is a
    no-op.

    **Returns:** the number of processes.
    """
    if _initialized():
        return jax.process_count()
    env = distributed_environment() or {}
    kwargs = {"coordinator_address": coordinator_address or env.get("coordinator_address"),
              "num_processes": num_processes if num_processes is not None
              else env.get("num_processes"),
              "process_id": process_id if process_id is not None else env.get("process_id")}
    timeout = _timeout() if timeout_s is None else int(timeout_s)
    if jax.config.jax_platforms in (None, "", "cpu") or "cpu" in str(jax.config.jax_platforms):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # a dead process is marked dead, not fatal to the others: the watch reports it
    jax.config.update("jax_enable_recoverability", True)
    try:
        jax.distributed.initialize(**kwargs, initialization_timeout=timeout,
                                   heartbeat_timeout_seconds=timeout)
    except (RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VlmfitError(f"jax.distributed.initialize failed ({first}); set "
                          "JAX_COORDINATOR_ADDRESS=host:port, JAX_NUM_PROCESSES and "
                          "JAX_PROCESS_ID on every host") from exc
    global _watch
    if jax.process_count() > 1:
        from jax._src import distributed

        _watch = LostProcessWatch(distributed.global_state.client, jax.process_index(),
                                  jax.process_count(), timeout).start()
    return jax.process_count()


_watch = None


def _initialized() -> bool:
    from jax._src import distributed

    return distributed.global_state.client is not None


def is_writer() -> bool:
    """Whether this process writes shared outputs (checkpoints, images): process 0."""
    return jax.process_index() == 0


def receiver_mesh(devices=None) -> Mesh:
    """A 1-D :class:`jax.sharding.Mesh` over `devices` (default: all devices of all
    processes, in `jax.devices()` order) with the axis :data:`RECEIVER_AXIS`."""
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise VlmfitError("a receiver mesh needs at least one device")
    return Mesh(np.array(devs), (RECEIVER_AXIS,))


def mesh_size(mesh: Mesh) -> int:
    """Shards along :data:`RECEIVER_AXIS`."""
    return int(mesh.shape[RECEIVER_AXIS])


def row_sharding(mesh: Mesh) -> NamedSharding:
    """Arrays split along their first axis over the mesh."""
    return NamedSharding(mesh, PartitionSpec(RECEIVER_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """Arrays held whole on every device of the mesh."""
    return NamedSharding(mesh, PartitionSpec())


def padded_rows(n: int, mesh: Mesh) -> int:
    """`n` rounded up to a multiple of the mesh's shards."""
    d = mesh_size(mesh)
    return -(-int(n) // d) * d


def process_rows(num_rows: int, mesh: Mesh) -> tuple[int, int]:
    """`(start, stop)`: the contiguous rows of a `(num_rows, ...)` row-sharded array
    (`num_rows` a multiple of the shards) that live on this process's devices."""
    d = mesh_size(mesh)
    if num_rows % d:
        raise VlmfitError(f"{num_rows} rows do not split over {d} shards")
    block = num_rows // d
    mine = [k for k, dev in enumerate(mesh.devices.ravel())
            if dev.process_index == jax.process_index()]
    if not mine:
        return 0, 0
    if mine != list(range(mine[0], mine[-1] + 1)):
        raise VlmfitError("this process's devices are not adjacent in the mesh; build it "
                          "from jax.devices() order")
    return mine[0] * block, (mine[-1] + 1) * block


def global_rows(local, num_rows: int, mesh: Mesh):
    """A row-sharded global `jax.Array` of `num_rows` rows from this process's rows
    `local` (:func:`process_rows`' range; other processes supply theirs)."""
    local = np.asarray(local)
    start, stop = process_rows(num_rows, mesh)
    if local.shape[0] != stop - start:
        raise VlmfitError(f"this process holds rows {start}:{stop}, got {local.shape[0]}")
    shape = (num_rows,) + local.shape[1:]

    def block(index):
        lo, hi, _ = index[0].indices(num_rows)
        return local[lo - start:hi - start][(slice(None),) + tuple(index[1:])]

    return jax.make_array_from_callback(shape, row_sharding(mesh), block)


def global_replicated(value, mesh: Mesh):
    """A replicated global `jax.Array` of `value` (the same on every process)."""
    value = np.asarray(value)
    return jax.make_array_from_callback(value.shape, replicated(mesh), lambda i: value[i])


def gather_rows(array) -> np.ndarray:
    """The whole of a (possibly multi-process) row-sharded array, on every process."""
    if getattr(array, "is_fully_addressable", True):
        return np.asarray(array)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(array, tiled=True))
