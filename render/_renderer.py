"""The deferred real-time renderer: G-buffer, shadow maps, phase 1, lighting.

One frame of :class:`Renderer`:

1. **G-buffer** (`gbuffer.glsl`): the scene rasterised into float32 targets; each
   covered pixel holds the point where the ray through the pixel *centre* meets the
   face (as the ray-cast G-buffer of :func:`vlmfit.render_gbuffer`), the face normal
   turned towards the camera, the albedo and the object id.
2. **Shadow maps** (`shadow.glsl`): one atlas of square tiles: 6 (a cube) per point
   light and per spot wider than 75 degrees, 1 per narrower spot (perspective) and per
   directional light (orthographic over the scene's bounding sphere).
3. **Hemicubes** (`hemicube_pass.glsl`, the shadowed model's indirect shadows only):
   one distance map per VLM face sample, seen from the real surface point in front of
   it, over the face's emitting hemisphere (`hemicube.glsl`); rendered once per VLM.
4. **Phase 1**: VLM face radiance `colors * E / pi`, either uploaded (e.g. the JAX
   model's :func:`vlmfit.vlm_face_radiance`, for parity) or computed on the GPU
   (`phase1.glsl`: the mean over the model's `quadrature^2` samples per face of the
   irradiance, shadow-map lookups from the real surface point in front of each sample).
5. **Lighting** (`lighting.glsl`): direct light `albedo / pi * E` and indirect light
   `albedo * sum_v L_v F_v` (clipped form factor, id exclusion, all faces or the grid
   cell's candidates; the shadowed model multiplies each `F_v` by the fraction `V_v` of
   the face's samples that the receiver sees, from the hemicubes).

The shading model (:class:`vlmfit.ShadingModel`, default the seed's) picks the number of
phase-1 samples and whether indirect shadows are on; with them off, frames run exactly
the seed's passes and shaders.

VLM triangles, radiance, ids, grid candidate lists, lights and shadow views live in
SSBOs (bindings in `shaders/irradiance.glsl`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from vlmfit import Camera, DirectionalLight, PointLight, SpotLight, VlmfitError, shading_model

from . import _shaders
from ._context import check_context, create_context

_WIDE_SPOT = math.radians(75.0)  # spots with a wider outer angle get a cube of 6 tiles
_MAX_ATLAS = 8192
_FAR_CLEAR = 3.0e38
_TYPES = {PointLight: 0, SpotLight: 1, DirectionalLight: 2}
# Indirect shadows: hemicube tile sizes R (texels) tried in order by default (the first
# whose hemicubes fit max_vlm_shadow_bytes), the lookup's normal offset and depth bias
# (in texels) and 2x2 percentage-closer filtering, chosen against vlmfit.vlm_occlusion
# (tests/test_render_gl.py: Cornell relative L2 7.5e-3 at R = 64, 5.1e-3 at 128).
VLM_SHADOW_SIZES = (128, 64, 32)
HEMI_OFFSET = 0.1
HEMI_BIAS = 1.0
HEMI_PCF = True
HEMI_NEAR = 1e-5  # metres
MAX_VLM_SHADOW_BYTES = 512 << 20
_HEMI_BATCH = 1 << 22  # scene triangles x views per instanced draw


def hemicube_bytes(num_faces: int, samples: int, size: int = VLM_SHADOW_SIZES[0]) -> int:
    """GPU memory of the indirect-shadow hemicubes: `faces x samples x 3 size^2 x 4`
    bytes (five views per surface point: one `size^2` tile and four half tiles, float32
    distances)."""
    return int(num_faces) * int(samples) * 3 * int(size) ** 2 * 4


def _face_frames(normals):
    """`(T, 3)` unit tangents and bitangents (`cross(n, tangent)`) for unit `normals`."""
    n = np.asarray(normals, np.float64)
    helper = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = np.cross(helper, n)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    return t, np.cross(n, t)


def _look_at(eye, forward, up):
    """World-to-view `(4, 4)` (OpenGL: camera looks down -z)."""
    f = np.asarray(forward, np.float64)
    f = f / np.linalg.norm(f)
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-6:
        r = np.cross(f, (1.0, 0.0, 0.0) if abs(f[0]) < 0.9 else (0.0, 0.0, 1.0))
    r = r / np.linalg.norm(r)
    u = np.cross(r, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = r, u, -f
    m[:3, 3] = -m[:3, :3] @ np.asarray(eye, np.float64)
    return m


def _perspective(fov, near, far):
    f = 1.0 / math.tan(fov / 2)
    m = np.zeros((4, 4))
    m[0, 0] = m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def _orthographic(half, near, far):
    m = np.eye(4)
    m[0, 0] = m[1, 1] = 1.0 / half
    m[2, 2] = -2.0 / (far - near)
    m[2, 3] = -(far + near) / (far - near)
    return m


_CUBE = (((1, 0, 0), (0, -1, 0)), ((-1, 0, 0), (0, -1, 0)), ((0, 1, 0), (0, 0, 1)),
         ((0, -1, 0), (0, 0, -1)), ((0, 0, 1), (0, -1, 0)), ((0, 0, -1), (0, -1, 0)))


def _f4(x):
    return np.ascontiguousarray(x, np.float32)


def _set(prog, name, value):
    if name in prog:
        prog[name].value = value


class Renderer:
    """GPU resources for repeated frames of one scene.

    **Arguments:**

    - `scene`: the :class:`vlmfit.Scene` (uploaded once).
    - `camera`: the first :class:`vlmfit.Camera` (image size); change with
      :meth:`set_camera`.
    - `lights`: real lights (default: the scene's).
    - `ctx`: a moderngl context (default: a new headless one, released with the renderer).
    - `shadow_size`: shadow-map tile size in texels.
    - `model`: the :class:`vlmfit.ShadingModel` or its name (`"seed"`, `"shadowed"`);
      `None` = the seed's. Change with :meth:`set_model`.
    - `vlm_shadow_size`: hemicube tile size `R` in texels (indirect shadows; even);
      `None`: the first of `VLM_SHADOW_SIZES` (128, 64, 32) whose hemicubes fit
      `max_vlm_shadow_bytes` (`self.hemi_size` is the one in use).
    - `max_vlm_shadow_bytes`: refuse (:class:`vlmfit.VlmfitError`) a VLM whose hemicubes
      (:func:`hemicube_bytes`) would need more GPU memory than this.

    Set the VLM with :meth:`set_vlm`, then :meth:`render` and :meth:`read`. Call
    :meth:`release` (or use it as a context manager) to free every GL object.
    """

    def __init__(self, scene, camera: Camera | None = None, lights=None, ctx=None,
                 shadow_size: int = 1024, model=None, vlm_shadow_size: int | None = None,
                 max_vlm_shadow_bytes: int = MAX_VLM_SHADOW_BYTES):
        self.ctx = create_context() if ctx is None else check_context(ctx)
        self._own_ctx = ctx is None
        self.scene = scene
        self.shadow_size = int(shadow_size)
        self._objects = []  # everything to release, besides the size-dependent targets
        self._targets = []
        self._size = None
        self.vlm = None
        self.grid = None
        self._uploaded_radiance = None
        self.num_faces = 0
        self.num_samples = 1
        self.timings = {}
        self.timer_queries = False
        self.model = shading_model(model)
        if vlm_shadow_size is not None and (int(vlm_shadow_size) < 4 or vlm_shadow_size % 2):
            raise VlmfitError(f"renderer: vlm_shadow_size must be an even number >= 4, "
                              f"got {vlm_shadow_size}")
        self.vlm_shadow_size = None if vlm_shadow_size is None else int(vlm_shadow_size)
        self.hemi_size = self.vlm_shadow_size or VLM_SHADOW_SIZES[0]
        self.max_vlm_shadow_bytes = int(max_vlm_shadow_bytes)
        self.vlm_shadow_bytes = 0
        self._hemi = self._hemi_fbo = None
        self._hemi_valid = False
        self.prog_lighting_shadowed = self.prog_hemi = None
        try:
            self._programs()
            self._upload_scene(scene)
            self._tri = self._buf(16)
            self._rad = self._buf(16)
            self._ids = self._buf(16)
            self._grid_buf = self._buf(16)
            self._lights_buf = self._buf(16)
            self._views_buf = self._buf(16 * 24)
            self._phase1_buf = self._buf(64)
            self._samples_buf = self._buf(32)
            self._atlas = None
            self.set_lights(scene.lights if lights is None else lights)
            self.set_camera(scene.camera if camera is None else camera)
        except BaseException:
            self.release()
            raise

    # -- resources -------------------------------------------------------------------
    def _buf(self, size):
        b = self.ctx.buffer(reserve=max(int(size), 16))
        self._objects.append(b)
        return b

    def _write(self, attr, data):
        """Write `data` into the SSBO `attr`, growing (re-allocating) it when needed."""
        data = np.ascontiguousarray(data).tobytes()
        buf = getattr(self, attr)
        if len(data) > buf.size:
            self._objects.remove(buf)
            buf.release()
            buf = self._buf(len(data))
            setattr(self, attr, buf)
        if data:
            buf.write(data)
        return buf

    def _programs(self):
        ctx = self.ctx
        self.prog_gbuffer = _shaders.program(ctx, "gbuffer.glsl")
        self.prog_shadow = _shaders.program(ctx, "shadow.glsl")
        self.prog_lighting = _shaders.program(ctx, "lighting.glsl")
        self.prog_phase1 = _shaders.compute(ctx, "phase1.glsl")
        self._objects += [self.prog_gbuffer, self.prog_shadow, self.prog_lighting,
                          self.prog_phase1]
        self.prog_lighting["g_position"].value = 0
        self.prog_lighting["g_normal"].value = 1
        self.prog_lighting["g_albedo_id"].value = 2
        for prog in (self.prog_lighting, self.prog_phase1):
            _set(prog, "shadow_atlas", 3)
        self._empty_vao = ctx.vertex_array(self.prog_lighting, [])
        self._default_fbo = ctx.detect_framebuffer(0)  # a wrapper of name 0; not released
        self._objects.append(self._empty_vao)

    def _upload_scene(self, scene):
        tri = _f4(scene.triangles)
        t = tri.shape[0]
        nrm = np.repeat(_f4(scene.normals)[:, None], 3, 1)
        alb = np.concatenate([_f4(scene.albedo), scene.ids[:, None].astype(np.float32)], 1)
        alb = np.repeat(alb[:, None], 3, 1)
        data = np.concatenate([tri, nrm, alb], -1).reshape(t * 3, 10)
        self._scene_vbo = self.ctx.buffer(_f4(data).tobytes())
        self._objects.append(self._scene_vbo)
        self._vao_gbuffer = self.ctx.vertex_array(
            self.prog_gbuffer, [(self._scene_vbo, "3f 3f 4f", "in_position", "in_normal",
                                 "in_albedo_id")])
        self._vao_shadow = self.ctx.vertex_array(
            self.prog_shadow, [(self._scene_vbo, "3f 12x 16x", "in_position")])
        self._objects += [self._vao_gbuffer, self._vao_shadow]
        lo, hi = scene.bounds.astype(np.float64)
        self._center = 0.5 * (lo + hi)
        self._radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)

    def _release_targets(self):
        for obj in self._targets:
            obj.release()
        self._targets = []

    def _make_targets(self, width, height):
        self._release_targets()
        ctx = self.ctx
        size = (width, height)
        self.g_position = ctx.texture(size, 4, dtype="f4")
        self.g_normal = ctx.texture(size, 4, dtype="f4")
        self.g_albedo = ctx.texture(size, 4, dtype="f4")
        self.g_depth = ctx.depth_renderbuffer(size)
        self.fbo_gbuffer = ctx.framebuffer([self.g_position, self.g_normal, self.g_albedo],
                                           self.g_depth)
        self.out_direct = ctx.texture(size, 4, dtype="f4")
        self.out_indirect = ctx.texture(size, 4, dtype="f4")
        self.fbo_lighting = ctx.framebuffer([self.out_direct, self.out_indirect])
        for tex in (self.g_position, self.g_normal, self.g_albedo, self.out_direct,
                    self.out_indirect):
            tex.filter = (ctx.NEAREST, ctx.NEAREST)
        self._targets = [self.fbo_gbuffer, self.fbo_lighting, self.g_position, self.g_normal,
                         self.g_albedo, self.g_depth, self.out_direct, self.out_indirect]
        self._size = size

    # -- state -----------------------------------------------------------------------
    def set_camera(self, camera: Camera):
        """Use `camera` for the next frames (re-allocates targets if the size changed)."""
        self.camera = camera
        if self._size != (camera.width, camera.height):
            self._make_targets(camera.width, camera.height)

    def set_lights(self, lights):
        """Upload real lights (point, spot, directional) and lay out their shadow tiles."""
        lights = tuple(lights)
        rows, views = [], []
        for light in lights:
            kind = _TYPES.get(type(light))
            if kind is None:
                raise VlmfitError(f"renderer: unsupported light type {type(light).__name__}")
            if kind == 2:
                pos = np.zeros(3)
                direction, cos_out, value, width = light.direction, 0.0, light.irradiance, 1.0
                tiles = [("ortho", np.asarray(light.direction, np.float64))]
            else:
                pos = np.asarray(light.position, np.float64)
                value = light.intensity
                if kind == 1:
                    direction = light.direction
                    c_in, c_out = np.cos(light.inner_angle), np.cos(light.outer_angle)
                    cos_out, width = float(c_out), float(max(c_in - c_out, 1e-6))
                    wide = light.outer_angle > _WIDE_SPOT
                else:
                    direction, cos_out, width, wide = np.zeros(3), 0.0, 1.0, True
                if wide:
                    tiles = [("cube", np.asarray(f, np.float64), np.asarray(u, np.float64))
                             for f, u in _CUBE]
                else:
                    tiles = [("spot", np.asarray(light.direction, np.float64),
                              2.0 * light.outer_angle + math.radians(2.0))]
            rows.append((pos, kind, direction, cos_out, value, width, len(views), len(tiles),
                         light))
            views += [(light, t) for t in tiles]
        self.lights = lights
        self._light_rows = rows
        self._shadow_tiles = views
        n = max(len(views), 1)
        cols = math.ceil(math.sqrt(n))
        nrows = math.ceil(n / cols)
        tile = self.shadow_size
        while tile > 64 and (cols * tile > _MAX_ATLAS or nrows * tile > _MAX_ATLAS):
            tile //= 2
        self._tile, self._cols = tile, cols
        atlas_size = (cols * tile, nrows * tile)
        if self._atlas is None or self._atlas.size != atlas_size:
            for obj in (getattr(self, "_atlas_fbo", None), self._atlas,
                        getattr(self, "_atlas_depth", None)):
                if obj is not None:
                    self._objects.remove(obj)
                    obj.release()
            self._atlas = self.ctx.texture(atlas_size, 1, dtype="f4")
            self._atlas.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
            self._atlas_depth = self.ctx.depth_renderbuffer(atlas_size)
            self._atlas_fbo = self.ctx.framebuffer([self._atlas], self._atlas_depth)
            self._objects += [self._atlas, self._atlas_depth, self._atlas_fbo]
        # lights SSBO: position.xyz type, direction.xyz cos_out, intensity.rgb width, shadow
        lbuf = np.zeros((max(len(rows), 1), 16), np.float32)
        ibuf = lbuf.view(np.int32)
        for k, (pos, kind, direction, cos_out, value, width, first, count, _) in enumerate(rows):
            lbuf[k, 0:3], lbuf[k, 3] = pos, kind
            lbuf[k, 4:7], lbuf[k, 7] = direction, cos_out
            lbuf[k, 8:11], lbuf[k, 11] = value, width
            ibuf[k, 12], ibuf[k, 13] = first, count
        self._write("_lights_buf", lbuf)
        self._view_mats = self._shadow_matrices()
        self._shadows_valid = False

    def _shadow_matrices(self):
        """`[(world_to_clip (4,4), rect (4,), params (4,), light_pos, light_dir, ortho)]`."""
        out = []
        tile, cols = self._tile, self._cols
        aw, ah = self._atlas.size
        for k, (light, spec) in enumerate(self._shadow_tiles):
            col, row = k % cols, k // cols
            rect = np.array([col * tile / aw, row * tile / ah, tile / aw, tile / ah])
            if spec[0] == "ortho":
                d = spec[1] / np.linalg.norm(spec[1])
                eye = self._center - d * 2.0 * self._radius
                m = _orthographic(self._radius * 1.001, 0.0, 4.0 * self._radius) @ _look_at(
                    eye, d, (0.0, 1.0, 0.0))
                params = (2.0 * self._radius / tile, 1.0, 0.0, 0.0)
                pos, ortho = np.zeros(3), True
            else:
                pos = np.asarray(light.position, np.float64)
                dist = np.linalg.norm(pos - self._center) + self._radius
                near = max(1e-4 * self._radius, 1e-5)
                if spec[0] == "cube":
                    fov = 2.0 * math.atan(1.0 + 4.0 / tile)  # a little overlap at the seams
                    m = _perspective(fov, near, dist + 1.0) @ _look_at(pos, spec[1], spec[2])
                else:
                    fov = min(spec[2], math.radians(170.0))
                    m = _perspective(fov, near, dist + 1.0) @ _look_at(pos, spec[1],
                                                                         (0.0, 1.0, 0.0))
                # worst-case (corner) texel size per metre of distance
                params = (2.0 * math.sqrt(2.0) * math.tan(fov / 2) / tile, 0.0, 0.0, 0.0)
                d, ortho = np.zeros(3), False
            out.append((m, rect, np.asarray(params), pos, d, ortho))
        vbuf = np.zeros((max(len(out), 1), 24), np.float32)
        for k, (m, rect, params, *_rest) in enumerate(out):
            vbuf[k, :16] = m.T.reshape(-1)  # column-major
            vbuf[k, 16:20], vbuf[k, 20:24] = rect, params
        self._write("_views_buf", vbuf)
        return out

    def set_vlm(self, vlm, grid=None, radiance=None):
        """Upload a VLM (triangles, ids, colours, the model's face samples and the real
        surface points in front of them), an optional grid for it, and optional phase-1
        radiance `(T, 3)` (`None`: computed on the GPU each frame). With indirect
        shadows, its hemicubes are rendered before the next frame."""
        tri = np.asarray(vlm.triangles, np.float32)
        t = tri.shape[0]
        hemi_size = self._choose_hemi_size(t, self.model)
        tri4 = np.zeros((t, 3, 4), np.float32)
        tri4[..., :3] = tri
        self._write("_tri", tri4)
        self._write("_ids", np.asarray(vlm.ids, np.int32))
        p1 = np.zeros((t, 4, 4), np.float32)
        p1[:, 0, :3] = np.asarray(vlm.normals)
        p1[:, 1, :3] = np.asarray(vlm.colors)
        p1[:, 2, :3], p1[:, 3, :3] = _face_frames(np.asarray(vlm.normals))
        self._write("_phase1_buf", p1)
        self.vlm = vlm
        self.num_faces = t
        self._vlm_tri = tri
        self.hemi_size = hemi_size
        self._upload_samples()
        self.set_grid(grid)
        self.set_radiance(radiance)

    def set_model(self, model):
        """Use shading model `model` (a :class:`vlmfit.ShadingModel` or its name) for the
        next frames; re-uploads the current VLM's face samples if needed."""
        model = shading_model(model)
        if model == self.model:
            return
        if self.vlm is not None:
            self.hemi_size = self._choose_hemi_size(self.num_faces, model)
        old, self.model = self.model, model
        if self.vlm is not None and old.quadrature != model.quadrature:
            self._upload_samples()
        self._hemi_valid = False

    def _choose_hemi_size(self, num_faces, model):
        """The hemicube size for `num_faces` faces under `model`; raises
        :class:`VlmfitError` when even the smallest allowed one is over the memory limit
        (or the texture size limit)."""
        if not model.indirect_shadows:
            return self.hemi_size
        sizes = VLM_SHADOW_SIZES if self.vlm_shadow_size is None else (self.vlm_shadow_size,)
        s = model.quadrature ** 2
        for size in sizes:
            layout = self._hemi_layout(num_faces * s, size)
            need = hemicube_bytes(num_faces, s, size) if layout is None else \
                layout[0] * layout[1] * 3 * size * size * 4
            if layout is not None and need <= self.max_vlm_shadow_bytes:
                return size
        raise VlmfitError(
            f"renderer: indirect shadows for {num_faces} VLM faces x {s} samples need "
            f"{need / 2**20:.0f} MB of hemicubes at {size}^2 texels (limit "
            f"{self.max_vlm_shadow_bytes / 2**20:.0f} MB, textures up to "
            f"{self._max_texture}^2): use the seed model (--model seed) or a smaller VLM")

    def _upload_samples(self):
        """Face samples (binding 7): the model's sample points and surface points."""
        from vlmfit import sample_points, surface_points

        m = self.model.quadrature
        vlm = self.vlm
        t = self.num_faces
        with np.errstate(invalid="ignore"):  # faces with no surface in front: inf * 0
            origins = surface_points(self.scene, vlm, m)  # (T, S, 3)
        s = m * m
        data = np.zeros((t, s, 2, 4), np.float32)
        if m == 1:
            data[:, 0, 0, :3] = np.asarray(vlm.centroids)
        else:
            data[:, :, 0, :3] = np.asarray(sample_points(vlm.triangles, m))
        data[:, :, 1, :3] = origins
        self._write("_samples_buf", data)
        self.num_samples = s
        self._hemi_valid = False

    def set_radiance(self, radiance=None):
        """Phase 1 from outside (`(T, 3)` W/m^2/sr), or `None` to compute it on the GPU."""
        if radiance is None:
            self._uploaded_radiance = None
            self._write("_rad", np.zeros((max(self.num_faces, 1), 4), np.float32))
            return
        r = np.asarray(radiance, np.float32)
        if r.shape != (self.num_faces, 3):
            raise VlmfitError(f"renderer: radiance must be ({self.num_faces}, 3), got {r.shape}")
        r4 = np.zeros((self.num_faces, 4), np.float32)
        r4[:, :3] = r
        self._write("_rad", r4)
        self._uploaded_radiance = r

    def set_grid(self, grid=None):
        """Upload a :class:`vlmfit.Grid` (its candidate lists), or `None` for all faces."""
        self.grid = grid
        if grid is None:
            return
        from ._grid import grid_layout

        self._grid_info = grid_layout(grid, self.num_faces)
        self._write("_grid_buf", self._grid_info["candidates"])

    # -- frames ----------------------------------------------------------------------
    def _bind_storage(self):
        for binding, buf in enumerate((self._tri, self._rad, self._ids, self._grid_buf,
                                       self._lights_buf, self._views_buf, self._phase1_buf,
                                       self._samples_buf)):
            buf.bind_to_storage_buffer(binding)

    def _light_uniforms(self, prog, shadows, use_grid):
        _set(prog, "num_lights", len(self.lights))
        _set(prog, "num_faces", self.num_faces)
        _set(prog, "num_samples", self.num_samples)
        _set(prog, "use_shadows", int(bool(shadows)))
        grid_on = use_grid and self.grid is not None
        _set(prog, "grid_enabled", int(grid_on))
        if grid_on:
            info = self._grid_info
            _set(prog, "grid_resolution", tuple(int(x) for x in info["resolution"]))
            _set(prog, "grid_lo", tuple(float(x) for x in info["lo"]))
            _set(prog, "grid_hi", tuple(float(x) for x in info["hi"]))
            _set(prog, "grid_cell_size", tuple(float(x) for x in info["cell_size"]))
            _set(prog, "grid_tol", info["tol"])
            _set(prog, "grid_capacity", int(info["capacity"]))

    def _render_shadows(self):
        ctx = self.ctx
        fbo = self._atlas_fbo
        fbo.use()
        fbo.clear(_FAR_CLEAR, 0.0, 0.0, 0.0, depth=1.0)
        prog = self.prog_shadow
        tile = self._tile
        for k, (m, _rect, _params, pos, _d, ortho) in enumerate(self._view_mats):
            light = self._shadow_tiles[k][0]
            col, row = k % self._cols, k // self._cols
            fbo.viewport = (col * tile, row * tile, tile, tile)
            prog["world_to_clip"].write(_f4(m.T).tobytes())
            _set(prog, "light_position", tuple(float(x) for x in pos))
            d = light.direction if ortho else np.zeros(3)
            _set(prog, "light_direction", tuple(float(x) for x in d))
            _set(prog, "orthographic", int(ortho))
            self._vao_shadow.render(ctx.TRIANGLES)

    def _shadowed_programs(self):
        """Compile the indirect-shadow programs (hemicube pass, lighting variant) once."""
        if self.prog_hemi is not None:
            return
        ctx = self.ctx
        self.prog_hemi = _shaders.program(ctx, "hemicube_pass.glsl")
        self._objects.append(self.prog_hemi)
        self.prog_lighting_shadowed = _shaders.program(ctx, "lighting.glsl",
                                                       {"VLM_INDIRECT_SHADOWS": 1, **(
                                                           {"VLM_HEMI_PCF": 1} if HEMI_PCF
                                                           else {})})
        self._objects.append(self.prog_lighting_shadowed)
        prog = self.prog_lighting_shadowed
        prog["g_position"].value = 0
        prog["g_normal"].value = 1
        prog["g_albedo_id"].value = 2
        _set(prog, "shadow_atlas", 3)
        _set(prog, "hemi_atlas", 4)
        self._vao_hemi = ctx.vertex_array(
            self.prog_hemi, [(self._scene_vbo, "3f 12x 16x", "in_position")])
        self._empty_vao_shadowed = ctx.vertex_array(prog, [])
        self._objects += [self._vao_hemi, self._empty_vao_shadowed]

    @property
    def _max_texture(self):
        return int(self.ctx.info.get("GL_MAX_TEXTURE_SIZE", 16384))

    def _hemi_layout(self, points=None, size=None):
        """`(cols, rows)` of the hemicube atlas (`points` hemicubes of `size`; default:
        the current VLM and model), `None` if it does not fit one texture."""
        k = max(self.num_faces * self.num_samples if points is None else points, 1)
        r = self.hemi_size if size is None else size
        max_size = self._max_texture
        if 3 * r > max_size:
            return None
        rows = -(-k // (max_size // (3 * r)))
        cols = -(-k // rows)  # the fewest empty slots for that many rows
        return None if rows * r > max_size else (cols, rows)

    def _render_hemicubes(self):
        """Distance maps of every VLM surface point's hemisphere (indirect shadows)."""
        self._shadowed_programs()
        ctx = self.ctx
        cols, rows = self._hemi_layout()
        r = self.hemi_size
        size = (cols * 3 * r, rows * r)
        if self._hemi is None or self._hemi.size != size:
            for obj in (self._hemi_fbo, self._hemi):
                if obj is not None:
                    self._objects.remove(obj)
                    obj.release()
            self._hemi = ctx.texture(size, 1, dtype="f4")
            self._hemi.filter = (ctx.NEAREST, ctx.NEAREST)
            self._hemi_fbo = ctx.framebuffer([self._hemi])
            self._objects += [self._hemi, self._hemi_fbo]
        self.vlm_shadow_bytes = size[0] * size[1] * 4
        prog = self.prog_hemi
        _set(prog, "num_samples", self.num_samples)
        _set(prog, "hemi_size", r)
        _set(prog, "hemi_cols", cols)
        _set(prog, "atlas_size", (float(size[0]), float(size[1])))
        _set(prog, "near_dist", HEMI_NEAR)
        fbo = self._hemi_fbo
        fbo.use()
        fbo.viewport = (0, 0) + size
        fbo.clear(_FAR_CLEAR, 0.0, 0.0, 0.0)
        ctx.disable(ctx.DEPTH_TEST)
        ctx.enable(ctx.BLEND)
        ctx.blend_equation = ctx.MIN
        try:
            points = self.num_faces * self.num_samples
            n_tri = max(self.scene.triangles.shape[0], 1)
            batch = max(1, _HEMI_BATCH // (5 * n_tri))
            for first in range(0, points, batch):
                _set(prog, "first_point", first)
                self._vao_hemi.render(ctx.TRIANGLES, instances=5 * min(batch, points - first))
        finally:
            ctx.blend_equation = ctx.FUNC_ADD
            ctx.disable(ctx.BLEND)
            ctx.enable(ctx.DEPTH_TEST)

    def _hemi_uniforms(self, prog):
        cols, _ = self._hemi_layout()
        r = self.hemi_size
        _set(prog, "hemi_size", r)
        _set(prog, "hemi_cols", cols)
        _set(prog, "hemi_texel", 2.0 * math.sqrt(2.0) / r)
        _set(prog, "hemi_offset", HEMI_OFFSET)
        _set(prog, "hemi_bias", HEMI_BIAS)

    def _render_gbuffer(self):
        cam = self.camera
        fwd, right, up = cam.basis()
        lo, hi = self.scene.bounds.astype(np.float64)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        depth = (corners - cam.eye) @ fwd
        far = max(float(depth.max()) * 1.01, 1e-3)
        near = max(float(depth.min()) * 0.99, far * 1e-4)  # 24-bit depth: keep it coarse
        vp = cam.projection_matrix(near, far) @ cam.view_matrix()
        prog = self.prog_gbuffer
        prog["view_proj"].write(_f4(vp.T).tobytes())
        _set(prog, "eye", tuple(float(x) for x in cam.eye))
        _set(prog, "forward", tuple(float(x) for x in fwd))
        _set(prog, "right", tuple(float(x) for x in right))
        _set(prog, "up", tuple(float(x) for x in up))
        tan_y = math.tan(cam.fov_y / 2)
        _set(prog, "tan_half", (tan_y * cam.width / cam.height, tan_y))
        _set(prog, "image_size", (float(cam.width), float(cam.height)))
        self.fbo_gbuffer.use()
        self.fbo_gbuffer.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self._vao_gbuffer.render(self.ctx.TRIANGLES)
        self._view_proj = vp

    def render(self, indirect_only: bool = False, shadows: bool = True, use_grid: bool = True,
               direct: bool = True, indirect: bool = True, timings: bool = False,
               update_shadows: bool | None = None):
        """Render one frame into the renderer's targets (read them with :meth:`read`).

        **Arguments:** `indirect_only` (skip direct light), `shadows` (shadow maps for
        direct light and GPU phase 1), `use_grid` (use the grid set with the VLM),
        `direct` / `indirect` (which lighting terms to evaluate), `timings` (record the
        wall-clock time of each pass in `self.timings`, in ms, with `ctx.finish()`
        between passes: slower; for benchmarks), `update_shadows` (`True`: render the
        shadow maps this frame, as for moving lights; `None`: only after
        :meth:`set_lights`, since the scene is static).
        """
        if self.vlm is None:
            raise VlmfitError("renderer: no VLM set (call set_vlm first)")
        ctx = self.ctx
        direct = direct and not indirect_only
        need_shadows = shadows and self.lights and (
            direct or (indirect and self._uploaded_radiance is None))
        marks = [time.perf_counter()]

        def mark(name):
            if timings:
                ctx.finish()
                now = time.perf_counter()
                self.timings[name] = 1e3 * (now - marks[0])
                marks[0] = now

        # bound again at the end: our targets may be released while moderngl still
        # remembers them as bound (it re-binds that name when it creates a framebuffer)
        previous_fbo = ctx.fbo if ctx.fbo is not None else self._default_fbo
        ctx.disable(ctx.CULL_FACE | ctx.BLEND)
        ctx.enable(ctx.DEPTH_TEST)
        ctx.wireframe = False
        self._bind_storage()
        if need_shadows and (update_shadows or not self._shadows_valid):
            self._render_shadows()
            self._shadows_valid = True
            # the atlas is read by texelFetch in the compute and lighting passes
            ctx.memory_barrier(ctx.TEXTURE_FETCH_BARRIER_BIT | ctx.FRAMEBUFFER_BARRIER_BIT)
        mark("shadows")
        hemi = self.model.indirect_shadows and indirect
        if hemi and not self._hemi_valid:
            self._render_hemicubes()
            self._hemi_valid = True
            ctx.memory_barrier(ctx.TEXTURE_FETCH_BARRIER_BIT | ctx.FRAMEBUFFER_BARRIER_BIT)
            mark("vlm_shadows")
        self._render_gbuffer()
        ctx.memory_barrier(ctx.TEXTURE_FETCH_BARRIER_BIT | ctx.FRAMEBUFFER_BARRIER_BIT)
        mark("gbuffer")
        self._atlas.use(3)
        if indirect and self._uploaded_radiance is None:
            prog = self.prog_phase1
            self._light_uniforms(prog, shadows, use_grid)
            prog.run(max(1, -(-self.num_faces // 64)))
            ctx.memory_barrier(ctx.SHADER_STORAGE_BARRIER_BIT)
        mark("phase1")
        ctx.disable(ctx.DEPTH_TEST)
        prog = self.prog_lighting_shadowed if hemi else self.prog_lighting
        self._light_uniforms(prog, shadows, use_grid)
        if hemi:
            self._hemi_uniforms(prog)
            self._hemi.use(4)
        _set(prog, "want_direct", int(direct))
        _set(prog, "want_indirect", int(indirect))
        self.g_position.use(0)
        self.g_normal.use(1)
        self.g_albedo.use(2)
        self._atlas.use(3)
        self.fbo_lighting.use()
        (self._empty_vao_shadowed if hemi else self._empty_vao).render(ctx.TRIANGLES,
                                                                      vertices=3)
        mark("lighting")
        previous_fbo.use()

    def _read_texture(self, tex):
        w, h = tex.size
        img = np.frombuffer(tex.read(), np.float32).reshape(h, w, 4)
        return np.ascontiguousarray(img[::-1, :, :3])

    def read(self, which: str = "combined") -> np.ndarray:
        """The last frame's `"direct"`, `"indirect"` or `"combined"` image: `(H, W, 3)`
        float32 linear radiance, row 0 at the top."""
        if which == "direct":
            return self._read_texture(self.out_direct)
        if which == "indirect":
            return self._read_texture(self.out_indirect)
        if which == "combined":
            return self._read_texture(self.out_direct) + self._read_texture(self.out_indirect)
        raise VlmfitError(f"renderer: unknown image {which!r} (direct, indirect, combined)")

    def read_gbuffer(self) -> dict:
        """The last frame's G-buffer: `position`, `normal`, `albedo` `(H, W, 3)`, `ids`
        `(H, W)` int32 (-1 where uncovered), row 0 at the top."""
        pos = np.frombuffer(self.g_position.read(), np.float32).reshape(
            self._size[1], self._size[0], 4)[::-1]
        alb = np.frombuffer(self.g_albedo.read(), np.float32).reshape(
            self._size[1], self._size[0], 4)[::-1]
        covered = pos[..., 3] > 0.5
        return {"position": pos[..., :3].copy(), "normal": self._read_texture(self.g_normal),
                "albedo": alb[..., :3].copy(),
                "ids": np.where(covered, alb[..., 3], -1).astype(np.int32)}

    def frame(self, indirect_only: bool = False, shadows: bool = True) -> np.ndarray:
        """Render and read one frame: `(H, W, 3)` float32 (indirect only, or combined)."""
        self.render(indirect_only=indirect_only, shadows=shadows)
        return self.read("indirect" if indirect_only else "combined")

    @property
    def view_proj(self) -> np.ndarray:
        """The last G-buffer pass's world-to-clip `(4, 4)` matrix."""
        return self._view_proj

    def radiance(self) -> np.ndarray:
        """The phase-1 VLM radiance used by the last frame: `(T, 3)` float32."""
        r = np.frombuffer(self._rad.read(), np.float32)[: 4 * self.num_faces]
        return r.reshape(self.num_faces, 4)[:, :3].copy()

    def release(self):
        """Free every GL object (and the context if the renderer made it)."""
        if self.ctx is not None and self.ctx.fbo in self._targets + self._objects:
            self._default_fbo.use()
        self._release_targets()
        for obj in reversed(self._objects):
            obj.release()
        self._objects = []
        if self._own_ctx and self.ctx is not None:
            self.ctx.release()
        self.ctx = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def render_frame(scene, vlm, camera, lights, grid=None, indirect_only: bool = False,
                 shadows: bool = True, radiance=None, ctx=None, model=None) -> np.ndarray:
    """Render one frame with the real-time renderer.

    **Arguments:**

    - `scene`, `vlm`, `camera`, `lights`: as for :func:`vlmfit.render_view`.
    - `grid`: optional :class:`vlmfit.Grid` for phase 2.
    - `indirect_only`: return only the VLM's light.
    - `shadows`: shadow maps for direct light and (GPU) phase 1.
    - `radiance`: phase-1 VLM radiance `(T, 3)` to upload (e.g. from
      :func:`vlmfit.vlm_face_radiance`); `None` computes it on the GPU.
    - `ctx`: a moderngl context to use (default: a new headless one, released after).
    - `model`: the :class:`vlmfit.ShadingModel` or its name (`"seed"`, `"shadowed"`);
      `None` = the seed's. Uploaded `radiance` should come from the same model
      (`vlm_face_radiance(..., quadrature=model.quadrature)`).

    **Returns:** `(H, W, 3)` float32 linear radiance, row 0 at the top.
    """
    lights = tuple(scene.lights if lights is None else lights)
    with Renderer(scene, camera, lights, ctx=ctx, model=model) as r:
        r.set_vlm(vlm, grid=grid, radiance=radiance)
        return r.frame(indirect_only=indirect_only, shadows=shadows)
