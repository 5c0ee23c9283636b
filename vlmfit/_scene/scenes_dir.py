"""Where the test scenes live: one folder, named by `VLMFIT_SCENES`.

The project reads its real test scenes (Sponza, Sibenik, Conference, the Mitsuba and
McGuire Cornell boxes, the Stanford bunny) in place and never copies them. By default
they are the `shared/scenes` folder beside the checkout (`<checkout>/../shared/scenes`);
set `VLMFIT_SCENES=/path/to/scenes` to read them from elsewhere. Tests that need a scene
which is not there skip with its path; scripts stop with a one-line error.
"""

from __future__ import annotations

import os

from vlmfit._errors import VlmfitError

ENV = "VLMFIT_SCENES"


def scenes_dir() -> str:
    """The scenes folder: `$VLMFIT_SCENES`, else `<checkout>/../shared/scenes`."""
    env = os.environ.get(ENV)
    if env:
        return os.path.abspath(os.path.expanduser(env))
    checkout = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return os.path.abspath(os.path.join(checkout, "..", "shared", "scenes"))


def scene_path(*parts: str, must_exist: bool = False) -> str:
    """Path of a file or folder inside :func:`scenes_dir`, e.g.
    `scene_path("sponza-dabrovic", "sponza.obj")`.

    With `must_exist`, a missing path raises a one-line :class:`VlmfitError` that names
    it and the variable that moves the folder.
    """
    path = os.path.join(scenes_dir(), *parts)
    if must_exist and not os.path.exists(path):
        raise VlmfitError(f"scene not found: {path} (set {ENV} to the folder that holds "
                          f"the test scenes)")
    return path
