"""`occlusion_keep`: the full occlusion estimator only for each receiver's pairs of
largest form factor, one ray for the rest, none where the form factor is 0; against the
every-pair estimator on the Cornell box."""

from __future__ import annotations

import numpy as np
import pytest

import vlmfit
from vlmfit import VlmfitError
from vlmfit._visibility.occlusion_pairs import columns, pair_form_factors, split_pairs


def _big(keep):
    return vlmfit.ShadingModel(indirect_shadows=True, occlusion_spacing=0.1,
                               occlusion_weighting="form_factor", occlusion_slack=0.01,
                               exclusion="visibility", occlusion_keep=keep)


@pytest.fixture(scope="module")
def cornell():
    scene = vlmfit.load_scene("cornell", width=14, height=14)
    vlm = vlmfit.vlm_from_scene(scene, max_edge=0.25)
    gb = vlmfit.render_gbuffer(scene, scene.camera)
    p, n, _, _ = gb.covered()
    return scene, vlm, p, n


def test_split_pairs_takes_the_fewest_largest_pairs_reaching_keep():
    ff = np.array([[0.1, 0.5, 0.0, 0.3, 0.1],
                   [0.0, 0.0, 0.0, 0.0, 0.0],
                   [0.0, 0.0, 0.2, 0.0, 0.0]])
    order, n_full, n_pos = split_pairs(ff, 0.8)
    np.testing.assert_array_equal(order[0, :2], [1, 3])
    np.testing.assert_array_equal(n_full, [2, 0, 1])
    np.testing.assert_array_equal(n_pos, [4, 0, 1])
    assert split_pairs(ff, 0.81)[1][0] == 3
    assert split_pairs(ff, 1.0)[1][0] == 4
    cols, ok = columns(order, n_full, n_pos)  # the tail, left-aligned
    assert cols.shape == (3, 2)
    assert sorted(cols[0][ok[0]]) == [0, 4] and not ok[1].any() and not ok[2].any()


def test_pair_form_factors_match_the_dense_form_factor(cornell):
    scene, vlm, p, n = cornell
    faces = np.array([[0, 5, vlm.num_faces], [3, 3, -1]] * 3)
    got = pair_form_factors(p[:6], n[:6], vlm.triangles, faces, rows_per_call=4)
    dense = np.asarray(vlmfit.form_factor(p[:6].astype(np.float32), n[:6].astype(np.float32),
                                          np.asarray(vlm.triangles, np.float32)))
    want = np.where((faces >= 0) & (faces < vlm.num_faces),
                    np.take_along_axis(dense, np.clip(faces, 0, vlm.num_faces - 1), 1), 0)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-8)


def test_keep_one_shades_exactly_as_every_pair(cornell):
    """With `keep = 1` every pair of form factor > 0 gets the full estimator; the
    others (no ray) add nothing to the image."""
    scene, vlm, _, _ = cornell
    cam = scene.camera
    every = vlmfit.render_view(scene, vlm, cam, model=_big(None), indirect_only=True)
    kept = vlmfit.render_view(scene, vlm, cam, model=_big(1.0), indirect_only=True)
    np.testing.assert_array_equal(kept.indirect, every.indirect)


def test_kept_pairs_are_exact_and_the_rest_within_the_bound(cornell):
    """Full pairs carry the every-pair value; per receiver the form-factor-weighted
    difference is at most `(1 - keep)` of its form-factor sum; fewer rays are cast."""
    scene, vlm, p, n = cornell
    keep = 0.9
    counted = vlmfit.Scene(scene.triangles, scene.albedo, scene.ids, scene.names,
                           scene.camera, scene.lights)
    counter = vlmfit.internal.count_rays(counted)
    every = vlmfit.vlm_occlusion(counted, vlm, p, n, **_big(None).occlusion_kwargs(
        vlm.triangles))
    rays_every = counter.rays
    counter.reset()
    kept = vlmfit.vlm_occlusion(counted, vlm, p, n, **_big(keep).occlusion_kwargs(
        vlm.triangles), ray_budget=1 << 12)
    rays_kept = counter.rays
    ff = np.asarray(vlmfit.form_factor(p.astype(np.float32), n.astype(np.float32),
                                       np.asarray(vlm.triangles, np.float32)), np.float64)
    order, n_full, _ = split_pairs(ff, keep)
    full = np.zeros(ff.shape, bool)
    np.put_along_axis(full, order, np.arange(ff.shape[1])[None] < n_full[:, None], axis=1)
    np.testing.assert_array_equal(kept[full], every[full])
    np.testing.assert_array_equal(kept[ff == 0], 1.0)
    err = (ff * np.abs(kept - every)).sum(1)
    assert np.all(err <= (1 - keep) * ff.sum(1) + 1e-7)
    assert np.any(kept[~full & (ff > 0)] != every[~full & (ff > 0)])  # the tail is cheaper
    assert rays_kept < 0.75 * rays_every, (rays_kept, rays_every)  # 0.60 measured


def test_candidate_pairs_with_keep_leave_the_sentinel_at_zero(cornell):
    scene, vlm, p, n = cornell
    t = vlm.num_faces
    faces = np.tile(np.array([[t, 0, 1, 2, 3, 4, 5, 6]]), (len(p), 1))
    kw = _big(1.0).occlusion_kwargs(vlm.triangles)
    got = vlmfit.vlm_occlusion_pairs(scene, vlm, p, n, faces, **kw)
    np.testing.assert_array_equal(got[:, 0], 0.0)
    dense = vlmfit.vlm_occlusion(scene, vlm, p, n, **kw)
    ff = np.asarray(vlmfit.form_factor(p.astype(np.float32), n.astype(np.float32),
                                       np.asarray(vlm.triangles, np.float32)))[:, :7]
    np.testing.assert_array_equal(np.where(ff > 0, got[:, 1:], 0),
                                  np.where(ff > 0, dense[:, :7], 0))


def test_keep_is_validated_and_only_gl_hemicubes_refuse_it():
    from render._renderer import _gl_model

    for bad in (0.0, 1.5, float("nan"), True):
        with pytest.raises(VlmfitError, match="occlusion_keep"):
            vlmfit.ShadingModel(occlusion_keep=bad)
    scene = vlmfit.load_scene("cornell", width=4, height=4)
    vlm = vlmfit.cornell_vlm(scene)
    with pytest.raises(VlmfitError, match="occlusion keep"):
        vlmfit.vlm_occlusion(scene, vlm, np.zeros((1, 3)), np.array([[0, 1.0, 0]]), keep=2.0)
    m = vlmfit.ShadingModel(indirect_shadows=True, occlusion_keep=0.9)
    assert m.large_face_occlusion and "0.9 of the form factor" in m.name
    assert m.to_dict()["occlusion_keep"] == 0.9
    assert _gl_model(m, "exact") == m  # the exact rays have the keep split
    with pytest.raises(VlmfitError, match="hemicube"):
        _gl_model(m, "hemicube")


def test_importance_ranks_by_light_and_skips_dark_faces(cornell):
    """With `importance (T,)`, a face of importance 0 adds no light, so its pairs get 1
    without a ray; the bound holds on `F * importance`."""
    scene, vlm, p, n = cornell
    t = vlm.num_faces
    imp = np.where(np.arange(t) % 3 == 0, 0.0, 1.0 + np.arange(t) % 5)
    kw = _big(0.9).occlusion_kwargs(vlm.triangles)
    every = vlmfit.vlm_occlusion(scene, vlm, p, n, **_big(None).occlusion_kwargs(
        vlm.triangles))
    got = vlmfit.vlm_occlusion(scene, vlm, p, n, importance=imp, **kw)
    np.testing.assert_array_equal(got[:, imp == 0], 1.0)
    w = np.asarray(vlmfit.form_factor(p.astype(np.float32), n.astype(np.float32),
                                      np.asarray(vlm.triangles, np.float32)),
                   np.float64) * imp[None]
    assert np.all((w * np.abs(got - every)).sum(1) <= 0.1 * w.sum(1) + 1e-7)
    with pytest.raises(VlmfitError, match="importance"):
        vlmfit.vlm_occlusion(scene, vlm, p, n, importance=-imp, **kw)


def test_coarse_pass_is_exact_where_a_face_is_all_seen_or_all_hidden(cornell):
    """`coarse = 2`: pairs whose samples all agree keep their exact value (1 or 0) with
    fewer rays; the coarse pass errs only on pairs that are partly hidden."""
    scene, vlm, p, n = cornell
    counted = vlmfit.Scene(scene.triangles, scene.albedo, scene.ids, scene.names,
                           scene.camera, scene.lights)
    counter = vlmfit.internal.count_rays(counted)
    kw = _big(None).occlusion_kwargs(vlm.triangles)
    full = vlmfit.vlm_occlusion(counted, vlm, p, n, **kw)
    rays_full = counter.rays
    counter.reset()
    coarse = vlmfit.vlm_occlusion(counted, vlm, p, n, **{**kw, "coarse": 2})
    assert counter.rays < 0.8 * rays_full, (counter.rays, rays_full)
    np.testing.assert_array_equal(coarse[full == 1], 1.0)
    np.testing.assert_array_equal(coarse[full == 0], 0.0)
    wrong = coarse != full
    assert np.all((full[wrong] > 0) & (full[wrong] < 1))
    assert np.mean(np.abs(coarse - full)) < 0.02
    with pytest.raises(VlmfitError, match="coarse"):
        vlmfit.vlm_occlusion(scene, vlm, p[:1], n[:1], **{**kw, "coarse": 1})
    with pytest.raises(VlmfitError, match="occlusion_coarse"):
        vlmfit.ShadingModel(occlusion_coarse=1)
    m = vlmfit.ShadingModel(indirect_shadows=True, occlusion_coarse=4)
    assert m.large_face_occlusion and m.to_dict()["occlusion_coarse"] == 4


def test_large_face_model_is_named_and_refused_by_gl_hemicubes():
    from render._renderer import _gl_model

    m = vlmfit.LARGE_FACE_MODEL
    assert vlmfit.shading_model("large") is m and m.name == "large"
    assert m.occlusion_keep == 0.95 and m.occlusion_coarse == 4
    assert m.exclusion == "visibility" and m.phase1_spacing == 0.5
    assert _gl_model("large") is m
    with pytest.raises(VlmfitError, match="hemicube"):
        _gl_model("large", "hemicube")


def test_cli_takes_model_large_and_gl_hemicubes_refuse_it_in_one_line(tmp_path, capsys):
    import json

    from app import cli

    scene = vlmfit.load_scene("cornell")
    vlmfit.save_vlm(vlmfit.cornell_vlm(scene), str(tmp_path / "v.ply"))
    view = {"camera": {"eye": [0.278, 0.273, -0.8], "target": [0.278, 0.273, 0.0],
                       "up": [0, 1, 0], "fov_y": 39.3, "width": 8, "height": 8},
            "lights": [{"type": "point", "position": [0.278, 0.5, 0.2795],
                        "intensity": [0.5, 0.5, 0.5]}]}
    (tmp_path / "view.json").write_text(json.dumps(view))
    rc = cli.main(["render", "--scene", "cornell", "--vlm", str(tmp_path / "v.ply"), "--view",
                   str(tmp_path / "view.json"), "--backend", "gl", "--model", "large",
                   "--vlm-shadows", "hemicube", "--out", str(tmp_path / "x.exr")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "large model" in err[0] and "exact" in err[0]
    assert not (tmp_path / "x.exr").exists()
    rc = cli.main(["render", "--scene", "cornell", "--vlm", str(tmp_path / "v.ply"), "--view",
                   str(tmp_path / "view.json"), "--backend", "gl", "--model", "large",
                   "--out", str(tmp_path / "x.exr")])  # exact rays, the default
    assert rc == 0 and (tmp_path / "x.exr").exists()
    assert "(gl, large model" in capsys.readouterr().out
