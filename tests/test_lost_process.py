"""A lost process in one line, without processes: the watch on a fake coordination
client, and the supervisor on a child that aborts the way JAX's client does."""

from __future__ import annotations

import io
import sys
import textwrap

import vlmfit
from app._supervise import needs_supervisor, supervise
from vlmfit._parallel.lost_process import LostProcessWatch


class FakeClient:
    """`get_live_nodes` from `live` (or raising when `None`), a key-value store."""

    def __init__(self, live):
        self.live, self.store = live, {}

    def get_live_nodes(self, ids):
        if self.live is None:
            raise RuntimeError("UNAVAILABLE: Failed to send RPC to coordination service")
        return {k: 1 for k in ids if k in self.live}

    def key_value_set(self, key, value):
        self.store[key] = value

    def key_value_try_get(self, key):
        if key not in self.store:
            raise RuntimeError(f"NOT_FOUND: {key}")
        return self.store[key]


def _watch(client, process_id=0, n=3):
    stream, status = io.StringIO(), []
    return LostProcessWatch(client, process_id, n, 7, stream=stream, exit=status.append), \
        stream, status


def test_the_watch_names_the_lost_process_and_not_one_that_left_done():
    client = FakeClient({0, 2})
    watch, stream, status = _watch(client)
    assert watch.lost_processes() == [1]
    watch._run()  # polls until it finds process 1 lost
    assert status == [vlmfit.internal.LOST_PROCESS_STATUS] and watch.wait(0) == [1]
    assert stream.getvalue() == ("error: lost process 1 of 3 (no heartbeat for 7 s: it "
                                 "died, was killed or its host is unreachable); stopping\n")
    client.store["vlmfit/done/1"] = "1"  # a process that finished is not lost
    assert _watch(client)[0].lost_processes() == []


def test_the_watch_names_a_lost_coordinator_and_process_zero_waits_at_exit():
    watch, stream, status = _watch(FakeClient(None), process_id=1, n=2)
    watch._run()
    assert status == [vlmfit.internal.LOST_PROCESS_STATUS]
    assert stream.getvalue().startswith("error: lost process 0 of 2, the coordinator (")
    client = FakeClient({0})  # the others have disconnected
    watch, _, status = _watch(client, process_id=0, n=3)
    watch.close()
    assert client.store == {"vlmfit/done/0": "1"} and status == []


def _child(body):
    return [sys.executable, "-c", textwrap.dedent(body)]


def test_the_supervisor_turns_jaxs_abort_into_one_line(monkeypatch):
    monkeypatch.setenv("JAX_NUM_PROCESSES", "2")
    out = io.BytesIO()
    status = supervise([], stream=out, command=_child("""
        import os, sys
        sys.stderr.write("fit:  10%|#  | 1/10 [00:01<00:09]\\r")
        sys.stderr.write("W1216 21:06:33.1 6550 service.cc:185] a warning\\n")
        sys.stderr.write("ordinary line\\n")
        sys.stderr.write("E1216 21:06:33.9 6550 agent.cc:289] Polled an error\\n")
        sys.stderr.write("F1216 21:06:33.9 6550 client.h:80] Terminating process because "
                         "the JAX distributed service detected fatal errors. absl::Status:\\n")
        sys.stderr.write("Additional GRPC error information\\n")
        sys.stderr.write("*** Check failure stack trace: ***\\n")
        sys.stderr.write("    @     0x7fd32eb40634  SendToLog()\\n")
        sys.stderr.flush()
        os.abort()
    """))
    text = out.getvalue().decode()
    assert status == vlmfit.internal.LOST_PROCESS_STATUS
    assert text.startswith("fit:  10%|#  | 1/10 [00:01<00:09]\rW1216"), text
    assert "ordinary line\n" in text and "Polled" not in text and "Check failure" not in text
    assert text.endswith("ordinary line\nerror: lost process 0 of 2, the coordinator (it hosts "
                         "JAX's coordination service: it died, was killed or its host is "
                         "unreachable); stopping\n"), text


def test_the_supervisor_passes_other_endings_through(monkeypatch):
    out = io.BytesIO()
    status = supervise([], stream=out, command=_child("""
        import sys
        sys.stderr.write("E1216 21:06:33.9 6550 x.cc:1] a logged error\\nerror: bad input\\n")
        sys.exit(2)
    """))
    assert status == 2
    assert out.getvalue().decode() == "E1216 21:06:33.9 6550 x.cc:1] a logged error\n" \
                                      "error: bad input\n"
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "127.0.0.1:1")
    monkeypatch.setenv("JAX_NUM_PROCESSES", "2")
    monkeypatch.delenv("VLMFIT_SUPERVISED", raising=False)
    assert needs_supervisor()
    monkeypatch.setenv("VLMFIT_SUPERVISED", "1")
    assert not needs_supervisor()
    monkeypatch.setenv("JAX_NUM_PROCESSES", "1")
    monkeypatch.delenv("VLMFIT_SUPERVISED")
    assert not needs_supervisor()
