"""The report's Cornell-box workload: held-out and training views, their path-traced
references (the project's :func:`vlmfit.render_reference`), the VLM family
(scene faces subdivided: 34, 136, 544, 2,176 ... triangles, and the hand-made 60-face
VLM), and the error / frame-time measurements every section shares.

Held-out views use a camera and light positions that no training view uses.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from optim import relative_l2

from ._common import NotRun, Timing, missing_dependency, time_call

# Light positions inside the box (metres). Training and held-out sets are disjoint.
TRAIN_LIGHTS = ((0.278, 0.50, 0.2795), (0.15, 0.45, 0.15), (0.42, 0.40, 0.40))
HELDOUT_LIGHTS = ((0.20, 0.47, 0.36), (0.38, 0.44, 0.18))
INTENSITY = (0.5, 0.5, 0.5)
TRAIN_EYES = (((0.278, 0.273, -0.8), (0.278, 0.273, 0.0)),
              ((0.10, 0.35, -0.70), (0.30, 0.25, 0.28)))
HELDOUT_EYES = (((0.42, 0.22, -0.72), (0.26, 0.28, 0.28)),
                ((0.20, 0.40, -0.75), (0.30, 0.20, 0.30)))


def make_views(eyes, lights, width, height, count):
    """`count` views pairing cameras and single point lights round-robin."""
    import vlmfit

    views = []
    for k in range(count):
        eye, target = eyes[k % len(eyes)]
        cam = vlmfit.Camera(eye, target, (0.0, 1.0, 0.0), np.radians(39.3077), width, height)
        light = vlmfit.PointLight(lights[k % len(lights)], INTENSITY)
        views.append(vlmfit.View(cam, (light,)))
    return views


@dataclasses.dataclass
class Reference:
    view: object
    indirect: np.ndarray  # (H, W, 3)
    gbuffer: object
    noise: float  # relative L2 of the reference's own standard error
    seconds: float


# which of optim.cornell_views' 9 training (3 cameras x 3 lights) and 3 held-out views
# each report size uses: a spread of cameras and lights; the fully held-out view first
TRAIN_PICK = {1: (0,), 2: (0, 4), 3: (0, 4, 8), 9: tuple(range(9))}
# held-out: 0 = a held-out camera with a training light, 1 = a training camera with the
# held-out light, 2 = both held out
HELDOUT_PICK = {1: (2,), 2: (2, 1), 3: (0, 1, 2)}


def views_for(width, train, heldout):
    """`(train, heldout, source)`: the fitting contributor's default Cornell views
    (`optim.cornell_views`) when optim is importable, else the report's own."""
    try:
        from optim import cornell_views
    except ImportError:
        return (make_views(TRAIN_EYES, TRAIN_LIGHTS, width, width, train),
                make_views(HELDOUT_EYES, HELDOUT_LIGHTS, width, width, heldout),
                "experiments.report._cornell")
    tr, ho = cornell_views(width)
    tp = TRAIN_PICK.get(train, tuple(range(min(train, len(tr)))))
    hp = HELDOUT_PICK.get(heldout, tuple(range(min(heldout, len(ho)))))
    return [tr[i] for i in tp], [ho[i] for i in hp], "optim.cornell_views"


class Cornell:
    """Scene, views and references, computed once per report run and shared."""

    def __init__(self, width=48, height=48, spp=256, heldout=2, train=3, seed=7,
                 heldout_spp=None):
        import vlmfit

        self.scene = vlmfit.load_scene("cornell", width=width, height=height)
        self.width, self.height, self.spp, self.seed = width, height, spp, seed
        self.heldout_spp = spp if heldout_spp is None else int(heldout_spp)
        self.train_views, self.heldout_views, self.views_source = views_for(
            width, train, heldout)
        self._refs = {}
        # the shading model of the fitting pipeline (optim.DEFAULT_MODEL: shadowed);
        # section 1 also charts the seed's model
        self.model = report_model()

    def reference(self, view, key) -> Reference:
        from vlmfit import render_reference

        if key not in self._refs:
            offset = (100 if key[0] == "train" else 0) + int(key[1])
            spp = self.heldout_spp if key[0] == "heldout" else self.spp
            r = render_reference(self.scene, view.camera, view.lights, spp=spp,
                                 seed=self.seed * 1000 + offset)
            noise = float(np.linalg.norm(np.nan_to_num(r.stderr)) /
                          max(np.linalg.norm(r.indirect), 1e-30))
            self._refs[key] = Reference(view, r.indirect, r.gbuffer, noise, r.seconds)
        return self._refs[key]

    def heldout_refs(self):
        return [self.reference(v, ("heldout", k)) for k, v in enumerate(self.heldout_views)]

    def train_refs(self):
        return [self.reference(v, ("train", k)) for k, v in enumerate(self.train_views)]

    # -- VLMs -------------------------------------------------------------------------
    def unfitted_vlm(self, size_label):
        """`"hand60"`: the hand-made 60-face VLM; `"genN"`: optim's generated start VLM
        of budget N for the training views (simplification / refinement only, albedo
        colours); an int `k`: the scene's faces subdivided `k` times (34 * 4**k faces),
        colours = albedo, 1 cm behind."""
        import vlmfit

        if size_label == "hand60":
            return vlmfit.cornell_vlm(self.scene)
        if isinstance(size_label, str) and size_label.startswith("gen"):
            from optim import generate_vlm

            return generate_vlm(self.scene, self.train_views, int(size_label[3:]))
        return vlmfit.vlm_from_scene(self.scene, subdivisions=int(size_label))

    # -- measurements -------------------------------------------------------------------
    def heldout_error(self, vlm, grid=None, model=None):
        """Relative L2 of the VLM's indirect image (JAX renderer with `model`, default
        the report's, on the reference's own G-buffer samples) against the path-traced
        reference, over all held-out views together; also per view."""
        model = self.model if model is None else model
        num = den = 0.0
        per = []
        images = []
        for ref in self.heldout_refs():
            img = render_indirect(self.scene, vlm, ref.view, ref.gbuffer, grid, model)
            d = np.asarray(img, np.float64) - ref.indirect
            num += float(np.sum(d * d))
            den += float(np.sum(np.asarray(ref.indirect, np.float64) ** 2))
            per.append(relative_l2(img, ref.indirect))
            images.append(img)
        return float(np.sqrt(num / den)), per, images

    def reference_noise(self):
        refs = self.heldout_refs()
        return float(np.sqrt(np.mean([r.noise ** 2 for r in refs])))


def report_model():
    """The fitting pipeline's shading model (optim.DEFAULT_MODEL), else the seed's."""
    import vlmfit

    try:
        from optim import DEFAULT_MODEL
    except ImportError:
        return vlmfit.SEED_MODEL
    return DEFAULT_MODEL


def render_indirect(scene, vlm, view, gbuffer, grid=None, model=None):
    import vlmfit

    res = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                             gbuffer=gbuffer, indirect_only=True,
                             model=report_model() if model is None else model)
    return np.asarray(res.indirect)


def jax_frame_time(scene, vlm, view, gbuffer, grid, repeats, model=None):
    """Median wall time of the VLM part of a JAX frame (phase 1 with shadow rays and
    phase 2 over the given G-buffer; with the shadowed model also the indirect-shadow
    rays), after one warm-up (compilation) call."""
    import vlmfit

    model = report_model() if model is None else model

    def once():
        r = vlmfit.render_view(scene, vlm, view.camera, view.lights, grid=grid,
                               gbuffer=gbuffer, indirect_only=True, model=model)
        return np.asarray(r.indirect)

    timing, _ = time_call(once, repeats, warmup=1)
    return timing


class GLTimer:
    """The GL renderer (render.Renderer) kept open for a run; `NotRun` when it or an
    OpenGL 4.3 context is unavailable."""

    def __init__(self, scene, camera):
        try:
            from render import Renderer
        except ImportError as exc:
            if missing_dependency(exc) is None:
                raise
            raise NotRun(f"GL renderer not importable ({exc})") from exc
        try:
            self.r = Renderer(scene, camera)
        except Exception as exc:  # noqa: BLE001 - VlmfitError or a driver error
            raise NotRun(f"GL renderer unavailable: {exc}") from exc

    def frame_time(self, vlm, view, grid, repeats, radiance=None, update_shadows=True,
                   model=None):
        """`(frame, lighting)` :class:`Timing` of an indirect-only frame (shadow maps
        re-rendered unless `update_shadows=None`: static lights, maps rendered once in
        the warm-up; G-buffer, phase 1 on the GPU unless `radiance` is given, lighting),
        with `ctx.finish()` after each pass (the renderer's `timings=True`); `lighting`
        is the phase-2 pass alone."""
        r = self.r
        if model is not None and hasattr(r, "set_model"):
            r.set_model(model)
        r.set_camera(view.camera)
        r.set_lights(view.lights)
        r.set_vlm(vlm, grid=grid, radiance=radiance)
        light = []

        def once():
            r.render(indirect_only=True, timings=True, update_shadows=update_shadows)
            r.ctx.finish()
            light.append(r.timings.get("lighting", float("nan")) / 1e3)

        timing, _ = time_call(once, repeats, warmup=2)
        return timing, Timing(tuple(light[2:]))

    @property
    def model(self):
        """The :class:`vlmfit.ShadingModel` the renderer shades with now (the one the
        last :meth:`frame_time` set)."""
        return self.r.model

    def indirect(self):
        return self.r.read("indirect")

    def close(self):
        self.r.release()
