"""The embedded default scene: the Cornell box from Cornell's published measurements.

Geometry: the Cornell Program of Computer Graphics box data (the same vertices as
Mitsuba's `cbox` meshes), converted from millimetres to metres, Y up, the open side
facing -Z where the camera stands. The ceiling is the full quad (the luminaire's hole
cover is left out: the real lights replace the luminaire). The blocks keep all six
faces (their bottoms rest on the floor, unseen), so the scene has 34 triangles.
"""

from __future__ import annotations

import numpy as np

from vlmfit._scene.camera import Camera
from vlmfit._scene.lights import PointLight
from vlmfit._scene.scene import Scene

WHITE = (0.725, 0.71, 0.68)
RED = (0.63, 0.065, 0.05)
GREEN = (0.14, 0.45, 0.091)

_MM = 1e-3

# Quads in millimetres, each (4, 3); orientation is fixed below, not trusted here.
_WALLS = {
    "floor": [[552.8, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 559.2], [549.6, 0.0, 559.2]],
    "ceiling": [[556.0, 548.8, 0.0], [556.0, 548.8, 559.2], [0.0, 548.8, 559.2],
                [0.0, 548.8, 0.0]],
    "back_wall": [[549.6, 0.0, 559.2], [0.0, 0.0, 559.2], [0.0, 548.8, 559.2],
                  [556.0, 548.8, 559.2]],
    "red_wall": [[552.8, 0.0, 0.0], [549.6, 0.0, 559.2], [556.0, 548.8, 559.2],
                 [556.0, 548.8, 0.0]],
    "green_wall": [[0.0, 0.0, 559.2], [0.0, 0.0, 0.0], [0.0, 548.8, 0.0], [0.0, 548.8, 559.2]],
}
_BLOCKS = {
    # footprint corners (x, z) and height, millimetres
    "short_block": ([[130.0, 65.0], [82.0, 225.0], [240.0, 272.0], [290.0, 114.0]], 165.0),
    "tall_block": ([[423.0, 247.0], [265.0, 296.0], [314.0, 456.0], [472.0, 406.0]], 330.0),
}
_ALBEDO = {"floor": WHITE, "ceiling": WHITE, "back_wall": WHITE, "red_wall": RED,
           "green_wall": GREEN, "short_block": WHITE, "tall_block": WHITE}

CORNELL_EYE = (0.278, 0.273, -0.8)
CORNELL_TARGET = (0.278, 0.273, 0.0)
CORNELL_FOV_Y_DEG = 39.3077
CORNELL_LIGHT_POSITION = (0.278, 0.5, 0.2795)
CORNELL_LIGHT_INTENSITY = (0.5, 0.5, 0.5)


def _quad_triangles(quad: np.ndarray) -> np.ndarray:
    return np.stack([quad[[0, 1, 2]], quad[[0, 2, 3]]])


def _orient(tris: np.ndarray, toward: np.ndarray, outward: bool) -> np.ndarray:
    """Flip triangles so their front faces `toward` (or away from it if `outward`)."""
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    c = tris.mean(axis=1)
    s = np.einsum("ij,ij->i", n, toward[None] - c)
    flip = (s > 0) if outward else (s < 0)
    out = tris.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def cornell_box(width: int = 256, height: int = 256, blocks: bool = True) -> Scene:
    """Build the Cornell box.

    **Arguments:**

    - `width`, `height`: the default camera's image size in pixels.
    - `blocks`: `False` gives the empty (convex) box.

    **Returns:** a :class:`Scene` with objects `floor, ceiling, back_wall, red_wall,
    green_wall[, short_block, tall_block]`, each its own id, a default camera at
    `(0.278, 0.273, -0.8)` looking +Z (fov 39.3077 deg) and a point light of 0.5 W/sr at
    `(0.278, 0.5, 0.2795)`.
    """
    room_centre = np.array([278.0, 274.4, 279.6]) * _MM
    names, tris, albedo, ids = [], [], [], []

    def add(name, t):
        names.append(name)
        tris.append(t.astype(np.float32))
        albedo.append(np.tile(np.asarray(_ALBEDO[name], np.float32), (len(t), 1)))
        ids.append(np.full(len(t), len(names) - 1, np.int32))

    for name, quad in _WALLS.items():
        t = _quad_triangles(np.asarray(quad) * _MM)
        add(name, _orient(t, room_centre, outward=False))
    if blocks:
        for name, (foot, h) in _BLOCKS.items():
            foot = np.asarray(foot) * _MM
            h = h * _MM
            lo = np.column_stack([foot[:, 0], np.zeros(4), foot[:, 1]])
            hi = np.column_stack([foot[:, 0], np.full(4, h), foot[:, 1]])
            faces = [hi, lo[::-1]]
            for k in range(4):
                k2 = (k + 1) % 4
                faces.append(np.stack([lo[k], hi[k], hi[k2], lo[k2]]))
            t = np.concatenate([_quad_triangles(f) for f in faces])
            centre = np.concatenate([foot.mean(0)[:1], [h / 2], foot.mean(0)[1:]])
            add(name, _orient(t, centre, outward=True))
    camera = Camera(CORNELL_EYE, CORNELL_TARGET, (0.0, 1.0, 0.0),
                    np.radians(CORNELL_FOV_Y_DEG), width, height)
    light = PointLight(CORNELL_LIGHT_POSITION, CORNELL_LIGHT_INTENSITY)
    return Scene(np.concatenate(tris), np.concatenate(albedo), np.concatenate(ids),
                 tuple(names), camera, (light,), source="cornell" if blocks else "cornell-empty")
