"""The host passes of the grid builder's selection in compiled code (`_rows_cpu.cc`,
through ctypes, which releases the GIL):

- :func:`key_words`: a batch's uint64 sort words computed from the lights and the
  cells, the exact test (its plane test included) and the priority as the seed builder
  computes them, bit for bit, with each row's candidates counted (this replaces the
  device's key kernel and the plane masks before it);
- :func:`write_lists`: the sorted rows' lists and counts written into the grid (numpy
  needs a fancy-index copy and a masked pass for it).

numpy's own sort stays in between (:func:`._host_sort.finish_keys`).

Compiled on first use with the form factor kernel's compiler and cache folder
(:mod:`vlmfit._formfactor.native`; a small C++ file, about a second once). Where no
compiler works or `VLMFIT_NATIVE=0`, :func:`available` is False and the builder uses the
device's key kernel and numpy's row passes (the same lists and counts)."""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import subprocess
from pathlib import Path

import numpy as np

from vlmfit._formfactor import native as _ffn

_SOURCE = Path(__file__).with_name("_rows_cpu.cc")
_P, _I = ctypes.c_void_p, ctypes.c_int64


def available() -> bool:
    """Whether the compiled row passes are built, loaded and enabled
    (`VLMFIT_NATIVE=0` turns them off, as it does the form factor kernel)."""
    return os.environ.get("VLMFIT_NATIVE", "1") != "0" and _load() is not None


def _build(cxx: str) -> Path:
    # IEEE arithmetic whatever the compiler's default: no fast math, no contraction of
    # products into multiply-adds (the key words must round as the JAX kernels do); no
    # errno, so that the square root vectorises (the same values)
    return _ffn.build_library(_SOURCE, "grid_rows_cpu", cxx,
                              ["-O3", "-std=c++17", "-shared", "-fPIC", "-fno-fast-math",
                               "-ffp-contract=off", "-fno-math-errno"], timeout=120)


@functools.cache
def _load():
    cxx = _ffn._compiler()
    if cxx is None:
        return None
    try:
        lib = ctypes.cdll.LoadLibrary(str(_build(cxx)))
        lib.vlmfit_grid_write_lists.argtypes = [_P, _I, _I, _I, _P, _P, _P, _I, _P]
        lib.vlmfit_grid_key_words.argtypes = [_P, _P, _I, _P, _I, _I, _P, _P, _P, _I, _P, _P]
        for fn in (lib.vlmfit_grid_write_lists, lib.vlmfit_grid_key_words):
            fn.restype = None
    except (OSError, subprocess.SubprocessError, AttributeError) as err:
        logging.getLogger("vlmfit").warning(
            "grid: the compiled row passes could not be built or loaded (%s); the grid "
            "builder uses the device key kernel and numpy's row passes (slower)",
            _ffn.failure_reason(err))
        return None
    return lib


def write_lists(words, kk, cell, counts, cells, grid_counts) -> None:
    """For rows `r` of sorted `words (R, W)` uint64 (C-contiguous) with `cell[r] >= 0`:
    `cells[cell[r], :n] = ` the lights of the row's first `n = min(counts[r], kk)` words,
    and `grid_counts[cell[r]] += counts[r]`. `cell (R,)` int64, `counts (R,)` int32;
    `cells (C, K)` int32 and `grid_counts (C,)` int32, C-contiguous; `kk <= min(K, W)`."""
    rows, w = words.shape
    assert words.dtype == np.uint64 and words.flags.c_contiguous
    assert cell.shape == (rows,) and cell.dtype == np.int64 and cell.flags.c_contiguous
    assert counts.shape == (rows,) and counts.dtype == np.int32 and counts.flags.c_contiguous
    assert cells.dtype == np.int32 and cells.flags.c_contiguous and cells.ndim == 2
    assert grid_counts.dtype == np.int32 and grid_counts.flags.c_contiguous
    assert grid_counts.shape == (cells.shape[0],) and 0 <= kk <= min(cells.shape[1], w)
    if rows and cell.max(initial=-1) >= cells.shape[0]:
        raise IndexError("write_lists: cell index past the grid")
    _load().vlmfit_grid_write_lists(words.ctypes.data, w, rows, kk, cell.ctypes.data,
                                    counts.ctypes.data, cells.ctypes.data, cells.shape[1],
                                    grid_counts.ctypes.data)


# the order of the light arrays the key pass reads (:func:`._lights.device_params`)
_KEY_PARAMS = ("c0", "c1", "c2", "n0", "n1", "n2", "R", "w", "A", "r")


class KeyTable:
    """The light arrays of :func:`._lights.device_params` (null light included) as
    float32 numpy arrays and the pointer table the key pass reads; kept for a build."""

    def __init__(self, lights):
        self.arrays = [np.ascontiguousarray(np.asarray(lights[k]), np.float32)
                       for k in _KEY_PARAMS]
        self.size = self.arrays[0].size
        assert all(a.shape == (self.size,) for a in self.arrays)
        self.table = (ctypes.c_void_p * len(self.arrays))(*[a.ctypes.data
                                                            for a in self.arrays])


def key_words(table: KeyTable, lid, nodes, lo, h, res, sub, words, counts) -> None:
    """The selection's sort words computed on the host, bit for bit the seed builder's
    (:func:`._exact.cell_keys` with its plane test, then :func:`._host_sort.sort_hi`),
    joined with the lights (`hi << 32 | light`): `words (M q3, W)` uint64
    C-contiguous, row `s q3 + q` for cell `q` of subtile `nodes[s]` against the lights
    `lid[s, :W]`, and `counts (M q3,)` int32 each row's candidates. The plane test
    (:func:`._exact.plane_hit`) runs where the exact test needs it (few entries), in the
    same pass. Subnormal floats count as zero, as on XLA CPU. The lights' parameters must
    be finite where `R >= 0` (:func:`._lights.light_params` gives `R = -1`, never a
    candidate, to faces with non-finite centres): the C++ min / max differ from XLA's on
    NaN.

    `lid (M, >= W)` int32 (unit stride along the last axis; padded with the null light,
    index `table.size - 1`); `nodes (M,)` the subtiles' linear indices in the grid of
    subtiles of `sub` cells; `lo`, `h` `(3,)` the grid's corner and cell size, `res` its
    cells per axis."""
    m, w = nodes.size, words.shape[1]
    q3 = sub ** 3
    assert lid.dtype == np.int32 and lid.shape[0] == m and lid.shape[1] >= w
    assert lid.strides[1] == 4
    assert words.shape == (m * q3, w) and words.flags.c_contiguous and words.dtype == np.uint64
    assert counts.shape == (m * q3,) and counts.dtype == np.int32 and counts.flags.c_contiguous
    if m and w and (lid[:, :w].min() < 0 or lid[:, :w].max() >= table.size):
        raise IndexError("key_words: light index out of range")
    nodes = np.ascontiguousarray(nodes, np.int64)
    lo = np.ascontiguousarray(lo, np.float32)
    h = np.ascontiguousarray(h, np.float32)
    res = np.ascontiguousarray(res, np.int64)
    _load().vlmfit_grid_key_words(table.table, lid.ctypes.data, lid.strides[0] // 4,
                                  nodes.ctypes.data, m, w, lo.ctypes.data, h.ctypes.data,
                                  res.ctypes.data, sub, words.ctypes.data, counts.ctypes.data)
