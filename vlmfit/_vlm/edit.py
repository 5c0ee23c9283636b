"""Per-object artist edits of a VLM: bounce gain and tint.

Colours enter the image linearly (phase 1 is `colors * E / pi`, phase 2 sums
`L_v F_v`), so scaling an object's face colours by `gain * tint` scales exactly its
share of the indirect light by the same factor per channel; nothing geometric (phase-1
irradiance, form factors, visibility) changes.

Objects are named by id (`"3"`, or the int `3`) or by name: `VLM.names`, else the
scene's names passed as `names` (`Scene.names`, indexed by id).
"""

from __future__ import annotations

import numpy as np

from vlmfit._errors import VlmfitError
from vlmfit._vlm.vlm import MERGED_ID, VLM


def object_ids(vlm: VLM, objects, names=None) -> tuple[int, ...]:
    """The object ids of `objects` (ids as ints or digit strings, or names), in order,
    without repeats.

    **Arguments:** `vlm`, the :class:`VLM`; `objects`, a sequence of ids or names;
    `names`, object names indexed by id to use when the VLM has none (e.g.
    `Scene.names`).

    **Raises:** :class:`VlmfitError` (one line) for an unknown name, or an id that no
    face of the VLM has."""
    table = tuple(vlm.names) or tuple(names or ())
    present = set(np.unique(np.asarray(vlm.ids)).tolist())
    out = []
    for obj in objects:
        text = str(obj).strip()
        if text.lstrip("-").isdigit():
            oid = int(text)
        elif text in table:
            oid = table.index(text)
        else:
            known = ", ".join(table) if table else "none (give --scene or ids)"
            raise VlmfitError(f"no object named {text!r}; object names: {known}")
        if oid not in present:
            label = "merged faces" if oid == MERGED_ID else f"object id {oid}"
            raise VlmfitError(f"the VLM has no faces of {label} ({text!r})")
        if oid not in out:
            out.append(oid)
    if not out:
        raise VlmfitError("no objects given")
    return tuple(out)


def edit_factors(vlm: VLM, ids, gain: float = 1.0, tint=(1.0, 1.0, 1.0)) -> np.ndarray:
    """`(T, 3)` float32 per-face colour multipliers: `gain * tint` on the faces whose
    object id is in `ids`, 1 elsewhere. `gain >= 0` and `tint (3,) >= 0`, finite."""
    tint = np.asarray(tint, np.float64).reshape(-1)
    if tint.shape != (3,):
        raise VlmfitError(f"tint must be 3 numbers (R G B), got {tint.size}")
    if not (np.isfinite(gain) and gain >= 0 and np.all(np.isfinite(tint)) and
            np.all(tint >= 0)):
        raise VlmfitError(f"gain and tint must be finite and >= 0, got gain {gain}, "
                          f"tint {tint.tolist()}")
    sel = np.isin(np.asarray(vlm.ids), np.asarray(list(ids), np.int64))
    out = np.ones((vlm.num_faces, 3), np.float64)
    out[sel] = float(gain) * tint
    return out.astype(np.float32)


def edit_objects(vlm: VLM, objects, gain: float = 1.0, tint=(1.0, 1.0, 1.0),
                 names=None) -> VLM:
    """`vlm` with the colours of `objects`' faces multiplied by `gain * tint` (see
    :func:`object_ids` for `objects` and `names`). The VLM keeps (or, from `names`,
    gains) its object names, so the file says what was edited."""
    ids = object_ids(vlm, objects, names)
    colors = np.asarray(vlm.colors, np.float32) * edit_factors(vlm, ids, gain, tint)
    out = vlm.with_colors(colors)
    if not out.names and names:
        out = out.with_names(names)
    return out
