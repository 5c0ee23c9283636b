"""The fit recipe for large scenes: what `vlmfit generate` and :func:`optim.generate`
change from the Cornell recipe on a scene of more than :data:`LARGE_FIT_TRIANGLES`
triangles.

On such a scene a 2,000-face VLM has 6,000 colours and the data term is normalised to
the training views' relative L2 (about 0.2 after the colour stage), so the Cornell
ridge of 0.01 per face and channel weighs `0.01 x 6,000` against it: the colours stay
pinned to the ridge's anchor (the least-squares multiple of the albedo,
`Priors(ridge_gain=True)`) and the fit cannot move them where the references ask.
:data:`LARGE_SCENE_RIDGE` is a weaker ridge, chosen on the training views with one held
out as validation (`python -m experiments.fit_generalise --validate`).
"""

from __future__ import annotations

import dataclasses

from ._priors import Priors

# the threshold of vlmfit.commands.generate.LARGE_SCENE_TRIANGLES (the real-scene model)
LARGE_FIT_TRIANGLES = 10_000
# the colour ridge's weight per face and channel on large scenes
LARGE_SCENE_RIDGE = 1e-4


def is_large_scene(num_triangles: int) -> bool:
    """Whether a scene of `num_triangles` gets the large-scene fit recipe."""
    return int(num_triangles) > LARGE_FIT_TRIANGLES


def large_scene_priors(priors: Priors | None, num_triangles: int) -> Priors:
    """On a scene of more than :data:`LARGE_FIT_TRIANGLES` triangles, `priors` with the
    colour ridge at :data:`LARGE_SCENE_RIDGE` (`None`: the large-scene default of
    `vlmfit generate`, the ridge pulling towards the least-squares multiple of the
    albedo, `Priors(ridge_gain=True)`); on a smaller scene `priors` unchanged (`None`:
    :class:`Priors`)."""
    if not is_large_scene(num_triangles):
        return Priors() if priors is None else priors
    priors = Priors(ridge_gain=True) if priors is None else priors
    return dataclasses.replace(priors, ridge=LARGE_SCENE_RIDGE)
