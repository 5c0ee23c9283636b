"""Headless OpenGL contexts for the real-time renderer.

The renderer needs OpenGL 4.3 (shader storage buffers, compute shaders). Headless
contexts come from EGL (Mesa llvmpipe on a machine without a GPU, the vendor driver
elsewhere); an X display (GLX) is the fallback. When no backend gives a 4.3 context
:func:`create_context` raises one :class:`vlmfit.VlmfitError` that says what to install;
the JAX renderer (`vlmfit render --backend jax`) works without any of it.
"""

from __future__ import annotations

import logging

from vlmfit import VlmfitError

log = logging.getLogger(__name__)

REQUIRED_VERSION = 430

_INSTALL_HINT = ("install an OpenGL 4.3 driver with EGL, e.g. `apt-get install libegl1 "
                 "libgl1-mesa-dri` (Mesa llvmpipe works without a GPU), or use "
                 "`--backend jax`")


def check_context(ctx, required: int = REQUIRED_VERSION):
    """Raise :class:`VlmfitError` unless `ctx` is at least OpenGL `required` (e.g. 430)."""
    if ctx.version_code < required:
        renderer = ctx.info.get("GL_RENDERER", "?")
        raise VlmfitError(f"OpenGL {ctx.version_code // 100}.{ctx.version_code % 100 // 10} "
                          f"context ({renderer}) is too old: the renderer needs "
                          f"{required // 100}.{required % 100 // 10}; {_INSTALL_HINT}")
    return ctx


def create_context(backend: str | None = None, required: int = REQUIRED_VERSION):
    """A standalone (headless) moderngl context with at least OpenGL `required`.

    **Arguments:**

    - `backend`: `"egl"` or `"x11"` to force one; `None` tries EGL, then the default
      (GLX on a display).
    - `required`: minimum `version_code` (430 = OpenGL 4.3).

    **Returns:** a `moderngl.Context`. Raises :class:`VlmfitError` (what to install) when
    none can be made.
    """
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover - moderngl is a dependency
        raise VlmfitError(f"moderngl is not importable ({exc}); `pip install moderngl`") from exc
    attempts = [backend] if backend else ["egl", None]
    errors = []
    for b in attempts:
        kwargs = {"standalone": True, "require": required}
        if b:
            kwargs["backend"] = b
        try:
            ctx = moderngl.create_context(**kwargs)
        except Exception as exc:  # noqa: BLE001 - glcontext raises many types
            errors.append(f"{b or 'default'}: {str(exc).splitlines()[0] if str(exc) else exc!r}")
            continue
        try:
            check_context(ctx, required)
        except VlmfitError as exc:
            ctx.release()
            errors.append(f"{b or 'default'}: {exc}")
            continue
        log.debug("OpenGL context %s (%s)", ctx.version_code, ctx.info.get("GL_RENDERER"))
        return ctx
    raise VlmfitError(f"no usable OpenGL {required // 100}.{required % 100 // 10} context "
                      f"({'; '.join(errors)}); {_INSTALL_HINT}")
