"""The recipe strings of `experiments.studies.fit_generalise` (which fit settings a row runs)."""

from __future__ import annotations

import pytest


def test_fit_generalise_recipes_parse():
    from experiments.studies.fit_generalise import Recipe, parse_recipe

    assert parse_recipe("default") == Recipe()
    r = parse_recipe("p2048,s0,r1e-4,spp1024,frozen,nogain")
    assert (r.pixels, r.steps, r.ridge, r.spp, r.positions, r.ridge_gain) == \
        (2048, 0, 1e-4, 1024, "frozen", False)
    assert parse_recipe("gain").ridge_gain and not Recipe().ridge_gain
    with pytest.raises(ValueError, match="unknown recipe token"):
        parse_recipe("p256,x")
