"""The form factor's vertex partials as a compiled CPU kernel (XLA FFI custom call).

XLA CPU fuses no loops with several outputs: the nine partials `dF/d(vertex
coordinate)` of a pair, written in JAX (:mod:`vlmfit._formfactor.grad`), become nine
loops that each recompute the pair. `_form_factor_cpu.cc` computes all nine in one pass
per pair (eight pairs per SIMD step). It is compiled on first use with the system C++
compiler (`CXX`, else `c++`/`g++`/`clang++`) against jaxlib's FFI headers into a cache
folder (`VLMFIT_NATIVE_CACHE`, default `~/.cache/vlmfit`), keyed by the source, the
compiler, jaxlib and the CPU (`-march=native`); the first derivative pays the build (a
few seconds). When no compiler works, the source is missing, or `VLMFIT_NATIVE=0`,
:func:`available` is False and the form factor uses JAX's autodiff.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp

_SOURCE = Path(__file__).with_name("cpu.cc")
_DENSE = "vlmfit_form_factor_partials_dense"
_PAIRS = "vlmfit_form_factor_partials_pairs"
_VJP = "vlmfit_form_factor_vjp_dense"


def _compiler() -> str | None:
    for name in (os.environ.get("CXX"), "c++", "g++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _cache_dir() -> Path:
    root = os.environ.get("VLMFIT_NATIVE_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "vlmfit"


def _cpu_id() -> str:
    """The CPU's feature flags (Linux) or name: `-march=native` builds are per CPU."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    return line
    except OSError:
        pass
    return platform.processor()


def build_library(source: Path, stem: str, cxx: str, flags, key_parts=(),
                  timeout: float = 300) -> Path:
    """Compile C++ `source` into a shared library in the cache folder (once per source,
    compiler, `flags`, `key_parts`, machine and CPU: `stem-KEY.so`) and return its path.
    The build goes to a temporary file renamed into place (a concurrent build writes the
    same bytes). Raises `subprocess.SubprocessError` / `OSError` when it fails."""
    flags = [*flags]
    if platform.machine().lower() in ("x86_64", "amd64", "i386", "i686"):
        flags.append("-march=native")
    key = hashlib.sha256(source.read_bytes() + " ".join(
        [cxx, *flags, *key_parts, platform.machine(), _cpu_id()]).encode()).hexdigest()[:16]
    lib = _cache_dir() / f"{stem}-{key}.so"
    if lib.exists():
        return lib
    lib.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=lib.parent)
    os.close(fd)
    try:
        subprocess.run([cxx, *flags, str(source), "-o", tmp], check=True,
                       capture_output=True, timeout=timeout)
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return lib


def failure_reason(err: Exception) -> str:
    """One line for a failed build or load: the compiler's last stderr line, else the
    error itself."""
    detail = getattr(err, "stderr", b"") or b""
    if isinstance(detail, bytes):
        detail = detail.decode(errors="replace")
    return detail.strip().splitlines()[-1] if detail.strip() else str(err)


def _build(cxx: str) -> Path:
    """Compile the kernel (once per source, compiler and jaxlib) and return the library."""
    return build_library(_SOURCE, "form_factor_cpu", cxx,
                         ["-O3", "-ffp-contract=fast", "-std=c++17", "-shared", "-fPIC",
                          "-pthread", f"-I{jax.ffi.include_dir()}"], [jax.__version__])


_DISABLED = [os.environ.get("VLMFIT_NATIVE", "1") == "0"]


def available() -> bool:
    """Whether the compiled kernel is built, registered with XLA (CPU) and enabled.
    Read when a function is traced: jitted functions keep what they were traced with."""
    return not _DISABLED[0] and _load()


@contextlib.contextmanager
def disabled():
    """Trace with the JAX partials instead of the compiled kernel (benchmarks; affects
    functions first traced inside the block)."""
    before = _DISABLED[0]
    _DISABLED[0] = True
    try:
        yield
    finally:
        _DISABLED[0] = before


@functools.cache
def _load() -> bool:
    cxx = _compiler()
    if cxx is None:
        return False
    try:
        lib = ctypes.cdll.LoadLibrary(str(_build(cxx)))
        jax.ffi.register_ffi_target(_DENSE, jax.ffi.pycapsule(lib.VlmfitFormFactorPartialsDense),
                                    platform="cpu")
        jax.ffi.register_ffi_target(_PAIRS, jax.ffi.pycapsule(lib.VlmfitFormFactorPartialsPairs),
                                    platform="cpu")
        jax.ffi.register_ffi_target(_VJP, jax.ffi.pycapsule(lib.VlmfitFormFactorVjpDense),
                                    platform="cpu")
    except (OSError, subprocess.SubprocessError, AttributeError) as err:
        logging.getLogger("vlmfit").warning(
            "form factor: the compiled gradient kernel could not be built or loaded (%s); "
            "gradients use JAX's autodiff (slower)", failure_reason(err))
        return False
    return True


def dense_partials(points, normals, tri9, f):
    """`(9, N, T)` partials `dF/d(tri coordinate)`: `points`, `normals` `(N, 3)`, `tri9`
    `(9, T)` (vertex-major coordinates `a.x, a.y, ..., c.z`), `f` `(N, T)` float32."""
    out = jax.ShapeDtypeStruct((9,) + f.shape, jnp.float32)
    return jax.ffi.ffi_call(_DENSE, out, vmap_method="sequential")(points, normals, tri9, f)


def pairs_partials(x15, f):
    """`(9, M)` partials of matched pairs: `x15` `(15, M)` = the coordinates of `p, n, a,
    b, c`, `f` `(M,)` float32."""
    out = jax.ShapeDtypeStruct((9,) + f.shape, jnp.float32)
    return jax.ffi.ffi_call(_PAIRS, out, vmap_method="sequential")(x15, f)


def dense_vjp(points, normals, tri9, f, g):
    """Cotangents `(points (N, 3), normals (N, 3), tri9 (9, T))` of all-pairs form
    factors `f (N, T)` for their cotangent `g (N, T)`, one pass per lit pair."""
    n_pts, n_tri = f.shape
    outs = (jax.ShapeDtypeStruct((n_pts, 3), jnp.float32),
            jax.ShapeDtypeStruct((n_pts, 3), jnp.float32),
            jax.ShapeDtypeStruct((9, n_tri), jnp.float32))
    return jax.ffi.ffi_call(_VJP, outs, vmap_method="sequential")(points, normals, tri9, f, g)
