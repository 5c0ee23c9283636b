"""The one-bounce reference renderer: convergence, agreement with the VLM model where the
VLM is exact (no occlusion of indirect light), one-sided hits, reproducibility, CLI."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from app.cli import main
from vlmfit import Camera, PointLight, Scene, VlmfitError, render_reference


def _quad(a, b, c, d):
    return np.array([[a, b, c], [a, c, d]], np.float32)


def wall_and_floor(width=32, height=32):
    """A floor (y = 0, facing up) and a wall (z = 1, facing -z) meeting at a right angle,
    lit by a point light: every bounce path is unoccluded, so a VLM that copies the two
    quads (offset 0) is exact up to its phase-1 centroid rule."""
    floor = _quad([0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0])
    wall = _quad([0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1])
    tri = np.concatenate([floor, wall])
    albedo = np.array([[0.8, 0.8, 0.8]] * 2 + [[0.7, 0.3, 0.2]] * 2, np.float32)
    cam = Camera((0.5, 0.9, -0.6), (0.5, 0.25, 0.7), (0, 1, 0), np.radians(55), width, height)
    light = PointLight((0.5, 0.5, 0.35), (1.0, 1.0, 1.0))
    return Scene(tri, albedo, np.array([0, 0, 1, 1]), ("floor", "wall"), cam, (light,))


def _compare(scene, ref, subdivisions):
    """(relative L2 of VLM - reference, relative MC error, pooled chi^2 ratio) away from
    edges: the ratio sum (vlm - ref)^2 / sum stderr^2 is ~1 when they agree within MC."""
    vlm = vlmfit.vlm_from_scene(scene, subdivisions=subdivisions, offset=0.0)
    v = vlmfit.render_view(scene, vlm, scene.camera, indirect_only=True, gbuffer=ref.gbuffer)
    keep = ~ref.gbuffer.edge_mask(1)
    a, b, s = ref.indirect[keep], v.indirect[keep], ref.stderr[keep]
    norm = np.linalg.norm(a)
    return (float(np.linalg.norm(a - b) / norm), float(np.linalg.norm(s) / norm),
            float(np.sum((a - b) ** 2) / np.sum(s**2)))


def test_wall_and_floor_agree_with_vlm_within_mc_error():
    scene = wall_and_floor()
    ref = render_reference(scene, scene.camera, spp=512, seed=1)
    assert ref.indirect.max() > 0
    rel, mc, chi = _compare(scene, ref, subdivisions=4)
    # measured: rel 0.015, mc 0.016, chi 0.94 (VLM exact up to the centroid rule)
    assert chi < 1.6, (rel, mc, chi)
    assert rel < 1.3 * mc + 0.002


def test_empty_cornell_agrees_with_vlm():
    scene = vlmfit.load_scene("cornell-empty", width=32, height=32)
    ref = render_reference(scene, scene.camera, spp=1024, seed=2)
    rel, mc, chi = _compare(scene, ref, subdivisions=4)
    # 2,560 VLM faces: the centroid rule's error is far below the MC error here
    # (measured: rel 0.025, mc 0.026, chi 0.93; with 160 faces chi 41)
    assert chi < 1.6, (rel, mc, chi)
    assert rel < 1.3 * mc + 0.005 and mc < 0.05
    # too coarse a VLM is visibly off (the phase-1 centroid rule, NOTES.md)
    rel2, _, chi2 = _compare(scene, ref, subdivisions=2)
    assert chi2 > 4 * chi and rel2 > 2 * rel


def test_error_falls_as_inverse_sqrt_spp():
    scene = vlmfit.load_scene("cornell-empty", width=16, height=16)
    truth = render_reference(scene, scene.camera, spp=8192, seed=100).indirect
    errs = {}
    for spp in (16, 256):
        runs = [render_reference(scene, scene.camera, spp=spp, seed=s, sampler="random")
                for s in (1, 2)]
        errs[spp] = np.sqrt(np.mean([np.mean((r.indirect - truth) ** 2) for r in runs]))
        # the i.i.d. standard error is calibrated: sum err^2 / sum stderr^2 ~ 1
        ratio = np.mean([np.sum((r.indirect - truth) ** 2) / np.sum(r.stderr**2)
                         for r in runs])
        assert 0.6 < ratio < 1.5, (spp, ratio)
    assert 3.0 < errs[16] / errs[256] < 5.3, errs  # 1/sqrt(spp): 4
    # the shifted lattice is at least as good as random at the same spp, and its
    # replicate-based error estimate is calibrated too
    lat = [render_reference(scene, scene.camera, spp=256, seed=s) for s in (1, 2, 3)]
    err_lat = np.sqrt(np.mean([np.mean((r.indirect - truth) ** 2) for r in lat]))
    assert err_lat < errs[256]
    ratio = np.mean([np.sum((r.indirect - truth) ** 2) / np.sum(r.stderr**2) for r in lat])
    assert 0.5 < ratio < 2.0, ratio


def test_back_faces_bring_no_light():
    # A floor under a quad that faces up, a light above: the floor sees only the quad's
    # back (one-sided, black), so its indirect light is exactly zero. Turning the quad
    # over and putting the light between the two gives the floor indirect light.
    floor = _quad([-1, 0, -1], [-1, 0, 1], [1, 0, 1], [1, 0, -1])
    up = _quad([-0.3, 0.5, -0.3], [-0.3, 0.5, 0.3], [0.3, 0.5, 0.3], [0.3, 0.5, -0.3])
    cam = Camera((0.0, 2.0, -0.5), (0.0, 0.0, 0.0), (0, 1, 0), np.radians(60), 16, 16)
    alb = np.full((4, 3), 0.8, np.float32)
    ids = np.array([0, 0, 1, 1])
    lit_above = Scene(np.concatenate([floor, up]), alb, ids, ("floor", "quad"), cam,
                      (PointLight((0.0, 1.0, 0.0), (1.0, 1.0, 1.0)),))
    res = render_reference(lit_above, cam, spp=64)
    floor_px = res.gbuffer.ids.reshape(16, 16) == 0
    assert floor_px.any()
    assert np.all(res.indirect[floor_px] == 0.0)
    assert res.direct[floor_px].max() > 0
    down = up[:, [0, 2, 1]]
    lit_between = Scene(np.concatenate([floor, down]), alb, ids, ("floor", "quad"), cam,
                        (PointLight((0.0, 0.25, 0.0), (1.0, 1.0, 1.0)),))
    res2 = render_reference(lit_between, cam, spp=64)
    assert res2.indirect[res2.gbuffer.ids.reshape(16, 16) == 0].mean() > 1e-3


def test_reproducible_and_independent_of_batching_and_threads():
    scene = vlmfit.load_scene("cornell", width=12, height=10)
    a = render_reference(scene, scene.camera, spp=32, seed=7)
    b = render_reference(scene, scene.camera, spp=32, seed=7, batch_rays=100, threads=1)
    c = render_reference(scene, scene.camera, spp=32, seed=8)
    np.testing.assert_allclose(a.indirect, b.indirect, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(a.stderr, b.stderr, rtol=1e-4, atol=1e-7)
    assert not np.allclose(a.indirect, c.indirect)
    assert a.indirect.shape == (10, 12, 3) and a.direct.shape == (10, 12, 3)
    assert a.spp == 32 and a.rays >= 12 * 10 * 32 * 0.5
    np.testing.assert_array_equal(a.direct, c.direct)


def test_direct_matches_render_view():
    scene = vlmfit.load_scene("cornell", width=16, height=16)
    ref = render_reference(scene, scene.camera, spp=4)
    view = vlmfit.render_view(scene, vlmfit.cornell_vlm(scene), scene.camera,
                              gbuffer=ref.gbuffer)
    np.testing.assert_allclose(ref.direct, view.direct, rtol=1e-5, atol=1e-6)


def test_supersample_splits_spp_and_progress_is_called():
    scene = vlmfit.load_scene("cornell-empty", width=8, height=8)
    calls = []
    res = render_reference(scene, scene.camera, spp=10, supersample=2,
                           progress=lambda d, t: calls.append((d, t)), batch_rays=64)
    assert res.gbuffer.spp == 4
    assert res.spp == 12  # ceil(10 / 4) = 3 per G-buffer sample (3 replicates of 1)
    assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1] > 0
    assert len(calls) > 2
    assert all(d2 >= d1 for (d1, _), (d2, _) in zip(calls, calls[1:]))


@pytest.mark.parametrize("spp", [0, -3, 2.5, True])
def test_bad_spp(spp):
    scene = vlmfit.load_scene("cornell-empty", width=4, height=4)
    with pytest.raises(VlmfitError, match="spp"):
        render_reference(scene, scene.camera, spp=spp)


def test_bad_sampler():
    scene = vlmfit.load_scene("cornell-empty", width=4, height=4)
    with pytest.raises(VlmfitError, match="sampler"):
        render_reference(scene, scene.camera, spp=4, sampler="sobol")


def test_cli_reference_writes_outputs(tmp_path, capsys):
    out = tmp_path / "t.exr"
    rc = main(["reference", "--scene", "cornell", "--size", "12", "8", "--spp", "8",
               "--seed", "3", "--quiet", "--out", str(out),
               "--direct-out", str(tmp_path / "d.exr"), "--gbuffer-out", str(tmp_path / "gb"),
               "--stderr-out", str(tmp_path / "s.exr")])
    assert rc == 0
    img = vlmfit.read_image(str(out))
    assert img.shape == (8, 12, 3)
    scene = vlmfit.load_scene("cornell", width=12, height=8)
    ref = render_reference(scene, scene.camera, spp=8, seed=3)
    np.testing.assert_array_equal(img, ref.indirect)
    for name in ("t.png", "d.exr", "d.png", "s.exr", "gb/position.exr", "gb/normal.exr",
                 "gb/albedo.exr", "gb/ids.exr", "gb/coverage.exr"):
        assert (tmp_path / name).is_file(), name
    assert "M rays/s" in capsys.readouterr().out


def test_cli_reference_with_view_file(tmp_path):
    view = tmp_path / "v.json"
    scene = vlmfit.load_scene("cornell", width=10, height=6)
    vlmfit.save_views([vlmfit.scene_view(scene)], str(view))
    rc = main(["reference", "--view", str(view), "--spp", "4", "--quiet",
               "--out", str(tmp_path / "t.exr")])
    assert rc == 0
    assert vlmfit.read_image(str(tmp_path / "t.exr")).shape == (6, 10, 3)


@pytest.mark.parametrize("argv, needle", [
    (["--spp", "0"], "--spp"),
    (["--spp", "-5"], "--spp"),
    (["--supersample", "0"], "--supersample"),
    (["--view", "/nonexistent/v.json"], "not found"),
    (["--view-index", "3"], "--view-index"),
])
def test_cli_reference_errors(tmp_path, capsys, argv, needle):
    out = tmp_path / "t.exr"
    rc = main(["reference", "--size", "4", "4", "--quiet", "--out", str(out)] + argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("error:") and needle in err
    assert not out.exists()


def test_cli_reference_rejects_non_exr(tmp_path, capsys):
    rc = main(["reference", "--spp", "4", "--quiet", "--out", str(tmp_path / "t.png")])
    assert rc == 2 and ".exr" in capsys.readouterr().err


@pytest.mark.slow
def test_empty_cornell_64px_high_spp():
    scene = vlmfit.load_scene("cornell-empty", width=64, height=64)
    ref = render_reference(scene, scene.camera, spp=4096, seed=5)
    rel, mc, chi = _compare(scene, ref, subdivisions=4)
    assert chi < 1.5 and rel < 0.01, (rel, mc, chi)


def test_no_lights_and_nothing_in_view():
    scene = vlmfit.load_scene("cornell-empty", width=6, height=6)
    dark = render_reference(scene, scene.camera, lights=(), spp=8)
    assert np.all(dark.indirect == 0) and np.all(dark.direct == 0)
    away = Camera((0.278, 0.273, -0.8), (0.278, 0.273, -2.0), (0, 1, 0), np.radians(30), 6, 6)
    empty = render_reference(scene, away, spp=8)
    assert not empty.gbuffer.coverage.any()
    assert np.all(empty.indirect == 0) and np.all(empty.stderr == 0) and empty.rays == 0


def test_single_lattice_uses_the_iid_error_estimate():
    scene = vlmfit.load_scene("cornell-empty", width=8, height=8)
    one = render_reference(scene, scene.camera, spp=64, replicates=1)
    four = render_reference(scene, scene.camera, spp=64)
    assert np.all(np.isfinite(one.stderr)) and one.stderr.mean() > 0
    assert one.stderr.mean() > four.stderr.mean()  # conservative for a lattice
    single = render_reference(scene, scene.camera, spp=1)
    assert single.spp == 1 and np.all(np.isnan(single.stderr[single.gbuffer.pixel_coverage > 0]))


def test_reference_command_reports_its_progress(tmp_path, capsys):
    """Captured output is not a terminal: progress is a log line (at most every 10 s) and
    one at the end, not a redrawn bar; `--quiet` none."""
    from app.cli import main

    out = str(tmp_path / "ref.exr")
    args = ["reference", "--scene", "cornell", "--size", "8", "8", "--spp", "4",
            "--out", out]
    assert main(args) in (0, None)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("reference:")]
    assert 1 <= len(lines) <= 3 and lines[-1].startswith("reference: 256/256 ray"), err
    assert "\r" not in err and "<" not in err  # no bar (tqdm's "elapsed<remaining")
    assert main([*args, "--quiet"]) in (0, None)
    assert "reference:" not in capsys.readouterr().err
