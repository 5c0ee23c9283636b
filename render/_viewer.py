"""The interactive viewer: a glfw window with the real-time renderer (`vlmfit view`).

One window, one :class:`Renderer` on the window's context, one :class:`Display` that
tone-maps each frame into the window and draws the VLM wireframe over it. A VLM given as
a file is watched (:class:`VlmWatcher`) and reloaded when it changes, so a fit in
progress can be seen live; the shadowed model's hemicubes are re-rendered on each
reload.

Controls: left drag orbits, right drag pans, wheel zooms (:class:`OrbitCamera`); keys
(:class:`ViewerState`) `1` direct only, `2` indirect only, `3` both, `W` the VLM
wireframe, `G` the grid on / off (when one is built), `S` shadows on / off, `+` / `-`
exposure, `R` reload the VLM now, `Esc` / `Q` quit.

Artist controls (:class:`render.ViewerEdit`): a left click (or `O` / Tab) selects an
object, whose VLM faces are then outlined in cyan, with a swatch of its bounce colour in
the lower left corner and its gain and tint in the title bar; `]` / `[` gain, `4` `5`
`6` / `7` `8` `9` red, green, blue tint up / down, `0` reset, `P` save to the VLM file
(or `save_path`). An edit re-colours the renderer's VLM (:func:`render.recolor`): no
phase-1 irradiance, visibility or hemicube is recomputed.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time

import numpy as np

from vlmfit import VlmfitError, build_grid, model_of, scene_view, write_png

from ._context import check_context
from ._display import Display
from ._orbit import OrbitCamera
from ._recolor import recolor
from ._renderer import Renderer
from ._viewer_edit import EDIT_KEYS, ViewerEdit
from ._watcher import VlmWatcher

log = logging.getLogger(__name__)

KEYS = "123WGSR+-"  # the keys ViewerState.press takes (besides Q, quit)
_MODES = ("both", "direct", "indirect")
_POLL_S = 0.5  # seconds between looks at a watched VLM file, and title updates


class ViewerState:
    """What the viewer shows; :meth:`press` applies one key.

    **Arguments:** `mode` (`"both"`, `"direct"`, `"indirect"`), `wireframe`, `exposure`
    (linear scale), `grid` (whether a grid exists to toggle; it starts on).
    """

    def __init__(self, mode: str = "both", wireframe: bool = False, exposure: float = 1.0,
                 grid: bool = False):
        if mode not in _MODES:
            raise VlmfitError(f"viewer: unknown mode {mode!r} ({', '.join(_MODES)})")
        self.direct = mode != "indirect"
        self.indirect = mode != "direct"
        self.wire = bool(wireframe)
        self.has_grid = bool(grid)
        self.grid = self.has_grid
        self.shadows = True
        self.exposure = float(exposure)
        self.reload = False
        self.quit = False

    def press(self, key: str):
        """Apply key `key`: one of `KEYS` or `"Q"` (case-insensitive)."""
        key = key.upper()
        if key == "Q":
            self.quit = True
        elif key in "123" and len(key) == 1:
            self.direct, self.indirect = key != "2", key != "1"
        elif key == "W":
            self.wire = not self.wire
        elif key == "G":
            self.grid = not self.grid and self.has_grid
        elif key == "S":
            self.shadows = not self.shadows
        elif key == "R":
            self.reload = True
        elif key == "+":
            self.exposure *= 1.25
        elif key == "-":
            self.exposure /= 1.25
        else:
            raise VlmfitError(f"viewer: unknown key {key!r} (use {' '.join(KEYS)})")

    def press_all(self, keys: str):
        """Apply every key of `keys` in order (spaces ignored); checks them all first."""
        keys = "".join(keys.split()).upper()
        for key in keys:
            if key not in KEYS:
                raise VlmfitError(f"viewer: unknown key {key!r} (use {' '.join(KEYS)})")
        for key in keys:
            self.press(key)

    def title(self, renderer, frame_ms: float, edit: str = "") -> str:
        mode = ("direct+indirect" if self.direct and self.indirect else
                "direct" if self.direct else "indirect")
        grid = "grid" if self.grid else "no grid"
        edit = f" | {edit}" if edit else ""
        return (f"vlmfit view - {mode}, {grid}, {renderer.model.name} model, "
                f"{renderer.num_faces} VLM faces, {frame_ms:.1f} ms{edit}")


def press_keys(state: ViewerState, edit: ViewerEdit, keys: str):
    """Apply `keys` (spaces ignored) in order: edit keys (`EDIT_KEYS`) to `edit`, the rest
    to `state`; all are checked first."""
    keys = "".join(keys.split()).upper()
    for key in keys:
        if key not in KEYS + EDIT_KEYS + "Q":
            raise VlmfitError(f"viewer: unknown key {key!r} (use {' '.join(KEYS + EDIT_KEYS)})")
    for key in keys:
        (edit if key in EDIT_KEYS else state).press(key)


@dataclasses.dataclass(frozen=True)
class ViewerResult:
    """How a viewer session ended: `frames` rendered, `frame_ms` (a running mean of the
    frame time, ms), the last framebuffer `size` `(width, height)`, and the
    `screenshot` path written (or `None`)."""

    frames: int
    frame_ms: float
    size: tuple[int, int]
    screenshot: str | None = None
    saved: str | None = None


def _open_window(width: int, height: int):
    """`(glfw, window)`: a window with a current OpenGL 4.3 core context."""
    try:
        import glfw
    except ImportError as exc:
        raise VlmfitError(f"vlmfit view needs glfw ({exc}); `pip install glfw`") from exc
    if not glfw.init():
        raise VlmfitError("glfw could not initialise a display (is DISPLAY set? headless: "
                          "run under `xvfb-run -s '-screen 0 1280x1024x24'`, or use "
                          "`vlmfit render --backend gl`)")
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 4)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    window = glfw.create_window(width, height, "vlmfit view", None, None)
    if not window:
        glfw.terminate()
        raise VlmfitError("glfw could not open an OpenGL 4.3 core window (needs a 4.3 "
                          "driver, e.g. Mesa: `apt-get install libgl1-mesa-dri`)")
    glfw.make_context_current(window)
    glfw.swap_interval(0)
    return glfw, window


def _key_names(glfw) -> dict:
    """glfw key codes to :meth:`ViewerState.press` keys."""
    names = {getattr(glfw, f"KEY_{c}"): c for c in "123WGSRQ" + "O4567890P"}
    names.update({glfw.KEY_ESCAPE: "Q", glfw.KEY_EQUAL: "+", glfw.KEY_KP_ADD: "+",
                  glfw.KEY_MINUS: "-", glfw.KEY_KP_SUBTRACT: "-", glfw.KEY_TAB: "O",
                  glfw.KEY_LEFT_BRACKET: "[", glfw.KEY_RIGHT_BRACKET: "]"})
    return names


def pick_object(renderer, x: float, y: float, window_size, edit: ViewerEdit) -> bool:
    """Select the object under window position `(x, y)` (pixels from the top left of a
    window of `window_size` `(w, h)`) from the renderer's last G-buffer."""
    ids = renderer.read_gbuffer()["ids"]
    h, w = ids.shape
    px = min(max(int(x * w / max(window_size[0], 1)), 0), w - 1)
    py = min(max(int(y * h / max(window_size[1], 1)), 0), h - 1)
    return edit.select(int(ids[py, px]))


def _input_callbacks(glfw, window, state, orbit, renderer, edit):
    """Keys to `state` and `edit`, mouse drags and the wheel to `orbit`, a left click
    (press and release without moving) to :func:`pick_object`."""
    names = _key_names(glfw)
    drag = {"button": None, "last": None, "moved": 0.0}

    def on_key(win, key, scancode, action, mods):
        if action == glfw.PRESS and key in names:
            press_keys(state, edit, names[key])

    def on_button(win, button, action, mods):
        pos = glfw.get_cursor_pos(win)
        if (action == glfw.RELEASE and button == glfw.MOUSE_BUTTON_LEFT
                and drag["moved"] < 3.0):
            pick_object(renderer, pos[0], pos[1], glfw.get_window_size(win), edit)
        drag["button"] = button if action == glfw.PRESS else None
        drag["last"] = pos
        drag["moved"] = 0.0

    def on_cursor(win, x, y):
        if drag["button"] is None or drag["last"] is None:
            return
        dx, dy = x - drag["last"][0], y - drag["last"][1]
        drag["last"] = (x, y)
        drag["moved"] += abs(dx) + abs(dy)
        if drag["button"] == glfw.MOUSE_BUTTON_LEFT:
            orbit.orbit(dx, dy)
        else:
            orbit.pan(dx, dy, renderer.camera)

    glfw.set_key_callback(window, on_key)
    glfw.set_mouse_button_callback(window, on_button)
    glfw.set_cursor_pos_callback(window, on_cursor)
    glfw.set_scroll_callback(window, lambda win, dx, dy: orbit.zoom(dy))


def _save_screenshot(screen, size, path):
    """The window's framebuffer (8-bit sRGB, as shown) as a PNG, atomically."""
    w, h = size
    data = screen.read(viewport=(0, 0, w, h), components=3)
    img = np.frombuffer(data, np.uint8).reshape(h, w, 3)[::-1]
    write_png(path, img.astype(np.float32) / 255.0, linear=False)


def _save_edit(edit: ViewerEdit, path, watcher, progress, model):
    """Write the edited VLM to `path` (atomic; recording shading `model`) and make it the
    base; the watcher is told so the viewer does not reload its own file. Returns the
    path, or `None`."""
    from vlmfit import save_vlm

    if path is None:
        progress("not saved: the VLM has no file (pass save_path / --save)")
        return None
    save_vlm(edit.vlm().with_model(model), path)
    edit.commit()
    if watcher is not None and os.path.abspath(watcher.path) == os.path.abspath(path):
        watcher.mark_current()
    progress(f"saved the edited VLM to {path}")
    return path


def run_viewer(scene, vlm, view=None, *, width: int = 960, height: int = 720,
               model=None, grid_resolution=None, grid_capacity: int = 32,
               grid_range: float = 2.5, mode: str = "both", wireframe: bool = False,
               exposure: float = 1.0, keys: str = "", screenshot: str | None = None,
               frames: int = 1, progress=None, vlm_shadow_method: str = "auto",
               save_path: str | None = None) -> ViewerResult:
    """Open the viewer window and run it until it is closed (or the screenshot is taken).

    **Arguments:**

    - `scene`: the :class:`vlmfit.Scene`.
    - `vlm`: a :class:`vlmfit.VLM`, or the path of a VLM PLY file, watched and reloaded
      when it changes.
    - `view`: the :class:`vlmfit.View` for the first camera and the lights (default:
      the scene's).
    - `width`, `height`: window size in pixels.
    - `model`: the :class:`vlmfit.ShadingModel` or its name; `None` = the model the VLM
      records (`VLM.model`, read from its file), else the seed's. An edit saved with `P`
      records the model it was made under.
    - `grid_resolution`: `(nx, ny, nz)` to build a candidate grid (of `grid_capacity`
      slots per cell, active-hemisphere range `grid_range`) for each VLM, toggled with
      `G`; `None`: no grid.
    - `mode`, `wireframe`, `exposure`: what to show first (:class:`ViewerState`).
    - `keys`: keys pressed before the first frame (for scripts and tests), from `KEYS`
      and the edit keys `EDIT_KEYS` (:class:`ViewerEdit`).
    - `screenshot`: a PNG path: render `frames` frames, save the window there and return.
    - `progress`: called with one line per event (a reload); default: logging.
    - `vlm_shadow_method`: the shadowed model's indirect shadows, as for
      :class:`render.Renderer` (`"auto"`: exact rays in small scenes; `"hemicube"` is
      faster on a software rasteriser).
    - `save_path`: where `P` saves the edited VLM (default: the watched VLM file; a VLM
      given as an object has no file, so `P` then says so).

    **Returns:** a :class:`ViewerResult`. Raises :class:`vlmfit.VlmfitError` when no
    window or OpenGL 4.3 context can be had.
    """
    import moderngl

    if width < 1 or height < 1 or frames < 1:
        raise VlmfitError(f"viewer: width, height and frames must be at least 1, got "
                          f"{width}, {height}, {frames}")
    progress = progress or log.info
    view = scene_view(scene) if view is None else view
    watcher = None
    if isinstance(vlm, (str, os.PathLike)):
        watcher = VlmWatcher(os.fspath(vlm), len(scene.names))
        vlm = watcher.load()
    model = model_of(vlm, model)
    state = ViewerState(mode, wireframe, exposure, grid=grid_resolution is not None)
    edit = ViewerEdit(vlm, scene.names)
    press_keys(state, edit, keys)
    save_path = save_path or (watcher.path if watcher is not None else None)
    saved = None

    def make_grid(v):
        if grid_resolution is None:
            return None
        return build_grid(v, resolution=tuple(grid_resolution), capacity=grid_capacity,
                          range=grid_range, bounds=scene.bounds)

    glfw, window = _open_window(width, height)
    orbit = OrbitCamera(view.camera)
    renderer = display = None
    try:
        ctx = check_context(moderngl.create_context(require=430))
        screen = ctx.detect_framebuffer()
        fw, fh = glfw.get_framebuffer_size(window)
        renderer = Renderer(scene, orbit.camera(fw, fh), view.lights, ctx=ctx, model=model,
                            vlm_shadow_method=vlm_shadow_method)
        renderer.set_vlm(edit.base, grid=make_grid(vlm))
        display = Display(ctx)
        _input_callbacks(glfw, window, state, orbit, renderer, edit)
        count, frame_ms, next_poll, next_title = 0, 0.0, 0.0, 0.0
        while not (state.quit or glfw.window_should_close(window)):
            now = time.perf_counter()
            if watcher is not None and (now >= next_poll or state.reload):
                new = watcher.poll(force=state.reload)
                if new is not None:
                    edit.rebase(new)
                    renderer.set_vlm(edit.base, grid=make_grid(new))
                    progress(f"reloaded {watcher.path} ({new.num_faces} faces)")
                next_poll = now + _POLL_S
            state.reload = False
            if edit.changed:
                recolor(renderer, np.asarray(edit.vlm().colors))
                edit.changed = False
            if edit.save:
                edit.save = False
                saved = _save_edit(edit, save_path, watcher, progress, model) or saved
            fw, fh = glfw.get_framebuffer_size(window)
            if fw < 1 or fh < 1:  # minimised
                glfw.wait_events()
                continue
            t0 = time.perf_counter()
            renderer.set_camera(orbit.camera(fw, fh))
            renderer.render(shadows=state.shadows, use_grid=state.grid, direct=state.direct,
                            indirect=state.indirect)
            screen.viewport = (0, 0, fw, fh)
            display.draw(renderer, screen, state.direct, state.indirect, state.exposure)
            if state.wire:
                display.draw_wireframe(renderer, screen)
            if edit.selected is not None:
                display.draw_wireframe(renderer, screen, (0.1, 0.9, 1.0, 1.0),
                                       faces=edit.selected_faces())
                display.draw_swatch(screen, edit.swatch(), state.exposure)
            ctx.finish()
            ms = 1e3 * (time.perf_counter() - t0)
            frame_ms = 0.9 * frame_ms + 0.1 * ms if count else ms
            count += 1
            if screenshot and count >= frames:
                _save_screenshot(screen, (fw, fh), screenshot)
                return ViewerResult(count, frame_ms, (fw, fh), screenshot, saved)
            glfw.swap_buffers(window)
            glfw.poll_events()
            if now >= next_title:
                glfw.set_window_title(window, state.title(renderer, frame_ms, edit.label()))
                next_title = now + _POLL_S
        return ViewerResult(count, frame_ms, (fw, fh), None, saved)
    finally:
        if display is not None:
            display.release()
        if renderer is not None:
            renderer.release()
        glfw.destroy_window(window)
        glfw.terminate()
