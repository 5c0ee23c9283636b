"""The deferred real-time renderer: G-buffer, shadow maps, phase 1, lighting.

One frame of :class:`Renderer`:

1. **G-buffer** (`gbuffer.glsl`): the scene rasterised into float32 targets; each
   covered pixel holds the point where the ray through the pixel *centre* meets the
   face (as the ray-cast G-buffer of :func:`vlmfit.render_gbuffer`), the face normal
   turned towards the camera, the albedo and the object id.
2. **Shadow maps** (:class:`render._shadow_atlas.ShadowAtlas`, `shadow.glsl`): one atlas
   of square tiles for the real lights.
3. **Hemicubes** (:class:`render._hemicubes.Hemicubes`, the shadowed model's indirect
   shadows by `vlm_shadow_method="hemicube"` only): one distance map per VLM face
   sample; rendered once per VLM. By default no hemicubes: exact rays through a BVH
   of the scene (:mod:`render._scene_rays`).
4. **Phase 1**: VLM face radiance `colors * E / pi`, either uploaded (e.g. the JAX
   model's :func:`vlmfit.vlm_face_radiance`, for parity) or computed on the GPU
   (`phase1.glsl`: the mean over the model's `quadrature^2` samples per face of the
   irradiance, shadow-map lookups from the real surface point in front of each sample).
   A model with `phase1_spacing` (per-face sample orders, e.g. `"real"`) has no GPU
   phase 1: the renderer computes the JAX model's once per VLM, lights and `shadows`.
5. **Lighting** (`lighting.glsl`): direct light `albedo / pi * E` and indirect light
   `albedo * sum_v L_v F_v` (clipped form factor, the model's exclusion by id or none
   (by visibility: the horizon and the indirect shadows), all faces or the grid
   cell's candidates; with indirect shadows (the shadowed and real models) each `F_v`
   is multiplied by the fraction `V_v` of the face's samples that the receiver sees:
   exact rays against the scene's triangles or hemicube lookups). The large model
   (:attr:`vlmfit.ShadingModel.large_face_occlusion`, exact rays only) runs the JAX
   model's estimator instead (:mod:`render._large_occlusion`, `large_occlusion.glsl`):
   ragged per-face samples, form-factor weights, slack, the coarse pass and, with
   `occlusion_keep`, a rank pass that splits each pixel's pairs; its indirect light is
   added over passes of a slice of each pixel's pairs (llvmpipe's loop limit).

The shading model (:class:`vlmfit.ShadingModel`, default the seed's) picks the number of
phase-1 samples, whether indirect shadows are on and whether receivers skip their own
object's VLM faces; for the seed's model, frames run exactly the seed's passes and
shaders.

VLM triangles, radiance, ids, grid candidate lists, lights and shadow views live in
SSBOs (bindings in `shaders/irradiance.glsl`, `shaders/face_samples.glsl`,
`shaders/scene_rays.glsl` and `shaders/large_occlusion.glsl`).
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from vlmfit import Camera, VlmfitError, shading_model

from . import _shaders
from ._context import check_context, create_context
from ._gl import GLObjects, f4, set_uniform, write_matrix
from ._hemicubes import MAX_VLM_SHADOW_BYTES, Hemicubes
from ._large_occlusion import (
    FACES_BINDING,
    SAMPLES_BINDING,
    loop_capped,
    occlusion_defines,
    occlusion_rows,
    set_occlusion_uniforms,
    slice_pairs,
    upload_key,
)
from ._scene_rays import SceneRays, resolve_method, shadow_defines
from ._shadow_atlas import ShadowAtlas


def _gl_model(model, method: str = "exact"):
    """`shading_model(model)` for indirect shadows by `method` (resolved): the large-face
    options (:attr:`vlmfit.ShadingModel.large_face_occlusion`: per-face occlusion
    orders, form-factor weights, slack, keep, the coarse pass) only on the exact rays
    (:mod:`render._large_occlusion`); hemicubes refuse them."""
    model = shading_model(model)
    if model.large_face_occlusion and method != "exact":
        raise VlmfitError(f"the hemicube indirect shadows have no large-face occlusion (the "
                          f"{model.name} model): use vlm_shadow_method 'exact' or 'auto'")
    return model

# SSBO names in binding order (0 ... 7); "lights" and "views" belong to the shadow atlas
_BINDINGS = ("tri", "rad", "ids", "grid", "lights", "views", "phase1", "samples")
# the large-face estimator's (bindings 10, 11; 8 and 9 are the scene rays')
_OCCLUSION_BINDINGS = (("occ_faces", FACES_BINDING), ("occ_samples", SAMPLES_BINDING))
_UPLOADS = itertools.count(1)  # VLM upload numbers, unique in the process
_ATLAS_UNIT, _HEMI_UNIT, _RANK_UNIT = 3, 4, 5  # texture units (0-2: the G-buffer)


def _face_frames(normals):
    """`(T, 3)` unit tangents and bitangents (`cross(n, tangent)`) for unit `normals`."""
    n = np.asarray(normals, np.float64)
    helper = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = np.cross(helper, n)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    return t, np.cross(n, t)


class Renderer:
    """GPU resources for repeated frames of one scene.

    **Arguments:**

    - `scene`: the :class:`vlmfit.Scene` (uploaded once).
    - `camera`: the first :class:`vlmfit.Camera` (image size); change with
      :meth:`set_camera`.
    - `lights`: real lights (default: the scene's).
    - `ctx`: a moderngl context (default: a new headless one, released with the renderer).
    - `shadow_size`: shadow-map tile size in texels.
    - `model`: the :class:`vlmfit.ShadingModel` or its name (`"seed"`, `"shadowed"`,
      `"real"`, `"large"`); `None` = the seed's. Change with :meth:`set_model`.
    - `vlm_shadow_size`: hemicube tile size `R` in texels (indirect shadows; even);
      `None`: the first of `VLM_SHADOW_SIZES` (128, 64, 32) whose hemicubes fit
      `max_vlm_shadow_bytes` (`self.hemi_size` is the one in use).
    - `max_vlm_shadow_bytes`: refuse (:class:`vlmfit.VlmfitError`) a VLM whose hemicubes
      (:func:`hemicube_bytes`) would need more GPU memory than this.
    - `vlm_shadow_method`: how indirect shadows (shadowed, real, large model) are found:
      `"exact"` (the ray-cast model's own rays, against the scene's triangles),
      `"hemicube"` (distance maps) or `"auto"` (exact, through a BVH of the scene's
      triangles; :mod:`render._scene_rays`). The large model needs the exact rays.
      The one in use is `self.vlm_shadow_method`.

    Set the VLM with :meth:`set_vlm`, then :meth:`render` and :meth:`read`. Call
    :meth:`release` (or use it as a context manager) to free every GL object.
    `vlm_upload` numbers each :meth:`set_vlm` (unique in the process, for caches of the
    VLM's GL objects such as :class:`render.Display`'s wireframe).
    """

    def __init__(self, scene, camera: Camera | None = None, lights=None, ctx=None,
                 shadow_size: int = 1024, model=None, vlm_shadow_size: int | None = None,
                 max_vlm_shadow_bytes: int = MAX_VLM_SHADOW_BYTES,
                 vlm_shadow_method: str = "auto"):
        self.ctx = create_context() if ctx is None else check_context(ctx)
        self._own_ctx = ctx is None
        self._objects = GLObjects(self.ctx)  # released with the renderer
        self._targets = GLObjects(self.ctx)  # the size-dependent frame targets
        self._default_fbo = self.ctx.detect_framebuffer(0)  # a wrapper of name 0; kept
        self.scene = scene
        self.shadow_size = int(shadow_size)
        self._size = None
        self.vlm = None
        self.vlm_triangles = np.zeros((0, 3, 3), np.float32)
        self.vlm_upload = 0
        self.grid = None
        self._uploaded_radiance = None
        self._jax_phase1 = {}  # shadows -> radiance (T, 4) of the JAX model's phase 1
        self.num_faces = 0
        self.num_samples = 1
        self.timings = {}
        self.vlm_shadow_method = resolve_method(vlm_shadow_method, scene.triangles.shape[0])
        self.model = _gl_model(model, self.vlm_shadow_method)
        self._lighting_programs = {}  # defines -> (program, VAO) with indirect shadows
        self._occlusion_key = None  # upload_key of the large-face rows uploaded
        self.slice_pairs = None  # slots per additive pass (None: slice_pairs of the VLM)
        self._max_samples = 1  # the most occlusion samples of a face uploaded
        self._count_loops = False  # tests: the large-face passes count their loops
        try:
            self._programs()
            self._upload_scene(scene)
            self._hemicubes = Hemicubes(self.ctx, self._objects, self._scene_vbo,
                                        scene.triangles.shape[0], vlm_shadow_size,
                                        max_vlm_shadow_bytes)
            self._scene_rays = (SceneRays(self._objects, scene.triangles)
                                if self.vlm_shadow_method == "exact" else None)
            self._ssbo = {name: self._objects.buffer(size) for name, size in
                          (("tri", 16), ("rad", 16), ("ids", 16), ("grid", 16),
                           ("phase1", 64), ("samples", 32), ("occ_faces", 32),
                           ("occ_samples", 16))}
            self.set_lights(scene.lights if lights is None else lights)
            self.set_camera(scene.camera if camera is None else camera)
        except BaseException:
            self.release()
            raise

    # -- resources -------------------------------------------------------------------
    def _write(self, name, data):
        """Write `data` into SSBO `name`, growing (re-allocating) it when needed."""
        self._ssbo[name] = self._objects.write(self._ssbo[name], data)

    def _programs(self):
        ctx, add = self.ctx, self._objects.add
        self.prog_gbuffer = add(_shaders.program(ctx, "gbuffer.glsl"))
        self.prog_lighting = add(_shaders.program(ctx, "lighting.glsl"))
        self.prog_phase1 = add(_shaders.compute(ctx, "phase1.glsl"))
        self._bind_gbuffer_units(self.prog_lighting)
        set_uniform(self.prog_phase1, "shadow_atlas", _ATLAS_UNIT)
        self._empty_vao = add(ctx.vertex_array(self.prog_lighting, []))

    @staticmethod
    def _bind_gbuffer_units(prog):
        set_uniform(prog, "g_position", 0)
        set_uniform(prog, "g_normal", 1)
        set_uniform(prog, "g_albedo_id", 2)
        set_uniform(prog, "shadow_atlas", _ATLAS_UNIT)

    def _lighting_shadowed(self, extra: dict | None = None):
        """The lighting program and its VAO with indirect shadows and the `#define`s
        `extra` (compiled once per set of `#define`s)."""
        defines = dict(shadow_defines(self.vlm_shadow_method), **(extra or {}))
        if self._count_loops:
            defines["VLM_COUNT_LOOPS"] = 1
        key = tuple(sorted(defines.items()))
        if key not in self._lighting_programs:
            prog = self._objects.add(_shaders.program(self.ctx, "lighting.glsl", defines))
            self._bind_gbuffer_units(prog)
            set_uniform(prog, "hemi_atlas", _HEMI_UNIT)
            set_uniform(prog, "g_rank", _RANK_UNIT)
            vao = self._objects.add(self.ctx.vertex_array(prog, []))
            self._lighting_programs[key] = (prog, vao)
        return self._lighting_programs[key]

    def _upload_scene(self, scene):
        tri = f4(scene.triangles)
        t = tri.shape[0]
        nrm = np.repeat(f4(scene.normals)[:, None], 3, 1)
        alb = np.concatenate([f4(scene.albedo), scene.ids[:, None].astype(np.float32)], 1)
        alb = np.repeat(alb[:, None], 3, 1)
        data = np.concatenate([tri, nrm, alb], -1).reshape(t * 3, 10)
        self._scene_vbo = self._objects.add(self.ctx.buffer(f4(data).tobytes()))
        self._vao_gbuffer = self._objects.add(self.ctx.vertex_array(
            self.prog_gbuffer, [(self._scene_vbo, "3f 3f 4f", "in_position", "in_normal",
                                 "in_albedo_id")]))
        self._atlas = ShadowAtlas(self.ctx, self._objects, self._scene_vbo, scene.bounds,
                                  self.shadow_size)

    def _make_targets(self, width, height):
        self._targets.release()
        ctx, add = self.ctx, self._targets.add
        size = (width, height)
        self.g_position = add(ctx.texture(size, 4, dtype="f4"))
        self.g_normal = add(ctx.texture(size, 4, dtype="f4"))
        self.g_albedo = add(ctx.texture(size, 4, dtype="f4"))
        self.g_depth = add(ctx.depth_renderbuffer(size))
        self.out_direct = add(ctx.texture(size, 4, dtype="f4"))
        self.out_indirect = add(ctx.texture(size, 4, dtype="f4"))
        for tex in (self.g_position, self.g_normal, self.g_albedo, self.out_direct,
                    self.out_indirect):
            tex.filter = (ctx.NEAREST, ctx.NEAREST)
        self.fbo_gbuffer = add(ctx.framebuffer([self.g_position, self.g_normal,
                                                self.g_albedo], self.g_depth))
        self.fbo_lighting = add(ctx.framebuffer([self.out_direct, self.out_indirect]))
        # the large-face model's passes: its keep split per pixel, its slices of pairs
        self.g_rank = add(ctx.texture(size, 4, dtype="f4"))
        self.g_rank.filter = (ctx.NEAREST, ctx.NEAREST)
        self.fbo_rank = add(ctx.framebuffer([self.g_rank]))
        self.fbo_indirect = add(ctx.framebuffer([self.out_indirect]))
        self._size = size

    # -- state -----------------------------------------------------------------------
    @property
    def lights(self) -> tuple:
        """The real lights in use."""
        return self._atlas.lights

    @property
    def hemi_size(self) -> int:
        """The hemicube tile size `R` in use (texels)."""
        return self._hemicubes.size

    @property
    def vlm_shadow_bytes(self) -> int:
        """GPU memory of the hemicubes rendered last (0 before any)."""
        return self._hemicubes.bytes

    @property
    def hemicubes_compiled(self) -> bool:
        """Whether the hemicube pass has been compiled (only for a model with indirect
        shadows)."""
        return self._hemicubes.compiled

    def set_camera(self, camera: Camera):
        """Use `camera` for the next frames (re-allocates targets if the size changed)."""
        self.camera = camera
        if self._size != (camera.width, camera.height):
            self._make_targets(camera.width, camera.height)

    def set_lights(self, lights):
        """Upload real lights (point, spot, directional) and lay out their shadow tiles."""
        self._atlas.set_lights(lights)
        self._jax_phase1 = {}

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
        self._write("tri", tri4)
        self._write("ids", np.asarray(vlm.ids, np.int32))
        p1 = np.zeros((t, 4, 4), np.float32)
        p1[:, 0, :3] = np.asarray(vlm.normals)
        p1[:, 1, :3] = np.asarray(vlm.colors)
        p1[:, 2, :3], p1[:, 3, :3] = _face_frames(np.asarray(vlm.normals))
        self._write("phase1", p1)
        self.vlm = vlm
        self.vlm_upload = next(_UPLOADS)
        self.num_faces = t
        self.vlm_triangles = tri
        self._jax_phase1 = {}
        self._hemicubes.size = hemi_size
        self._upload_samples()
        self._occlusion_key = None
        self._upload_occlusion()
        self.set_grid(grid)
        self.set_radiance(radiance)

    def _choose_hemi_size(self, num_faces: int, model) -> int:
        if self._scene_rays is not None:  # exact rays: no hemicubes
            return self._hemicubes.size
        return self._hemicubes.choose_size(num_faces, model)

    def set_model(self, model):
        """Use shading model `model` (a :class:`vlmfit.ShadingModel` or its name) for the
        next frames; re-uploads the current VLM's face samples if needed."""
        model = _gl_model(model, self.vlm_shadow_method)
        if model == self.model:
            return
        if self.vlm is not None:
            self._hemicubes.size = self._choose_hemi_size(self.num_faces, model)
        old, self.model = self.model, model
        self._jax_phase1 = {}
        if self.vlm is not None and old.quadrature != model.quadrature:
            self._upload_samples()
        if self.vlm is not None:
            self._upload_occlusion()
        self._hemicubes.valid = False

    def _upload_occlusion(self):
        """The large-face estimator's face records and ragged samples (bindings 10, 11)
        for a model with :attr:`vlmfit.ShadingModel.large_face_occlusion`, when the
        model's orders (or its need of tail points) changed since the last upload."""
        if not self.model.large_face_occlusion:
            return
        key = upload_key(self.model)
        if key == self._occlusion_key:
            return
        faces, samples = occlusion_rows(self.scene, self.vlm, self.model,
                                        self._scene_rays.origin)
        self._write("occ_faces", faces)
        self._write("occ_samples", samples)
        self._max_samples = int(faces.view(np.int32)[:, 5].max(initial=1))
        self._occlusion_key = key

    def _upload_samples(self):
        """Face samples (binding 7): the model's sample points and surface points."""
        from vlmfit.internal import sample_points, surface_points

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
        self._write("samples", data)
        self.num_samples = s
        self._hemicubes.valid = False

    def set_radiance(self, radiance=None):
        """Phase 1 from outside (`(T, 3)` W/m^2/sr), or `None` to compute it on the GPU."""
        if radiance is None:
            self._uploaded_radiance = None
            self._write("rad", np.zeros((max(self.num_faces, 1), 4), np.float32))
            return
        r = np.asarray(radiance, np.float32)
        if r.shape != (self.num_faces, 3):
            raise VlmfitError(f"renderer: radiance must be ({self.num_faces}, 3), got {r.shape}")
        r4 = np.zeros((self.num_faces, 4), np.float32)
        r4[:, :3] = r
        self._write("rad", r4)
        self._uploaded_radiance = r

    def _write_jax_phase1(self, shadows: bool):
        """Phase 1 of the JAX model (per-face sample orders, shadow rays) into binding 1,
        computed again only when the VLM, lights or model changed (kept for both values of
        `shadows`, which the viewer toggles)."""
        if shadows not in self._jax_phase1:
            from vlmfit import vlm_face_radiance

            rad = np.asarray(vlm_face_radiance(
                self.scene, self.vlm, tuple(self.lights), shadows, self.model.quadrature,
                self.model.phase1_orders(self.vlm.triangles)), np.float32)
            r4 = np.zeros((max(self.num_faces, 1), 4), np.float32)
            r4[: self.num_faces, :3] = rad
            self._jax_phase1[shadows] = r4
        self._write("rad", self._jax_phase1[shadows])  # each frame: set_radiance may clear it

    def set_grid(self, grid=None):
        """Upload a :class:`vlmfit.Grid` (its candidate lists), or `None` for all faces."""
        self.grid = grid
        if grid is None:
            return
        from ._grid import grid_layout

        self._grid_info = grid_layout(grid, self.num_faces)
        self._write("grid", self._grid_info["candidates"])

    # -- frames ----------------------------------------------------------------------
    def _bind_storage(self):
        bufs = dict(self._ssbo, lights=self._atlas.lights_buf, views=self._atlas.views_buf)
        for binding, name in enumerate(_BINDINGS):
            bufs[name].bind_to_storage_buffer(binding)
        for name, binding in _OCCLUSION_BINDINGS:
            bufs[name].bind_to_storage_buffer(binding)

    def _light_uniforms(self, prog, shadows, use_grid):
        set_uniform(prog, "num_lights", len(self.lights))
        set_uniform(prog, "num_faces", self.num_faces)
        set_uniform(prog, "num_samples", self.num_samples)
        set_uniform(prog, "use_shadows", int(bool(shadows)))
        set_uniform(prog, "exclude_ids", int(self.model.exclusion == "id"))
        grid_on = use_grid and self.grid is not None
        set_uniform(prog, "grid_enabled", int(grid_on))
        if grid_on:
            info = self._grid_info
            set_uniform(prog, "grid_resolution", tuple(int(x) for x in info["resolution"]))
            set_uniform(prog, "grid_lo", tuple(float(x) for x in info["lo"]))
            set_uniform(prog, "grid_hi", tuple(float(x) for x in info["hi"]))
            set_uniform(prog, "grid_cell_size", tuple(float(x) for x in info["cell_size"]))
            set_uniform(prog, "grid_tol", info["tol"])
            set_uniform(prog, "grid_capacity", int(info["capacity"]))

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
        write_matrix(prog, "view_proj", vp)
        set_uniform(prog, "eye", tuple(float(x) for x in cam.eye))
        set_uniform(prog, "forward", tuple(float(x) for x in fwd))
        set_uniform(prog, "right", tuple(float(x) for x in right))
        set_uniform(prog, "up", tuple(float(x) for x in up))
        tan_y = math.tan(cam.fov_y / 2)
        set_uniform(prog, "tan_half", (tan_y * cam.width / cam.height, tan_y))
        set_uniform(prog, "image_size", (float(cam.width), float(cam.height)))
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
        gpu_phase1 = (indirect and self._uploaded_radiance is None
                      and not self.model.phase1_spacing)
        need_shadows = shadows and self.lights and (direct or gpu_phase1)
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
        # the atlases are read by texelFetch in the compute and lighting passes
        barrier = ctx.TEXTURE_FETCH_BARRIER_BIT | ctx.FRAMEBUFFER_BARRIER_BIT
        if need_shadows and (update_shadows or not self._atlas.valid):
            self._atlas.render()
            ctx.memory_barrier(barrier)
        mark("shadows")
        hemi = self.model.indirect_shadows and indirect
        if hemi and self._scene_rays is None and not self._hemicubes.valid:
            self._hemicubes.render(self.num_faces, self.num_samples)
            ctx.memory_barrier(barrier)
            mark("vlm_shadows")
        self._render_gbuffer()
        ctx.memory_barrier(barrier)
        mark("gbuffer")
        atlas = self._atlas.texture
        atlas.use(_ATLAS_UNIT)
        if indirect and self._uploaded_radiance is None and self.model.phase1_spacing:
            self._write_jax_phase1(bool(shadows))
        elif gpu_phase1:
            prog = self.prog_phase1
            self._light_uniforms(prog, shadows, use_grid)
            prog.run(max(1, -(-self.num_faces // 64)))
            ctx.memory_barrier(ctx.SHADER_STORAGE_BARRIER_BIT)
        mark("phase1")
        ctx.disable(ctx.DEPTH_TEST)
        large = hemi and self.model.large_face_occlusion
        prog, vao = self._lighting_shadowed() if hemi and not large else (self.prog_lighting,
                                                                          self._empty_vao)
        self._light_uniforms(prog, shadows, use_grid)
        if hemi and self._scene_rays is not None:
            self._scene_rays.bind(prog)
        elif hemi:
            self._hemicubes.bind(prog, _HEMI_UNIT)
        set_uniform(prog, "want_direct", int(direct))
        set_uniform(prog, "want_indirect", int(indirect and not large))
        self.g_position.use(0)
        self.g_normal.use(1)
        self.g_albedo.use(2)
        atlas.use(_ATLAS_UNIT)
        self.fbo_lighting.use()
        vao.render(ctx.TRIANGLES, vertices=3)
        if large:
            self._large_indirect(shadows, use_grid)
        mark("lighting")
        previous_fbo.use()

    def _large_indirect(self, shadows, use_grid):
        """The large-face model's indirect light, added to `out_indirect` (cleared by the
        lighting pass): with keep, the split per pixel (`g_rank`); then the pixels' pairs
        in slices of `slice_pairs` slots (default: :func:`render._large_occlusion.slice_pairs`),
        one additive pass each (llvmpipe ends a shader invocation's loops after 65,535
        iterations, :mod:`render._large_occlusion`; other drivers draw every pair in one
        pass)."""
        ctx = self.ctx
        grid_on = use_grid and self.grid is not None
        pairs = self._grid_info["capacity"] if grid_on else self.num_faces
        defines = occlusion_defines(self.model, pairs)
        if self.model.occlusion_keep is not None:
            prog, vao = self._lighting_shadowed(dict(defines, VLM_RANK_PASS=1))
            self._large_uniforms(prog, shadows, use_grid)
            self.fbo_rank.use()
            vao.render(ctx.TRIANGLES, vertices=3)
            ctx.memory_barrier(ctx.TEXTURE_FETCH_BARRIER_BIT | ctx.FRAMEBUFFER_BARRIER_BIT)
        prog, vao = self._lighting_shadowed(dict(defines, VLM_SLICE_PASS=1))
        self._large_uniforms(prog, shadows, use_grid)
        self.g_rank.use(_RANK_UNIT)
        self.fbo_indirect.use()
        ctx.enable(ctx.BLEND)
        ctx.blend_func = ctx.ONE, ctx.ONE
        ctx.blend_equation = ctx.FUNC_ADD, ctx.MAX  # rgb: the sum; alpha: 1 (or counts)
        try:
            step = max(int(self.slice_pairs or slice_pairs(self._max_samples, pairs,
                                                            loop_capped(ctx))), 1)
            for begin in range(0, max(pairs, 1), step):
                set_uniform(prog, "slot_begin", begin)
                set_uniform(prog, "slot_end", begin + step)
                vao.render(ctx.TRIANGLES, vertices=3)
        finally:
            ctx.blend_equation = ctx.FUNC_ADD
            ctx.blend_func = ctx.SRC_ALPHA, ctx.ONE_MINUS_SRC_ALPHA  # moderngl's default
            ctx.disable(ctx.BLEND)

    def _large_uniforms(self, prog, shadows, use_grid):
        self._light_uniforms(prog, shadows, use_grid)
        self._scene_rays.bind(prog)
        set_occlusion_uniforms(prog, self.model)

    def _loop_counts(self) -> dict:
        """With `_count_loops` set before the frame: the most loop iterations one pixel
        of the large-face passes took, `{"rank": ..., "slice": ...}` (tests)."""
        out = {"slice": float(self._read_alpha(self.out_indirect).max())}
        if self.model.occlusion_keep is not None:
            w, h = self.g_rank.size
            rank = np.frombuffer(self.g_rank.read(), np.float32).reshape(h, w, 4)
            out["rank"] = float(rank[..., 2].max())
        return out

    def _read_alpha(self, tex):
        w, h = tex.size
        return np.frombuffer(tex.read(), np.float32).reshape(h, w, 4)[..., 3]

    # -- results ---------------------------------------------------------------------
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
        r = np.frombuffer(self._ssbo["rad"].read(), np.float32)[: 4 * self.num_faces]
        return r.reshape(self.num_faces, 4)[:, :3].copy()

    def release(self):
        """Free every GL object (and the context if the renderer made it)."""
        if self.ctx is not None:
            fbo = self.ctx.fbo
            if fbo is not None and (fbo in self._targets or fbo in self._objects):
                self._default_fbo.use()
        self._targets.release()
        self._objects.release()
        if self._own_ctx and self.ctx is not None:
            self.ctx.release()
        self.ctx = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def render_frame(scene, vlm, camera, lights, grid=None, indirect_only: bool = False,
                 shadows: bool = True, radiance=None, ctx=None, model=None,
                 vlm_shadow_method: str = "auto") -> np.ndarray:
    """Render one frame with the real-time renderer.

    **Arguments:**

    - `scene`, `vlm`, `camera`, `lights`: as for :func:`vlmfit.render_view`.
    - `grid`: optional :class:`vlmfit.Grid` for phase 2.
    - `indirect_only`: return only the VLM's light.
    - `shadows`: shadow maps for direct light and (GPU) phase 1.
    - `radiance`: phase-1 VLM radiance `(T, 3)` to upload (e.g. from
      :func:`vlmfit.vlm_face_radiance`); `None` computes it on the GPU.
    - `ctx`: a moderngl context to use (default: a new headless one, released after).
    - `model`: the :class:`vlmfit.ShadingModel` or its name (`"seed"`, `"shadowed"`,
      `"real"`); `None` = the seed's. Uploaded `radiance` should come from the same
      model (`vlm_face_radiance(..., model.quadrature,
      model.phase1_orders(vlm.triangles))`).
    - `vlm_shadow_method`: as for :class:`Renderer`.

    **Returns:** `(H, W, 3)` float32 linear radiance, row 0 at the top.
    """
    lights = tuple(scene.lights if lights is None else lights)
    with Renderer(scene, camera, lights, ctx=ctx, model=model,
                  vlm_shadow_method=vlm_shadow_method) as r:
        r.set_vlm(vlm, grid=grid, radiance=radiance)
        return r.frame(indirect_only=indirect_only, shadows=shadows)
