"""A persistent XLA compilation cache for the command line and scripts.

vlmfit's kernels are compiled per shape: the fast grid builder alone compiles over 30
(one per width bucket of its batches), which makes a process's first
`build_grid(100^3, 100k lights)` take 9-10 s against about 2 s for the next one
(measured on the 2-core CPU machine). JAX can keep compiled executables on disk; with
them a later process's first build took 3.8-4.8 s (2.7-3.5 s at 50^3 against 7.4-8.1 s),
the rest being tracing and lowering, which JAX does again in every process.

`vlmfit` commands turn the cache on (except `vlmfit report`, whose timings include
every first compilation by design); library users call :func:`enable_compilation_cache`
themselves: it changes JAX's global configuration.
"""

from __future__ import annotations

import os
import warnings

ENV = "VLMFIT_XLA_CACHE"
_OFF = ("", "0", "off", "false", "no", "none")


def default_cache_dir() -> str | None:
    """The cache folder: `$VLMFIT_XLA_CACHE` if set (`0`, `off`, `false`, `no`, `none` or
    empty: no cache, None), else `$XDG_CACHE_HOME/vlmfit/xla`, else
    `~/.cache/vlmfit/xla`."""
    env = os.environ.get(ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else os.path.abspath(os.path.expanduser(env))
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "vlmfit", "xla")


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Keep JAX's compiled executables in the folder `path` (default
    :func:`default_cache_dir`), for every compilation (JAX's own default skips those
    under 1 s, which is all of vlmfit's kernels). Returns the folder in use, or None
    where the cache is off. A folder the caller already gave JAX is left as it is. A
    folder that cannot be made only warns: the cache is an optimisation, never a
    reason to fail."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    path = default_cache_dir() if path is None else os.path.abspath(os.path.expanduser(path))
    if path is None:
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        warnings.warn(f"vlmfit: no XLA compilation cache ({path}: {exc.strerror or exc})",
                      stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
