"""Reading and writing VLMs: PLY (Blender, MeshLab and Houdini open it), or glTF 2.0
by extension (`.glb`/`.gltf`; the layout is in :mod:`vlmfit._vlm.gltf`).

PLY layout (little-endian binary)::

    element vertex V:  property float x, y, z
    element face T:    property list uchar int vertex_indices
                       property float red, green, blue   (HDR linear light colour)
                       property int object_id

Object names (`VLM.names`), when the VLM has them, are header comments, one per id in
id order: `comment vlmfit_object_name <id> <name as a JSON string>` (PLY readers skip
comments; JSON keeps any name exact). A file without them loads with no names.

The shading model the VLM was generated, fitted or edited under (`VLM.model`), when it
has one, is one header comment: `comment vlmfit_shading_model <JSON object>`, the
model's name and every field of :class:`vlmfit.ShadingModel`
(:meth:`ShadingModel.to_dict`). A file without it loads with `model = None`.

Floats are stored as float32, so a save/load round trip is exact. Files are written
atomically (a temporary file renamed into place).
"""

from __future__ import annotations

import io
import json
import os

import numpy as np

from vlmfit._atomic import atomic_write_bytes
from vlmfit._errors import VlmfitError
from vlmfit._vlm.gltf import vlm_from_gltf_bytes, vlm_to_glb_bytes, vlm_to_gltf_bytes
from vlmfit._vlm.vlm import VLM

NAME_COMMENT = "comment vlmfit_object_name"
MODEL_COMMENT = "comment vlmfit_shading_model"


def _header_model(header: str, path: str):
    """The :class:`ShadingModel` of a PLY header's model comment (`None` without one)."""
    from vlmfit._shading.model import ShadingModel

    found = [line for line in header.splitlines() if line.startswith(MODEL_COMMENT + " ")]
    if not found:
        return None
    if len(found) > 1:
        raise VlmfitError(f"{path}: more than one shading model comment")
    try:
        fields = json.loads(found[0][len(MODEL_COMMENT) + 1:])
    except ValueError as exc:
        raise VlmfitError(f"{path}: malformed shading model comment {found[0]!r}") from exc
    return ShadingModel.from_dict(fields, path)


def _header_names(header: str, path: str) -> tuple:
    """The object names of a PLY header's name comments (`()` without any)."""
    found = {}
    for line in header.splitlines():
        if not line.startswith(NAME_COMMENT + " "):
            continue
        try:
            key, text = line[len(NAME_COMMENT) + 1:].split(" ", 1)
            found[int(key)] = json.loads(text)
        except ValueError as exc:
            raise VlmfitError(f"{path}: malformed object name comment {line!r}") from exc
        if not isinstance(found[int(key)], str):
            raise VlmfitError(f"{path}: object name of id {key} is not a string")
    if sorted(found) != list(range(len(found))):
        raise VlmfitError(f"{path}: object name comments must number ids 0 .. "
                          f"{len(found) - 1}, got {sorted(found)}")
    return tuple(found[k] for k in range(len(found)))


def vlm_to_ply_bytes(vlm: VLM) -> bytes:
    """The binary little-endian PLY of `vlm` (the layout in the module docstring)."""
    v = np.asarray(vlm.vertices, "<f4")
    f = np.asarray(vlm.faces, "<i4")
    c = np.asarray(vlm.colors, "<f4")
    i = np.asarray(vlm.ids, "<i4")
    names = "".join(f"{NAME_COMMENT} {k} {json.dumps(n)}\n" for k, n in enumerate(vlm.names))
    if vlm.model is not None:
        names += f"{MODEL_COMMENT} {json.dumps(vlm.model.to_dict())}\n"
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment vlmfit virtual light mesh: face "
        "red/green/blue = HDR linear light colour, object_id = receiver exclusion id\n"
        f"{names}element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\n"
        "property float red\nproperty float green\nproperty float blue\n"
        "property int object_id\nend_header\n"
    ).encode("ascii")
    face_dt = np.dtype([("n", "u1"), ("idx", "<i4", 3), ("rgb", "<f4", 3), ("id", "<i4")])
    rec = np.empty(len(f), face_dt)
    rec["n"], rec["idx"], rec["rgb"], rec["id"] = 3, f, c, i
    return header + v.tobytes() + rec.tobytes()


def _column(element, name, count):
    """Property `name` of a PLY element as parsed by trimesh (a structured array for
    binary files, a dict of `(count, 1)` arrays for ASCII ones), or `None`."""
    data = element.get("data")
    if data is None:
        return None
    names = data.dtype.names if hasattr(data, "dtype") else tuple(data)
    if name not in (names or ()):
        return None
    return np.asarray(data[name]).reshape(count, -1)


def _parse_ply(data: bytes, path: str) -> VLM:
    """Read with trimesh's PLY parser. Its mesh quantises face colours to 8 bits, so the
    values come from the elements it parsed as stored (`metadata["_ply_raw"]`): float32
    colours and int32 object ids exactly as written."""
    from trimesh.exchange.ply import load_ply

    if not data.startswith(b"ply") or b"end_header" not in data:
        raise VlmfitError(f"{path}: not a PLY file")
    header_text = data[:data.index(b"end_header")].decode("ascii", "replace")
    names = _header_names(header_text, path)
    model = _header_model(header_text, path)
    header = header_text.split()
    if any(header[k:k + 3] == ["element", "face", "0"] for k in range(len(header))):
        # checked here: trimesh fails on an empty face element that has colours
        raise VlmfitError(f"{path}: the VLM has no faces")
    raw = load_ply(io.BytesIO(data), prefer_color=None, skip_materials=True,
                   fix_texture=False)["metadata"]["_ply_raw"]
    if "vertex" not in raw or "face" not in raw:
        raise VlmfitError(f"{path}: PLY needs vertex and face elements")
    nv, nf = int(raw["vertex"]["length"]), int(raw["face"]["length"])
    if nf == 0:
        raise VlmfitError(f"{path}: the VLM has no faces")
    xyz = [_column(raw["vertex"], k, nv) for k in "xyz"]
    if any(x is None for x in xyz):
        raise VlmfitError(f"{path}: PLY vertices need x, y and z")
    verts = np.concatenate(xyz, 1).astype(np.float32)
    face = raw["face"]
    idx = _column(face, "vertex_indices", nf)
    if idx is None:
        idx = _column(face, "vertex_index", nf)
    if idx is None:
        raise VlmfitError(f"{path}: PLY faces need vertex_indices")
    if idx.dtype.names:  # binary list: (count, indices) per face
        counts, idx = idx["f0"].reshape(nf), idx["f1"].reshape(nf, -1)
        if np.any(counts != idx.shape[1]):
            raise VlmfitError(f"{path}: VLM faces must be triangles")
    if idx.shape[1] != 3:
        raise VlmfitError(f"{path}: VLM faces must be triangles")
    faces = idx.astype(np.int64)
    rgb = [_column(face, k, nf) for k in ("red", "green", "blue")]
    cols = (np.ones((nf, 3), np.float32) if any(c is None for c in rgb)
            else np.concatenate(rgb, 1).astype(np.float32))
    ids = _column(face, "object_id", nf)
    ids_f = np.zeros(nf) if ids is None else ids.reshape(nf).astype(np.float64)
    if not np.all(ids_f == np.round(ids_f)):
        raise VlmfitError(f"{path}: object_id values must be integers")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise VlmfitError(f"{path}: face indices must lie in [0, {len(verts)}), got "
                          f"[{faces.min()}, {faces.max()}]")
    vlm = VLM(vertices=verts, faces=faces.astype(np.int32), colors=cols,
              ids=ids_f.astype(np.int32), names=names, model=model)
    return vlm.validate(path)


def save_vlm(vlm: VLM, path: str) -> str:
    """Write `vlm` to `path` as binary PLY, `.glb` or `.gltf` (by extension). Atomic: an
    existing file is replaced only once the new one is complete. Returns the path."""
    vlm.validate(path)
    ext = os.path.splitext(path)[1].lower()
    writers = {".ply": vlm_to_ply_bytes, ".glb": vlm_to_glb_bytes, ".gltf": vlm_to_gltf_bytes}
    if ext not in writers:
        raise VlmfitError(f"unsupported VLM format {ext!r} ({path}); use .ply, .glb or .gltf")
    atomic_write_bytes(path, writers[ext](vlm))
    return path


def load_vlm(path: str) -> VLM:
    """Read a VLM from a PLY (binary or ASCII), `.glb` or `.gltf` file and validate it.
    Its `model` is the shading model the file records (`None` if it records none)."""
    if not os.path.isfile(path):
        raise VlmfitError(f"VLM file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".ply", ".glb", ".gltf"):
        raise VlmfitError(f"unsupported VLM format {ext!r} ({path}); use .ply, .glb or .gltf")
    with open(path, "rb") as fh:
        data = fh.read()
    if ext in (".glb", ".gltf"):
        return vlm_from_gltf_bytes(data, path)
    try:
        return _parse_ply(data, path)
    except (KeyError, ValueError, IndexError, StopIteration, UnicodeDecodeError) as exc:
        if isinstance(exc, VlmfitError):
            raise
        raise VlmfitError(f"{path}: malformed PLY ({type(exc).__name__}: {exc})") from exc
