"""Views: a camera plus a set of real lights, read from and written to JSON.

A view file holds one view, a views file `{"views": [view, ...]}`::

    {"camera": {"eye": [x, y, z], "target": [x, y, z], "up": [x, y, z],
                "fov_y": degrees, "width": px, "height": px},
     "lights": [{"type": "point", "position": [x, y, z], "intensity": [r, g, b]},
                {"type": "spot", "position": [...], "direction": [...],
                 "intensity": [r, g, b], "inner_angle": deg, "outer_angle": deg},
                {"type": "directional", "direction": [...], "irradiance": [r, g, b]}]}

Angles are degrees in files and radians in code. Every problem is reported as one
:class:`VlmfitError` that names the file and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np

from ._atomic import atomic_write_text
from ._camera import Camera
from ._errors import VlmfitError
from ._lights import DirectionalLight, PointLight, SpotLight


@dataclasses.dataclass(frozen=True)
class View:
    """A camera and the real lights that light the scene for it."""

    camera: Camera
    lights: tuple


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, msg: str):
        raise VlmfitError(f"{self.source}: {field}: {msg}")

    def get(self, obj, key, field, required=True):
        if not isinstance(obj, dict):
            self.fail(field, f"expected an object, got {type(obj).__name__}")
        if key not in obj:
            if required:
                self.fail(f"{field}.{key}" if field else key, "missing")
            return None
        return obj[key]

    def number(self, x, field, positive=False, nonneg=False):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            self.fail(field, f"expected a finite number, got {x!r}")
        if positive and x <= 0:
            self.fail(field, f"must be positive, got {x!r}")
        if nonneg and x < 0:
            self.fail(field, f"must be non-negative, got {x!r}")
        return float(x)

    def integer(self, x, field):
        if isinstance(x, bool) or not isinstance(x, int):
            if isinstance(x, float) and x.is_integer():
                x = int(x)
            else:
                self.fail(field, f"expected an integer, got {x!r}")
        if x < 1:
            self.fail(field, f"must be positive, got {x!r}")
        return int(x)

    def vec3(self, x, field, unit=False, nonneg=False):
        if not isinstance(x, list) or len(x) != 3:
            self.fail(field, f"expected a list of 3 numbers, got {x!r}")
        v = np.array([self.number(c, f"{field}[{k}]") for k, c in enumerate(x)])
        if unit and np.linalg.norm(v) < 1e-12:
            self.fail(field, "has zero length")
        if nonneg and np.any(v < 0):
            self.fail(field, f"must be non-negative, got {x!r}")
        return v


def parse_view(obj, source: str = "<view>", index: int | None = None) -> View:
    """Build a :class:`View` from parsed JSON, validating every field."""
    r = _Reader(source)
    pre = "" if index is None else f"views[{index}]."
    cam = r.get(obj, "camera", pre.rstrip("."))
    f = pre + "camera"
    eye = r.vec3(r.get(cam, "eye", f), f + ".eye")
    target = r.vec3(r.get(cam, "target", f), f + ".target")
    up_raw = r.get(cam, "up", f, required=False)
    up = np.array([0.0, 1.0, 0.0]) if up_raw is None else r.vec3(up_raw, f + ".up", unit=True)
    fov = r.number(r.get(cam, "fov_y", f), f + ".fov_y", positive=True)
    if fov >= 180:
        r.fail(f + ".fov_y", f"must be below 180 degrees, got {fov}")
    width = r.integer(r.get(cam, "width", f), f + ".width")
    height = r.integer(r.get(cam, "height", f), f + ".height")
    fwd = target - eye
    if np.linalg.norm(fwd) < 1e-12:
        r.fail(f + ".target", "coincides with eye")
    if np.linalg.norm(np.cross(fwd / np.linalg.norm(fwd), up / np.linalg.norm(up))) < 1e-6:
        r.fail(f + ".up", "is parallel to the viewing direction")
    camera = Camera(eye, target, up, math.radians(fov), width, height)

    lights_raw = r.get(obj, "lights", pre.rstrip("."))
    if not isinstance(lights_raw, list):
        r.fail(pre + "lights", "expected a list")
    lights = []
    for k, lo in enumerate(lights_raw):
        lf = f"{pre}lights[{k}]"
        kind = r.get(lo, "type", lf)
        if kind == "point":
            lights.append(PointLight(r.vec3(r.get(lo, "position", lf), lf + ".position"),
                                     r.vec3(r.get(lo, "intensity", lf), lf + ".intensity",
                                            nonneg=True)))
        elif kind == "spot":
            inner = r.number(r.get(lo, "inner_angle", lf, required=False) or 20.0,
                             lf + ".inner_angle", nonneg=True)
            outer = r.number(r.get(lo, "outer_angle", lf, required=False) or 30.0,
                             lf + ".outer_angle", positive=True)
            if not inner <= outer < 180:
                r.fail(lf + ".outer_angle", "needs inner_angle <= outer_angle < 180")
            lights.append(SpotLight(r.vec3(r.get(lo, "position", lf), lf + ".position"),
                                    r.vec3(r.get(lo, "direction", lf), lf + ".direction",
                                           unit=True),
                                    r.vec3(r.get(lo, "intensity", lf), lf + ".intensity",
                                           nonneg=True),
                                    math.radians(inner), math.radians(outer)))
        elif kind == "directional":
            lights.append(DirectionalLight(
                r.vec3(r.get(lo, "direction", lf), lf + ".direction", unit=True),
                r.vec3(r.get(lo, "irradiance", lf), lf + ".irradiance", nonneg=True)))
        else:
            r.fail(lf + ".type", f"must be point, spot or directional, got {kind!r}")
    return View(camera, tuple(lights))


def load_views(path: str) -> list[View]:
    """Read a view file (one view) or a views file (`{"views": [...]}`)."""
    if not os.path.isfile(path):
        raise VlmfitError(f"views file not found: {path}")
    try:
        with open(path, encoding="utf-8") as fh:
            obj = json.load(fh)
    except json.JSONDecodeError as exc:
        raise VlmfitError(f"{path}: malformed JSON at line {exc.lineno} column {exc.colno}: "
                          f"{exc.msg}") from exc
    except UnicodeDecodeError as exc:
        raise VlmfitError(f"{path}: not UTF-8 text") from exc
    if isinstance(obj, dict) and "views" in obj:
        if not isinstance(obj["views"], list) or not obj["views"]:
            raise VlmfitError(f"{path}: views: expected a non-empty list")
        return [parse_view(v, path, k) for k, v in enumerate(obj["views"])]
    return [parse_view(obj, path)]


def view_to_json(view: View) -> dict:
    c = view.camera
    lights = []
    for light in view.lights:
        if isinstance(light, PointLight):
            lights.append({"type": "point", "position": np.asarray(light.position).tolist(),
                           "intensity": np.asarray(light.intensity).tolist()})
        elif isinstance(light, SpotLight):
            lights.append({"type": "spot", "position": np.asarray(light.position).tolist(),
                           "direction": np.asarray(light.direction).tolist(),
                           "intensity": np.asarray(light.intensity).tolist(),
                           "inner_angle": math.degrees(light.inner_angle),
                           "outer_angle": math.degrees(light.outer_angle)})
        else:
            lights.append({"type": "directional",
                           "direction": np.asarray(light.direction).tolist(),
                           "irradiance": np.asarray(light.irradiance).tolist()})
    return {"camera": {"eye": c.eye.tolist(), "target": c.target.tolist(), "up": c.up.tolist(),
                       "fov_y": math.degrees(c.fov_y), "width": c.width, "height": c.height},
            "lights": lights}


def save_views(views, path: str) -> str:
    """Write `{"views": [...]}` atomically."""
    atomic_write_text(path, json.dumps({"views": [view_to_json(v) for v in views]}, indent=2))
    return path


def scene_view(scene) -> View:
    """The scene's default camera and lights as a :class:`View`."""
    return View(scene.camera, tuple(scene.lights))
