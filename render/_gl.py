"""Small moderngl helpers shared by the renderer's passes: float32 uploads, optional
uniforms, and one list of owned GL objects that is released in one place."""

from __future__ import annotations

import numpy as np


def f4(x) -> np.ndarray:
    """`x` as a C-contiguous float32 array (the layout GL buffers and uniforms expect)."""
    return np.ascontiguousarray(x, np.float32)


def set_uniform(prog, name: str, value):
    """Set uniform `name` of `prog` if the program has it (the GLSL compiler drops unused
    uniforms, and several programs share one setter)."""
    if name in prog:
        prog[name].value = value


def write_matrix(prog, name: str, m):
    """Write a `(4, 4)` row-major float64 matrix to a `mat4` uniform (GL is column-major)."""
    prog[name].write(f4(np.asarray(m).T).tobytes())


class GLObjects:
    """The GL objects one renderer owns, so that every one is released exactly once.

    `add` records objects, `buffer` makes a recorded buffer, `write` uploads into a
    recorded buffer and grows it (a new buffer) when the data does not fit, `drop`
    releases some now and `release` all the rest, newest first.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        self._objects = []

    def add(self, *objs):
        self._objects += objs
        return objs[0] if len(objs) == 1 else objs

    def __contains__(self, obj) -> bool:
        return any(obj is o for o in self._objects)

    def buffer(self, size: int):
        """A recorded buffer of at least `size` bytes (and at least 16)."""
        return self.add(self.ctx.buffer(reserve=max(int(size), 16)))

    def write(self, buf, data):
        """Write `data` (an array) into `buf`; returns `buf`, or the larger buffer that
        replaced it (the old one is released)."""
        data = np.ascontiguousarray(data).tobytes()
        if len(data) > buf.size:
            self.drop(buf)
            buf = self.buffer(len(data))
        if data:
            buf.write(data)
        return buf

    def drop(self, *objs):
        """Release `objs` now (`None`s are skipped)."""
        for obj in objs:
            if obj is not None:
                self._objects = [o for o in self._objects if o is not obj]
                obj.release()

    def release(self):
        for obj in reversed(self._objects):
            obj.release()
        self._objects = []
