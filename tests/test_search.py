"""The budget search (optim._search) on the Cornell box."""

from __future__ import annotations

import numpy as np
import pytest

import optim
import vlmfit
from optim import _search

SIZE = 16
FIT = dict(max_steps=1, pixels_per_view=32)


@pytest.fixture(scope="module")
def scene():
    return vlmfit.load_scene("cornell", width=SIZE, height=SIZE)


@pytest.fixture(scope="module")
def views():
    train, held = optim.cornell_views(SIZE)
    return [train[0], train[4]], held[:1]


def test_search_budgets_are_log_spaced_and_end_at_the_maximum():
    assert _search.search_budgets(64) == [8, 11, 16, 23, 32, 45, 64]
    assert _search.search_budgets(50, per_octave=1) == [8, 16, 32, 50]
    assert _search.search_budgets(5) == [5]
    with pytest.raises(vlmfit.VlmfitError, match="at least 1"):
        _search.search_budgets(0)


@pytest.mark.parametrize("budget", [8, 30, 64])
def test_start_builder_is_generate_vlm(scene, views, budget):
    build = _search.StartBuilder(scene, views[0])
    a, b = build(budget), optim.generate_vlm(scene, views[0], budget)
    for x, y in ((a.vertices, b.vertices), (a.faces, b.faces), (a.colors, b.colors),
                 (a.ids, b.ids)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_bracket_then_bisection_on_a_known_error_curve(scene, views, monkeypatch):
    """With the fit and the held-out rows stubbed by a known error per budget (not
    monotonic), the search brackets every octave, bisects, and returns the smallest
    passing budget among those tried."""
    train, held = views
    err = {8: 0.9, 11: 0.5, 16: 0.7, 23: 0.45, 32: 0.3, 45: 0.2, 64: 0.1}

    class Fit:
        def __init__(self, vlm):
            self.vlm = vlm

    def fake_eval(scene_, vlm, views_, refs, model=None):
        return [{"rel_l2": err[vlm.num_faces]}], None

    monkeypatch.setattr(_search, "fit", lambda prob, **kw: Fit(prob.start_vlm))
    monkeypatch.setattr(_search, "default_problem",
                        lambda scene_, start, *a, **k: type("P", (), {"start_vlm": start}))
    monkeypatch.setattr(_search, "evaluate_vlm", fake_eval)
    refs = [np.zeros((SIZE, SIZE, 3), np.float32)]
    best, curve = optim.search_budget(scene, train, held, tolerance=0.46, max_budget=64,
                                      targets=refs * 2, heldout_refs=refs)
    tried = [r["budget"] for r in curve]
    assert tried[:3] == [8, 16, 32]  # the bracket: one octave a step; 32 passes
    assert sorted(tried[3:]) == [23]  # then bisection between 16 and 32: 23 passes
    assert best.vlm.num_faces == 23 == min(b for b in tried if err[b] <= 0.46)
    best, curve = optim.search_budget(scene, train, held, tolerance=0.05, max_budget=64,
                                      targets=refs * 2, heldout_refs=refs)
    assert best is None and [r["budget"] for r in curve] == [8, 16, 32, 64]


@pytest.mark.slow
def test_search_returns_the_smallest_passing_budget_and_renders_references_once(
        scene, views, monkeypatch):
    train, held = views
    calls = {"refs": 0, "visible": 0}
    real_refs, real_visible = _search.render_references, _search.visible_faces

    def refs(*a, **k):
        calls["refs"] += 1
        return real_refs(*a, **k)

    def visible(*a, **k):
        calls["visible"] += 1
        return real_visible(*a, **k)

    monkeypatch.setattr(_search, "render_references", refs)
    monkeypatch.setattr(_search, "visible_faces", visible)
    budgets = (8, 12, 16, 24, 32)
    _, curve = optim.search_budget(scene, train, held, tolerance=0.0, budgets=budgets,
                                   spp=8, **FIT)
    # nothing passes: the bracket walk tries every second candidate and the last
    assert [r["budget"] for r in curve] == [8, 16, 32]
    assert calls == {"refs": 2, "visible": 1}
    targets, _ = real_refs(scene, train, spp=8)
    hrefs, _ = real_refs(scene, held, spp=8, seed=1000)
    tol = sorted(r["heldout_rel_l2"] for r in curve)[1]  # some pass, some fail
    best, curve = optim.search_budget(scene, train, held, tolerance=tol, budgets=budgets,
                                      targets=targets, heldout_refs=hrefs, **FIT)
    assert calls["refs"] == 2  # the given references are used
    passing = [r["budget"] for r in curve if r["heldout_rel_l2"] <= tol]
    assert best is not None and best.vlm.num_faces == min(passing)
    assert len({r["budget"] for r in curve}) == len(curve)  # no budget fitted twice
