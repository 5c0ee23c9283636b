"""`vlmfit view`: an interactive real-time preview of a scene lit by a VLM.

A glfw window with the moderngl renderer (direct light with shadow maps, phase 1 on the
GPU, phase 2 with the exact clipped form factor). The VLM file is reloaded when its
modification time changes, so a fit in progress can be watched live.

Controls: left drag orbits, right drag pans, wheel zooms; `1` direct only, `2` indirect
only, `3` both; `W` VLM wireframe overlay; `G` grid on / off (when `--grid` is given);
`S` shadows on / off; `+` / `-` exposure; `R` reload the VLM now; `Esc` / `Q` quit.

`--model seed|shadowed` (default shadowed) picks the shading model (vlmfit.ShadingModel);
the shadowed model's indirect-shadow hemicubes are re-rendered on each VLM reload.

`--screenshot PATH --frames N` renders N frames, saves the window's contents as a PNG
and exits (for tests, e.g. under `xvfb-run`).
"""

from __future__ import annotations

import logging
import math
import os

from ._common import add_model_argument, add_scene_argument, load_scene_arg, load_views_arg

log = logging.getLogger(__name__)

HELP = ("mouse: left drag orbit, right drag pan, wheel zoom | keys: 1 direct, 2 indirect, "
        "3 both, W wireframe, G grid, S shadows, +/- exposure, R reload, Esc quit")


def register(sub):
    p = sub.add_parser("view", help="interactive real-time preview of a scene and a VLM",
                       description="Open a window with the real-time (moderngl) renderer: "
                                   "orbit camera, direct / indirect toggles, VLM wireframe, "
                                   "grid on/off, live reload of the VLM file. " + HELP)
    add_scene_argument(p)
    p.add_argument("--vlm", help="VLM PLY file, reloaded when it changes (default: the "
                                 "hand-made Cornell VLM)")
    p.add_argument("--view", help="view JSON for the first camera and the lights")
    p.add_argument("--width", type=int, default=960, help="window width in pixels")
    p.add_argument("--height", type=int, default=720, help="window height in pixels")
    p.add_argument("--grid", type=int, nargs=3, metavar=("NX", "NY", "NZ"),
                   help="build a candidate grid of this resolution (toggle with G)")
    p.add_argument("--capacity", type=int, default=32, help="grid candidates per cell")
    p.add_argument("--range", type=float, default=2.5, help="grid active-hemisphere range")
    p.add_argument("--exposure", type=float, default=1.0, help="display exposure (linear)")
    add_model_argument(p)
    p.add_argument("--mode", choices=("both", "direct", "indirect"), default="both",
                   help="what to show first")
    p.add_argument("--wireframe", action="store_true", help="start with the VLM wireframe on")
    p.add_argument("--keys", default="",
                   help="keys to press before the first frame, e.g. 'W2' (for scripts and "
                        "tests): 1 2 3 W G S + - R")
    p.add_argument("--screenshot", help="save the window as this PNG after --frames frames, "
                                        "then exit")
    p.add_argument("--frames", type=int, default=1, help="frames to render before "
                                                         "--screenshot (default 1)")
    p.set_defaults(func=run)


class VlmWatcher:
    """Reload a VLM file when its modification time (or size) changes.

    `poll()` returns a new, validated VLM after a change, else `None`; a file that is
    being written or is broken is skipped (logged) and tried again on the next change.
    """

    def __init__(self, path: str, num_objects: int | None = None):
        self.path = path
        self.num_objects = num_objects
        self._stamp = self._stat()

    def _stat(self):
        try:
            st = os.stat(self.path)
        except OSError:
            return None
        return (st.st_mtime_ns, st.st_size)

    def load(self):
        from vlmfit import load_vlm

        return load_vlm(self.path).validate(self.path, self.num_objects)

    def poll(self, force: bool = False):
        from vlmfit import VlmfitError

        stamp = self._stat()
        if stamp is None or (stamp == self._stamp and not force):
            return None
        self._stamp = stamp
        try:
            return self.load()
        except VlmfitError as exc:
            log.warning("not reloading %s: %s", self.path, exc)
            return None


class OrbitCamera:
    """Yaw / pitch / distance around a target; builds a :class:`vlmfit.Camera`."""

    def __init__(self, camera):
        import numpy as np

        self.target = np.asarray(camera.target, np.float64)
        d = np.asarray(camera.eye, np.float64) - self.target
        self.distance = float(np.linalg.norm(d))
        self.yaw = math.atan2(d[0], d[2])
        self.pitch = math.asin(max(-1.0, min(1.0, d[1] / self.distance)))
        self.fov_y = camera.fov_y

    def eye(self):
        import numpy as np

        cp = math.cos(self.pitch)
        d = np.array([cp * math.sin(self.yaw), math.sin(self.pitch), cp * math.cos(self.yaw)])
        return self.target + self.distance * d

    def orbit(self, dx, dy):
        self.yaw -= 0.01 * dx
        self.pitch = max(-1.5, min(1.5, self.pitch + 0.01 * dy))

    def zoom(self, steps):
        self.distance = max(1e-3, self.distance * 0.9 ** steps)

    def pan(self, dx, dy, camera):
        _, right, up = camera.basis()
        s = self.distance * 0.0015
        self.target = self.target - s * dx * right + s * dy * up

    def camera(self, width, height):
        from vlmfit import Camera

        return Camera(self.eye(), self.target, (0.0, 1.0, 0.0), self.fov_y, max(width, 1),
                      max(height, 1))


def _open_window(width, height, visible=True):
    from vlmfit import VlmfitError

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
    glfw.window_hint(glfw.VISIBLE, visible)
    window = glfw.create_window(width, height, "vlmfit view", None, None)
    if not window:
        glfw.terminate()
        raise VlmfitError("glfw could not open an OpenGL 4.3 core window (needs a 4.3 "
                          "driver, e.g. Mesa: `apt-get install libgl1-mesa-dri`)")
    glfw.make_context_current(window)
    glfw.swap_interval(0)
    return glfw, window


def run(args) -> int:
    import time

    import moderngl
    import numpy as np

    from render import Display, Renderer, check_context
    from vlmfit import VlmfitError, cornell_vlm

    from ._common import check_positive

    check_positive("--width", args.width)
    check_positive("--height", args.height)
    check_positive("--frames", args.frames)
    scene = load_scene_arg(args)
    view = load_views_arg(args.view, scene)[0]
    watcher = None
    if args.vlm:
        watcher = VlmWatcher(args.vlm, len(scene.names))
        vlm = watcher.load()
    elif scene.source.startswith("cornell"):
        vlm = cornell_vlm(scene)
    else:
        raise VlmfitError("--vlm is required for scenes other than the Cornell box")

    def make_grid(vlm):
        if not args.grid:
            return None
        from vlmfit._grid import build_grid

        return build_grid(vlm, resolution=tuple(args.grid), capacity=args.capacity,
                          range=args.range, bounds=scene.bounds)

    glfw, window = _open_window(args.width, args.height)
    state = {"direct": args.mode != "indirect", "indirect": args.mode != "direct",
             "wire": args.wireframe, "grid": bool(args.grid), "shadows": True,
             "exposure": float(args.exposure), "reload": False, "drag": None,
             "last": None}
    orbit = OrbitCamera(view.camera)
    renderer = display = None
    try:
        ctx = check_context(moderngl.create_context(require=430))
        screen = ctx.detect_framebuffer()
        fw, fh = glfw.get_framebuffer_size(window)
        renderer = Renderer(scene, orbit.camera(fw, fh), view.lights, ctx=ctx,
                            model=args.model)
        renderer.set_vlm(vlm, grid=make_grid(vlm))
        display = Display(ctx)

        def on_key(win, key, scancode, action, mods):
            if action != glfw.PRESS:
                return
            if key in (glfw.KEY_ESCAPE, glfw.KEY_Q):
                glfw.set_window_should_close(win, True)
            elif key == glfw.KEY_1:
                state["direct"], state["indirect"] = True, False
            elif key == glfw.KEY_2:
                state["direct"], state["indirect"] = False, True
            elif key == glfw.KEY_3:
                state["direct"], state["indirect"] = True, True
            elif key == glfw.KEY_W:
                state["wire"] = not state["wire"]
            elif key == glfw.KEY_G:
                state["grid"] = not state["grid"] and bool(args.grid)
            elif key == glfw.KEY_S:
                state["shadows"] = not state["shadows"]
            elif key == glfw.KEY_R:
                state["reload"] = True
            elif key in (glfw.KEY_EQUAL, glfw.KEY_KP_ADD):
                state["exposure"] *= 1.25
            elif key in (glfw.KEY_MINUS, glfw.KEY_KP_SUBTRACT):
                state["exposure"] /= 1.25

        def on_button(win, button, action, mods):
            state["drag"] = button if action == glfw.PRESS else None
            state["last"] = glfw.get_cursor_pos(win)

        def on_cursor(win, x, y):
            if state["drag"] is None or state["last"] is None:
                return
            dx, dy = x - state["last"][0], y - state["last"][1]
            state["last"] = (x, y)
            if state["drag"] == glfw.MOUSE_BUTTON_LEFT:
                orbit.orbit(dx, dy)
            else:
                orbit.pan(dx, dy, renderer.camera)

        def on_scroll(win, dx, dy):
            orbit.zoom(dy)

        keymap = {"1": glfw.KEY_1, "2": glfw.KEY_2, "3": glfw.KEY_3, "W": glfw.KEY_W,
                  "G": glfw.KEY_G, "S": glfw.KEY_S, "R": glfw.KEY_R, "+": glfw.KEY_EQUAL,
                  "-": glfw.KEY_MINUS}
        for ch in args.keys.upper():
            if ch.isspace():
                continue
            if ch not in keymap:
                raise VlmfitError(f"--keys: unknown key {ch!r} (use {' '.join(keymap)})")
            on_key(window, keymap[ch], 0, glfw.PRESS, 0)
        glfw.set_key_callback(window, on_key)
        glfw.set_mouse_button_callback(window, on_button)
        glfw.set_cursor_pos_callback(window, on_cursor)
        glfw.set_scroll_callback(window, on_scroll)
        if not args.screenshot:
            print(HELP)

        frames, next_poll, t_title = 0, 0.0, 0.0
        frame_ms = 0.0
        while not glfw.window_should_close(window):
            now = time.perf_counter()
            if watcher is not None and (now >= next_poll or state["reload"]):
                new = watcher.poll(force=state["reload"])
                if new is not None:
                    renderer.set_vlm(new, grid=make_grid(new))
                    print(f"reloaded {args.vlm} ({new.num_faces} faces)")
                next_poll = now + 0.5
            state["reload"] = False
            fw, fh = glfw.get_framebuffer_size(window)
            if fw < 1 or fh < 1:
                glfw.wait_events()
                continue
            t0 = time.perf_counter()
            renderer.set_camera(orbit.camera(fw, fh))
            renderer.render(shadows=state["shadows"], use_grid=state["grid"],
                            direct=state["direct"], indirect=state["indirect"])
            screen.viewport = (0, 0, fw, fh)
            display.draw(renderer, screen, state["direct"], state["indirect"],
                         state["exposure"])
            if state["wire"]:
                display.draw_wireframe(renderer, screen)
            ctx.finish()
            frame_ms = 0.9 * frame_ms + 0.1 * 1e3 * (time.perf_counter() - t0) if frames else \
                1e3 * (time.perf_counter() - t0)
            frames += 1
            if args.screenshot and frames >= args.frames:
                data = screen.read(viewport=(0, 0, fw, fh), components=3)
                img = np.frombuffer(data, np.uint8).reshape(fh, fw, 3)[::-1]
                from PIL import Image

                from vlmfit._atomic import atomic_path

                with atomic_path(args.screenshot) as tmp:
                    Image.fromarray(np.ascontiguousarray(img)).save(tmp, format="PNG")
                print(f"saved {args.screenshot} ({fw}x{fh}, {frames} frames, "
                      f"{frame_ms:.1f} ms/frame)")
                break
            glfw.swap_buffers(window)
            glfw.poll_events()
            if now - t_title > 0.5:
                mode = ("direct+indirect" if state["direct"] and state["indirect"] else
                        "direct" if state["direct"] else "indirect")
                grid = "grid" if state["grid"] else "no grid"
                glfw.set_window_title(window, f"vlmfit view - {mode}, {grid}, "
                                              f"{renderer.model.name} model, "
                                              f"{renderer.num_faces} VLM faces, "
                                              f"{frame_ms:.1f} ms")
                t_title = now
    finally:
        if display is not None:
            display.release()
        if renderer is not None:
            renderer.release()
        glfw.destroy_window(window)
        glfw.terminate()
    return 0
