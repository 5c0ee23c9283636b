"""Reloading a VLM file while a fit writes it (the viewer's live preview)."""

from __future__ import annotations

import logging
import os

from vlmfit import VlmfitError, load_vlm

log = logging.getLogger(__name__)


class VlmWatcher:
    """Reload a VLM file when its modification time (or size) changes.

    **Arguments:** `path`, the VLM PLY file; `num_objects`, the scene's object count
    (ids are checked against it), or `None`.

    :meth:`poll` returns a new, validated VLM after a change, else `None`; a file that is
    being written or is broken is skipped (logged) and tried again on the next change.
    """

    def __init__(self, path: str, num_objects: int | None = None):
        self.path = path
        self.num_objects = num_objects
        self._stamp = self._stat()

    def _stat(self):
        try:
            st = os.stat(self.path)
        except OSError:
            return None
        return (st.st_mtime_ns, st.st_size)

    def mark_current(self):
        """Take the file as it is now as seen (the viewer wrote it itself)."""
        self._stamp = self._stat()

    def load(self):
        """Read and validate the file now (raises :class:`vlmfit.VlmfitError`)."""
        return load_vlm(self.path).validate(self.path, self.num_objects)

    def poll(self, force: bool = False):
        """The reloaded VLM if the file changed since the last look (or `force`), else
        `None`."""
        stamp = self._stat()
        if stamp is None or (stamp == self._stamp and not force):
            return None
        self._stamp = stamp
        try:
            return self.load()
        except VlmfitError as exc:
            log.warning("not reloading %s: %s", self.path, exc)
            return None
