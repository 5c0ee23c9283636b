"""Write the training and held-out views files of Sibenik and Conference.

The cameras and point lights of :data:`experiments.scenes.SCENES` (chosen
before the footprint rule): views 1-4 train (camera and light each), view 0's camera and
light are held out, as `experiments/views/sponza_{train,heldout}.json` are for Sponza.
128 x 72 pixels, 60 degrees, the scene file's own light intensity; Conference in the
loader's scaled metres (scale 0.003).

    python -m experiments.make_scene_views [--out experiments/views]
"""

from __future__ import annotations

import argparse
import os

from .scenes import SCENES, VIEWS_DIR, make_views

TRAIN, HELDOUT = (1, 2, 3, 4), (0,)


def scene_views(key, width: int = 128, height: int = 72):
    """`(train, heldout)` lists of :class:`vlmfit.View` of scene `key` of `SCENES`."""
    entry = SCENES[key]
    scene = entry.load()
    return tuple(make_views(scene, [entry.cameras[k] for k in ks], width, height)
                 for ks in (TRAIN, HELDOUT))


def main(argv=None):
    import vlmfit

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=["sibenik", "conference"])
    p.add_argument("--out", default=VIEWS_DIR)
    a = p.parse_args(argv)
    for key in a.scenes:
        train, held = scene_views(key)
        for name, views in (("train", train), ("heldout", held)):
            path = os.path.join(a.out, f"{key}_{name}.json")
            vlmfit.save_views(views, path)
            print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
