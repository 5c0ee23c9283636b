"""Default training and held-out views for the embedded Cornell box (in code; write them
out with :func:`vlmfit.save_views`). Training: 3 cameras x 3 point-light positions inside
the box; held out: a 4th camera with the default light, the default camera with a 4th
light position, and the 4th camera with the 4th light."""

from __future__ import annotations

import math

import numpy as np

from vlmfit import Camera, PointLight, View

INTENSITY = (0.5, 0.5, 0.5)
TRAIN_CAMERAS = (
    ((0.278, 0.273, -0.8), (0.278, 0.273, 0.0)),
    ((0.12, 0.36, -0.62), (0.30, 0.24, 0.30)),
    ((0.44, 0.20, -0.68), (0.24, 0.27, 0.30)),
)
TRAIN_LIGHTS = ((0.278, 0.5, 0.2795), (0.15, 0.40, 0.20), (0.42, 0.44, 0.40))
HELDOUT_CAMERA = ((0.34, 0.31, -0.74), (0.24, 0.21, 0.28))
HELDOUT_LIGHT = (0.36, 0.42, 0.15)
FOV_Y = math.radians(39.3077)


def _camera(eye_target, size):
    eye, target = eye_target
    return Camera(np.array(eye), np.array(target), (0.0, 1.0, 0.0), FOV_Y, size, size)


def cornell_views(size: int = 64):
    """`(train, heldout)` lists of :class:`vlmfit.View` (one point light each)."""
    train = [View(_camera(c, size), (PointLight(p, INTENSITY),))
             for c in TRAIN_CAMERAS for p in TRAIN_LIGHTS]
    held = [View(_camera(HELDOUT_CAMERA, size), (PointLight(TRAIN_LIGHTS[0], INTENSITY),)),
            View(_camera(TRAIN_CAMERAS[0], size), (PointLight(HELDOUT_LIGHT, INTENSITY),)),
            View(_camera(HELDOUT_CAMERA, size), (PointLight(HELDOUT_LIGHT, INTENSITY),))]
    return train, held
