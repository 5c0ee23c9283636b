"""glTF 2.0 export/import of VLMs: exact round trip, trimesh reads the same geometry, and
bad input gives a one-line VlmfitError."""

import base64
import json
import os
import pathlib
import struct

import numpy as np
import pytest

import vlmfit
from vlmfit import VLM, VlmfitError


def _random_vlm(rng, v=50, t=40):
    colors = rng.uniform(0, 5, (t, 3)).astype(np.float32)
    colors[0] = [np.float32(1.0000001), np.float32(3.4e38), 0.0]  # HDR, float32 edge cases
    ids = rng.integers(0, 2**31 - 1, t)
    ids[:2] = [0, 2**31 - 1]
    return VLM(vertices=rng.normal(size=(v, 3)) * 3.0, faces=rng.integers(0, v, (t, 3)),
               colors=colors, ids=ids)


def _assert_same(w, v):
    for name in ("vertices", "faces", "colors", "ids"):
        a, b = np.asarray(getattr(w, name)), np.asarray(getattr(v, name))
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_round_trip_is_exact(tmp_path, rng, ext):
    v = _random_vlm(rng)
    path = str(tmp_path / f"v{ext}")
    assert vlmfit.save_vlm(v, path) == path
    _assert_same(vlmfit.load_vlm(path), v)
    # the exact-vertex accessor also keeps vertices no face uses
    v2 = VLM(vertices=np.concatenate([np.asarray(v.vertices), [[9.0, 9.0, 9.0]]]),
             faces=v.faces, colors=v.colors, ids=v.ids)
    vlmfit.save_vlm(v2, path)
    _assert_same(vlmfit.load_vlm(path), v2)


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_trimesh_reads_the_same_geometry_and_colours(tmp_path, rng, ext):
    import trimesh

    v = _random_vlm(rng)
    path = str(tmp_path / f"v{ext}")
    vlmfit.save_vlm(v, path)
    scene = trimesh.load(path, process=False)
    meshes = list(scene.geometry.values()) if isinstance(scene, trimesh.Scene) else [scene]
    assert len(meshes) == 1
    m = meshes[0]
    tri = np.asarray(v.triangles)
    assert m.faces.shape == (v.num_faces, 3) and m.vertices.shape == (3 * v.num_faces, 3)
    np.testing.assert_array_equal(np.asarray(m.triangles, np.float32), tri)
    # COLOR_0 is the display colour min(c, 1) on the three corners of each face (trimesh
    # keeps it beside the material as a float vertex attribute)
    vc = np.asarray(m.visual.vertex_attributes["color"])
    np.testing.assert_array_equal(vc, np.minimum(np.repeat(np.asarray(v.colors), 3, 0), 1.0))
    # the exact HDR light colour as a custom vertex attribute
    light = np.asarray(m.vertex_attributes["_LIGHT_COLOR"])
    np.testing.assert_array_equal(light, np.repeat(np.asarray(v.colors), 3, axis=0))
    # and trimesh's merged mesh has the same surface as the VLM
    merged = trimesh.load(path, force="mesh")
    np.testing.assert_allclose(merged.area, float(np.sum(np.asarray(v.areas))), rtol=1e-5)


def test_cornell_vlm_round_trip_and_ply_equivalence(tmp_path):
    v = vlmfit.cornell_vlm()
    vlmfit.save_vlm(v, str(tmp_path / "c.ply"))
    vlmfit.save_vlm(v, str(tmp_path / "c.glb"))
    _assert_same(vlmfit.load_vlm(str(tmp_path / "c.glb")), vlmfit.load_vlm(str(tmp_path / "c.ply")))


def test_foreign_gltf_is_read_from_geometry(tmp_path, rng):
    """A glTF written by another tool (here trimesh, with a node transform): world-space
    triangles, colour from COLOR_0, ids 0."""
    import trimesh

    m = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
                        faces=[[0, 1, 2], [1, 3, 2]], process=False)
    m.visual.vertex_colors = np.array([[255, 0, 0, 255], [255, 0, 0, 255], [255, 0, 0, 255],
                                       [0, 0, 255, 255]], np.uint8)
    shift = np.eye(4)
    shift[:3, 3] = [0.0, 0.0, 2.5]
    scene = trimesh.Scene()
    scene.add_geometry(m, transform=shift)
    path = str(tmp_path / "foreign.glb")
    scene.export(path)
    w = vlmfit.load_vlm(path)
    assert w.num_faces == 2
    np.testing.assert_allclose(np.asarray(w.triangles)[..., 2], 2.5)
    np.testing.assert_allclose(np.sort(np.asarray(w.areas)), [0.5, 0.5], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(w.colors)[0], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(w.ids), [0, 0])


def test_edited_geometry_is_read_from_positions(tmp_path, rng):
    """Extras that no longer match the geometry (moved in a DCC tool) are not trusted."""
    v = _random_vlm(rng, v=6, t=4)
    path = str(tmp_path / "v.gltf")
    vlmfit.save_vlm(v, path)
    doc = json.loads((tmp_path / "v.gltf").read_text())
    uri = doc["buffers"][0]["uri"]
    buf = bytearray(base64.b64decode(uri.split(",", 1)[1]))
    pos = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    off = doc["bufferViews"][pos["bufferView"]]["byteOffset"]
    x = struct.unpack_from("<f", buf, off)[0]
    struct.pack_into("<f", buf, off, x + 1.0)
    doc["buffers"][0]["uri"] = uri.split(",", 1)[0] + "," + base64.b64encode(buf).decode()
    (tmp_path / "v.gltf").write_text(json.dumps(doc))
    w = vlmfit.load_vlm(path)
    assert w.num_faces == 4 and len(w.vertices) == 12
    np.testing.assert_allclose(np.asarray(w.triangles)[0, 0, 0], x + 1.0, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(w.colors), np.asarray(v.colors))


def test_bad_input_is_one_line_error(tmp_path, rng):
    v = _random_vlm(rng, v=6, t=4)
    with pytest.raises(VlmfitError, match="unsupported VLM format '.fbx'"):
        vlmfit.save_vlm(v, str(tmp_path / "v.fbx"))
    good = str(tmp_path / "good.glb")
    vlmfit.save_vlm(v, good)
    data = pathlib.Path(good).read_bytes()
    cases = {
        "junk.glb": b"\x00\x01garbage",
        "cut.glb": data[: len(data) // 2],
        "magic.glb": b"glTX" + data[4:],
        "empty.gltf": b"",
        "notjson.gltf": b"{ not json",
        "v1.gltf": json.dumps({"asset": {"version": "1.0"}}).encode(),
        "nomesh.gltf": json.dumps({"asset": {"version": "2.0"}}).encode(),
    }
    doc = json.loads(vlmfit._vlm.gltf.vlm_to_gltf_bytes(v))
    doc["accessors"][0]["count"] = 10**6
    cases["overrun.gltf"] = json.dumps(doc).encode()
    doc = json.loads(vlmfit._vlm.gltf.vlm_to_gltf_bytes(v))
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64,@@@@"
    cases["b64.gltf"] = json.dumps(doc).encode()
    for name, blob in cases.items():
        p = tmp_path / name
        p.write_bytes(blob)
        with pytest.raises(VlmfitError) as info:
            vlmfit.load_vlm(str(p))
        msg = str(info.value)
        assert "\n" not in msg and name in msg, (name, msg)


def test_save_is_atomic(tmp_path, rng):
    path = str(tmp_path / "keep.glb")
    v = _random_vlm(rng, v=6, t=4)
    vlmfit.save_vlm(v, path)
    before = pathlib.Path(path).read_bytes()
    bad = VLM(vertices=v.vertices, faces=v.faces, colors=-np.asarray(v.colors), ids=v.ids)
    with pytest.raises(VlmfitError):
        vlmfit.save_vlm(bad, path)
    assert pathlib.Path(path).read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["keep.glb"]


def test_cli_renders_a_glb_vlm(tmp_path):
    """`vlmfit render --vlm X.glb` lights the scene exactly like the same VLM in memory."""
    import subprocess
    import sys

    scene = vlmfit.load_scene("cornell", width=16, height=12)
    view = str(tmp_path / "view.json")
    vlmfit.save_views([vlmfit.scene_view(scene)], view)
    glb = str(tmp_path / "c.glb")
    vlm = vlmfit.cornell_vlm(scene)
    vlmfit.save_vlm(vlm, glb)
    out = str(tmp_path / "frame.exr")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    r = subprocess.run([sys.executable, "-m", "app", "render", "--view", view, "--vlm", glb,
                        "--out", out, "--indirect-only", "--no-shadows"], capture_output=True,
                       text=True, cwd=root, timeout=300)
    assert r.returncode == 0, r.stderr
    ref = vlmfit.render_view(scene, vlm, scene.camera, indirect_only=True, shadows=False,
                             model="shadowed").indirect
    np.testing.assert_allclose(vlmfit.read_image(out), ref, rtol=1e-5, atol=1e-7)
