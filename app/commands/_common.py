"""Helpers shared by the subcommands: scene and view arguments, output folders."""

from __future__ import annotations

import os


def add_scene_argument(p, default="cornell"):
    p.add_argument("--scene", default=default,
                   help="'cornell' (embedded), 'cornell-empty', or an OBJ/PLY/glTF path "
                        f"(default: {default})")
    p.add_argument("--scale", type=float, default=1.0,
                   help="scale applied to a scene file's positions (e.g. 0.003 for conference)")


def load_scene_arg(args, width=256, height=256):
    from vlmfit import load_scene

    if args.scene in ("cornell", "cornell-box", "cornell-empty"):
        return load_scene(args.scene, width=width, height=height)
    return load_scene(args.scene, scale=args.scale, width=width, height=height)


def load_views_arg(path, scene):
    """Views from a file, or the scene's default view when `path` is None."""
    from vlmfit import load_views, scene_view

    return [scene_view(scene)] if path is None else load_views(path)


def ensure_dir(path):
    os.makedirs(path, exist_ok=True)
    return path


def check_positive(name, value):
    from vlmfit import VlmfitError

    if value is None or value < 1:
        raise VlmfitError(f"{name} must be at least 1, got {value}")
    return value


def add_vlm_shadows_argument(p):
    """`--vlm-shadows auto|exact|hemicube`: how the GL renderer shadows VLM light."""
    p.add_argument("--vlm-shadows", default="auto", choices=("auto", "exact", "hemicube"),
                   help="GL, shadowed model: indirect shadows from exact rays against the "
                        "scene's triangles ('exact'), hemicube depth maps ('hemicube', "
                        "faster on a software rasteriser) or 'auto' (the default: exact, "
                        "through a BVH of the scene)")


# optim.LARGE_SCENE_TRIANGLES and LARGE_SCENE_MODEL, written out so that `vlmfit --help`
# does not import optim (and JAX); tests/test_fit_scale.py checks that they agree
LARGE_SCENE_TRIANGLES = 10_000
LARGE_SCENE_MODEL = "large"
BY_SCENE = (f"'{LARGE_SCENE_MODEL}' for scenes of more than {LARGE_SCENE_TRIANGLES:,} "
            "triangles, else 'shadowed'")


def add_model_argument(p, default="shadowed", recorded: str | None = None,
                       by_scene: bool = False):
    """`--model seed|shadowed|real|large`: the VLM shading model (vlmfit.ShadingModel).
    With `recorded` (what the VLM is, e.g. "the --vlm file"), the option's value is
    `None` unless given: :func:`resolve_vlm_model` then takes the model that VLM records,
    else `default`. With `by_scene`, `None` unless given, for the pipeline's choice by the
    scene's size (:func:`optim.model_for_scene`)."""
    fallback = BY_SCENE if by_scene else default
    default_text = f"the model {recorded} records, else {fallback}" if recorded else fallback
    p.add_argument("--model", default=None if recorded or by_scene else default,
                   choices=("seed", "shadowed", "real", "large"),
                   help="VLM shading model: 'seed' = the thesis's (phase 1 at face "
                        "centroids, VLM light not occluded, a receiver ignores its own "
                        "object's faces), 'shadowed' = phase-1 quadrature (4 samples per "
                        "face) and indirect shadows, 'real' = for real scenes: indirect "
                        "shadows, phase-1 samples every 0.5 m of a face's longest edge, "
                        "and an object lights its own other parts (no id exclusion; "
                        "occlusion removes a surface's own faces), 'large' = 'real' with "
                        "occlusion samples every 1 m of a face, form-factor weighted, "
                        "rays stopping 0.5 m short (GL: exact rays only, not hemicubes) "
                        f"(default: {default_text})")


def add_distributed_argument(p):
    """`--distributed`: split the fit's receivers over all devices of all processes."""
    p.add_argument("--distributed", action="store_true",
                   help="split the fit over all devices, and over several hosts when "
                        "JAX_COORDINATOR_ADDRESS=host:port, JAX_NUM_PROCESSES and "
                        "JAX_PROCESS_ID are set; run the same command on every host; "
                        "process 0 writes the outputs. VLMFIT_DISTRIBUTED_TIMEOUT: seconds "
                        "before the others stop when a process dies (default 100)")


def start_distributed(args) -> bool:
    """With `--distributed`, join the other processes (:func:`vlmfit.initialize_distributed`,
    when the environment names a coordinator) before any JAX work. Returns whether the fit
    is to be split over the devices."""
    if not getattr(args, "distributed", False):
        return False
    from vlmfit import initialize_distributed
    from vlmfit.internal import distributed_environment

    if distributed_environment() is not None:
        initialize_distributed()
    return True


def resolve_vlm_model(command: str, given, vlm, source: str | None, default):
    """The :class:`vlmfit.ShadingModel` a command shades `vlm` with, and one line saying
    which: `given` (`--model`; `None` when not given) wins, with a note when it differs
    from the model `vlm` records; else the recorded model; else `default` (a name or
    model). `source` names the VLM's file (`None`: a VLM the command made itself)."""
    from vlmfit import shading_model

    recorded = getattr(vlm, "model", None)
    what = source or "the VLM"
    if given is not None:
        model = shading_model(given)
        if recorded is not None and recorded != model:
            print(f"{command}: --model {model.name} differs from the model {what} was "
                  f"fitted under ({recorded.name}); shading with {model.name}")
        else:
            print(f"{command}: shading model {model.name} (--model)")
        return model
    if recorded is not None:
        print(f"{command}: shading model {recorded.name} (recorded in {what})")
        return recorded
    model = shading_model(default)
    if source:
        print(f"{command}: {source} records no shading model; using the default "
              f"{model.name}")
    else:
        print(f"{command}: shading model {model.name} (the default)")
    return model
