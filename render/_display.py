"""Drawing a :class:`Renderer`'s frame to a window: exposure + sRGB, the VLM as a
wireframe overlay (all faces, or a selected object's), and the edit panel's colour
swatch (used by `vlmfit view`)."""

from __future__ import annotations

import numpy as np

from . import _shaders


class Display:
    """GL programs that put a renderer's linear images on a framebuffer (the window).

    **Arguments:** `ctx`, the renderer's moderngl context. Call :meth:`release` when done.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        self.prog = _shaders.program(ctx, "display.glsl")
        self.prog_wire = _shaders.program(ctx, "wireframe.glsl")
        self.prog["direct_image"].value = 0
        self.prog["indirect_image"].value = 1
        self._vao = ctx.vertex_array(self.prog, [])
        self._wires = {}  # "all" / "selected" -> (key, vbo, vao): both overlays stay cached

    def draw(self, renderer, fbo, direct: bool = True, indirect: bool = True,
             exposure: float = 1.0):
        """Tone-map the renderer's last frame (`direct`/`indirect` terms) into `fbo`."""
        ctx = self.ctx
        fbo.use()
        ctx.disable(ctx.DEPTH_TEST | ctx.BLEND)
        self.prog["direct_weight"].value = float(direct)
        self.prog["indirect_weight"].value = float(indirect)
        self.prog["exposure"].value = float(exposure)
        renderer.out_direct.use(0)
        renderer.out_indirect.use(1)
        self._vao.render(ctx.TRIANGLES, vertices=3)

    def draw_wireframe(self, renderer, fbo, color=(1.0, 0.75, 0.1, 1.0), faces=None):
        """Draw the renderer's VLM edges over `fbo` (no depth test: an overlay); `faces`
        `(T,)` bool draws only those faces' edges."""
        ctx = self.ctx
        tri = renderer.vlm_triangles
        key = renderer.vlm_upload  # unique per upload; an id() could be reused
        slot = "all"
        if faces is not None:
            faces = np.asarray(faces, bool)
            tri = tri[faces]
            key, slot = (key, faces.tobytes()), "selected"
            if len(tri) == 0:
                return
        if slot not in self._wires or self._wires[slot][0] != key:
            self._release_wire(slot)
            vbo = ctx.buffer(np.ascontiguousarray(tri, np.float32).tobytes())
            vao = ctx.vertex_array(self.prog_wire, [(vbo, "3f", "in_position")])
            self._wires[slot] = (key, vbo, vao)
        vao = self._wires[slot][2]
        fbo.use()
        ctx.disable(ctx.DEPTH_TEST)
        self.prog_wire["view_proj"].write(np.ascontiguousarray(renderer.view_proj.T,
                                                               np.float32).tobytes())
        self.prog_wire["color"].value = tuple(float(c) for c in color)
        ctx.wireframe = True
        try:
            vao.render(ctx.TRIANGLES)
        finally:
            ctx.wireframe = False

    def draw_swatch(self, fbo, color, exposure: float = 1.0, size: int = 24):
        """A `size`-pixel square of linear `color (3,)` (times `exposure`, sRGB, clipped)
        in `fbo`'s lower left corner, on a white border: the edit panel."""
        c = np.clip(np.asarray(color, np.float64) * exposure, 0.0, 1.0)
        srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
        fbo.use()
        fbo.clear(1.0, 1.0, 1.0, 1.0, viewport=(4, 4, size + 4, size + 4))
        fbo.clear(*(float(v) for v in srgb), 1.0, viewport=(6, 6, size, size))

    def _release_wire(self, slot):
        if slot in self._wires:
            _, vbo, vao = self._wires.pop(slot)
            vao.release()
            vbo.release()

    def release(self):
        for slot in list(self._wires):
            self._release_wire(slot)
        for obj in (self._vao, self.prog, self.prog_wire):
            obj.release()
