"""Reading and writing VLMs as PLY (Blender, MeshLab and Houdini open it).

PLY layout (little-endian binary)::

    element vertex V:  property float x, y, z
    element face T:    property list uchar int vertex_indices
                       property float red, green, blue   (HDR linear light colour)
                       property int object_id

Floats are stored as float32, so a save/load round trip is exact. Files are written
atomically (a temporary file renamed into place).
"""

from __future__ import annotations

import os

import numpy as np

from ._atomic import atomic_write_bytes
from ._errors import VlmfitError
from ._vlm import VLM
from ._vlm_gltf import vlm_from_gltf_bytes, vlm_to_glb_bytes, vlm_to_gltf_bytes

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def vlm_to_ply_bytes(vlm: VLM) -> bytes:
    v = np.asarray(vlm.vertices, "<f4")
    f = np.asarray(vlm.faces, "<i4")
    c = np.asarray(vlm.colors, "<f4")
    i = np.asarray(vlm.ids, "<i4")
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment vlmfit virtual light mesh: face "
        "red/green/blue = HDR linear light colour, object_id = receiver exclusion id\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\n"
        "property float red\nproperty float green\nproperty float blue\n"
        "property int object_id\nend_header\n"
    ).encode("ascii")
    face_dt = np.dtype([("n", "u1"), ("idx", "<i4", 3), ("rgb", "<f4", 3), ("id", "<i4")])
    rec = np.empty(len(f), face_dt)
    rec["n"], rec["idx"], rec["rgb"], rec["id"] = 3, f, c, i
    return header + v.tobytes() + rec.tobytes()


def _parse_ply(data: bytes, path: str) -> VLM:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise VlmfitError(f"{path}: not a PLY file")
    header_end = data.index(b"\n", end) + 1
    lines = data[:header_end].decode("ascii", "replace").splitlines()
    fmt = None
    elements = []
    for line in lines:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property" and elements:
            elements[-1][2].append(tok[1:])
    if fmt not in ("binary_little_endian", "ascii"):
        raise VlmfitError(f"{path}: PLY format {fmt!r} is not supported "
                          "(use binary_little_endian or ascii)")
    body = data[header_end:]
    out = {}
    if fmt == "ascii":
        values = iter(body.decode("ascii", "replace").split())
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row = {}
                for p in props:
                    if p[0] == "list":
                        n = int(next(values))
                        row[p[3]] = [float(next(values)) for _ in range(n)]
                    else:
                        row[p[1]] = float(next(values))
                rows.append(row)
            out[name] = rows
        verts = np.array([[r["x"], r["y"], r["z"]] for r in out.get("vertex", [])], np.float32)
        frows = out.get("face", [])
        if any(len(r.get("vertex_indices", r.get("vertex_index", []))) != 3 for r in frows):
            raise VlmfitError(f"{path}: VLM faces must be triangles")
        faces = np.array([r.get("vertex_indices", r.get("vertex_index")) for r in frows],
                         np.int64).reshape(-1, 3)
        cols = np.array([[r.get("red", 1.0), r.get("green", 1.0), r.get("blue", 1.0)]
                         for r in frows], np.float32).reshape(-1, 3)
        ids_f = np.array([r.get("object_id", 0) for r in frows], np.float64)
    else:
        offset = 0
        for name, count, props in elements:
            if any(p[0] == "list" for p in props):
                fields = []
                for p in props:
                    if p[0] == "list":
                        if p[1] not in ("uchar", "uint8") or p[2] not in ("int", "int32", "uint",
                                                                          "uint32"):
                            raise VlmfitError(f"{path}: unsupported list type {p[1:3]}")
                        fields += [("_n", "u1"), (p[3], "<" + _PLY_TYPES[p[2]], 3)]
                    else:
                        fields.append((p[1], "<" + _PLY_TYPES[p[0]]))
                dt = np.dtype(fields)
                if count and body[offset] != 3:
                    raise VlmfitError(f"{path}: VLM faces must be triangles")
            else:
                dt = np.dtype([(p[1], "<" + _PLY_TYPES[p[0]]) for p in props])
            size = dt.itemsize * count
            if offset + size > len(body):
                raise VlmfitError(f"{path}: truncated PLY (element {name!r})")
            arr = np.frombuffer(body, dt, count, offset)
            if "_n" in (dt.names or ()) and count and np.any(arr["_n"] != 3):
                raise VlmfitError(f"{path}: VLM faces must be triangles")
            out[name] = arr
            offset += size
        vert = out.get("vertex")
        face = out.get("face")
        if vert is None or face is None:
            raise VlmfitError(f"{path}: PLY needs vertex and face elements")
        verts = np.stack([vert["x"], vert["y"], vert["z"]], 1).astype(np.float32)
        key = "vertex_indices" if "vertex_indices" in face.dtype.names else "vertex_index"
        faces = np.asarray(face[key], np.int64).reshape(-1, 3)
        names = face.dtype.names
        if all(k in names for k in ("red", "green", "blue")):
            cols = np.stack([face["red"], face["green"], face["blue"]], 1).astype(np.float32)
        else:
            cols = np.ones((len(faces), 3), np.float32)
        ids_f = np.asarray(face["object_id"] if "object_id" in names else np.zeros(len(faces)),
                           np.float64)
    if len(faces) == 0:
        raise VlmfitError(f"{path}: the VLM has no faces")
    if not np.all(ids_f == np.round(ids_f)):
        raise VlmfitError(f"{path}: object_id values must be integers")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise VlmfitError(f"{path}: face indices must lie in [0, {len(verts)}), got "
                          f"[{faces.min()}, {faces.max()}]")
    vlm = VLM(vertices=verts, faces=faces.astype(np.int32), colors=cols,
              ids=ids_f.astype(np.int32))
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
    """Read a VLM from a PLY (binary or ASCII), `.glb` or `.gltf` file and validate it."""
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
