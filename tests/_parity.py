"""Parity checks of GL images against JAX ones, Mitsuba's way: on failure, write the
GL image, the JAX image and their difference where a person can look, and say where."""

from __future__ import annotations

import os

import numpy as np

import vlmfit


def rel_l2(a, b, mask):
    return float(np.linalg.norm((a - b)[mask]) / np.linalg.norm(b[mask]))


def allclose_excess(got, want, rtol=1e-7, atol=0.0) -> float:
    """The largest `|got - want| - rtol |want|`: `np.testing.assert_allclose(got, want,
    rtol, atol)` passes where this is `<= atol` (NaN where either is NaN)."""
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    return float(np.max(np.abs(got - want) - rtol * np.abs(want), initial=-np.inf))


def _finite(img):
    return np.nan_to_num(np.asarray(img, np.float32), nan=0.0, posinf=3e38, neginf=-3e38)


def write_parity_images(out_dir, name, gl, ref, mask=None) -> str:
    """Write `{name}_gl`, `{name}_jax` and `{name}_error` (`|gl - ref|`, zero outside
    `mask`) as EXR and PNG (`(H, W)`, `(H, W, 1)` or `(H, W, 3)`; non-finite values
    clamped); returns the folder."""
    gl, ref = np.asarray(gl, np.float32), np.asarray(ref, np.float32)
    err = np.abs(gl - ref)
    err = np.where(np.isfinite(err), err, 3e38)
    if mask is not None:
        m = np.asarray(mask, bool)
        err = np.where(m.reshape(m.shape + (1,) * (err.ndim - m.ndim)), err, 0.0)
    os.makedirs(out_dir, exist_ok=True)
    finite_ref = ref[np.isfinite(ref)]
    top = float(np.percentile(np.abs(finite_ref), 99)) if finite_ref.size else 0.0
    exposure = 1.0 / top if top > 0 else 1.0
    err_top = float(err.max()) if err.size else 0.0
    for label, img, exp in (("gl", gl, exposure), ("jax", ref, exposure),
                            ("error", err, 1.0 / err_top if err_top > 0 else 1.0)):
        vlmfit.write_exr(os.path.join(out_dir, f"{name}_{label}.exr"), _finite(img))
        vlmfit.write_png(os.path.join(out_dir, f"{name}_{label}.png"), _finite(img), exp)
    return out_dir


def assert_parity(out_dir, name, gl, ref, mask=None, **checks):
    """Assert `value <= tol` for every `label=(value, tol)` in `checks`; on failure write
    the GL, JAX and error images (:func:`write_parity_images`) and name the folder."""
    failed = [f"{label} {value:.3g} > {tol:.3g}" for label, (value, tol) in checks.items()
              if not value <= tol]
    if failed:
        where = write_parity_images(out_dir, name, gl, ref, mask)
        raise AssertionError(f"{name}: {', '.join(failed)}; GL, JAX and |GL - JAX| images "
                             f"({name}_gl/_jax/_error .exr/.png) in {where}")
