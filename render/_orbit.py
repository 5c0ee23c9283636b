"""The viewer's orbit camera: yaw, pitch and distance around a target point."""

from __future__ import annotations

import math

import numpy as np

from vlmfit import Camera


class OrbitCamera:
    """Yaw / pitch (radians) and distance (metres) around a target; builds a
    :class:`vlmfit.Camera` (Y up).

    **Arguments:** `camera`, the :class:`vlmfit.Camera` to start from (its eye, target and
    field of view).

    Mouse motion maps to :meth:`orbit` and :meth:`pan` in pixels and to :meth:`zoom` in
    wheel steps.
    """

    def __init__(self, camera: Camera):
        self.target = np.asarray(camera.target, np.float64)
        d = np.asarray(camera.eye, np.float64) - self.target
        self.distance = float(np.linalg.norm(d))
        self.yaw = math.atan2(d[0], d[2])
        self.pitch = math.asin(max(-1.0, min(1.0, d[1] / self.distance)))
        self.fov_y = camera.fov_y

    def eye(self) -> np.ndarray:
        """The eye position `(3,)`."""
        cp = math.cos(self.pitch)
        d = np.array([cp * math.sin(self.yaw), math.sin(self.pitch), cp * math.cos(self.yaw)])
        return self.target + self.distance * d

    def orbit(self, dx: float, dy: float):
        """Turn by a mouse drag of `(dx, dy)` pixels (pitch kept inside +-1.5 rad)."""
        self.yaw -= 0.01 * dx
        self.pitch = max(-1.5, min(1.5, self.pitch + 0.01 * dy))

    def zoom(self, steps: float):
        """Move towards the target by 10% per wheel step (away for negative steps)."""
        self.distance = max(1e-3, self.distance * 0.9 ** steps)

    def pan(self, dx: float, dy: float, camera: Camera):
        """Move the target in `camera`'s image plane by a drag of `(dx, dy)` pixels."""
        _, right, up = camera.basis()
        s = self.distance * 0.0015
        self.target = self.target - s * dx * right + s * dy * up

    def camera(self, width: int, height: int) -> Camera:
        """The :class:`vlmfit.Camera` for an image of `width` x `height` pixels."""
        return Camera(self.eye(), self.target, (0.0, 1.0, 0.0), self.fov_y, max(width, 1),
                      max(height, 1))
