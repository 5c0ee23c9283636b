"""A lost process stops the others with one `error:` line, not JAX's abort.

With several processes (:func:`vlmfit.initialize_distributed`), JAX's coordination
service runs in *recoverable* mode (`jax_enable_recoverability`): a process that stops
sending heartbeats for the timeout is marked dead instead of aborting every other
process. A :class:`LostProcessWatch` thread in each process polls the service's live
processes (`get_live_nodes`) twice a second; when one is missing it writes

    error: lost process K of N (no heartbeat for T s: it died, was killed or its host
    is unreachable); stopping       (one line)

to stderr and ends the process with :data:`LOST_PROCESS_STATUS`. A collective that
fails first (gloo raises as soon as a peer's socket closes) reaches `sys.excepthook`,
which waits for the watch's verdict so that the same line, and no traceback, ends the
process. At a normal exit a process marks itself done in the service's key-value store
before it disconnects (so that the others do not count it lost), and process 0, whose
service the others need until they disconnect, waits for them.

The coordinator's own death (process 0, which hosts the service) is seen by JAX's
client thread as a failed RPC, and JAX aborts at once with its own message (no Python
hook runs there); the watch names process 0 only when its poll fails first.
"""

from __future__ import annotations

import atexit
import os
import re
import sys
import threading
import time

LOST_PROCESS_STATUS = 75  # sysexits' EX_TEMPFAIL: the run may succeed if started again
_POLL_S = 0.5
# text of the exceptions a collective raises when a peer has gone (gloo, NCCL, MPI, gRPC)
_COLLECTIVE_FAILURE = re.compile(
    r"gloo|nccl|mpi|connection (closed|reset|refused)|peer|unavailable|socket closed",
    re.IGNORECASE)


class LostProcessWatch:
    """Watch the other processes of a `jax.distributed` run (see the module docstring).

    **Arguments:**

    - `client`: JAX's `DistributedRuntimeClient` (`get_live_nodes`, `key_value_set`,
      `key_value_try_get`).
    - `process_id`, `num_processes`: this process and the run's size.
    - `timeout_s`: the coordination service's heartbeat timeout (named in the line; the
      excepthook waits up to twice it, process 0's exit up to it).
    - `stream`: where the line goes (default `sys.stderr`); `exit`: `status -> None`
      (default `os._exit`: the main thread may be blocked in a collective).
    """

    def __init__(self, client, process_id: int, num_processes: int, timeout_s: int,
                 stream=None, exit=os._exit):
        self.client = client
        self.process_id = int(process_id)
        self.num_processes = int(num_processes)
        self.timeout_s = int(timeout_s)
        self.stream = stream
        self.exit = exit
        self.lost: list[int] | None = None
        self._found = threading.Event()
        self._stop = threading.Event()
        # the line and a traceback never interleave on the stream
        self._write = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="vlmfit-lost-process-watch",
                                        daemon=True)

    def start(self) -> LostProcessWatch:
        """Start polling, hook `sys.excepthook` and register :meth:`close` at exit."""
        self._previous_hook = sys.excepthook
        sys.excepthook = self._excepthook
        atexit.register(self.close)
        self._thread.start()
        return self

    def missing(self) -> list[int]:
        """The processes the coordination service no longer counts as live, left done or
        not (raises when the service cannot be reached)."""
        live = self.client.get_live_nodes(list(range(self.num_processes)))
        return [k for k in range(self.num_processes) if k not in live]

    def _done(self, k: int) -> bool:
        try:
            self.client.key_value_try_get(_done_key(k))
        except Exception:  # NOT_FOUND  # noqa: BLE001
            return False
        return True

    def lost_processes(self) -> list[int]:
        """The processes that are not live and did not leave done."""
        return [k for k in self.missing() if not self._done(k)]

    def message(self, lost) -> str:
        """The one-line error for the processes `lost` (a list of process ids)."""
        names = ", ".join(map(str, lost))
        what = "process" if len(lost) == 1 else "processes"
        return (f"error: lost {what} {names} of {self.num_processes} (no heartbeat for "
                f"{self.timeout_s} s: it died, was killed or its host is unreachable); "
                "stopping")

    def report(self, line: str) -> None:
        """Write `line` and end the process with :data:`LOST_PROCESS_STATUS`."""
        stream = self.stream or sys.stderr
        try:
            sys.stdout.flush()  # os._exit skips Python's own flushing
        except (OSError, ValueError):
            pass
        with self._write:
            stream.write(line + "\n")
            stream.flush()
            self.exit(LOST_PROCESS_STATUS)

    def _run(self):
        while not self._stop.wait(_POLL_S):
            try:
                lost = self.lost_processes()
            except Exception:  # the service (process 0) is gone  # noqa: BLE001
                if self._stop.is_set():
                    return
                self._verdict([0], coordinator_lost_line(self.num_processes))
                return
            if lost and not self._stop.is_set():
                self._verdict(lost, self.message(lost))
                return

    def _verdict(self, lost, line):
        self.lost = lost
        self._found.set()
        self.report(line)

    def wait(self, timeout_s: float) -> list[int] | None:
        """Block until the watch finds a lost process (its list) or `timeout_s` passes
        (`None`)."""
        self._found.wait(timeout_s)
        return self.lost

    def _excepthook(self, kind, value, tb):
        # a collective that failed because a peer went away: let the watch name it
        # (the service marks a process dead some time after `timeout_s` without heartbeats:
        # 17 s after a peer died with a 10 s timeout was measured not to be enough)
        if not self._stop.is_set() and _COLLECTIVE_FAILURE.search(f"{kind.__name__} {value}"):
            self.wait(2 * self.timeout_s + 5 * _POLL_S + 10)
        with self._write:
            self._previous_hook(kind, value, tb)

    def close(self) -> None:
        """Stop watching and mark this process done; process 0 (the service's host) then
        waits, up to the timeout, until the others have disconnected."""
        if self._stop.is_set():
            return
        self._stop.set()
        if sys.excepthook == self._excepthook:
            sys.excepthook = self._previous_hook
        if self.lost is not None:
            return
        try:
            self.client.key_value_set(_done_key(self.process_id), "1")
            if self.process_id != 0:
                return
            others = self.num_processes - 1
            end = time.monotonic() + self.timeout_s
            while len(self.missing()) < others and time.monotonic() < end:
                time.sleep(_POLL_S / 5)
        except Exception:  # noqa: BLE001 (at exit: the service may be gone already)
            pass


def coordinator_lost_line(num_processes) -> str:
    """The one-line error when process 0, which hosts the coordination service, is
    lost."""
    return (f"error: lost process 0 of {num_processes}, the coordinator (it hosts JAX's "
            "coordination service: it died, was killed or its host is unreachable); "
            "stopping")


def _done_key(process_id: int) -> str:
    return f"vlmfit/done/{int(process_id)}"
