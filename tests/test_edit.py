"""Per-object bounce gain and tint (vlmfit.edit_objects) and the `vlmfit edit` command."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from app.cli import main
from vlmfit import VlmfitError


def test_edit_scales_only_the_named_objects(cornell):
    vlm = vlmfit.cornell_vlm(cornell)
    ids = np.asarray(vlm.ids)
    red, green = cornell.names.index("red_wall"), cornell.names.index("green_wall")
    out = vlmfit.edit_objects(vlm, ["red_wall", str(green)], gain=2.0, tint=(0.5, 1, 3),
                              names=cornell.names)
    assert out.names == cornell.names
    c0, c1 = np.asarray(vlm.colors), np.asarray(out.colors)
    sel = np.isin(ids, [red, green])
    np.testing.assert_allclose(c1[sel], c0[sel] * [1.0, 2.0, 6.0], rtol=1e-6)
    np.testing.assert_array_equal(c1[~sel], c0[~sel])
    assert vlmfit.object_ids(out, ["green_wall", "red_wall", "red_wall"]) == (green, red)


def test_edit_errors_are_one_line(cornell):
    vlm = vlmfit.cornell_vlm(cornell)
    for objects, match in ((["purple"], "no object named 'purple'"),
                           (["99"], "no faces of object id 99"), ([], "no objects")):
        with pytest.raises(VlmfitError, match=match) as exc:
            vlmfit.edit_objects(vlm, objects, names=cornell.names)
        assert "\n" not in str(exc.value)
    with pytest.raises(VlmfitError, match=">= 0"):
        vlmfit.edit_objects(vlm, ["floor"], gain=-1, names=cornell.names)
    with pytest.raises(VlmfitError, match="3 numbers"):
        vlmfit.internal.edit_factors(vlm, (0,), tint=(1, 1))


def test_an_edit_scales_exactly_that_objects_share_of_the_light(cornell):
    """Colours enter linearly: edited - start = (gain * tint - 1) x (the image of the
    VLM with only that object's faces lit), rendered independently."""
    vlm = vlmfit.cornell_vlm(cornell)
    red = cornell.names.index("red_wall")
    sel = np.asarray(vlm.ids) == red
    only = vlm.with_colors(np.where(sel[:, None], np.asarray(vlm.colors), 0.0))
    edited = vlmfit.edit_objects(vlm, ["red_wall"], gain=1.5, tint=(0.2, 1.0, 4.0),
                                 names=cornell.names)
    img = {k: np.asarray(vlmfit.render_view(cornell, v, cornell.camera, model="shadowed",
                                            indirect_only=True).indirect, np.float64)
           for k, v in (("start", vlm), ("only", only), ("edited", edited))}
    expect = img["start"] + img["only"] * (np.array([0.3, 1.5, 6.0]) - 1.0)
    scale = np.abs(img["edited"]).max()
    assert np.abs(img["only"]).max() > 0.05 * scale  # the red wall lights the view
    np.testing.assert_allclose(img["edited"], expect, atol=2e-5 * scale)


def test_edit_cli_round_trip(tmp_path, cornell, capsys):
    src, dst = str(tmp_path / "v.ply"), str(tmp_path / "e.glb")
    vlm = vlmfit.cornell_vlm(cornell)
    vlmfit.save_vlm(vlm, src)  # no names in the file: the scene's are used and written
    assert main(["edit", "--vlm", src, "--object", "red_wall", "green_wall", "--gain", "0.5",
                 "--tint", "0", "0", "1", "--out", dst]) == 0
    out = vlmfit.load_vlm(dst)
    assert out.names == cornell.names
    sel = np.isin(np.asarray(vlm.ids), [cornell.names.index(n) for n in
                                        ("red_wall", "green_wall")])
    np.testing.assert_allclose(np.asarray(out.colors)[sel],
                               np.asarray(vlm.colors)[sel] * [0, 0, 0.5], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.colors)[~sel], np.asarray(vlm.colors)[~sel])
    # a second edit reads the names from the file itself, by id too
    assert main(["edit", "--vlm", dst, "--object", "3", "--gain", "2", "--out", dst]) == 0
    again = vlmfit.load_vlm(dst)
    red = np.asarray(vlm.ids) == 3
    np.testing.assert_allclose(np.asarray(again.colors)[red],
                               np.asarray(vlm.colors)[red] * [0, 0, 1.0], rtol=1e-6)
    capsys.readouterr()
    assert main(["edit", "--vlm", dst, "--object", "nope", "--out", dst]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no object named 'nope'") and err.count("\n") == 1
    assert main(["edit", "--vlm", dst]) == 2
