"""Scene files: OBJ (with MTL), PLY and glTF/GLB through trimesh.

What this loader adds over a plain `trimesh.load`:

- OBJ negative (relative) face indices are rewritten to absolute ones in memory before
  trimesh parses the file (trimesh resolves them against the wrong base).
- Albedo comes from the material's diffuse colour at full float precision (the MTL's
  `Kd` as trimesh keeps it in `material.kwargs`, or a PBR `baseColorFactor`), not the
  uint8 copy trimesh makes for display. Faces without a material are mid grey (0.5).
- One object id per OBJ object/group/material chunk or glTF node.
- Faces of emissive materials (`Ke` > 0, the luminaire quads of the McGuire Cornell
  boxes) are dropped: vlmfit's real lights replace them.
"""

from __future__ import annotations

import io
import os
import re
import warnings

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._scene.camera import Camera
from vlmfit._scene.lights import PointLight
from vlmfit._scene.scene import Scene

_GENERIC = re.compile(r"^geometry(_\d+)?$")


def absolutize_obj_indices(text: str) -> str:
    """Rewrite negative OBJ indices in `f`/`l` lines as absolute, 1-based ones.

    A negative index counts back from the last vertex (`v`, `vt` or `vn`) read *so far*.
    Whitespace in `v`/`vt`/`vn`/`f`/`l` lines is normalised to single spaces (trimesh
    does not recognise a tab after `v`; the McGuire Cornell files have such lines).
    """
    out = []
    counts = {"v": 0, "vt": 0, "vn": 0}
    keys = ("v", "vt", "vn")
    for line in text.splitlines():
        s = line.lstrip()
        head = s.split(maxsplit=1)[0] if s else ""
        if head in counts:
            counts[head] += 1
            line = " ".join(s.split())  # trimesh misses `v<TAB>` lines
        elif head in ("f", "l"):
            items = []
            for item in s.split()[1:]:
                fields = item.split("/")
                for k, x in enumerate(fields):
                    if x.startswith("-"):
                        fields[k] = str(int(x) + counts[keys[k]] + 1)
                items.append("/".join(fields))
            line = head + " " + " ".join(items)
        out.append(line)
    return "\n".join(out) + "\n"


def _material_albedo(material) -> tuple[np.ndarray, bool]:
    """(albedo (3,), emissive) from a trimesh material, in float precision."""
    if material is None:
        return np.full(3, 0.5, np.float32), False
    kw = getattr(material, "kwargs", None) or {}
    emissive = False
    ke = kw.get("ke")
    if ke is not None and np.any(np.asarray(ke, float) > 0):
        emissive = True
    for key in ("kd",):
        if key in kw:
            return np.asarray(kw[key], np.float32).reshape(-1)[:3], emissive
    base = getattr(material, "baseColorFactor", None)
    if base is not None:
        base = np.asarray(base, np.float32).reshape(-1)[:3]
        if base.max() > 1.0:
            base = base / 255.0
        emf = getattr(material, "emissiveFactor", None)
        if emf is not None and np.any(np.asarray(emf) > 0):
            emissive = True
        return base, emissive
    diffuse = getattr(material, "diffuse", None)
    if diffuse is not None:
        return np.asarray(diffuse, np.float32).reshape(-1)[:3] / 255.0, emissive
    main = getattr(material, "main_color", None)
    if main is not None:
        return np.asarray(main, np.float32)[:3] / 255.0, emissive
    return np.full(3, 0.5, np.float32), emissive


def _default_view(tris: np.ndarray, width: int, height: int):
    lo, hi = tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0)
    centre, size = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    eye = centre + np.array([0.0, 0.1, -0.9]) * size
    camera = Camera(eye, centre, (0.0, 1.0, 0.0), np.radians(45.0), width, height)
    light = PointLight(centre + np.array([0.0, 0.3 * (hi[1] - lo[1]), 0.0]),
                       np.full(3, 0.25 * size * size, np.float32))
    return camera, (light,)


def _trimesh_load(path: str, ext: str):
    import trimesh

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # trimesh warns on benign mesh quirks
        if ext == ".obj":
            with open(path, encoding="utf-8", errors="replace") as fh:
                text = absolutize_obj_indices(fh.read())
            resolver = trimesh.resolvers.FilePathResolver(os.path.dirname(os.path.abspath(path)))
            return trimesh.load(io.StringIO(text), file_type="obj", resolver=resolver,
                                force="scene", process=False, split_object=True,
                                group_material=False, maintain_order=True)
        return trimesh.load(path, force="scene", process=False)


def load_scene_file(path: str, scale: float = 1.0, width: int = 256, height: int = 256,
                    keep_emissive: bool = False) -> Scene:
    """Load an OBJ/PLY/glTF/GLB scene.

    **Arguments:**

    - `path`: the file.
    - `scale`: multiplies every position (e.g. 0.003 for `conference`, in inches).
    - `width`, `height`: the default camera's size.
    - `keep_emissive`: keep faces of emissive materials.

    **Returns:** a :class:`Scene`; its default camera looks at the bounds' centre from
    -Z and its default point light sits above the centre.
    """
    if not os.path.isfile(path):
        raise VlmfitError(f"scene file not found: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".obj", ".ply", ".gltf", ".glb", ".off", ".stl"):
        raise VlmfitError(f"unsupported scene format {ext!r} ({path}); use OBJ, PLY or glTF")
    try:
        loaded = _trimesh_load(path, ext)
    except Exception as exc:  # trimesh raises many types
        raise VlmfitError(f"cannot read scene {path}: {type(exc).__name__}: {exc}") from exc

    names, tris, albedo, ids = [], [], [], []
    for node in loaded.graph.nodes_geometry:
        transform, geom_name = loaded.graph[node]
        mesh = loaded.geometry[geom_name]
        if not hasattr(mesh, "faces") or len(mesh.faces) == 0:
            continue
        material = getattr(getattr(mesh, "visual", None), "material", None)
        alb, emissive = _material_albedo(material)
        if emissive and not keep_emissive:
            continue
        v = np.asarray(mesh.vertices, np.float64)
        v = v @ transform[:3, :3].T + transform[:3, 3]
        t = v[np.asarray(mesh.faces)] * scale
        name = str(geom_name)
        if _GENERIC.match(name) or name.startswith(os.path.basename(os.path.dirname(
                os.path.abspath(path)))):
            # trimesh names OBJ chunks generically: the material names the object
            name = str(getattr(material, "name", None) or node)
        base, k = name, 1
        while name in names:
            k += 1
            name = f"{base}.{k}"
        names.append(name)
        tris.append(t.astype(np.float32))
        albedo.append(np.tile(np.clip(alb, 0.0, 1.0), (len(t), 1)))
        ids.append(np.full(len(t), len(names) - 1, np.int32))
    if not tris:
        raise VlmfitError(f"scene {path} has no triangles")
    tris = np.concatenate(tris)
    if not np.all(np.isfinite(tris)):
        raise VlmfitError(f"scene {path} has non-finite vertex positions")
    camera, lights = _default_view(tris, width, height)
    return Scene(tris, np.concatenate(albedo), np.concatenate(ids), tuple(names), camera,
                 lights, source=str(path))


def load_scene(name_or_path: str = "cornell", **kwargs) -> Scene:
    """Load a scene: `"cornell"` (the embedded Cornell box), `"cornell-empty"` (no
    blocks) or a path to an OBJ/PLY/glTF file. Keyword arguments go to the builder
    (`width`, `height`; for files also `scale`, `keep_emissive`)."""
    from vlmfit._scene.cornell import cornell_box

    if name_or_path in ("cornell", "cornell-box"):
        return cornell_box(**kwargs)
    if name_or_path == "cornell-empty":
        return cornell_box(blocks=False, **kwargs)
    return load_scene_file(str(name_or_path), **kwargs)
