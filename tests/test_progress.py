"""Progress in a log: where the output is not a terminal, long work writes a line at most
every 10 s and one at the end, not a bar redrawn at every step."""

from __future__ import annotations

import io

from app import Progress
from app.commands._progress import progress_bar


def test_a_log_gets_a_line_at_most_every_interval_and_one_at_the_end():
    out = io.StringIO()
    with Progress(300, "fit (bfgs)", "step", stream=out) as p:  # not a terminal
        for step in range(1, 301):
            p.update(step, loss=f"{1.0 / step:.4g}")
    lines = out.getvalue().splitlines()
    assert len(lines) == 2, lines  # the first update and the end (well under 10 s)
    assert lines[0].startswith("fit (bfgs): 1/300 step, loss 1")
    assert lines[-1].startswith("fit (bfgs): 300/300 step, loss 0.003333")


def test_every_interval_a_line():
    out = io.StringIO()
    p = Progress(5, "references", "view", stream=out, interval=0.0)
    for k in range(1, 6):
        p.update(k)
    p.close()
    p.close()  # once
    assert out.getvalue().splitlines()[-1].startswith("references: 5/5 view")
    assert len(out.getvalue().splitlines()) == 6


def test_a_terminal_gets_a_bar():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    with Progress(10, "grid build", "step", stream=out) as p:
        p.update(10, loss="0.5")
    assert "grid build" in out.getvalue() and "10/10" in out.getvalue()
    assert "loss=0.5" in out.getvalue()
    out = Tty()
    with Progress(2_000_000, "reference", "ray", stream=out, unit_scale=True) as p:
        p.update(1_500_000)
    assert "1.50M/2.00M" in out.getvalue()  # SI prefixes, as the reference bar had


def test_the_commands_callbacks_resize_and_close(capsys):
    with progress_bar("rays", "ray") as progress:
        progress(1, 4)
        progress(8, 8)  # a changed total
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("rays: 1/4 ray") and err[-1].startswith("rays: 8/8 ray")
    with progress_bar("rays", "ray", quiet=True) as progress:
        assert progress is None
