"""`experiments.studies.color_stage_cv.ColourStage` on a synthetic design: the bounded colour
solve recovers known colours, an infinite ridge keeps the anchor, the gain scales it, and
leaving a view out changes what is fitted."""

from __future__ import annotations

import numpy as np


def synthetic(views=3, rows=60, faces=5, seed=0):
    rng = np.random.default_rng(seed)
    n = views * rows
    a = rng.uniform(0.0, 1.0, (n, 3, faces)).astype(np.float32)
    truth = rng.uniform(0.2, 0.9, (faces, 3))
    b = np.einsum("nct,tc->nc", a.astype(np.float64), truth)
    seg = np.array([(k * rows, (k + 1) * rows) for k in range(views)])
    d = {"a": a, "b": b, "seg": seg, "c0": np.full((faces, 3), 0.5),
         "free": np.ones(faces, bool), "pairs": np.zeros((0, 2), int),
         "edge": np.zeros(n, bool)}
    return d, truth


def test_colour_stage_recovers_colours_and_keeps_the_anchor_at_infinite_ridge():
    from experiments.studies.color_stage_cv import ColourStage

    d, truth = synthetic()
    cs = ColourStage(d, pixels_per_view=40)
    assert cs.nv == 2  # the last segment is the held-out view
    fitted = cs.solve(range(cs.nv), "all", "global", 1e-9, gain=False)
    np.testing.assert_allclose(fitted, truth, atol=1e-4)
    assert cs.error(fitted, 2) < 1e-4 < cs.error(cs.c0, 2)
    np.testing.assert_array_equal(cs.solve([0, 1], "all", "global", np.inf, False), cs.c0)
    # the gain: the least-squares multiple of the anchor (uniform 0.5 here)
    g = cs.solve([0, 1], "all", "start", np.inf, True) / cs.c0
    assert np.allclose(g, g[0, 0]) and abs(g[0, 0] - truth.mean() / 0.5) < 0.2


def test_colour_stage_leaves_a_view_out():
    from experiments.studies.color_stage_cv import ColourStage

    d, truth = synthetic(views=4, faces=8)
    # view 1's targets disagree with the others: fitting without it recovers the truth
    a, b = d["seg"][1]
    d["b"][a:b] *= 3.0
    cs = ColourStage(d, pixels_per_view=60)
    without = cs.solve([0, 2], "noedge", "global", 1e-9, False)
    with_it = cs.solve([0, 1, 2], "noedge", "global", 1e-9, False)
    np.testing.assert_allclose(without, truth, atol=1e-3)
    assert cs.error(without, 3) < 1e-3 < cs.error(with_it, 3)
