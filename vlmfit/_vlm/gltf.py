"""Reading and writing VLMs as glTF 2.0 (`.glb` binary, `.gltf` with an embedded buffer).

Layout of a written file: one scene, one node, one mesh with one triangle primitive whose
vertices are *unshared* (three per face, `3 T` in all), so that per-face flat colours
show in DCC tools and engines:

- `POSITION`: `(3 T, 3)` float32, the corners of face `t` at rows `3 t .. 3 t + 2`.
- `COLOR_0`: `(3 T, 3)` float32 display colour, `min(colour, 1)` (glTF colours are
  multipliers in [0, 1]); the material is unlit (`KHR_materials_unlit`), white.
- `_LIGHT_COLOR`: `(3 T, 3)` float32, the exact HDR linear light colour of the face
  (an application-specific attribute; trimesh reads it into `vertex_attributes`).
- `indices`: `0 .. 3 T - 1` (uint32).
- `primitive.extras["vlmfit"]`: `{"version": 1, "vertices": A, "faces": [...],
  "object_ids": [...]}` where `A` is the index of a float32 VEC3 accessor holding the
  VLM's shared `(V, 3)` vertices, `faces` the `(T, 3)` vertex indices flattened, and
  `object_ids` the `(T,)` object ids, as JSON integers (glTF has no int32 accessor). With
  these a save/load round trip is exact. `"object_names"` (present when the VLM names
  its objects) is the list of object names indexed by id (`VLM.names`); `"shading_model"`
  (present when the VLM records one, `VLM.model`) the model's name and every field of
  :class:`vlmfit.ShadingModel` (:meth:`ShadingModel.to_dict`). Other keys may be
  added to this dict; readers ignore the ones they do not know.

Reading also accepts glTF written by other tools: every triangle primitive of the default
scene, in world space (node transforms applied); the face colour is the first corner's
`_LIGHT_COLOR`, else its `COLOR_0`, else 1; object ids are 0. A vlmfit primitive whose
geometry no longer matches its extras (edited elsewhere) is read from its geometry too.
"""

from __future__ import annotations

import base64
import json
import os
import struct

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._vlm.vlm import VLM

_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_DATA_URI = "data:application/octet-stream;base64,"
_COMPONENTS = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def _gltf_document(vlm: VLM) -> tuple[dict, bytes]:
    """The glTF JSON dict and its binary buffer (without `buffers[0].uri`)."""
    v = np.asarray(vlm.vertices, "<f4")
    f = np.asarray(vlm.faces, np.int64)
    c = np.asarray(vlm.colors, "<f4")
    ids = np.asarray(vlm.ids, np.int64)
    t = len(f)
    corners = np.ascontiguousarray(v[f].reshape(3 * t, 3))
    light = np.ascontiguousarray(np.repeat(c, 3, axis=0))
    display = np.minimum(light, np.float32(1.0))
    index = np.arange(3 * t, dtype="<u4")
    blobs, views, accessors = [], [], []

    def add(arr: np.ndarray, kind: str, ctype: int, target: int | None, bounds: bool = False):
        offset = sum(len(b) for b in blobs)
        data = arr.tobytes()
        blobs.append(data + b"\0" * (-len(data) % 4))
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        acc = {"bufferView": len(views) - 1, "componentType": ctype,
               "count": int(arr.shape[0]), "type": kind}
        if bounds:
            acc["min"] = arr.min(0).astype(float).tolist()
            acc["max"] = arr.max(0).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    a_pos = add(corners, "VEC3", 5126, 34962, bounds=True)
    a_col = add(display, "VEC3", 5126, 34962)
    a_light = add(light, "VEC3", 5126, 34962)
    a_idx = add(index, "SCALAR", 5125, 34963)
    a_vert = add(np.ascontiguousarray(v), "VEC3", 5126, None, bounds=True)
    buffer = b"".join(blobs)
    extras = {"version": 1, "vertices": a_vert, "faces": f.reshape(-1).tolist(),
              "object_ids": ids.tolist()}
    if vlm.names:
        extras["object_names"] = list(vlm.names)
    if vlm.model is not None:
        extras["shading_model"] = vlm.model.to_dict()
    doc = {
        "asset": {"version": "2.0", "generator": "vlmfit"},
        "extensionsUsed": ["KHR_materials_unlit"],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "vlm"}],
        "materials": [{
            "name": "vlm_light_colour",
            "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 1, 1], "metallicFactor": 0.0,
                                     "roughnessFactor": 1.0},
            "extensions": {"KHR_materials_unlit": {}},
        }],
        "meshes": [{"name": "vlm", "primitives": [{
            "attributes": {"POSITION": a_pos, "COLOR_0": a_col, "_LIGHT_COLOR": a_light},
            "indices": a_idx, "material": 0, "mode": 4,
            "extras": {"vlmfit": extras},
        }]}],
        "buffers": [{"byteLength": len(buffer)}],
        "bufferViews": views,
        "accessors": accessors,
    }
    return doc, buffer


def vlm_to_glb_bytes(vlm: VLM) -> bytes:
    """`vlm` as a binary glTF (`.glb`) file's bytes."""
    doc, buffer = _gltf_document(vlm)
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    buffer += b"\0" * (-len(buffer) % 4)
    total = 12 + 8 + len(js) + 8 + len(buffer)
    return (struct.pack("<III", _GLB_MAGIC, 2, total) + struct.pack("<II", len(js), _CHUNK_JSON)
            + js + struct.pack("<II", len(buffer), _CHUNK_BIN) + buffer)


def vlm_to_gltf_bytes(vlm: VLM) -> bytes:
    """`vlm` as a `.gltf` (JSON, the buffer embedded as a base64 data URI) file's bytes."""
    doc, buffer = _gltf_document(vlm)
    doc["buffers"][0]["uri"] = _DATA_URI + base64.b64encode(buffer).decode("ascii")
    return json.dumps(doc, indent=1).encode("utf-8")


def _split_glb(data: bytes, path: str) -> tuple[dict, bytes | None]:
    if len(data) < 20:
        raise VlmfitError(f"{path}: truncated GLB file ({len(data)} bytes)")
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC:
        raise VlmfitError(f"{path}: not a GLB file (bad magic)")
    if version != 2:
        raise VlmfitError(f"{path}: GLB version {version} is not supported (use glTF 2.0)")
    if total > len(data):
        raise VlmfitError(f"{path}: truncated GLB file ({len(data)} of {total} bytes)")
    doc, binary, offset = None, None, 12
    while offset + 8 <= total:
        length, kind = struct.unpack_from("<II", data, offset)
        chunk = data[offset + 8: offset + 8 + length]
        if len(chunk) != length:
            raise VlmfitError(f"{path}: truncated GLB chunk at byte {offset}")
        if kind == _CHUNK_JSON and doc is None:
            doc = json.loads(chunk.decode("utf-8"))
        elif kind == _CHUNK_BIN and binary is None:
            binary = chunk
        offset += 8 + length
    if doc is None:
        raise VlmfitError(f"{path}: GLB file has no JSON chunk")
    return doc, binary


def _buffers(doc: dict, binary: bytes | None, path: str) -> list[bytes]:
    out = []
    for k, buf in enumerate(doc.get("buffers", [])):
        uri = buf.get("uri")
        if uri is None:
            if k != 0 or binary is None:
                raise VlmfitError(f"{path}: buffer {k} has no data")
            data = binary
        elif uri.startswith("data:"):
            data = base64.b64decode(uri.split(",", 1)[1], validate=True)
        else:
            ext = os.path.join(os.path.dirname(os.path.abspath(path)), uri)
            if not os.path.isfile(ext):
                raise VlmfitError(f"{path}: buffer file not found: {ext}")
            with open(ext, "rb") as fh:
                data = fh.read()
        if len(data) < int(buf["byteLength"]):
            raise VlmfitError(f"{path}: buffer {k} is truncated ({len(data)} of "
                              f"{buf['byteLength']} bytes)")
        out.append(data)
    return out


def _accessor(doc: dict, buffers: list[bytes], index: int, path: str) -> np.ndarray:
    """Accessor `index` as a `(count, width)` array (normalized integers scaled to [0, 1])."""
    acc = doc["accessors"][int(index)]
    if "sparse" in acc or "bufferView" not in acc:
        raise VlmfitError(f"{path}: accessor {index}: sparse or empty accessors are not "
                          "supported")
    ctype, width, count = int(acc["componentType"]), _WIDTH[acc["type"]], int(acc["count"])
    if ctype not in _COMPONENTS:
        raise VlmfitError(f"{path}: accessor {index}: unknown componentType {ctype}")
    dt = np.dtype(_COMPONENTS[ctype])
    view = doc["bufferViews"][int(acc["bufferView"])]
    data = buffers[int(view["buffer"])]
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    stride = int(view.get("byteStride", 0)) or dt.itemsize * width
    end = int(view.get("byteOffset", 0)) + int(view["byteLength"])
    need = start + stride * (count - 1) + dt.itemsize * width if count else start
    if need > end or end > len(data):
        raise VlmfitError(f"{path}: accessor {index} reads past the end of its buffer view")
    raw = np.frombuffer(data, np.uint8, need - start, start)
    rows = np.lib.stride_tricks.as_strided(raw, (count, dt.itemsize * width), (stride, 1))
    arr = np.ascontiguousarray(rows).view(dt).reshape(count, width)
    if acc.get("normalized") and dt.kind in "iu":
        arr = np.maximum(arr / float(np.iinfo(dt).max), -1.0)
    return arr


def _node_matrix(node: dict) -> np.ndarray:
    """The node's local 4x4 transform (column vectors)."""
    if "matrix" in node:
        return np.asarray(node["matrix"], np.float64).reshape(4, 4).T
    x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
    rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3] = rot * np.asarray(node.get("scale", [1.0, 1.0, 1.0]))[None, :]
    m[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    return m


def _mesh_instances(doc: dict, path: str) -> list[tuple[int, np.ndarray]]:
    """`(mesh index, world matrix)` for every mesh node of the default scene."""
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes")
    if scenes:
        roots = scenes[int(doc.get("scene", 0))].get("nodes", [])
    else:
        children = {c for n in nodes for c in n.get("children", [])}
        roots = [k for k in range(len(nodes)) if k not in children]
    out, stack = [], [(int(r), np.eye(4), 0) for r in roots]
    while stack:
        k, parent, depth = stack.pop()
        if depth > len(nodes):
            raise VlmfitError(f"{path}: the glTF node hierarchy has a cycle")
        world = parent @ _node_matrix(nodes[k])
        if "mesh" in nodes[k]:
            out.append((int(nodes[k]["mesh"]), world))
        stack += [(int(c), world, depth + 1) for c in nodes[k].get("children", [])]
    if not nodes and doc.get("meshes"):
        out = [(m, np.eye(4)) for m in range(len(doc["meshes"]))]
    return out


def _vlmfit_extras(doc, buffers, prim, positions, path) -> VLM | None:
    """The exact VLM of a vlmfit primitive, or None if it has none or its geometry was
    edited (positions no longer equal the stored vertices' face corners)."""
    ex = (prim.get("extras") or {}).get("vlmfit")
    if not isinstance(ex, dict) or "vertices" not in ex:
        return None
    verts = _accessor(doc, buffers, ex["vertices"], path).astype(np.float32)
    faces = np.asarray(ex["faces"], np.int64).reshape(-1, 3)
    ids = np.asarray(ex["object_ids"], np.int64)
    if len(ids) != len(faces) or len(positions) != 3 * len(faces):
        return None
    if faces.size and (faces.min() < 0 or faces.max() >= len(verts)):
        raise VlmfitError(f"{path}: vlmfit face indices must lie in [0, {len(verts)})")
    if not np.array_equal(verts[faces].reshape(-1, 3), positions):
        return None
    if ids.size and (ids.min() < np.iinfo(np.int32).min or ids.max() > np.iinfo(np.int32).max):
        raise VlmfitError(f"{path}: vlmfit object ids do not fit int32")
    attrs = prim["attributes"]
    key = "_LIGHT_COLOR" if "_LIGHT_COLOR" in attrs else "COLOR_0"
    colors = _accessor(doc, buffers, attrs[key], path)[0::3, :3].astype(np.float32)
    names = ex.get("object_names", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise VlmfitError(f"{path}: vlmfit object_names must be a list of strings")
    model = None
    if "shading_model" in ex:
        from vlmfit._shading.model import ShadingModel

        model = ShadingModel.from_dict(ex["shading_model"], path)
    return VLM(vertices=verts, faces=faces, colors=colors, ids=ids, names=names, model=model)


def _parse_gltf(doc: dict, binary: bytes | None, path: str) -> VLM:
    if not isinstance(doc, dict) or not str(doc.get("asset", {}).get("version", "")).startswith(
            "2"):
        raise VlmfitError(f"{path}: not a glTF 2.0 file (asset.version must be 2.x)")
    buffers = _buffers(doc, binary, path)
    parts, names, models = [], [], []
    for mesh, world in _mesh_instances(doc, path):
        for prim in doc["meshes"][mesh].get("primitives", []):
            if int(prim.get("mode", 4)) != 4:
                continue
            attrs = prim["attributes"]
            pos = _accessor(doc, buffers, attrs["POSITION"], path).astype(np.float32)
            if np.array_equal(world, np.eye(4)):
                exact = _vlmfit_extras(doc, buffers, prim, pos, path)
                if exact is not None:
                    parts.append((exact.vertices, exact.faces, exact.colors, exact.ids))
                    names.append(exact.names)
                    models.append(exact.model)
                    continue
            else:
                pos = (pos.astype(np.float64) @ world[:3, :3].T + world[:3, 3]).astype(
                    np.float32)
            if "indices" in prim:
                tri = _accessor(doc, buffers, prim["indices"], path).astype(np.int64)
            else:
                tri = np.arange(len(pos), dtype=np.int64)
            if len(tri) % 3:
                raise VlmfitError(f"{path}: a triangle primitive has {len(tri)} indices, not "
                                  "a multiple of 3")
            tri = tri.reshape(-1, 3)
            if tri.size and (tri.min() < 0 or tri.max() >= len(pos)):
                raise VlmfitError(f"{path}: primitive indices must lie in [0, {len(pos)})")
            key = next((k for k in ("_LIGHT_COLOR", "COLOR_0") if k in attrs), None)
            if key is None:
                cols = np.ones((len(tri), 3), np.float32)
            else:
                cols = _accessor(doc, buffers, attrs[key], path)[tri[:, 0], :3]
            parts.append((pos, tri, cols.astype(np.float32), np.zeros(len(tri), np.int64)))
    if not parts:
        raise VlmfitError(f"{path}: the glTF file has no triangle meshes")
    verts, faces, cols, ids, base = [], [], [], [], 0
    for v, f, c, i in parts:
        verts.append(np.asarray(v, np.float32))
        faces.append(np.asarray(f, np.int64) + base)
        cols.append(np.asarray(c, np.float32))
        ids.append(np.asarray(i, np.int64))
        base += len(v)
    # names and the model only when one vlmfit primitive is the whole file (ids of several
    # would clash; their models may differ)
    whole = len(parts) == 1 and bool(names)
    vlm = VLM(vertices=np.concatenate(verts), faces=np.concatenate(faces),
              colors=np.concatenate(cols), ids=np.concatenate(ids),
              names=names[0] if whole else (), model=models[0] if whole else None)
    return vlm.validate(path)


def vlm_from_gltf_bytes(data: bytes, path: str) -> VLM:
    """Parse a `.glb` or `.gltf` file's bytes (`path` names it in errors and resolves
    external buffer files). Raises :class:`VlmfitError` with one line on bad input."""
    try:
        if data[:4] == b"glTF":
            doc, binary = _split_glb(data, path)
        else:
            doc, binary = json.loads(data.decode("utf-8")), None
        return _parse_gltf(doc, binary, path)
    except VlmfitError:
        raise
    except (KeyError, ValueError, IndexError, TypeError, AttributeError, struct.error,
            UnicodeDecodeError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else ""
        raise VlmfitError(f"{path}: malformed glTF ({type(exc).__name__}: {msg})") from exc
