"""Helpers of the GL tests (test_render_gl*.py); their fixtures are in conftest.py."""

from __future__ import annotations

import numpy as np

from ._parity import allclose_excess, assert_parity, rel_l2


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


def assert_phase1_parity(out_dir, unshadowed, shadowed, want_unshadowed, want_shadowed,
                         shadowed_rel_l2):
    """GPU phase 1 against the JAX model's: without shadows to float precision; with
    shadow maps (against shadow rays) the same faces lit except near shadow boundaries
    (at most 10% disagreeing) and a relative L2 within `shadowed_rel_l2`."""
    assert_parity(out_dir, "radiance_unshadowed", unshadowed[None], want_unshadowed[None],
                  allclose_excess=(allclose_excess(unshadowed, want_unshadowed, rtol=1e-5),
                                   1e-7))
    agree = np.all(np.isclose(shadowed, want_shadowed, rtol=1e-4, atol=1e-6), axis=1)
    assert_parity(out_dir, "radiance_shadowed", shadowed[None], want_shadowed[None],
                  faces_disagreeing=(1.0 - agree.mean(), 0.1),
                  rel_l2=(rel_l2(shadowed, want_shadowed, np.ones(len(want_shadowed), bool)),
                          shadowed_rel_l2))
