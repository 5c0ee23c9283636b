"""Counting the rays a scene casts: a wrapper around its ray caster (benchmarks, tests)."""

from __future__ import annotations

import collections
import sys
import threading


class RayCounter:
    """A scene's ray caster that counts the rays (`intersect` and `occluded` calls, one
    per origin) of each function calling it: `counts` maps the caller's name to its rays,
    `rays` is their total, `reset()` starts again. Thread-safe; every other attribute is
    the wrapped caster's."""

    def __init__(self, caster):
        self.caster = caster
        self.counts = collections.Counter()
        self._lock = threading.Lock()

    @property
    def rays(self) -> int:
        return sum(self.counts.values())

    def reset(self) -> None:
        with self._lock:
            self.counts.clear()

    def _count(self, rays):
        caller = sys._getframe(2).f_code.co_name
        with self._lock:
            self.counts[caller] += int(rays)

    def intersect(self, origins, directions):
        self._count(len(origins))
        return self.caster.intersect(origins, directions)

    def occluded(self, origins, directions, tmax):
        self._count(len(origins))
        return self.caster.occluded(origins, directions, tmax)

    def __getattr__(self, name):
        return getattr(self.caster, name)


def count_rays(scene) -> RayCounter:
    """Count the rays `scene` casts from now on (its cached `ray_caster` replaced by a
    :class:`RayCounter` around it)."""
    counter = RayCounter(scene.ray_caster)
    scene.__dict__["ray_caster"] = counter
    return counter
