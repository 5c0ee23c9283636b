"""The `vlmfit fit`, `generate` and `evaluate` commands on a tiny Cornell setup."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import optim
import vlmfit
from app.cli import main

SIZE = 12


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fitcli")
    train, held = optim.cornell_views(SIZE)
    vlmfit.save_views(train[:2], str(d / "views.json"))
    vlmfit.save_views(held[1:2], str(d / "held.json"))
    scene = vlmfit.load_scene("cornell", width=SIZE, height=SIZE)
    mask = np.isin(np.array(scene.names)[scene.ids], ("floor", "ceiling", "back_wall",
                                                      "red_wall", "green_wall"))
    vlmfit.save_vlm(vlmfit.vlm_from_scene(scene, 0, mask=mask), str(d / "start.ply"))
    # an artist target: the start VLM's own image, 20 % brighter
    img = vlmfit.render_view(scene, vlmfit.load_vlm(str(d / "start.ply")), train[0].camera,
                             train[0].lights, indirect_only=True).indirect
    vlmfit.write_exr(str(d / "t0.exr"), 1.2 * img)
    vlmfit.write_exr(str(d / "t1.exr"), 1.2 * img)
    return d


def test_fit_with_targets_colours_only(files, capsys):
    out = files / "fit"
    rc = main(["fit", "--vlm", str(files / "start.ply"), "--views", str(files / "views.json"),
               "--targets", str(files / "t0.exr"), str(files / "t1.exr"), "--colors-only",
               "--steps", "3", "--pixels", "64", "--out", str(out)])
    assert rc == 0
    for name in ("vlm.ply", "start.ply", "loss.png", "summary.json", "target_0.png",
                 "start_0.png", "fit_0.png", "error_0.png", "fit_1.exr", "checkpoint.npz"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    assert s["positions"] == "frozen" and s["fit"]["status"] in ("converged", "max_steps")
    v0, v1 = vlmfit.load_vlm(str(files / "start.ply")), vlmfit.load_vlm(str(out / "vlm.ply"))
    np.testing.assert_array_equal(np.asarray(v0.vertices), np.asarray(v1.vertices))
    assert "fit:" in capsys.readouterr().out


def test_fit_rejects_nan_target(files, capsys):
    img = vlmfit.read_image(str(files / "t0.exr"))
    img[2, 3] = np.nan
    import OpenImageIO as oiio  # vlmfit.write_exr refuses NaN, so write it raw

    path = str(files / "bad.exr")
    o = oiio.ImageOutput.create(path)
    o.open(path, oiio.ImageSpec(img.shape[1], img.shape[0], 3, "float"))
    o.write_image(np.ascontiguousarray(img, np.float32))
    o.close()
    rc = main(["fit", "--vlm", str(files / "start.ply"), "--views", str(files / "views.json"),
               "--targets", str(files / "bad.exr"), str(files / "t1.exr"),
               "--out", str(files / "bad")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err
    assert not os.path.exists(files / "bad" / "vlm.ply")


@pytest.mark.slow
def test_generate_and_evaluate(files, capsys):
    out = files / "gen"
    rc = main(["generate", "--views", str(files / "views.json"), "--budget", "30",
               "--heldout", str(files / "held.json"), "--spp", "16", "--steps", "2",
               "--pixels", "48", "--out", str(out)])
    assert rc == 0
    vlm = vlmfit.load_vlm(str(out / "vlm.ply")).validate()
    assert vlm.num_faces == 30
    s = json.loads((out / "summary.json").read_text())
    assert len(s["heldout"]) == 1 and np.isfinite(s["heldout"][0]["fit_rel_l2"])
    capsys.readouterr()
    rc = main(["evaluate", "--vlm", str(out / "vlm.ply"), "--views", str(files / "held.json"),
               "--spp", "16", "--json", str(out / "eval.json")])
    assert rc == 0
    rows = json.loads((out / "eval.json").read_text())["views"]
    assert len(rows) == 1 and rows[0]["rel_l2"] > 0 and np.isfinite(rows[0]["psnr"])
    assert "rel_L2" in capsys.readouterr().out


PAINT_SIZE = 24


@pytest.fixture(scope="module")
def painted(tmp_path_factory):
    """`vlmfit edit --export` images of the Cornell VLM at 2 views, painted in code: in
    the region R where the red wall's VLM faces give over a quarter of the light, the
    red wall's share is doubled (the painter asks for a stronger red bounce there); the
    rest of the picture is left as exported."""
    d = tmp_path_factory.mktemp("paint")
    train, _ = optim.cornell_views(PAINT_SIZE)
    views = train[:2]
    vlmfit.save_views(views, str(d / "views.json"))
    scene = vlmfit.load_scene("cornell", width=PAINT_SIZE, height=PAINT_SIZE)
    vlm = vlmfit.cornell_vlm(scene)
    vlmfit.save_vlm(vlm, str(d / "start.ply"))
    assert main(["edit", "--vlm", str(d / "start.ply"), "--views", str(d / "views.json"),
                 "--export", str(d / "export")]) == 0
    exposures = vlmfit.load_paint_exposures(str(d / "export" / "paint.json"))
    red = np.asarray(vlm.ids) == scene.names.index("red_wall")
    only_red = vlm.with_colors(np.where(red[:, None], np.asarray(vlm.colors), 0.0))
    rows = []
    for k, v in enumerate(views):
        def render(m):
            return np.asarray(vlmfit.render_view(scene, m, v.camera, v.lights,
                                                 indirect_only=True, model="shadowed").indirect,
                              np.float64)

        full, part = render(vlm), render(only_red)
        region = part.sum(-1) > 0.25 * full.sum(-1)
        assert 20 < region.sum() < 0.5 * region.size  # a region, not the whole picture
        exported = vlmfit.read_image(str(d / "export" / f"paint_{k}.png"))
        shown = vlmfit.internal.paint_decode(exported, exposures[k])
        paint = np.where(region[..., None], shown + part, shown)
        vlmfit.write_png(str(d / f"painted_{k}.png"),
                         vlmfit.internal.paint_encode(paint, exposures[k]) / 255.0, linear=False)
        rows.append({"view": v, "full": full, "part": part, "region": region})
    return d, scene, vlm, red, rows


def _fit_painted(d, out, *extra):
    return main(["fit", "--vlm", str(d / "start.ply"), "--views", str(d / "views.json"),
                 "--targets", str(d / "painted_0.png"), str(d / "painted_1.png"),
                 "--paint", str(d / "export" / "paint.json"), "--colors-only", "--steps", "20",
                 "--pixels", "256", "--out", str(d / out), *extra])


def test_a_painted_region_moves_only_that_regions_light(painted):
    d, scene, vlm, red, rows = painted
    assert _fit_painted(d, "fit", "--ridge", "0") == 0
    fit = vlmfit.load_vlm(str(d / "fit" / "vlm.ply"))
    assert fit.names == scene.names  # the fitted file names its objects
    for r in rows:
        v = r["view"]
        img = np.asarray(vlmfit.render_view(scene, fit, v.camera, v.lights,
                                            indirect_only=True, model="shadowed").indirect,
                         np.float64)
        change = np.abs(img - r["full"]).sum(-1)
        inside, outside = change[r["region"]].mean(), change[~r["region"]].mean()
        asked = r["part"].sum(-1)[r["region"]].mean()
        assert inside > 0.5 * asked  # most of the painted change is carried
        assert outside < 0.35 * inside  # the light moves where it was painted
        assert outside < 0.05 * r["full"].sum(-1)[~r["region"]].mean()


def test_fit_objects_frees_only_those_faces(painted):
    d, scene, vlm, red, rows = painted
    assert _fit_painted(d, "fit_red", "--objects", "red_wall") == 0
    fit = vlmfit.load_vlm(str(d / "fit_red" / "vlm.ply"))
    c0, c1 = np.asarray(vlm.colors), np.asarray(fit.colors)
    np.testing.assert_array_equal(c1[~red], c0[~red])
    np.testing.assert_array_equal(np.asarray(fit.vertices), np.asarray(vlm.vertices))
    for r in rows:  # the red wall's faces alone carry part of the painted change
        v = r["view"]
        img = np.asarray(vlmfit.render_view(scene, fit, v.camera, v.lights,
                                            indirect_only=True, model="shadowed").indirect,
                         np.float64)
        gained = (img - r["full"]).sum(-1)[r["region"]].mean()
        assert gained > 0.3 * r["part"].sum(-1)[r["region"]].mean()
    assert main(["fit", "--vlm", str(d / "start.ply"), "--views", str(d / "views.json"),
                 "--objects", "nothing", "--out", str(d / "bad")]) == 2
