"""The `vlmfit` command line: `vlmfit <command> --help` for each command.

Each command lives in `app/commands/<name>.py` with a `register(subparsers)`
function that adds its parser and sets `func(args) -> int`. Heavy imports (JAX,
moderngl, optim) happen inside `func`, so `vlmfit --help` stays fast and core-only
use never loads moderngl.

Errors: a :class:`VlmfitError` (bad input) prints `error: <one line>` and exits 2;
Ctrl-C exits 130. A `--distributed` command of several processes runs in a supervised
child (:mod:`app._supervise`): a lost process is one `error:` line and status 75.

Compiled kernels are kept on disk between runs (:mod:`vlmfit._xla_cache`; a command
opts out with `set_defaults(xla_cache=False)`); `VLMFIT_XLA_CACHE=off` turns that off,
`VLMFIT_XLA_CACHE=DIR` moves it.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ("demo", "render", "reference", "view", "report", "fit", "generate", "evaluate",
            "edit")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vlmfit",
        description="Fit Virtual Light Meshes (VLMs) to indirect lighting and preview them.")
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"app.commands.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from importlib.metadata import version

        print(version("vlmfit"))
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from vlmfit import VlmfitError

    if getattr(args, "distributed", False):  # one of several processes: JAX may abort it
        from app._supervise import needs_supervisor, supervise

        if needs_supervisor():
            return supervise(sys.argv[1:] if argv is None else list(argv))
    if getattr(args, "xla_cache", True):
        from vlmfit import enable_compilation_cache

        enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except VlmfitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
