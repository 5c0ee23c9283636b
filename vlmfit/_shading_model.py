"""Which VLM shading model to evaluate: the seed's, or the shadowed extension.

The seed's model (seed 3.3) evaluates phase 1 at each face's centroid and lets VLM light
pass through all geometry. That is what the thesis renders in real time, but with a
point light close to a surface (the Cornell box's light hangs 4.9 cm below the
ceiling) the lit surface has a hot spot whose light the blocks shadow: on the Cornell
floor those indirect shadows carry most of the error of even a dense VLM. The
*shadowed* model adds two things, both fixed inputs outside the gradient:

- `quadrature = m`: phase 1 averages the shadowed irradiance over `m^2` lattice
  samples of each face (:mod:`vlmfit._face_samples`) instead of the centroid;
- `indirect_shadows`: each form factor `F_v(x)` is multiplied by the fraction of face
  `v`'s samples (their real surface points) that receiver `x` sees
  (:func:`vlmfit.vlm_occlusion`, shadow maps in the GL renderer).
"""

from __future__ import annotations

import dataclasses

from ._errors import VlmfitError


@dataclasses.dataclass(frozen=True)
class ShadingModel:
    """`quadrature`: phase-1 lattice order (1..8, `m^2` samples per face; 1 = centroid);
    `indirect_shadows`: occlude VLM light by the scene (receiver to face samples)."""

    quadrature: int = 1
    indirect_shadows: bool = False

    def __post_init__(self):
        q = self.quadrature
        if not isinstance(q, int) or isinstance(q, bool) or not 1 <= q <= 8:
            raise VlmfitError(f"shading model: quadrature must be an integer in 1..8, got {q!r}")

    @property
    def name(self) -> str:
        if self == SEED_MODEL:
            return "seed"
        if self == SHADOWED_MODEL:
            return "shadowed"
        return f"quadrature {self.quadrature}" + (", indirect shadows"
                                                 if self.indirect_shadows else "")

    def to_dict(self) -> dict:
        return {"name": self.name, "quadrature": self.quadrature,
                "indirect_shadows": self.indirect_shadows}


SEED_MODEL = ShadingModel()
SHADOWED_MODEL = ShadingModel(quadrature=2, indirect_shadows=True)
MODELS = {"seed": SEED_MODEL, "shadowed": SHADOWED_MODEL}


def shading_model(name_or_model) -> ShadingModel:
    """A :class:`ShadingModel` from itself, `None` (the seed's) or a name in `MODELS`."""
    if name_or_model is None:
        return SEED_MODEL
    if isinstance(name_or_model, ShadingModel):
        return name_or_model
    try:
        return MODELS[str(name_or_model)]
    except KeyError:
        raise VlmfitError(f"unknown shading model {name_or_model!r}; choose one of "
                          f"{', '.join(MODELS)}") from None
