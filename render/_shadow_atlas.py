"""Shadow maps of the real lights: one float32 atlas of square tiles.

Tiles per light: 6 (a cube) per point light and per spot wider than 75 degrees, 1 per
narrower spot (perspective, the cone plus 2 degrees) and per directional light
(orthographic over the scene's bounding sphere). Each tile stores the distance from the
light (perspective) or the depth along the light's travel direction (orthographic),
rendered by `shaders/shadow.glsl` and read by `vlm_shadow()` in
`shaders/irradiance.glsl`.

Two SSBOs go with the atlas (layouts in `irradiance.glsl`): the lights (16 floats each:
`position.xyz type, direction.xyz cos_out, intensity.rgb width, first_view count` with
the last two as int32) and the shadow views (24 floats each: the column-major
world-to-clip matrix, the tile's rectangle in atlas uv, and the texel size per metre of
distance, or per metre for orthographic tiles, used by the depth bias).
"""

from __future__ import annotations

import math

import numpy as np

from vlmfit import Camera, DirectionalLight, PointLight, SpotLight, VlmfitError

from . import _shaders
from ._gl import set_uniform, write_matrix

WIDE_SPOT = math.radians(75.0)  # spots with a wider outer angle get a cube of 6 tiles
MAX_ATLAS = 8192  # texels per side; tiles shrink (down to 64) to fit
FAR_CLEAR = 3.0e38  # "nothing here": farther than any distance
LIGHT_TYPES = {PointLight: 0, SpotLight: 1, DirectionalLight: 2}
# cube tiles: (forward, up) per face
_CUBE = (((1, 0, 0), (0, -1, 0)), ((-1, 0, 0), (0, -1, 0)), ((0, 1, 0), (0, 0, 1)),
         ((0, -1, 0), (0, 0, -1)), ((0, 0, 1), (0, -1, 0)), ((0, 0, -1), (0, -1, 0)))


def _orthographic(half: float, near: float, far: float) -> np.ndarray:
    """OpenGL orthographic `(4, 4)` matrix over `[-half, half]^2` and depths `near..far`."""
    m = np.eye(4)
    m[0, 0] = m[1, 1] = 1.0 / half
    m[2, 2] = -2.0 / (far - near)
    m[2, 3] = -(far + near) / (far - near)
    return m


def _light_view(eye, forward, up) -> np.ndarray:
    """:meth:`vlmfit.Camera.look_at`, with another up hint where `up` is (nearly)
    parallel to `forward` (a light can point anywhere, e.g. straight down)."""
    f = np.asarray(forward, np.float64)
    f = f / np.linalg.norm(f)
    if np.linalg.norm(np.cross(f, up)) < 1e-6:
        up = (1.0, 0.0, 0.0) if abs(f[0]) < 0.9 else (0.0, 0.0, 1.0)
    return Camera.look_at(eye, forward, up)


def _perspective(fov: float, near: float, far: float) -> np.ndarray:
    return Camera.perspective(fov, 1.0, near, far)


def light_rows(lights) -> tuple[np.ndarray, list]:
    """The lights SSBO `(max(L, 1), 16)` float32 (int32 view in columns 12, 13) and the
    shadow tiles `[(light, spec)]`; `spec` is `("ortho", direction)`, `("cube", forward,
    up)` or `("spot", direction, fov)`."""
    lbuf = np.zeros((max(len(lights), 1), 16), np.float32)
    ibuf = lbuf.view(np.int32)
    tiles = []
    for k, light in enumerate(lights):
        kind = LIGHT_TYPES.get(type(light))
        if kind is None:
            raise VlmfitError(f"renderer: unsupported light type {type(light).__name__}")
        if kind == 2:
            pos = np.zeros(3)
            direction, cos_out, value, width = light.direction, 0.0, light.irradiance, 1.0
            specs = [("ortho", np.asarray(light.direction, np.float64))]
        else:
            pos = np.asarray(light.position, np.float64)
            value = light.intensity
            if kind == 1:
                direction = light.direction
                c_in, c_out = np.cos(light.inner_angle), np.cos(light.outer_angle)
                cos_out, width = float(c_out), float(max(c_in - c_out, 1e-6))
                wide = light.outer_angle > WIDE_SPOT
            else:
                direction, cos_out, width, wide = np.zeros(3), 0.0, 1.0, True
            if wide:
                specs = [("cube", np.asarray(f, np.float64), np.asarray(u, np.float64))
                         for f, u in _CUBE]
            else:
                specs = [("spot", np.asarray(light.direction, np.float64),
                          2.0 * light.outer_angle + math.radians(2.0))]
        lbuf[k, 0:3], lbuf[k, 3] = pos, kind
        lbuf[k, 4:7], lbuf[k, 7] = direction, cos_out
        lbuf[k, 8:11], lbuf[k, 11] = value, width
        ibuf[k, 12], ibuf[k, 13] = len(tiles), len(specs)
        tiles += [(light, s) for s in specs]
    return lbuf, tiles


class ShadowAtlas:
    """The shadow atlas of one scene's real lights, its lights / views SSBOs and the pass
    that renders it.

    **Arguments:** `ctx`; `objects`, the owner's :class:`render._gl.GLObjects` (every GL
    object made here is recorded there); `scene_vbo`, the scene's interleaved vertex
    buffer (`3f` position first, 40 bytes a vertex); `bounds`, the scene's `(2, 3)`
    bounding box (for the directional and far planes); `tile_size`, texels per tile
    side (halved, down to 64, until the atlas fits `MAX_ATLAS`).

    `lights_buf` and `views_buf` (bindings 4 and 5) may be re-allocated by
    :meth:`set_lights`; `valid` is false until :meth:`render` has run for the lights set.
    """

    def __init__(self, ctx, objects, scene_vbo, bounds, tile_size: int):
        self.ctx = ctx
        self._objects = objects
        self.tile_size = int(tile_size)
        lo, hi = np.asarray(bounds, np.float64)
        self._center = 0.5 * (lo + hi)
        self._radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
        self.program = objects.add(_shaders.program(ctx, "shadow.glsl"))
        self._vao = objects.add(ctx.vertex_array(
            self.program, [(scene_vbo, "3f 12x 16x", "in_position")]))
        self.lights_buf = objects.buffer(16)
        self.views_buf = objects.buffer(16 * 24)
        self.texture = self._depth = self._fbo = None
        self.lights = ()
        self._tiles = []
        self._views = []
        self.valid = False

    def set_lights(self, lights):
        """Lay out the tiles of `lights` (point, spot, directional), upload the lights
        and views SSBOs, and mark the maps for rendering."""
        lights = tuple(lights)
        lbuf, tiles = light_rows(lights)
        n = max(len(tiles), 1)
        cols = math.ceil(math.sqrt(n))
        nrows = math.ceil(n / cols)
        tile = self.tile_size
        while tile > 64 and (cols * tile > MAX_ATLAS or nrows * tile > MAX_ATLAS):
            tile //= 2
        self._tile, self._cols = tile, cols
        size = (cols * tile, nrows * tile)
        if self.texture is None or self.texture.size != size:
            self._objects.drop(self._fbo, self.texture, self._depth)
            ctx = self.ctx
            self.texture = ctx.texture(size, 1, dtype="f4")
            self.texture.filter = (ctx.NEAREST, ctx.NEAREST)
            self._depth = ctx.depth_renderbuffer(size)
            self._fbo = ctx.framebuffer([self.texture], self._depth)
            self._objects.add(self.texture, self._depth, self._fbo)
        self.lights_buf = self._objects.write(self.lights_buf, lbuf)
        self.lights, self._tiles = lights, tiles
        self._views = self._view_matrices()
        self.valid = False

    def _view_matrices(self):
        """`[(world_to_clip (4, 4), light_position, light_direction, orthographic)]` per
        tile; also uploads the views SSBO."""
        out = []
        vbuf = np.zeros((max(len(self._tiles), 1), 24), np.float32)
        tile, cols = self._tile, self._cols
        aw, ah = self.texture.size
        c, radius = self._center, self._radius
        for k, (light, spec) in enumerate(self._tiles):
            col, row = k % cols, k // cols
            rect = np.array([col * tile / aw, row * tile / ah, tile / aw, tile / ah])
            if spec[0] == "ortho":
                d = spec[1] / np.linalg.norm(spec[1])
                eye = c - d * 2.0 * radius
                m = _orthographic(radius * 1.001, 0.0, 4.0 * radius) @ _light_view(
                    eye, d, (0.0, 1.0, 0.0))
                params = (2.0 * radius / tile, 1.0, 0.0, 0.0)
                pos, d, ortho = np.zeros(3), light.direction, True
            else:
                pos = np.asarray(light.position, np.float64)
                far = np.linalg.norm(pos - c) + radius + 1.0
                near = max(1e-4 * radius, 1e-5)
                if spec[0] == "cube":
                    fov = 2.0 * math.atan(1.0 + 4.0 / tile)  # a little overlap at the seams
                    m = _perspective(fov, near, far) @ _light_view(pos, spec[1], spec[2])
                else:
                    fov = min(spec[2], math.radians(170.0))
                    m = _perspective(fov, near, far) @ _light_view(pos, spec[1],
                                                                   (0.0, 1.0, 0.0))
                # worst-case (corner) texel size per metre of distance
                params = (2.0 * math.sqrt(2.0) * math.tan(fov / 2) / tile, 0.0, 0.0, 0.0)
                d, ortho = np.zeros(3), False
            vbuf[k, :16] = m.T.reshape(-1)  # column-major
            vbuf[k, 16:20], vbuf[k, 20:24] = rect, params
            out.append((m, pos, d, ortho))
        self.views_buf = self._objects.write(self.views_buf, vbuf)
        return out

    def render(self):
        """Render every tile (the caller sets depth test on and culling off)."""
        fbo, prog, tile = self._fbo, self.program, self._tile
        fbo.use()
        fbo.clear(FAR_CLEAR, 0.0, 0.0, 0.0, depth=1.0)
        for k, (m, pos, d, ortho) in enumerate(self._views):
            col, row = k % self._cols, k // self._cols
            fbo.viewport = (col * tile, row * tile, tile, tile)
            write_matrix(prog, "world_to_clip", m)
            set_uniform(prog, "light_position", tuple(float(x) for x in pos))
            set_uniform(prog, "light_direction", tuple(float(x) for x in d))
            set_uniform(prog, "orthographic", int(ortho))
            self._vao.render(self.ctx.TRIANGLES)
        self.valid = True

