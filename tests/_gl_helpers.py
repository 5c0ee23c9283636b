"""Helpers of the GL tests (test_render_gl*.py); their fixtures are in conftest.py."""

from __future__ import annotations

import numpy as np


def padded_bounds(scene):
    lo, hi = scene.bounds
    pad = 1e-3 * float((hi - lo).max()) + 1e-6
    return np.stack([lo - pad, hi + pad])


def count_objects(ctx):
    """Wrap the context's factories so that every GL object made is recorded."""
    made = []
    names = ("buffer", "texture", "depth_texture", "renderbuffer", "depth_renderbuffer",
             "framebuffer", "program", "compute_shader", "vertex_array", "sampler", "query")

    def wrap(name):
        orig = getattr(type(ctx), name)

        def factory(*args, **kwargs):
            obj = orig(ctx, *args, **kwargs)
            made.append(obj)
            return obj

        return factory

    for name in names:
        setattr(ctx, name, wrap(name))
    return made, names


def released(obj):
    return type(obj.mglo).__name__ == "InvalidObject"
