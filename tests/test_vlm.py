import os
import pathlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vlmfit
from vlmfit import VLM, VlmfitError


def _tiny():
    return VLM(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]],
               faces=[[0, 1, 2], [1, 3, 2]], colors=[[0.5, 2.0, 0.1], [1.0, 1.0, 1.0]],
               ids=[3, 7])


def test_ply_round_trip_is_exact(tmp_path, rng):
    v = VLM(vertices=rng.normal(size=(50, 3)), faces=rng.integers(0, 50, (40, 3)),
            colors=rng.uniform(0, 5, (40, 3)), ids=rng.integers(0, 9, 40))
    path = str(tmp_path / "v.ply")
    vlmfit.save_vlm(v, path)
    w = vlmfit.load_vlm(path)
    for name in ("vertices", "faces", "colors", "ids"):
        np.testing.assert_array_equal(np.asarray(getattr(w, name)), np.asarray(getattr(v, name)))


def test_ply_opens_in_trimesh(tmp_path):
    import trimesh

    path = str(tmp_path / "v.ply")
    vlmfit.save_vlm(_tiny(), path)
    m = trimesh.load(path, process=False)
    assert len(m.faces) == 2 and len(m.vertices) == 4


def test_ply_keeps_float_colours_and_int_ids_exactly(tmp_path):
    """trimesh parses the files; its mesh quantises face colours to 8 bits, so the reader
    must take them as stored: HDR colours far from any 8-bit value, and ids past 2^24
    (a float32 would round them), in binary and in ASCII."""
    cols = np.array([[1e-7, 123.456, 3.0e4], [0.1, 1.0 / 3.0, 7.77]], np.float32)
    ids = np.array([2**31 - 1, 2**24 + 1], np.int64)
    v = VLM(vertices=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], faces=[[0, 1, 2], [1, 3, 2]],
            colors=cols, ids=ids)
    path = tmp_path / "b.ply"
    vlmfit.save_vlm(v, str(path))
    w = vlmfit.load_vlm(str(path))
    np.testing.assert_array_equal(np.asarray(w.colors), cols)
    np.testing.assert_array_equal(np.asarray(w.ids), ids)
    rows = "".join(f"3 {f[0]} {f[1]} {f[2]} " + " ".join(f"{x:.9g}" for x in c) + f" {i}\n"
                   for f, c, i in zip([[0, 1, 2], [1, 3, 2]], cols, ids))
    (tmp_path / "a.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
        "property float z\nelement face 2\nproperty list uchar int vertex_indices\n"
        "property float red\nproperty float green\nproperty float blue\n"
        "property int object_id\nend_header\n0 0 0\n1 0 0\n0 1 0\n1 1 0.5\n" + rows)
    a = vlmfit.load_vlm(str(tmp_path / "a.ply"))
    np.testing.assert_array_equal(np.asarray(a.colors), cols)
    np.testing.assert_array_equal(np.asarray(a.ids), ids)


def test_binary_ply_with_quads_is_refused(tmp_path):
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n")
    body = np.zeros((4, 3), "<f4").tobytes() + bytes([4]) + np.arange(4, dtype="<i4").tobytes()
    (tmp_path / "q.ply").write_bytes(head + body)
    with pytest.raises(VlmfitError, match="triangles"):
        vlmfit.load_vlm(str(tmp_path / "q.ply"))


def test_ascii_ply_and_validation(tmp_path):
    def write(body_faces, verts="0 0 0\n1 0 0\n0 1 0\n", nf=1, idtype="int"):
        p = tmp_path / "a.ply"
        p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                     "property float y\nproperty float z\n"
                     f"element face {nf}\nproperty list uchar int vertex_indices\n"
                     "property float red\nproperty float green\nproperty float blue\n"
                     f"property {idtype} object_id\nend_header\n" + verts + body_faces)
        return str(p)

    v = vlmfit.load_vlm(write("3 0 1 2 0.5 0.25 2.0 4\n"))
    np.testing.assert_array_equal(np.asarray(v.colors), [[0.5, 0.25, 2.0]])
    assert int(v.ids[0]) == 4
    with pytest.raises(VlmfitError, match="integers"):
        vlmfit.load_vlm(write("3 0 1 2 1 1 1 1.5\n", idtype="float"))
    with pytest.raises(VlmfitError, match="face indices"):
        vlmfit.load_vlm(write("3 0 1 5 1 1 1 0\n"))
    with pytest.raises(VlmfitError, match="not finite"):
        vlmfit.load_vlm(write("3 0 1 2 1 1 1 0\n", verts="0 0 0\nnan 0 0\n0 1 0\n"))
    with pytest.raises(VlmfitError, match="no faces"):
        vlmfit.load_vlm(write("", nf=0))
    with pytest.raises(VlmfitError, match="triangles"):
        vlmfit.load_vlm(write("4 0 1 2 0 1 1 1 0\n"))
    with pytest.raises(VlmfitError, match="not found"):
        vlmfit.load_vlm(str(tmp_path / "missing.ply"))
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01garbage")
    with pytest.raises(VlmfitError, match="not a PLY"):
        vlmfit.load_vlm(str(tmp_path / "junk.ply"))


def test_save_is_atomic_and_validates(tmp_path):
    path = str(tmp_path / "keep.ply")
    vlmfit.save_vlm(_tiny(), path)
    before = pathlib.Path(path).read_bytes()
    bad = VLM(vertices=[[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]], faces=[[0, 1, 2]],
              colors=[[1, 1, 1]], ids=[0])
    with pytest.raises(VlmfitError, match="vertex 2"):
        vlmfit.save_vlm(bad, path)
    assert pathlib.Path(path).read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["keep.ply"]  # no temporary left behind


def test_shapes_are_checked():
    with pytest.raises(VlmfitError, match="colors"):
        VLM(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]], colors=np.zeros((2, 3)), ids=[0])
    with pytest.raises(VlmfitError, match="ids out of range"):
        _tiny().validate("x", num_objects=5)


def test_grad_reaches_vertices_and_colours():
    vlm = _tiny()
    pts = jnp.array([[0.3, 0.3, 1.0], [0.6, 0.2, 0.8]])
    nrm = jnp.array([[0.0, 0.0, -1.0], [0.0, 0.1, -1.0]]) / jnp.array([[1.0], [1.005]])

    def loss(v):
        f = vlmfit.form_factor(pts, nrm, v.triangles)
        return jnp.sum(f @ v.colors)

    g = eqx.filter_grad(loss)(vlm)
    assert np.all(np.isfinite(g.vertices)) and np.abs(g.vertices).sum() > 0
    assert np.abs(g.colors).sum() > 0
    gv = jax.grad(lambda x: loss(VLM(x, vlm.faces, vlm.colors, vlm.ids)))(vlm.vertices)
    np.testing.assert_allclose(gv, g.vertices, rtol=1e-6)


def test_cornell_vlm_sits_behind_the_surfaces(cornell):
    vlm = vlmfit.cornell_vlm(cornell)
    assert vlm.num_faces == 60
    c = np.asarray(vlm.centroids)
    n = np.asarray(vlm.normals)
    # the real surface is 1 cm in front of every face, and it is the same object
    t, prim = cornell.ray_caster.intersect(c, n)
    assert np.all(prim >= 0)
    np.testing.assert_allclose(t, 0.01, atol=2e-5)
    # a floor face under the short block may hit the coplanar block bottom instead
    bottom = (np.asarray(vlm.ids) == 0) & (cornell.ids[prim] >= 5)
    np.testing.assert_array_equal(cornell.ids[prim][~bottom], np.asarray(vlm.ids)[~bottom])
    assert bottom.sum() <= 1
    np.testing.assert_array_equal(np.asarray(vlm.colors), cornell.albedo[prim])


def test_subdivision_preserves_area_and_orientation(cornell):
    v0 = vlmfit.vlm_from_scene(cornell, subdivisions=0, offset=0.0)
    v2 = vlmfit.vlm_from_scene(cornell, subdivisions=2, offset=0.0)
    assert v2.num_faces == 16 * v0.num_faces
    np.testing.assert_allclose(float(v2.areas.sum()), float(v0.areas.sum()), rtol=1e-5)
    n0 = np.repeat(np.asarray(v0.normals), 16, axis=0)
    np.testing.assert_allclose(np.asarray(v2.normals), n0, atol=1e-5)


NAMES = ("floor", "red wall", 'quote " and \\ back', "caf\u00e9", "", "x", "y", "z")


@pytest.mark.parametrize("ext", [".ply", ".glb", ".gltf"])
def test_object_names_round_trip_exactly(tmp_path, ext):
    v = _tiny().with_names(NAMES)
    path = str(tmp_path / f"v{ext}")
    vlmfit.save_vlm(v, path)
    w = vlmfit.load_vlm(path)
    assert w.names == NAMES
    for name in ("vertices", "faces", "colors", "ids"):
        np.testing.assert_array_equal(np.asarray(getattr(w, name)), np.asarray(getattr(v, name)))


def test_files_without_names_still_load(tmp_path):
    path = str(tmp_path / "old.ply")
    vlmfit.save_vlm(_tiny(), path)  # no names: the header the format had before
    assert b"vlmfit_object_name" not in pathlib.Path(path).read_bytes()
    assert vlmfit.load_vlm(path).names == ()


def test_bad_names_are_one_line_errors(tmp_path):
    with pytest.raises(VlmfitError, match="distinct"):
        _tiny().with_names(("a", "a"))
    with pytest.raises(VlmfitError, match="object id 7 has no name"):
        _tiny().with_names(("a", "b")).validate()
    path = tmp_path / "v.ply"
    vlmfit.save_vlm(_tiny().with_names(NAMES), str(path))
    data = path.read_bytes().replace(b'comment vlmfit_object_name 1 "red wall"',
                                     b'comment vlmfit_object_name 1 "red wal')
    path.write_bytes(data)
    with pytest.raises(VlmfitError, match="malformed object name") as exc:
        vlmfit.load_vlm(str(path))
    assert "\n" not in str(exc.value)


def test_names_survive_jit_and_grad():
    v = _tiny().with_names(NAMES)
    g = eqx.filter_grad(lambda m: jnp.sum(m.colors * m.areas[:, None]))(v)
    assert g.names == NAMES
    assert eqx.filter_jit(lambda m: m)(v).names == NAMES
