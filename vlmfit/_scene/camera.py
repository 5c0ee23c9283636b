"""Pinhole camera.

Conventions: right-handed world, Y up, metres. ``forward = normalize(target - eye)``,
``right = normalize(forward x up)``, ``true_up = right x forward``. Pixel (row 0 at the
top, column 0 at the left) ``(i, j)`` samples through its centre ``(j + 0.5, i + 0.5)``
unless jittered. ``fov_y`` is the full vertical field of view in **radians**.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

from vlmfit._errors import VlmfitError


class Camera(eqx.Module):
    """A pinhole camera.

    **Arguments:**

    - `eye`, `target`, `up`: `(3,)` world positions / direction, metres.
    - `fov_y`: vertical field of view in radians.
    - `width`, `height`: image size in pixels (static).
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_y: float = eqx.field(static=True)
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def __init__(self, eye, target, up=(0.0, 1.0, 0.0), fov_y=np.radians(39.3077),
                 width=256, height=256):
        self.eye = np.asarray(eye, np.float64).reshape(3)
        self.target = np.asarray(target, np.float64).reshape(3)
        self.up = np.asarray(up, np.float64).reshape(3)
        self.fov_y = float(fov_y)
        self.width = int(width)
        self.height = int(height)

    def __check_init__(self):
        if self.width < 1 or self.height < 1:
            raise VlmfitError(f"camera size must be positive, got {self.width}x{self.height}")
        if not (0.0 < self.fov_y < np.pi):
            raise VlmfitError(f"camera fov_y must be in (0, 180) degrees, got "
                              f"{np.degrees(self.fov_y):g}")
        for name in ("eye", "target", "up"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise VlmfitError(f"camera {name} is not finite")
        fwd = self.target - self.eye
        if np.linalg.norm(fwd) < 1e-12:
            raise VlmfitError("camera eye and target coincide")
        if np.linalg.norm(self.up) < 1e-12:
            raise VlmfitError("camera up has zero length")
        if np.linalg.norm(np.cross(fwd, self.up)) < 1e-9 * np.linalg.norm(fwd) * np.linalg.norm(
                self.up):
            raise VlmfitError("camera up is parallel to the viewing direction")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Returns `(forward, right, true_up)`, unit `(3,)` vectors."""
        fwd = self.target - self.eye
        fwd = fwd / np.linalg.norm(fwd)
        right = np.cross(fwd, self.up)
        right = right / np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        return fwd, right, true_up

    @staticmethod
    def look_at(eye, forward, up) -> np.ndarray:
        """World-to-view `(4, 4)` matrix in the OpenGL convention (the view looks down
        -z) for an `eye` position, a `forward` direction and an `up` hint not parallel to
        it (the basis of :meth:`basis`). Shared by :meth:`view_matrix` and the real-time
        renderer's light views."""
        fwd = np.asarray(forward, np.float64)
        fwd = fwd / np.linalg.norm(fwd)
        right = np.cross(fwd, up)
        right = right / np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = right, true_up, -fwd
        m[:3, 3] = -m[:3, :3] @ np.asarray(eye, np.float64)
        return m

    @staticmethod
    def perspective(fov_y: float, aspect: float, near: float, far: float) -> np.ndarray:
        """OpenGL perspective `(4, 4)` matrix: full vertical field of view `fov_y`
        (radians), `aspect` = width / height, clip planes `near`, `far` (metres)."""
        f = 1.0 / np.tan(fov_y / 2)
        m = np.zeros((4, 4))
        m[0, 0] = f / aspect
        m[1, 1] = f
        m[2, 2] = (far + near) / (near - far)
        m[2, 3] = 2 * far * near / (near - far)
        m[3, 2] = -1.0
        return m

    def view_matrix(self) -> np.ndarray:
        """World-to-camera `(4, 4)` matrix in the OpenGL convention (camera looks down -z)."""
        return self.look_at(self.eye, self.target - self.eye, self.up)

    def projection_matrix(self, near: float = 0.01, far: float = 100.0) -> np.ndarray:
        """OpenGL perspective `(4, 4)` matrix for this camera's fov and aspect."""
        return self.perspective(self.fov_y, self.width / self.height, near, far)

    def rays(self, jitter: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Primary rays, one per pixel, row-major (row 0 at the top).

        **Arguments:**

        - `jitter`: optional `(H, W, 2)` sub-pixel offsets in `[0, 1)` (x, y); `None`
          samples pixel centres.

        **Returns:** `(origins, directions)`, each `(H*W, 3)` float64; directions unit length.
        """
        fwd, right, up = self.basis()
        h, w = self.height, self.width
        if jitter is None:
            jx = jy = 0.5
        else:
            jx, jy = jitter[..., 0], jitter[..., 1]
        jj, ii = np.meshgrid(np.arange(w), np.arange(h))
        tan_y = np.tan(self.fov_y / 2)
        tan_x = tan_y * w / h
        sx = (2.0 * (jj + jx) / w - 1.0) * tan_x
        sy = (1.0 - 2.0 * (ii + jy) / h) * tan_y
        d = fwd[None, None] + sx[..., None] * right + sy[..., None] * up
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        d = d.reshape(-1, 3)
        o = np.broadcast_to(self.eye, d.shape).copy()
        return o, d
