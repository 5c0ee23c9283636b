"""The scenes the experiments run on, and the folder of their view files: one table.

A scene is a file in the test scenes' folder (:func:`vlmfit.scene_path`, `VLMFIT_SCENES`)
loaded at a scale to metres, with five cameras, each with a point light (`cameras`:
`(eye, target, light position)`), chosen by looking at renders of the scene: view 0 is
held out, views 1 and 2 are where the real-scene studies chose their spacings.
`VIEWS_DIR` holds each scene's `KEY_train.json` and `KEY_heldout.json` (Sibenik's and
Conference's written from `cameras` by `python -m experiments.make_scene_views`).
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

VIEWS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "views")


@dataclasses.dataclass(frozen=True)
class SceneFile:
    """One scene of :data:`SCENES`: `key`, its `folder` and `file` in the scenes folder,
    the `scale` to metres and its `cameras`."""

    key: str
    folder: str
    file: str
    scale: float
    cameras: tuple

    @property
    def parts(self) -> tuple:
        """`(folder, file)`, the arguments of :func:`vlmfit.scene_path`."""
        return (self.folder, self.file)

    def path(self, must_exist: bool = False) -> str:
        """The scene file's path (:func:`vlmfit.scene_path`)."""
        import vlmfit

        return vlmfit.scene_path(self.folder, self.file, must_exist=must_exist)

    def load(self, must_exist: bool = False):
        """The scene at its scale (:func:`vlmfit.load_scene`)."""
        import vlmfit

        return vlmfit.load_scene(self.path(must_exist), scale=self.scale)

    def views_file(self, which: str) -> str:
        """`VIEWS_DIR/KEY_{which}.json`, `which` = `"train"` or `"heldout"`."""
        return os.path.join(VIEWS_DIR, f"{self.key}_{which}.json")

    @property
    def train_file(self) -> str:
        return self.views_file("train")

    @property
    def heldout_file(self) -> str:
        return self.views_file("heldout")

    def load_views(self, which: str) -> list:
        """The :class:`vlmfit.View` list of :meth:`views_file`."""
        import vlmfit

        return vlmfit.load_views(self.views_file(which))


SCENES = {s.key: s for s in (
    SceneFile("sponza", "sponza-dabrovic", "sponza.obj", 1.0, (
        ((11.0, 2.0, -0.5), (-6.0, 4.5, 0.5), (0.0, 8.0, 0.0)),
        ((-11.0, 2.5, 0.5), (6.0, 5.0, -0.5), (3.0, 8.0, -2.0)),
        ((2.0, 1.5, 2.5), (-4.0, 8.0, -3.0), (-6.0, 5.0, 1.0)),
        ((-8.0, 1.8, 3.5), (8.0, 3.0, -3.0), (-2.0, 3.0, 4.0)),
        ((6.0, 7.0, -4.0), (-6.0, 3.0, 4.0), (5.0, 2.0, 3.0)))),
    SceneFile("sibenik", "sibenik", "sibenik.obj", 1.0, (
        ((-16.0, -11.0, 0.0), (10.0, -9.0, 0.0), (0.0, -6.0, 0.0)),
        ((14.0, -12.0, 1.0), (-10.0, -6.0, -1.0), (-8.0, -8.0, 2.0)),
        ((0.0, -13.0, 5.0), (-5.0, -5.0, -6.0), (6.0, -4.0, -2.0)),
        ((8.0, -10.0, -4.0), (-12.0, -7.0, 4.0), (-4.0, -10.0, 3.0)),
        ((-6.0, -12.0, 5.0), (12.0, -5.0, -3.0), (10.0, -9.0, -4.0)))),
    SceneFile("conference", "conference", "conference.obj", 0.003, (
        ((4.6, 1.5, 1.6), (-2.0, 0.6, -2.0), (1.0, 1.7, -0.5)),
        ((-2.6, 1.6, -2.7), (3.0, 0.5, 1.0), (2.5, 1.6, 0.5)),
        ((3.0, 1.4, -2.5), (-1.5, 0.5, 1.0), (0.0, 1.6, 0.5)),
        ((-2.5, 1.2, 1.5), (4.0, 0.6, -2.5), (-1.0, 1.7, -2.0)),
        ((4.5, 1.7, -2.8), (-2.0, 0.4, 1.5), (3.5, 1.5, 1.2)))),
)}


def make_views(scene, cameras, width: int, height: int) -> list:
    """A :class:`vlmfit.View` per `(eye, target, light position)` of `cameras` (60 degrees,
    Y up, `width x height`), its point light at the scene file's first light's
    intensity."""
    import vlmfit

    inten = np.asarray(scene.lights[0].intensity, np.float32)
    return [vlmfit.View(vlmfit.Camera(e, t, (0.0, 1.0, 0.0), math.radians(60.0), width, height),
                        (vlmfit.PointLight(lp, inten),)) for e, t, lp in cameras]


def bench_camera(width: int, height: int):
    """The benchmarks' camera: inside Sponza's atrium, looking along it."""
    import vlmfit

    return vlmfit.Camera((-11.0, 2.5, 0.5), (6.0, 5.0, -0.5), (0.0, 1.0, 0.0),
                         math.radians(60.0), width, height)


def large_views(scene_key, scene, width, height):
    """`(train views, held-out view, description)` of the report's large scene
    (`"sponza"`, or `"cornell"`, the smoke size's stand-in)."""
    import vlmfit

    if scene_key == "cornell":
        cam = scene.camera
        held = vlmfit.Camera((0.42, 0.22, -0.72), (0.26, 0.28, 0.28), (0.0, 1.0, 0.0),
                             math.radians(39.3077), width, height)
        train_cam = vlmfit.Camera(cam.eye, cam.target, cam.up, cam.fov_y, width, height)
        light = vlmfit.PointLight((0.20, 0.47, 0.36), (0.5, 0.5, 0.5))
        return ([vlmfit.View(train_cam, scene.lights)], vlmfit.View(held, (light,)),
                "Cornell box (the smoke size's stand-in for a large scene)")
    inten = np.asarray(scene.lights[0].intensity, np.float32)
    train = [vlmfit.View(bench_camera(width, height), scene.lights),
             vlmfit.View(vlmfit.Camera((2.0, 1.5, 2.5), (-4.0, 8.0, -3.0), (0.0, 1.0, 0.0),
                                       math.radians(60.0), width, height),
                         (vlmfit.PointLight((3.0, 8.0, -2.0), inten),))]
    held = vlmfit.View(vlmfit.Camera((11.0, 2.0, -0.5), (-6.0, 4.5, 0.5), (0.0, 1.0, 0.0),
                                     math.radians(60.0), width, height),
                       (vlmfit.PointLight((0.0, 8.0, 0.0), inten),))
    return train, held, ("Sponza (Dabrovic, 66,450 triangles); held-out camera from the "
                         "east end of the atrium, point light at (0, 8, 0) m")
