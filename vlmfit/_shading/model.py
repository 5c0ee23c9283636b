"""Which VLM shading model to evaluate: the seed's, or the shadowed extension.

The seed's model (seed 3.3) evaluates phase 1 at each face's centroid and lets VLM light
pass through all geometry. That is what the thesis renders in real time, but with a
point light close to a surface (the Cornell box's light hangs 4.9 cm below the
ceiling) the lit surface has a hot spot whose light the blocks shadow: on the Cornell
floor those indirect shadows carry most of the error of even a dense VLM. The
*shadowed* model adds two things, both fixed inputs outside the gradient:

- `quadrature = m`: phase 1 averages the shadowed irradiance over `m^2` lattice
  samples of each face (:mod:`vlmfit._visibility.face_samples`) instead of the centroid;
- `indirect_shadows`: each form factor `F_v(x)` is multiplied by the fraction of face
  `v`'s samples (their real surface points) that receiver `x` sees
  (:func:`vlmfit.vlm_occlusion`, shadow maps in the GL renderer).

Two options for real scenes, whose faces span metres (Sponza's largest is 144 m^2) and
whose objects are concave (one object holds walls, floors and arches that light each
other):

- `phase1_spacing = h` (metres): phase-1 samples grow with the face, a lattice of order
  `ceil(longest edge / h)` (at least `quadrature`, at most `MAX_PHASE1_ORDER`) per face;
- `exclusion`: `"id"` (the seed's: a receiver ignores VLM faces of its own object) or
  `"visibility"` (no id test: a surface's own VLM part lies behind it, so the horizon
  clipping of the form factor and the indirect shadows remove it, and an object still
  lights its own other parts).

Two options for the indirect shadows of large faces (a 2,000-face VLM of a level has
faces up to 18 m long), where one ray per receiver-face pair says "all" or "nothing" of a
face that a wall hides in part:

- `occlusion_spacing = h` (metres): occlusion samples grow with the face, a lattice of
  order `ceil(longest edge / h)` (at least `quadrature`, at most `MAX_OCCLUSION_ORDER`)
  per face, so a pair casts up to `MAX_OCCLUSION_ORDER^2` rays;
- `occlusion_weighting`: `"uniform"` (the visible fraction of the face's samples) or
  `"form_factor"` (each sample weighted by its point-to-point form-factor kernel
  `cos_r cos_e / r^2` from the receiver, so the part of the face near the receiver and
  above its horizon counts most, as it does in the form factor it multiplies);
- `occlusion_slack` (metres): each occlusion ray stops that far short of its sample, so
  the real geometry that a simplified face cuts through or floats in front of (a
  decimated column's chord lies inside the column) does not shadow the face.

Two options make them affordable on every pixel:

- `occlusion_keep = k` in `(0, 1]`: each receiver's pairs of largest unoccluded form
  factor, until they sum to `k` of its total, get the estimator above; its other pairs
  one ray each to the face's centroid, and pairs of form factor 0 none
  (:mod:`vlmfit._visibility.occlusion_pairs`);
- `occlusion_coarse = c`: a pair of at least `2c` samples casts every `c`-th first, and
  the others only where those disagree (most pairs see all of a face or none of it).

They are fixed inputs of a fit like the other shadow rays. The GL renderer has all of
them on its exact rays (:mod:`render._large_occlusion`); its hemicube shadows refuse a
model that sets them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._visibility.face_samples import face_orders

EXCLUSIONS = ("id", "visibility")
MAX_PHASE1_ORDER = 32  # at most 1,024 phase-1 samples per face
MAX_OCCLUSION_ORDER = 8  # at most 64 occlusion rays per receiver-face pair
WEIGHTINGS = ("uniform", "form_factor")


@dataclasses.dataclass(frozen=True)
class ShadingModel:
    """`quadrature`: phase-1 lattice order (1..8, `m^2` samples per face; 1 = centroid),
    and the occlusion samples per face; `indirect_shadows`: occlude VLM light by the
    scene (receiver to face samples); `phase1_spacing`: `None` or metres between phase-1
    samples (the order then grows with the face); `exclusion`: `"id"` or
    `"visibility"`; `occlusion_spacing`: `None` or metres between occlusion samples;
    `occlusion_weighting`: `"uniform"` or `"form_factor"`; `occlusion_slack`: metres >= 0;
    `occlusion_keep`: `None` or the fraction in `(0, 1]` of each receiver's form-factor
    sum whose pairs get the full occlusion estimate; `occlusion_coarse`: `None` or every
    how many samples a large pair casts first (see the module docstring)."""

    quadrature: int = 1
    indirect_shadows: bool = False
    phase1_spacing: float | None = None
    exclusion: str = "id"
    occlusion_spacing: float | None = None
    occlusion_weighting: str = "uniform"
    occlusion_slack: float = 0.0
    occlusion_keep: float | None = None
    occlusion_coarse: int | None = None

    def __post_init__(self):
        q = self.quadrature
        if not isinstance(q, int) or isinstance(q, bool) or not 1 <= q <= 8:
            raise VlmfitError(f"shading model: quadrature must be an integer in 1..8, got {q!r}")
        for what in ("phase1_spacing", "occlusion_spacing"):
            h = getattr(self, what)
            if h is not None and not (isinstance(h, (int, float)) and not isinstance(h, bool)
                                      and math.isfinite(h) and h > 0):
                raise VlmfitError(f"shading model: {what} must be None or a positive "
                                  f"number of metres, got {h!r}")
        sl = self.occlusion_slack
        if not (isinstance(sl, (int, float)) and not isinstance(sl, bool) and math.isfinite(sl)
                and sl >= 0):
            raise VlmfitError(f"shading model: occlusion_slack must be a number of metres "
                              f">= 0, got {sl!r}")
        k = self.occlusion_keep
        if k is not None and not (isinstance(k, (int, float)) and not isinstance(k, bool)
                                  and math.isfinite(k) and 0 < k <= 1):
            raise VlmfitError(f"shading model: occlusion_keep must be None or a fraction "
                              f"in (0, 1], got {k!r}")
        c = self.occlusion_coarse
        if c is not None and not (isinstance(c, int) and not isinstance(c, bool) and c >= 2):
            raise VlmfitError(f"shading model: occlusion_coarse must be None or an integer "
                              f">= 2, got {c!r}")
        if self.occlusion_weighting not in WEIGHTINGS:
            raise VlmfitError(f"shading model: occlusion_weighting must be one of "
                              f"{', '.join(WEIGHTINGS)}, got {self.occlusion_weighting!r}")
        if self.exclusion not in EXCLUSIONS:
            raise VlmfitError(f"shading model: exclusion must be one of "
                              f"{', '.join(EXCLUSIONS)}, got {self.exclusion!r}")

    def phase1_orders(self, triangles):
        """`None` (every face uses `quadrature`) or `(T,)` int lattice orders of the
        faces `triangles (T, 3, 3)` under `phase1_spacing`."""
        if self.phase1_spacing is None:
            return None
        return face_orders(np.asarray(triangles), float(self.phase1_spacing),
                           self.quadrature, MAX_PHASE1_ORDER)

    def occlusion_orders(self, triangles):
        """`None` (every face uses `quadrature`) or `(T,)` int occlusion lattice orders of
        the faces `triangles (T, 3, 3)` under `occlusion_spacing`."""
        if self.occlusion_spacing is None:
            return None
        return face_orders(np.asarray(triangles), float(self.occlusion_spacing),
                           self.quadrature, MAX_OCCLUSION_ORDER)

    @property
    def large_face_occlusion(self) -> bool:
        """Whether the indirect shadows use a large-face option (`occlusion_spacing`,
        form-factor weighting, a slack, `occlusion_keep` or `occlusion_coarse`): the GL
        renderer has them on its exact rays only (its hemicubes refuse them)."""
        return self.indirect_shadows and (self.occlusion_spacing is not None
                                          or self.occlusion_weighting != "uniform"
                                          or self.occlusion_slack > 0
                                          or self.occlusion_keep is not None
                                          or self.occlusion_coarse is not None)

    def occlusion_kwargs(self, triangles) -> dict:
        """Keyword arguments of :func:`vlmfit.vlm_occlusion` / `vlm_occlusion_pairs` for
        this model's samples on `triangles (T, 3, 3)`."""
        return {"quadrature": self.quadrature, "orders": self.occlusion_orders(triangles),
                "weighting": self.occlusion_weighting, "slack": self.occlusion_slack,
                "keep": self.occlusion_keep, "coarse": self.occlusion_coarse}

    @property
    def name(self) -> str:
        if self == SEED_MODEL:
            return "seed"
        if self == SHADOWED_MODEL:
            return "shadowed"
        if self == REAL_SCENE_MODEL:
            return "real"
        if self == LARGE_FACE_MODEL:
            return "large"
        return (f"quadrature {self.quadrature}"
                + (", indirect shadows" if self.indirect_shadows else "")
                + (f", phase-1 spacing {self.phase1_spacing:g} m"
                   if self.phase1_spacing is not None else "")
                + (f", exclusion by {self.exclusion}" if self.exclusion != "id" else "")
                + (f", occlusion spacing {self.occlusion_spacing:g} m"
                   if self.occlusion_spacing is not None else "")
                + (f", {self.occlusion_weighting} occlusion weights"
                   if self.occlusion_weighting != "uniform" else "")
                + (f", occlusion slack {self.occlusion_slack:g} m"
                   if self.occlusion_slack > 0 else "")
                + (f", full occlusion for {self.occlusion_keep:g} of the form factor"
                   if self.occlusion_keep is not None else "")
                + (f", coarse occlusion pass every {self.occlusion_coarse} samples"
                   if self.occlusion_coarse is not None else ""))

    def to_dict(self) -> dict:
        """`{"name": ..., <every field>: value}`: JSON-ready (what VLM files record)."""
        return {"name": self.name, "quadrature": self.quadrature,
                "indirect_shadows": self.indirect_shadows,
                "phase1_spacing": self.phase1_spacing, "exclusion": self.exclusion,
                "occlusion_spacing": self.occlusion_spacing,
                "occlusion_weighting": self.occlusion_weighting,
                "occlusion_slack": self.occlusion_slack,
                "occlusion_keep": self.occlusion_keep,
                "occlusion_coarse": self.occlusion_coarse}


    @classmethod
    def from_dict(cls, fields: dict, source: str = "shading model") -> ShadingModel:
        """The model of a :meth:`to_dict` dict (its `"name"` is informative: the fields
        decide). Unknown or missing fields, or bad values: :class:`VlmfitError` naming
        `source`."""
        if not isinstance(fields, dict):
            raise VlmfitError(f"{source}: the shading model must be a JSON object")
        known = {f.name for f in dataclasses.fields(cls)}
        given = set(fields) - {"name"}
        if given != known:
            extra, missing = sorted(given - known), sorted(known - given)
            raise VlmfitError(f"{source}: shading model fields "
                              + (f"unknown {extra}" if extra else "")
                              + ("; " if extra and missing else "")
                              + (f"missing {missing}" if missing else ""))
        try:
            return cls(**{k: fields[k] for k in known})
        except VlmfitError as exc:
            raise VlmfitError(f"{source}: {exc}") from None


SEED_MODEL = ShadingModel()
SHADOWED_MODEL = ShadingModel(quadrature=2, indirect_shadows=True)
# the model for real scenes: phase-1 samples by face size, self-exclusion by visibility
REAL_SCENE_MODEL = ShadingModel(quadrature=1, indirect_shadows=True, phase1_spacing=0.5,
                                exclusion="visibility")
# the real-scene model with the large-face occlusion (samples every 1 m of a face's
# longest edge, form-factor weights, rays stopping 0.5 m short), the full estimate for
# the pairs that carry 95 % of each receiver's form factor, a coarse pass of every 4th
# sample first (JAX, and GL on its exact rays)
LARGE_FACE_MODEL = dataclasses.replace(REAL_SCENE_MODEL, occlusion_spacing=1.0,
                                       occlusion_weighting="form_factor",
                                       occlusion_slack=0.5, occlusion_keep=0.95,
                                       occlusion_coarse=4)
MODELS = {"seed": SEED_MODEL, "shadowed": SHADOWED_MODEL, "real": REAL_SCENE_MODEL,
          "large": LARGE_FACE_MODEL}


def no_shared_id(vlm_ids) -> int:
    """A receiver id that no VLM face has (below the merged faces' -1): what exclusion by
    visibility gives every receiver so that the id test removes nothing."""
    return min(int(np.min(np.asarray(vlm_ids), initial=0)), -1) - 1


def model_of(vlm, model=None, default=None) -> ShadingModel:
    """The model to shade `vlm` with: `model` (a :class:`ShadingModel` or a name) when
    given, else the model `vlm` records (`VLM.model`, read from its file), else
    `default` (`None`: the seed's)."""
    if model is not None:
        return shading_model(model)
    recorded = getattr(vlm, "model", None)
    return shading_model(default if recorded is None else recorded)


def shading_model(name_or_model) -> ShadingModel:
    """A :class:`ShadingModel` from itself, `None` (the seed's) or a name in `MODELS`
    (`"seed"`, `"shadowed"`, `"real"`, `"large"`)."""
    if name_or_model is None:
        return SEED_MODEL
    if isinstance(name_or_model, ShadingModel):
        return name_or_model
    try:
        return MODELS[str(name_or_model)]
    except KeyError:
        raise VlmfitError(f"unknown shading model {name_or_model!r}; choose one of "
                          f"{', '.join(MODELS)}") from None
