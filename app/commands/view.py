"""`vlmfit view`: an interactive real-time preview of a scene lit by a VLM
(:func:`render.run_viewer`).

A glfw window with the moderngl renderer (direct light with shadow maps, phase 1 on the
GPU, phase 2 with the exact clipped form factor). The VLM file is reloaded when its
modification time changes, so a fit in progress can be watched live.

Controls: left drag orbits, right drag pans, wheel zooms; `1` direct only, `2` indirect
only, `3` both; `W` VLM wireframe overlay; `G` grid on / off (when `--grid` is given);
`S` shadows on / off; `+` / `-` exposure; `R` reload the VLM now; `Esc` / `Q` quit.

`--model seed|shadowed|real|large` picks the shading model (vlmfit.ShadingModel; default:
the model the VLM file records, else shadowed); indirect-shadow hemicubes are
re-rendered on each VLM reload, and the real model's phase 1 (per-face sample orders,
which the GPU pass does not have) is computed with the JAX model on each reload.

Artist controls: a left click (or `O` / Tab) selects an object (its VLM faces outlined in
cyan, a swatch of its bounce colour in the lower left corner, its gain and tint in the
title bar); `]` / `[` gain up / down, `4` `5` `6` / `7` `8` `9` red / green / blue tint
up / down, `0` reset the object, `P` save the edited VLM to the file (or `--save`). The
frame changes at once: colours enter the image linearly, so an edit recomputes no
phase 1 or visibility.

`--screenshot PATH --frames N` renders N frames, saves the window's contents as a PNG
and exits (for tests, e.g. under `xvfb-run`).
"""

from __future__ import annotations

from ._common import (
    add_model_argument,
    add_scene_argument,
    add_vlm_shadows_argument,
    load_scene_arg,
    load_views_arg,
    resolve_vlm_model,
)

HELP = ("mouse: left drag orbit, right drag pan, wheel zoom, click select an object | keys: "
        "1 direct, 2 indirect, 3 both, W wireframe, G grid, S shadows, +/- exposure, "
        "R reload, Esc quit | edit: O/Tab next object, ]/[ gain, 4 5 6 / 7 8 9 tint R G B "
        "up / down, 0 reset, P save")


def register(sub):
    p = sub.add_parser("view", help="interactive real-time preview of a scene and a VLM",
                       description="Open a window with the real-time (moderngl) renderer: "
                                   "orbit camera, direct / indirect toggles, VLM wireframe, "
                                   "grid on/off, live reload of the VLM file. " + HELP)
    add_scene_argument(p)
    p.add_argument("--vlm", help="VLM file (.ply/.glb/.gltf), reloaded when it changes "
                                 "(default: the "
                                 "hand-made Cornell VLM)")
    p.add_argument("--view", help="view JSON for the first camera and the lights")
    p.add_argument("--width", type=int, default=960, help="window width in pixels")
    p.add_argument("--height", type=int, default=720, help="window height in pixels")
    p.add_argument("--grid", type=int, nargs=3, metavar=("NX", "NY", "NZ"),
                   help="build a candidate grid of this resolution (toggle with G)")
    p.add_argument("--capacity", type=int, default=32, help="grid candidates per cell")
    p.add_argument("--range", type=float, default=2.5, help="grid active-hemisphere range")
    p.add_argument("--exposure", type=float, default=1.0, help="display exposure (linear)")
    add_model_argument(p, recorded="the --vlm file")
    add_vlm_shadows_argument(p)
    p.add_argument("--mode", choices=("both", "direct", "indirect"), default="both",
                   help="what to show first")
    p.add_argument("--wireframe", action="store_true", help="start with the VLM wireframe on")
    p.add_argument("--keys", default="",
                   help="keys to press before the first frame, e.g. 'W2' (for scripts and "
                        "tests): 1 2 3 W G S + - R, and the edit keys O [ ] 4-9 0 P")
    p.add_argument("--save", help="where P saves the edited VLM (default: the --vlm file)")
    p.add_argument("--screenshot", help="save the window as this PNG after --frames frames, "
                                        "then exit")
    p.add_argument("--frames", type=int, default=1, help="frames to render before "
                                                         "--screenshot (default 1)")
    p.set_defaults(func=run)


def run(args) -> int:
    import render
    from vlmfit import VlmfitError, cornell_vlm, load_vlm

    from ._common import check_positive

    check_positive("--width", args.width)
    check_positive("--height", args.height)
    check_positive("--frames", args.frames)
    scene = load_scene_arg(args)
    view = load_views_arg(args.view, scene)[0]
    if args.vlm:
        vlm = args.vlm  # a path: watched and reloaded
        first = load_vlm(args.vlm)  # the model it records
    elif scene.source.startswith("cornell"):
        vlm = first = cornell_vlm(scene)
    else:
        raise VlmfitError("--vlm is required for scenes other than the Cornell box")
    model = resolve_vlm_model("view", args.model, first, args.vlm, "shadowed")
    if not args.screenshot:
        print(HELP)
    result = render.run_viewer(
        scene, vlm, view, width=args.width, height=args.height, model=model,
        grid_resolution=args.grid, grid_capacity=args.capacity, grid_range=args.range,
        mode=args.mode, wireframe=args.wireframe, exposure=args.exposure, keys=args.keys,
        screenshot=args.screenshot, frames=args.frames, progress=print,
        vlm_shadow_method=args.vlm_shadows, save_path=args.save)
    if result.screenshot:
        w, h = result.size
        print(f"saved {result.screenshot} ({w}x{h}, {result.frames} frames, "
              f"{result.frame_ms:.1f} ms/frame)")
    if result.saved:
        print(f"saved the edited VLM to {result.saved}")
    return 0
