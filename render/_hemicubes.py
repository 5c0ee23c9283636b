"""Indirect shadows: one hemicube distance map per VLM face sample.

For the shadowed shading model, each VLM face sample `k` gets a hemicube seen from the
real surface point in front of it (the face-samples SSBO), over the face's emitting
hemisphere: five views (one `R^2` tile and four `R x R/2` half tiles, laid out in a
`3R x R` slot by `shaders/hemicube.glsl`) holding the distance to the nearest scene
surface. `shaders/hemicube_pass.glsl` draws the scene into every view in instanced
batches; the lighting pass (`VLM_INDIRECT_SHADOWS`) then reads them to weight each form
factor by the fraction of the face's samples that the receiver sees. The maps depend
only on the scene and the VLM, so they are rendered once per VLM upload.

The defaults below (tile sizes, the lookup's normal offset and depth bias in texels,
2x2 percentage-closer filtering) are chosen against the ray-cast
`vlmfit.vlm_occlusion` (tests/test_render_gl.py holds the tolerances).
"""

from __future__ import annotations

import math

from vlmfit import VlmfitError

from . import _shaders
from ._gl import set_uniform
from ._shadow_atlas import FAR_CLEAR

VLM_SHADOW_SIZES = (128, 64, 32)  # tile sizes R (texels) tried in order by default
HEMI_OFFSET = 0.1  # the lookup's normal offset, texels
HEMI_BIAS = 1.0  # the lookup's depth bias, texels
HEMI_PCF = True  # 2x2 percentage-closer filtering of the lookup
HEMI_NEAR = 1e-5  # metres
MAX_VLM_SHADOW_BYTES = 512 << 20
_HEMI_BATCH = 1 << 22  # scene triangles x views per instanced draw


def hemicube_bytes(num_faces: int, samples: int, size: int = VLM_SHADOW_SIZES[0]) -> int:
    """GPU memory of the indirect-shadow hemicubes: `faces x samples x 3 size^2 x 4`
    bytes (five views per surface point: one `size^2` tile and four half tiles, float32
    distances)."""
    return int(num_faces) * int(samples) * 3 * int(size) ** 2 * 4


def lighting_defines() -> dict:
    """The `#define`s of the lighting pass that reads the hemicubes."""
    return {"VLM_INDIRECT_SHADOWS": 1, **({"VLM_HEMI_PCF": 1} if HEMI_PCF else {})}


class Hemicubes:
    """The hemicube atlas of one VLM and the pass that renders it.

    **Arguments:** `ctx`; `objects`, the owner's :class:`render._gl.GLObjects`;
    `scene_vbo` (interleaved, `3f` position first, 40 bytes a vertex) and
    `num_triangles`, the scene's; `size`, a fixed tile size `R` (even, >= 4) or `None`
    to pick the first of `VLM_SHADOW_SIZES` that fits; `max_bytes`, the most GPU memory
    the atlas may take.

    `size` is the tile size in use, `bytes` the atlas's GPU memory after the last
    :meth:`render`, `valid` false until :meth:`render` has run for the current VLM.
    The program is compiled on the first :meth:`render` (`compiled`).
    """

    def __init__(self, ctx, objects, scene_vbo, num_triangles: int, size: int | None = None,
                 max_bytes: int = MAX_VLM_SHADOW_BYTES):
        if size is not None and (int(size) < 4 or size % 2):
            raise VlmfitError(f"renderer: vlm_shadow_size must be an even number >= 4, "
                              f"got {size}")
        self.ctx = ctx
        self._objects = objects
        self._scene_vbo = scene_vbo
        self._num_triangles = max(int(num_triangles), 1)
        self.requested_size = None if size is None else int(size)
        self.size = self.requested_size or VLM_SHADOW_SIZES[0]
        self.max_bytes = int(max_bytes)
        self.bytes = 0
        self.program = self._vao = None
        self.texture = self._fbo = None
        self._cols = 1
        self.valid = False

    @property
    def compiled(self) -> bool:
        return self.program is not None

    @property
    def max_texture(self) -> int:
        return int(self.ctx.info.get("GL_MAX_TEXTURE_SIZE", 16384))

    def layout(self, points: int, size: int):
        """`(cols, rows)` of an atlas of `points` hemicubes of tile size `size`, `None`
        if it does not fit one texture."""
        k = max(points, 1)
        max_size = self.max_texture
        if 3 * size > max_size:
            return None
        rows = -(-k // (max_size // (3 * size)))
        cols = -(-k // rows)  # the fewest empty slots for that many rows
        return None if rows * size > max_size else (cols, rows)

    def choose_size(self, num_faces: int, model) -> int:
        """The tile size for `num_faces` faces under `model` (the current one when the
        model has no indirect shadows); raises :class:`VlmfitError` when even the
        smallest allowed one is over the memory or the texture size limit."""
        if not model.indirect_shadows:
            return self.size
        sizes = VLM_SHADOW_SIZES if self.requested_size is None else (self.requested_size,)
        s = model.quadrature ** 2
        for size in sizes:
            layout = self.layout(num_faces * s, size)
            need = hemicube_bytes(num_faces, s, size) if layout is None else \
                layout[0] * layout[1] * 3 * size * size * 4
            if layout is not None and need <= self.max_bytes:
                return size
        raise VlmfitError(
            f"renderer: indirect shadows for {num_faces} VLM faces x {s} samples need "
            f"{need / 2**20:.0f} MB of hemicubes at {size}^2 texels (limit "
            f"{self.max_bytes / 2**20:.0f} MB, textures up to "
            f"{self.max_texture}^2): use the seed model (--model seed) or a smaller VLM")

    def _compile(self):
        if self.program is None:
            self.program = self._objects.add(_shaders.program(self.ctx, "hemicube_pass.glsl"))
            self._vao = self._objects.add(self.ctx.vertex_array(
                self.program, [(self._scene_vbo, "3f 12x 16x", "in_position")]))

    def render(self, num_faces: int, num_samples: int):
        """Distance maps of every VLM surface point's hemisphere (the face-samples and
        phase-1 SSBOs bound), at tile size `size`."""
        self._compile()
        ctx = self.ctx
        points = num_faces * num_samples
        cols, rows = self.layout(points, self.size)
        r = self.size
        size = (cols * 3 * r, rows * r)
        if self.texture is None or self.texture.size != size:
            self._objects.drop(self._fbo, self.texture)
            self.texture = ctx.texture(size, 1, dtype="f4")
            self.texture.filter = (ctx.NEAREST, ctx.NEAREST)
            self._fbo = ctx.framebuffer([self.texture])
            self._objects.add(self.texture, self._fbo)
        self._cols = cols
        self.bytes = size[0] * size[1] * 4
        prog = self.program
        set_uniform(prog, "num_samples", num_samples)
        set_uniform(prog, "hemi_size", r)
        set_uniform(prog, "hemi_cols", cols)
        set_uniform(prog, "atlas_size", (float(size[0]), float(size[1])))
        set_uniform(prog, "near_dist", HEMI_NEAR)
        fbo = self._fbo
        fbo.use()
        fbo.viewport = (0, 0) + size
        fbo.clear(FAR_CLEAR, 0.0, 0.0, 0.0)
        ctx.disable(ctx.DEPTH_TEST)
        ctx.enable(ctx.BLEND)
        ctx.blend_equation = ctx.MIN  # keep the nearest distance, no depth buffer
        try:
            batch = max(1, _HEMI_BATCH // (5 * self._num_triangles))
            for first in range(0, points, batch):
                set_uniform(prog, "first_point", first)
                self._vao.render(ctx.TRIANGLES, instances=5 * min(batch, points - first))
        finally:
            ctx.blend_equation = ctx.FUNC_ADD
            ctx.disable(ctx.BLEND)
            ctx.enable(ctx.DEPTH_TEST)
        self.valid = True

    def bind(self, prog, unit: int):
        """Set the lighting program's hemicube uniforms and bind the atlas to `unit`."""
        r = self.size
        set_uniform(prog, "hemi_size", r)
        set_uniform(prog, "hemi_cols", self._cols)
        set_uniform(prog, "hemi_texel", 2.0 * math.sqrt(2.0) / r)
        set_uniform(prog, "hemi_offset", HEMI_OFFSET)
        set_uniform(prog, "hemi_bias", HEMI_BIAS)
        self.texture.use(unit)
