"""A distributed command under a supervisor, so that losing the coordinator is one line.

When process 0 dies, it takes JAX's coordination service with it, and JAX's client
thread in every other process aborts at once (SIGABRT) with a C++ log and a stack trace;
no Python code runs there (:mod:`vlmfit._parallel.lost_process` covers the other processes'
deaths in-process). The command line therefore runs a multi-process command in a child
process (the same command, with `VLMFIT_SUPERVISED=1`) and passes its output through.
JAX's log lines are held back until the next ordinary line (all lines after a fatal
one); if the child aborts with JAX's "detected fatal errors" message, they are dropped
and

    error: lost process 0 of N, the coordinator (it hosts JAX's coordination service: ...

ends the output, with exit status :data:`LOST_PROCESS_STATUS`. Otherwise the child's
exit status is the command's (128 + signal when a signal ended it).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

from vlmfit.internal import LOST_PROCESS_STATUS, coordinator_lost_line

ENV_SUPERVISED = "VLMFIT_SUPERVISED"
_FATAL = b"JAX distributed service detected fatal errors"
# absl / glog lines (`F1216 21:06:33.947726 6550 client.h:80] ...`), stack trace lines
_LOG_LINE = re.compile(rb"^(?:[FEWI]\d{4} \d\d:\d\d:\d\d\.\d+ +\d+ [^\]]+\]|\*\*\* |\s+@ +0x)")


def needs_supervisor() -> bool:
    """Whether this process is one of several (`JAX_NUM_PROCESSES` > 1) and not yet a
    supervised child."""
    if os.environ.get(ENV_SUPERVISED):
        return False
    try:
        return int(os.environ.get("JAX_NUM_PROCESSES", "1")) > 1 and \
            bool(os.environ.get("JAX_COORDINATOR_ADDRESS"))
    except ValueError:
        return False  # initialize_distributed names the bad value


def _pieces(buffer: bytes):
    """Split `buffer` after each `\\n` or `\\r` (tqdm redraws with `\\r`): `(complete
    pieces, rest)`."""
    parts = re.split(rb"(?<=[\r\n])", buffer)
    return parts[:-1], parts[-1]


def supervise(argv, stream=None, command=None) -> int:
    """Run `python -m app *argv` (or the argument list `command`) as a supervised
    child (see the module docstring); its stderr goes to `stream` (a binary file;
    default this process's stderr). Returns its exit status."""
    out = stream or sys.stderr.buffer
    env = dict(os.environ, **{ENV_SUPERVISED: "1"})
    command = [sys.executable, "-m", "app", *argv] if command is None else list(command)
    child = subprocess.Popen(command, env=env, stderr=subprocess.PIPE)
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    # Ctrl-C reaches the child through the terminal's process group; a TERM is passed on
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: child.terminate())
    held: list[bytes] = []
    rest = b""
    dying = False
    try:
        while True:
            data = child.stderr.read1(1 << 16)
            if not data:
                break
            pieces, rest = _pieces(rest + data)
            for piece in pieces:
                # a fatal log line: the rest (message lines, stack trace) is the abort's
                dying = dying or piece.startswith(b"F") and bool(_LOG_LINE.match(piece))
                if dying or _LOG_LINE.match(piece):
                    held.append(piece)
                    continue
                out.write(b"".join(held) + piece)
                held.clear()
                out.flush()
        status = child.wait()
    finally:
        child.stderr.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    held.append(rest)
    if status == -signal.SIGABRT and any(_FATAL in line for line in held):
        n = os.environ.get("JAX_NUM_PROCESSES", "?")
        out.write((coordinator_lost_line(n) + "\n").encode())
        out.flush()
        return LOST_PROCESS_STATUS
    out.write(b"".join(held))
    out.flush()
    return status if status >= 0 else 128 - status
