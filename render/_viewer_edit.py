"""The viewer's per-object bounce controls (`vlmfit view`): select an object, change its
gain and tint, see the frame at once (:func:`render._recolor.recolor`), save the file.

Keys (:meth:`ViewerEdit.press`): `O` (or Tab) selects the next object of the VLM (a
left click selects the object under the cursor), `]` / `[` raise / lower its gain by
1.25x, `4` `5` `6` raise its red, green, blue tint by 1.25x and `7` `8` `9` lower them,
`0` resets it, `P` saves the edited VLM.
"""

from __future__ import annotations

import numpy as np

from vlmfit import VLM, VlmfitError
from vlmfit.internal import edit_factors

EDIT_KEYS = "O[]4567890P"
STEP = 1.25


class ViewerEdit:
    """Per-object gain and tint over a base VLM.

    **Arguments:** `vlm`, the base :class:`vlmfit.VLM`; `names`, object names indexed
    by id to use when the VLM has none (`Scene.names`).

    `selected` is the selected object id (`None`: none yet); `changed` is set when the
    colours changed (the viewer re-colours the renderer and clears it); `save` when `P`
    was pressed.
    """

    def __init__(self, vlm: VLM, names=()):
        if not vlm.names and names:
            vlm = vlm.with_names(names)
        self.base = vlm
        self.objects = tuple(sorted(np.unique(np.asarray(vlm.ids)).tolist(),
                                    key=lambda i: (i < 0, i)))
        self.gain = {i: 1.0 for i in self.objects}
        self.tint = {i: np.ones(3) for i in self.objects}
        self.selected = None
        self.changed = False
        self.save = False

    def press(self, key: str):
        """Apply one key of `EDIT_KEYS` (case-insensitive)."""
        key = key.upper()
        if key not in EDIT_KEYS or len(key) != 1:
            raise VlmfitError(f"viewer: unknown edit key {key!r} (use {' '.join(EDIT_KEYS)})")
        if key == "O":
            k = -1 if self.selected is None else self.objects.index(self.selected)
            self.selected = self.objects[(k + 1) % len(self.objects)]
            return
        if key == "P":
            self.save = True
            return
        if self.selected is None:
            return  # nothing selected: the gain and tint keys do nothing
        s = self.selected
        if key == "]":
            self.gain[s] *= STEP
        elif key == "[":
            self.gain[s] /= STEP
        elif key in "456":
            self.tint[s][int(key) - 4] *= STEP
        elif key in "789":
            self.tint[s][int(key) - 7] /= STEP
        elif key == "0":
            self.gain[s], self.tint[s] = 1.0, np.ones(3)
        self.changed = True

    def select(self, object_id: int) -> bool:
        """Select `object_id` (a clicked surface's id); `False` if the VLM has no face of
        it (the selection is kept)."""
        if object_id not in self.objects:
            return False
        self.selected = int(object_id)
        return True

    def factors(self) -> np.ndarray:
        """`(T, 3)` colour multipliers of the edits."""
        out = np.ones((self.base.num_faces, 3), np.float32)
        for i in self.objects:
            if self.gain[i] != 1.0 or np.any(self.tint[i] != 1.0):
                out *= edit_factors(self.base, (i,), self.gain[i], self.tint[i])
        return out

    def vlm(self) -> VLM:
        """The edited VLM (names kept)."""
        return self.base.with_colors(np.asarray(self.base.colors) * self.factors())

    def rebase(self, vlm: VLM):
        """A new base VLM (the file was reloaded); the edits are kept for its objects."""
        fresh = ViewerEdit(vlm, self.base.names)
        for i in fresh.objects:
            if i in self.objects:
                fresh.gain[i], fresh.tint[i] = self.gain[i], self.tint[i].copy()
        fresh.selected = self.selected if self.selected in fresh.objects else None
        self.__dict__.update(fresh.__dict__)
        self.changed = True

    def commit(self) -> VLM:
        """The edited VLM becomes the base (after saving); the edits restart at 1."""
        self.rebase(self.vlm())
        for i in self.objects:
            self.gain[i], self.tint[i] = 1.0, np.ones(3)
        self.changed = False
        return self.base

    def name(self, object_id) -> str:
        names = self.base.names
        return names[object_id] if 0 <= object_id < len(names) else f"id {object_id}"

    def label(self) -> str:
        """One line for the title bar: the selected object's gain and tint."""
        if self.selected is None:
            return "O / click: select an object"
        s = self.selected
        t = " ".join(f"{v:.2f}" for v in self.tint[s])
        return f"editing {self.name(s)}: gain {self.gain[s]:.2f}, tint {t}"

    def swatch(self) -> np.ndarray | None:
        """`(3,)` the selected object's mean edited face colour (`None`: none selected)."""
        if self.selected is None:
            return None
        sel = np.asarray(self.base.ids) == self.selected
        return (np.asarray(self.base.colors)[sel].mean(0) * self.gain[self.selected]
                * self.tint[self.selected]).astype(np.float32)

    def selected_faces(self) -> np.ndarray | None:
        """`(T,)` bool: the selected object's faces (`None`: none selected)."""
        if self.selected is None:
            return None
        return np.asarray(self.base.ids) == self.selected
