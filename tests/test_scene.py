import numpy as np
import pytest

import vlmfit
from vlmfit import VlmfitError

from .conftest import scene_path


def test_cornell_box_objects_and_albedo(cornell):
    assert cornell.names == ("floor", "ceiling", "back_wall", "red_wall", "green_wall",
                             "short_block", "tall_block")
    assert cornell.num_triangles == 34
    counts = np.bincount(cornell.ids, minlength=7)
    assert counts.tolist() == [2, 2, 2, 2, 2, 12, 12]
    red = cornell.albedo[cornell.object_mask("red_wall")]
    np.testing.assert_array_equal(red, np.tile(np.float32([0.63, 0.065, 0.05]), (2, 1)))
    green = cornell.albedo[cornell.object_mask("green_wall")]
    np.testing.assert_array_equal(green, np.tile(np.float32([0.14, 0.45, 0.091]), (2, 1)))
    white = cornell.albedo[cornell.object_mask("floor")]
    np.testing.assert_array_equal(white, np.tile(np.float32([0.725, 0.71, 0.68]), (2, 1)))


def test_cornell_box_matches_mitsuba_meshes_in_metres(cornell):
    """Same geometry as the test scenes' cornell-box-mitsuba (millimetres there)."""
    lo, hi = cornell.bounds
    np.testing.assert_allclose(lo, [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(hi, [0.556, 0.5488, 0.5592], atol=1e-6)
    for name, obj in [("tall_block", "cbox_largebox.obj"), ("red_wall", "cbox_redwall.obj"),
                      ("floor", "cbox_floor.obj")]:
        ref = vlmfit.load_scene(scene_path("cornell-box-mitsuba", "meshes", obj))
        used = np.unique(ref.triangles.reshape(-1, 3) / 1000.0, axis=0)
        ours = np.unique(cornell.triangles[cornell.object_mask(name)].reshape(-1, 3), axis=0)
        np.testing.assert_allclose(ours, used, atol=1e-6)


def test_cornell_fronts_face_the_room_and_the_camera(cornell):
    n = cornell.normals
    c = cornell.triangles.mean(1)
    walls = cornell.ids < 5
    centre = np.array([0.278, 0.274, 0.28])
    assert np.all(np.einsum("ij,ij->i", n[walls], centre - c[walls]) > 0)
    # every surface the camera sees shows its front side
    o, d = cornell.camera.rays()
    t, prim = cornell.ray_caster.intersect(o, d)
    hit = prim >= 0
    assert hit.mean() > 0.9
    assert np.all(np.einsum("ij,ij->i", n[prim[hit]], d[hit]) < 0)


def test_cornell_default_camera_and_light(cornell):
    cam = cornell.camera
    np.testing.assert_allclose(cam.eye, [0.278, 0.273, -0.8])
    np.testing.assert_allclose(cam.target, [0.278, 0.273, 0.0])
    assert np.degrees(cam.fov_y) == pytest.approx(39.3077)
    fwd, right, up = cam.basis()
    np.testing.assert_allclose(right, np.cross(fwd, [0, 1, 0]))
    (light,) = cornell.lights
    np.testing.assert_allclose(light.position, [0.278, 0.5, 0.2795], rtol=1e-6)
    # the red wall (x = 0.55) is on the left of the image
    o, d = cam.rays()
    t, prim = cornell.ray_caster.intersect(o, d)
    ids = np.where(prim >= 0, cornell.ids[np.maximum(prim, 0)], -1).reshape(48, 48)
    assert ids[24, 1] == cornell.names.index("red_wall")
    assert ids[24, -2] == cornell.names.index("green_wall")


def test_empty_cornell_has_no_blocks():
    s = vlmfit.load_scene("cornell-empty", width=8, height=8)
    assert s.num_triangles == 10 and "tall_block" not in s.names


def test_mcguire_negative_indices_load_correctly():
    s = vlmfit.load_scene(scene_path("cornell-box-mcguire", "CornellBox-Original.obj"))
    lo, hi = s.bounds
    np.testing.assert_allclose(lo, [-1.02, 0.0, -1.04], atol=1e-6)
    np.testing.assert_allclose(hi, [1.0, 1.99, 0.99], atol=1e-6)
    # the luminaire quad (emissive) is dropped: 36 - 2 triangles
    assert s.num_triangles == 34
    assert len(s.names) == 7


def test_obj_albedo_keeps_float_precision():
    s = vlmfit.load_scene(scene_path("cornell-box-mcguire", "CornellBox-Original.obj"))
    k = s.names.index("leftWall")
    np.testing.assert_array_equal(s.albedo[s.ids == k][0], np.float32([0.63, 0.065, 0.05]))


def test_relative_index_rewrite():
    from vlmfit._scene.loader import absolutize_obj_indices

    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 0 0 1\nf 1 -3 -1\nvt 0 0\nf 1/-1 2/-1 4/-1\n"
    out = absolutize_obj_indices(text).splitlines()
    assert out[3] == "f 1 2 3"
    assert out[5] == "f 1 2 4"
    assert out[7] == "f 1/1 2/1 4/1"


def test_scale_and_object_ids_from_a_big_file():
    s = vlmfit.load_scene(scene_path("sponza-dabrovic", "sponza.obj"), scale=0.5)
    assert s.num_triangles == 66450
    np.testing.assert_allclose(s.bounds[1, 0], 17.41724 * 0.5, rtol=1e-5)
    assert len(s.names) > 10 and s.ids.max() == len(s.names) - 1


def test_ply_scene():
    s = vlmfit.load_scene(scene_path("stanford-bunny", "bun_zipper_res4.ply"))
    assert s.num_triangles == 948


def test_gltf_scene(tmp_path):
    import trimesh

    box = trimesh.creation.box((1.0, 2.0, 3.0))
    path = tmp_path / "box.glb"
    trimesh.Scene(box).export(str(path))
    g = vlmfit.load_scene(str(path))
    assert g.num_triangles == 12
    np.testing.assert_allclose(g.bounds, [[-0.5, -1, -1.5], [0.5, 1, 1.5]], atol=1e-6)


@pytest.mark.parametrize("content,err", [(None, "not found"), ("", "no triangles"),
                                         ("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
                                          "non-finite")])
def test_bad_scene_files(tmp_path, content, err):
    path = tmp_path / "bad.obj"
    if content is not None:
        path.write_text(content)
    with pytest.raises(VlmfitError, match=err):
        vlmfit.load_scene(str(path))
