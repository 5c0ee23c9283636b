"""Host work split over processes (vlmfit._parallel.process_share), checked in one process: every
process's share, computed here one after another, reassembles the whole result bit for
bit, and a share casts only its own rays. (Two real processes: tests/test_distributed.py.)"""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from vlmfit._parallel.process_share import light_visibility_share


def _scene(size=12):
    return vlmfit.load_scene("cornell", width=size, height=size)


def test_process_shares_cover_the_items_once():
    for n in (0, 1, 7, 12):
        for p in (1, 2, 3, 5):
            shares = [vlmfit.internal.process_share(n, k, p) for k in range(p)]
            assert shares[0][0] == 0 and shares[-1][1] == n
            assert all(a[1] == b[0] for a, b in zip(shares, shares[1:]))
            assert max(b - a for a, b in shares) - min(b - a for a, b in shares) <= 1
    assert vlmfit.internal.process_share(10) == (0, 10)  # this (only) process
    x = np.arange(6, dtype=np.float64).reshape(3, 2)
    gathered = vlmfit.internal.gather_shares(x)
    assert gathered is not None and np.array_equal(gathered, x)


@pytest.mark.parametrize("supersample", [1, 2])
def test_gbuffer_bands_equal_the_whole_gbuffer_and_cast_only_their_rows(supersample):
    scene = _scene(12)
    cam = scene.camera
    whole = vlmfit.render_gbuffer(scene, cam, supersample, seed=3)
    counter = vlmfit.internal.count_rays(scene)
    per_row = cam.width * whole.spp
    for k in range(3):
        y0, y1 = vlmfit.internal.process_share(cam.height, k, 3)
        before = sum(counter.counts.values())
        band = vlmfit.render_gbuffer(scene, cam, supersample, seed=3, rows=(y0, y1))
        assert sum(counter.counts.values()) - before == (y1 - y0) * per_row
        mine = slice(y0 * per_row, y1 * per_row)
        for f in ("position", "normal", "albedo", "ids", "coverage", "prim"):
            a, b = getattr(band, f), getattr(whole, f)
            assert np.array_equal(a[mine], b[mine]), f
        assert not band.coverage[:y0 * per_row].any() and not band.coverage[mine.stop:].any()
    assert vlmfit.internal.shared_gbuffer(scene, cam).coverage.sum() == \
        vlmfit.render_gbuffer(scene, cam).coverage.sum()
    with pytest.raises(vlmfit.VlmfitError, match="rows must lie within"):
        vlmfit.render_gbuffer(scene, cam, rows=(5, 20))


def test_reference_bands_equal_the_whole_reference():
    scene = _scene(10)
    cam = scene.camera
    whole = vlmfit.render_reference(scene, cam, spp=8, seed=2)
    for k in range(2):
        y0, y1 = vlmfit.internal.process_share(cam.height, k, 2)
        band = vlmfit.render_gbuffer(scene, cam, rows=(y0, y1))
        part = vlmfit.render_reference(scene, cam, spp=8, seed=2, gbuffer=band)
        for f in ("indirect", "direct", "stderr"):
            np.testing.assert_array_equal(getattr(part, f)[y0:y1], getattr(whole, f)[y0:y1])
            assert not np.any(getattr(part, f)[:y0]) and not np.any(getattr(part, f)[y1:])
        assert part.rays < whole.rays
    one = vlmfit.internal.shared_reference(scene, cam, spp=8, seed=2)  # one process: the plain one
    np.testing.assert_array_equal(one.indirect, whole.indirect)


@pytest.mark.parametrize("case", ["centroid", "quadrature", "orders"])
def test_phase1_shares_reassemble_the_whole_visibility(case):
    scene = _scene(8)
    vlm = vlmfit.vlm_from_scene(scene, 0, offset=0.01)
    kw = {"centroid": {}, "quadrature": {"quadrature": 2},
          "orders": {"orders": vlmfit.REAL_SCENE_MODEL.phase1_orders(vlm.triangles)}}[case]
    whole = vlmfit.internal.vlm_light_visibility(scene, vlm, scene.lights, **kw)
    assert whole.shape[0] > 3 and 0 < whole.mean() < 1
    parts = [light_visibility_share(scene, vlm, scene.lights, k, 3, **kw) for k in range(3)]
    assert all(len(p) < len(whole) for p in parts)
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    np.testing.assert_array_equal(vlmfit.internal.shared_light_visibility(scene, vlm, scene.lights,
                                                                 **kw), whole)
