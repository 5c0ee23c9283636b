"""Run `vlmfit generate` on a large scene under MODEL (what the command would do if
`optim.LARGE_SCENE_MODEL` were MODEL), timing it and noting the load.

    python -m experiments.studies.one_command MODEL -- GENERATE-ARGS...
"""

from __future__ import annotations

import os
import sys
import time


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    model, rest = argv[0], argv[argv.index("--") + 1:]
    from app import cli
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rc = cli.main(["generate", *rest, "--model", model])
    print(f"one_command: model {model}: {time.perf_counter() - t0:.0f} s wall, load "
          f"{load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
          f"(5-min {os.getloadavg()[1]:.1f})", file=sys.stderr, flush=True)
    return rc


if __name__ == "__main__":
    sys.exit(main())
