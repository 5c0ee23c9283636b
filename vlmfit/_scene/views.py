"""Views: a camera plus a set of real lights, read from and written to JSON.

A view file holds one view, a views file `{"views": [view, ...]}`::

    {"camera": {"eye": [x, y, z], "target": [x, y, z], "up": [x, y, z],
                "fov_y": degrees, "width": px, "height": px},
     "lights": [{"type": "point", "position": [x, y, z], "intensity": [r, g, b]},
                {"type": "spot", "position": [...], "direction": [...],
                 "intensity": [r, g, b], "inner_angle": deg, "outer_angle": deg},
                {"type": "directional", "direction": [...], "irradiance": [r, g, b]}]}

Angles are degrees in files and radians in code; `up` defaults to `[0, 1, 0]`, a spot's
`inner_angle`/`outer_angle` to 20/30 degrees. Every problem is reported as one
:class:`VlmfitError` that names the file and the field (`path: views[1].lights[0].intensity:
must be non-negative, got [...]`): malformed JSON, missing, unknown or mistyped fields,
sizes that are not positive integers (at most 16384), `fov_y` outside (0, 180), an eye on
the target, a zero-length `up` or direction, `up` parallel to the viewing direction,
`inner_angle > outer_angle`, negative intensities or irradiances.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os

import numpy as np

from vlmfit._atomic import atomic_write_text
from vlmfit._errors import VlmfitError
from vlmfit._scene.camera import Camera
from vlmfit._scene.lights import DirectionalLight, PointLight, SpotLight

MAX_IMAGE_SIZE = 16384  # pixels per side
_CAMERA_KEYS = ("eye", "target", "up", "fov_y", "width", "height")
_LIGHT_KEYS = {
    "point": ("type", "position", "intensity"),
    "spot": ("type", "position", "direction", "intensity", "inner_angle", "outer_angle"),
    "directional": ("type", "direction", "irradiance"),
}


def _json_type(x) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "a boolean"
    if isinstance(x, str):
        return "a string"
    if isinstance(x, list):
        return f"a list of {len(x)}"
    if isinstance(x, dict):
        return "an object"
    if isinstance(x, (int, float)):
        return "a number"
    return type(x).__name__


def _short(x, limit: int = 40) -> str:
    text = json.dumps(x) if not isinstance(x, float) or math.isfinite(x) else repr(x)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclasses.dataclass(frozen=True)
class View:
    """A camera and the real lights that light the scene for it."""

    camera: Camera
    lights: tuple


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, field: str, msg: str):
        raise VlmfitError(f"{self.source}: {field or '(top level)'}: {msg}")

    def obj(self, obj, field, allowed=None):
        """Check that `obj` is a JSON object (with only `allowed` keys, if given)."""
        if not isinstance(obj, dict):
            self.fail(field, f"expected an object, got {_json_type(obj)}")
        if allowed is not None:
            for key in obj:
                if key not in allowed:
                    self.fail(f"{field}.{key}" if field else str(key),
                              f"unknown field (expected one of {', '.join(allowed)})")
        return obj

    def get(self, obj, key, field, required=True):
        self.obj(obj, field)
        if key not in obj:
            if required:
                self.fail(f"{field}.{key}" if field else key, "missing")
            return None
        return obj[key]

    def number(self, x, field, positive=False, nonneg=False):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            self.fail(field, f"expected a number, got {_json_type(x)} {_short(x)}")
        if not math.isfinite(x):
            self.fail(field, f"expected a finite number, got {x!r}")
        if positive and x <= 0:
            self.fail(field, f"must be positive, got {x!r}")
        if nonneg and x < 0:
            self.fail(field, f"must be non-negative, got {x!r}")
        return float(x)

    def integer(self, x, field, maximum=MAX_IMAGE_SIZE):
        if isinstance(x, bool) or not isinstance(x, int):
            if isinstance(x, float) and math.isfinite(x) and x.is_integer():
                x = int(x)
            else:
                self.fail(field, f"expected an integer, got {_json_type(x)} {_short(x)}")
        if x < 1:
            self.fail(field, f"must be positive, got {x!r}")
        if x > maximum:
            self.fail(field, f"must be at most {maximum}, got {x!r}")
        return int(x)

    def vec3(self, x, field, unit=False, nonneg=False):
        if not isinstance(x, list) or len(x) != 3:
            self.fail(field, f"expected a list of 3 numbers, got {_json_type(x)} {_short(x)}")
        v = np.array([self.number(c, f"{field}[{k}]") for k, c in enumerate(x)])
        if unit and np.linalg.norm(v) < 1e-12:
            self.fail(field, "has zero length")
        if nonneg and np.any(v < 0):
            self.fail(field, f"must be non-negative, got {x!r}")
        return v


def parse_view(obj, source: str = "<view>", index: int | None = None) -> View:
    """Build a :class:`View` from parsed JSON, validating every field.

    Unknown fields of a camera or a light are errors (a misspelt optional field would
    otherwise be silently ignored); a view object may carry extra fields (metadata)."""
    r = _Reader(source)
    pre = "" if index is None else f"views[{index}]."
    r.obj(obj, pre.rstrip("."))
    f = pre + "camera"
    cam = r.obj(r.get(obj, "camera", pre.rstrip(".")), f, _CAMERA_KEYS)
    eye = r.vec3(r.get(cam, "eye", f), f + ".eye")
    target = r.vec3(r.get(cam, "target", f), f + ".target")
    up_raw = r.get(cam, "up", f, required=False)
    up = np.array([0.0, 1.0, 0.0]) if up_raw is None else r.vec3(up_raw, f + ".up", unit=True)
    fov = r.number(r.get(cam, "fov_y", f), f + ".fov_y", positive=True)
    if fov >= 180:
        r.fail(f + ".fov_y", f"must be below 180 degrees, got {fov:g}")
    width = r.integer(r.get(cam, "width", f), f + ".width")
    height = r.integer(r.get(cam, "height", f), f + ".height")
    fwd = target - eye
    if np.linalg.norm(fwd) < 1e-12:
        r.fail(f + ".target", "coincides with eye (zero-length viewing direction)")
    if np.linalg.norm(np.cross(fwd / np.linalg.norm(fwd), up / np.linalg.norm(up))) < 1e-6:
        r.fail(f + ".up", "is parallel to the viewing direction (target - eye)")
    try:
        camera = Camera(eye, target, up, math.radians(fov), width, height)
    except VlmfitError as exc:
        r.fail(f, str(exc))

    lights_raw = r.get(obj, "lights", pre.rstrip("."))
    if not isinstance(lights_raw, list):
        r.fail(pre + "lights", f"expected a list, got {_json_type(lights_raw)}")
    lights = []
    for k, lo in enumerate(lights_raw):
        lf = f"{pre}lights[{k}]"
        kind = r.get(lo, "type", lf)
        if not isinstance(kind, str) or kind not in _LIGHT_KEYS:
            r.fail(lf + ".type", f"must be point, spot or directional, got {_short(kind)}")
        r.obj(lo, lf, _LIGHT_KEYS[kind])
        try:
            lights.append(_parse_light(r, lo, lf, kind))
        except VlmfitError as exc:
            if str(exc).startswith(source):
                raise
            r.fail(lf, str(exc))
    return View(camera, tuple(lights))


def _parse_light(r: _Reader, lo: dict, lf: str, kind: str):
    def opt(key, default):
        value = r.get(lo, key, lf, required=False)
        return default if value is None else value

    if kind == "point":
        return PointLight(r.vec3(r.get(lo, "position", lf), lf + ".position"),
                          r.vec3(r.get(lo, "intensity", lf), lf + ".intensity", nonneg=True))
    if kind == "spot":
        inner = r.number(opt("inner_angle", 20.0), lf + ".inner_angle", nonneg=True)
        outer = r.number(opt("outer_angle", 30.0), lf + ".outer_angle", positive=True)
        if not inner <= outer < 180:
            r.fail(lf + ".outer_angle", f"needs inner_angle <= outer_angle < 180, got "
                                        f"{inner:g} and {outer:g}")
        return SpotLight(r.vec3(r.get(lo, "position", lf), lf + ".position"),
                         r.vec3(r.get(lo, "direction", lf), lf + ".direction", unit=True),
                         r.vec3(r.get(lo, "intensity", lf), lf + ".intensity", nonneg=True),
                         math.radians(inner), math.radians(outer))
    return DirectionalLight(
        r.vec3(r.get(lo, "direction", lf), lf + ".direction", unit=True),
        r.vec3(r.get(lo, "irradiance", lf), lf + ".irradiance", nonneg=True))


def load_views(path: str) -> list[View]:
    """Read a view file (one view) or a views file (`{"views": [...]}`)."""
    path = os.fspath(path)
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
    except RecursionError as exc:
        raise VlmfitError(f"{path}: malformed JSON: nested too deeply") from exc
    except OSError as exc:
        raise VlmfitError(f"cannot read views file {path}: {exc.strerror or exc}") from exc
    if isinstance(obj, dict) and "views" in obj:
        if not isinstance(obj["views"], list) or not obj["views"]:
            raise VlmfitError(f"{path}: views: expected a non-empty list, got "
                              f"{_json_type(obj['views'])}")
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
