"""The small fitting setup several test modules share: the Cornell box at 16 x 16 px, a
start VLM copied from its five walls 1 cm behind them, and two of the demo's training
views (cameras 0 and 1 with different lights)."""

from __future__ import annotations

SIZE = 16
WALLS = ("floor", "ceiling", "back_wall", "red_wall", "green_wall")


def walls_setup(size: int = SIZE):
    """`(scene, start, views)`: the scene, the walls VLM and two training views."""
    import numpy as np

    import optim
    import vlmfit

    scene = vlmfit.load_scene("cornell", width=size, height=size)
    mask = np.isin(np.array(scene.names)[scene.ids], WALLS)
    start = vlmfit.vlm_from_scene(scene, 0, offset=0.01, mask=mask)
    train, _ = optim.cornell_views(size)
    return scene, start, [train[0], train[4]]
