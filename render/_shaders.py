"""Shader sources: `.glsl` files under `render/shaders/` with a tiny preprocessor.

One program per file, with `#if defined VERTEX_SHADER`, `FRAGMENT_SHADER` or
`COMPUTE_SHADER` sections (the moderngl-window layout). `#include "name.glsl"` lines are
replaced by that file (from the same folder), each file at most once per program, so
the irradiance include can be shared by every pass. `#define`s given in Python go
right after `#version`.
"""

from __future__ import annotations

import functools
import os
import re

from vlmfit import VlmfitError

SHADER_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "shaders")
GLSL_VERSION = "#version 430 core"
_INCLUDE = re.compile(r'^[ \t]*#include[ \t]+"([^"]+)"[ \t]*$', re.MULTILINE)


@functools.cache
def _read(name: str) -> str:
    path = os.path.join(SHADER_DIR, name)
    try:
        with open(path, encoding="utf-8") as f:
            return f.read()
    except OSError as exc:
        raise VlmfitError(f"shader {path}: cannot read ({exc.strerror})") from exc


def preprocess(name: str, seen: set | None = None) -> str:
    """The text of shader file `name` with its `#include` lines expanded (each file once)."""
    seen = set() if seen is None else seen
    seen.add(name)

    def include(match):
        inc = match.group(1)
        if inc in seen:
            return f"// (already included: {inc})"
        return f"// begin {inc}\n{preprocess(inc, seen)}\n// end {inc}"

    return _INCLUDE.sub(include, _read(name))


def source(name: str, stage: str, defines: dict | None = None) -> str:
    """Full source of one stage (`"VERTEX_SHADER"`, `"FRAGMENT_SHADER"`, `"COMPUTE_SHADER"`)
    of shader file `name`, with `defines` (`{NAME: value}`) prepended."""
    lines = [GLSL_VERSION, f"#define {stage} 1"]
    for key, value in (defines or {}).items():
        lines.append(f"#define {key} {int(value) if isinstance(value, bool) else value}")
    return "\n".join(lines) + "\n#line 1\n" + preprocess(name)


def program(ctx, name: str, defines: dict | None = None):
    """Compile shader file `name` as a vertex + fragment program."""
    try:
        return ctx.program(vertex_shader=source(name, "VERTEX_SHADER", defines),
                           fragment_shader=source(name, "FRAGMENT_SHADER", defines))
    except Exception as exc:  # moderngl.Error
        raise VlmfitError(f"shader {name}: {str(exc).strip()[:2000]}") from exc


def compute(ctx, name: str, defines: dict | None = None):
    """Compile shader file `name` as a compute program."""
    try:
        return ctx.compute_shader(source(name, "COMPUTE_SHADER", defines))
    except Exception as exc:  # moderngl.Error
        raise VlmfitError(f"shader {name}: {str(exc).strip()[:2000]}") from exc
