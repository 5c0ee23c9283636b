"""The budget search behind `vlmfit generate --tolerance E`.

:func:`search_budget` finds the smallest face budget whose fitted VLM has a worst
held-out relative L2 `<= tolerance`, among log-spaced candidates
(:func:`search_budgets`: finer spacing for scenes with many visible faces). It walks
every `stride`-th candidate upwards until one meets the tolerance (the bracket), then
bisects the candidates inside the bracket on the log scale (their index).

Work shared by every budget is done once: the references (training targets and
held-out images), the views' check and the set of faces the views see or light
(:func:`optim.visible_faces`). The start VLM of a budget
is built exactly as :func:`optim.generate_vlm` builds it (same steps, same result).
"""

from __future__ import annotations

import math
import time

import numpy as np

from vlmfit import VLM, VlmfitError

from ._evaluate import DEFAULT_MODEL, evaluate_vlm
from ._fit import fit
from ._generate import (
    DEFAULT_VARIATION,
    GenerateResult,
    check_views,
    default_problem,
    render_references,
    start_from_faces,
    visible_faces,
)

LARGE_SCENE_FACES = 20_000  # visible faces from which the candidates are twice as fine


def search_budgets(max_budget: int, min_budget: int = 8, per_octave: int = 2) -> list:
    """Ascending distinct whole budgets `round(min_budget * 2 ** (k / per_octave))` up to
    and including `max_budget`."""
    if max_budget < 1:
        raise VlmfitError(f"budget must be at least 1, got {max_budget}")
    lo = min(int(min_budget), int(max_budget))
    n = int(math.floor(per_octave * math.log2(max_budget / lo) + 1e-9))
    out = sorted({int(round(lo * 2 ** (k / per_octave))) for k in range(n + 1)}
                 | {int(max_budget)})
    return [b for b in out if b <= max_budget]


class StartBuilder:
    """:func:`optim.generate_vlm` for many budgets of one scene and set of views, with
    the views' check and visible faces computed once."""

    def __init__(self, scene, views, offset: float = 0.01, energy_power: float = 0.0,
                 variation: float = DEFAULT_VARIATION):
        check_views(scene, views)
        keep = visible_faces(scene, views)
        if not keep.any():
            raise VlmfitError("no scene face is seen by a training camera or lit by a light")
        self.scene = scene
        self.tri = scene.triangles[keep].astype(np.float64)
        self.ids = scene.ids[keep]
        self.alb = scene.albedo[keep]
        self.lights = tuple(light for v in views for light in v.lights)
        self.offset, self.energy_power, self.variation = offset, energy_power, variation

    @property
    def num_visible(self) -> int:
        return len(self.tri)

    def __call__(self, budget: int) -> VLM:
        return start_from_faces(self.scene, self.tri, self.ids, self.alb, self.lights,
                                budget, self.offset, self.energy_power, self.variation)


def search_budget(scene, train_views, heldout_views, tolerance: float, budgets=None,
                  max_budget: int = 512, targets=None, heldout_refs=None, spp: int = 256,
                  callback=None, stride: int | None = None, solver: str = "bfgs",
                  max_steps: int = 100, positions: str = "free", pixels_per_view: int = 256,
                  priors=None, colors_linear: bool = True, offset: float = 0.01,
                  energy_power: float = 0.0, seed: int = 0, model=DEFAULT_MODEL,
                  **fit_kwargs):
    """Smallest budget whose fitted VLM has worst held-out relative L2 `<= tolerance`.

    **Arguments:** the scene, training and held-out views; `budgets`: ascending
    candidates (default :func:`search_budgets` up to `max_budget`, 4 per octave when the
    views see more than `LARGE_SCENE_FACES` faces, else 2); `targets`, `heldout_refs`:
    the references (rendered once at `spp` if `None`); `callback(row)` after each
    budget; `stride`: candidates between the bracket's steps (default: one octave);
    the rest as :func:`optim.generate`.

    **Returns:** `(best GenerateResult or None, curve)`; `curve` lists, in the order
    tried, `{"budget", "faces", "heldout_rel_l2" (worst view), "start_rel_l2", "fit_s"}`.
    `best` is the smallest tried budget that met the tolerance (`None`: none did)."""
    if not heldout_views:
        raise VlmfitError("a tolerance needs held-out views")
    if targets is None:
        targets, _ = render_references(scene, train_views, spp=spp, seed=seed)
    if heldout_refs is None:
        heldout_refs, _ = render_references(scene, heldout_views, spp=spp, seed=seed + 1000)
    build = StartBuilder(scene, train_views, offset, energy_power)
    per_octave = 4 if build.num_visible > LARGE_SCENE_FACES else 2
    if budgets is None:
        budgets = search_budgets(max_budget, per_octave=per_octave)
    budgets = sorted({int(b) for b in budgets})
    if not budgets or budgets[0] < 1:
        raise VlmfitError(f"budgets must be whole numbers >= 1, got {budgets}")
    if stride is None:  # about one octave of the candidates
        octaves = math.log2(budgets[-1] / budgets[0])
        stride = max(1, round((len(budgets) - 1) / octaves)) if octaves > 0 else 1
    results, curve = {}, []

    def run(i):
        b = budgets[i]
        t0 = time.perf_counter()
        start = build(b)
        prob = default_problem(scene, start, train_views, targets, positions,
                               pixels_per_view, priors, seed=seed, model=model)
        res = fit(prob, solver=solver, max_steps=max_steps, colors_linear=colors_linear,
                  **fit_kwargs)
        fit_s = time.perf_counter() - t0
        hs, _ = evaluate_vlm(scene, start, heldout_views, heldout_refs, model=model)
        hf, _ = evaluate_vlm(scene, res.vlm, heldout_views, heldout_refs, model=model)
        results[i] = GenerateResult(start, res.vlm, res, hs, hf, {"fit_s": fit_s})
        row = {"budget": b, "faces": res.vlm.num_faces,
               "heldout_rel_l2": max(x["rel_l2"] for x in hf),
               "start_rel_l2": max(x["rel_l2"] for x in hs), "fit_s": fit_s}
        curve.append(row)
        if callback is not None:
            callback(row)
        return row["heldout_rel_l2"] <= tolerance

    # the bracket: every stride-th candidate upwards (and the last one)
    steps = list(range(0, len(budgets), stride))
    if steps[-1] != len(budgets) - 1:
        steps.append(len(budgets) - 1)
    lo, hi = -1, None  # lo: largest index known to fail; hi: smallest known to pass
    for i in steps:
        if run(i):
            hi = i
            break
        lo = i
    if hi is None:
        return None, curve
    while hi - lo > 1:  # bisection on the candidates' index: the log scale
        mid = (lo + hi) // 2
        if run(mid):
            hi = mid
        else:
            lo = mid
    return results[hi], curve
