"""The form factor's hand-derived derivatives against JAX's autodiff of the kernel formula.

Paths: `vlmfit.form_factor`'s custom VJP and `form_factor_components`' custom JVP
(forward mode, `linearize`, vmapped coordinate tangents as optim/_model.py uses them,
reverse mode by transposition), each through the compiled CPU kernel (float32) and
the JAX adjoint sweep (float64 and float32, called by its mode: without the kernel the public
functions fall back to plain autodiff). Truth: JAX's own
autodiff of the same kernel formula in float64 (`_dense_autodiff`,
`form_factor_components_autodiff`); finite differences and the singular configurations
are in tests/test_form_factor.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vlmfit
from vlmfit._formfactor import form_factor as ff
from vlmfit._formfactor import native as native


def configurations(rng, n_pts, n_tri):
    """Receivers and triangles near them: many pairs straddle the horizon."""
    points = rng.uniform(-1, 1, (n_pts, 3))
    normals = rng.normal(size=(n_pts, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    centres = rng.uniform(-1.5, 1.5, (n_tri, 1, 3))
    tri = centres + rng.choice([0.1, 0.5, 1.5], (n_tri, 1, 1)) * rng.normal(size=(n_tri, 3, 3))
    return points, normals, tri


def rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-30))


def split(x):
    return tuple(x[..., k] for k in range(3))


def pairs_reference(points, normals, tri):
    """Matched pairs, plain autodiff of the kernel formula."""
    return ff.form_factor_components_autodiff(split(points), split(normals), split(tri[..., 0, :]),
                                              split(tri[..., 1, :]), split(tri[..., 2, :]))


def reference_grads(points, normals, tri, w):
    """Float64 autodiff of `sum(w * F)` w.r.t. points, normals, triangles (dense)."""
    with jax.enable_x64(True):
        args = [np.asarray(x, np.float64) for x in (points, normals, tri)]
        loss = lambda p, n, t: jnp.sum(ff._dense_autodiff(p, n, t) * w)  # noqa: E731
        return [np.asarray(g) for g in jax.grad(loss, argnums=(0, 1, 2))(*args)]


def test_float64_custom_rules_equal_autodiff():
    rng = np.random.default_rng(0)
    points, normals, tri = configurations(rng, 40, 30)
    w = rng.uniform(size=(40, 30))
    want = reference_grads(points, normals, tri, w)
    with jax.enable_x64(True):
        sweep_vjp = lambda p, n, t: ff._dense(p, n, t, False)  # noqa: E731
        for fn in (vlmfit.form_factor, ff._dense_forward, sweep_vjp):
            loss = lambda p, n, t, fn=fn: jnp.sum(fn(p, n, t) * w)  # noqa: E731
            got = jax.grad(loss, argnums=(0, 1, 2))(points, normals, tri)
            for g, r in zip(got, want):
                assert np.asarray(g).dtype == np.float64
                assert rel_err(g, r) <= 1e-12
    assert all(np.abs(r).max() > 1e-2 for r in want)


@pytest.mark.skipif(not native.available(), reason="no C++ compiler for the CPU kernel")
def test_float32_kernel_matches_float64_autodiff():
    """The compiled kernel (float32) against float64 autodiff at the same rounded inputs."""
    rng = np.random.default_rng(1)
    points, normals, tri = (x.astype(np.float32) for x in configurations(rng, 200, 48))
    w = rng.uniform(size=(200, 48)).astype(np.float32)
    want = reference_grads(points, normals, tri, w)
    loss = lambda p, n, t: jnp.sum(vlmfit.form_factor(p, n, t) * w)  # noqa: E731
    got = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(points, normals, tri)
    for g, r, name in zip(got, want, ("points", "normals", "triangles")):
        assert rel_err(g, r) <= 1e-5, name
    # the components' JVP (dense pattern) and matched pairs through the kernel
    dt = rng.normal(size=tri.shape).astype(np.float32)
    with jax.enable_x64(True):
        _, want_t = jax.jvp(lambda t: ff._dense_autodiff(points.astype(np.float64),
                                                         normals.astype(np.float64), t),
                            (tri.astype(np.float64),), (dt.astype(np.float64),))
    _, got_t = jax.jit(lambda t, d: jax.jvp(
        lambda x: ff._dense_forward(points, normals, x), (t,), (d,)))(tri, dt)
    assert rel_err(got_t, want_t) <= 1e-5
    pairs_loss = lambda t: jnp.sum(vlmfit.internal.form_factor_pairs(  # noqa: E731
        np.broadcast_to(points[:, None], (200, 48, 3)),
        np.broadcast_to(normals[:, None], (200, 48, 3)), t) * w)
    got_p = jax.jit(jax.grad(pairs_loss))(np.broadcast_to(tri[None], (200, 48, 3, 3)))
    assert rel_err(got_p.sum(0), want[2]) <= 1e-5


def test_kernel_is_used_on_cpu():
    """The float32 CPU derivative goes through the custom call when the kernel builds."""
    if not native.available():
        pytest.skip("no C++ compiler for the CPU kernel")
    p, n, t = (np.zeros(s, np.float32) for s in ((4, 3), (4, 3), (5, 3, 3)))
    hlo = jax.jit(jax.grad(lambda t: vlmfit.form_factor(p, n, t).sum())).lower(t).as_text()
    assert "vlmfit_form_factor_vjp_dense" in hlo
    hlo = jax.jit(jax.grad(lambda t: ff._dense(p, n, t, False).sum())).lower(t).as_text()
    assert "vlmfit_form_factor" not in hlo
    hlo = jax.jit(jax.grad(lambda t: ff._dense_forward(p, n, t).sum())).lower(t).as_text()
    assert "vlmfit_form_factor_partials_dense" in hlo


def coordinate_jvp(fn, tri):
    """optim/_model.py's use: the derivative w.r.t. each of the 9 coordinates of every
    triangle at once (vmapped basis tangents)."""
    basis = jnp.eye(9, dtype=tri.dtype).reshape(9, 3, 3)

    def one(e):
        return jax.jvp(fn, (tri,), (jnp.broadcast_to(e, tri.shape),))

    return jax.vmap(one, out_axes=(None, 0))(basis)


@pytest.mark.parametrize("dtype,use_kernel", [(np.float64, False), (np.float32, True),
                                              (np.float32, False)])
def test_forward_mode_linearize_and_coordinate_jvp(dtype, use_kernel):
    if use_kernel and not native.available():
        pytest.skip("no C++ compiler for the CPU kernel")
    rng = np.random.default_rng(2)
    points, normals, tri = configurations(rng, 25, 17)
    with jax.enable_x64(True):
        ref = lambda t: ff._dense_autodiff(points, normals, t)  # noqa: E731
        f_want, d_want = coordinate_jvp(ref, tri)
        d_want = np.asarray(d_want)
    p32, n32, t32 = (x.astype(dtype) for x in (points, normals, tri))

    def comps(t):
        pp = tuple(p32[:, k:k + 1] for k in range(3))
        nn = tuple(n32[:, k:k + 1] for k in range(3))
        a, b, c = (tuple(t[None, :, v, k] for k in range(3)) for v in range(3))
        if use_kernel:
            return vlmfit.internal.form_factor_components(pp, nn, a, b, c)
        # the custom JVP through the JAX adjoint sweep (the public path falls back to
        # plain autodiff without the kernel, which would compare autodiff with itself)
        return ff._form_factor_soa(pp, nn, a, b, c, "sweep")

    with jax.enable_x64(dtype == np.float64):
        f, d = jax.jit(lambda t: coordinate_jvp(comps, t))(t32)
        y, lin = jax.linearize(comps, t32)
        dt = rng.normal(size=tri.shape).astype(dtype)
        lin_d = lin(dt)
        _, vjp = jax.vjp(comps, t32)
        (ct,) = vjp(jnp.ones_like(y))
    tol = 1e-12 if dtype == np.float64 else 1e-5
    assert rel_err(f, f_want) <= tol
    assert rel_err(d, d_want) <= (tol if dtype == np.float64 else 2e-4)
    assert rel_err(lin_d, np.einsum("knt,tk->nt", d_want, dt.reshape(-1, 9))) <= (
        tol if dtype == np.float64 else 2e-4)
    assert rel_err(ct, d_want.sum(1).T.reshape(tri.shape)) <= (
        tol if dtype == np.float64 else 2e-4)


def test_grid_gathered_pairs_shape():
    """Receivers against gathered candidate lists `(N, K)`, as vlmfit/_shading/shading.py does."""
    rng = np.random.default_rng(3)
    points, normals, tri = (x.astype(np.float32) for x in configurations(rng, 64, 20))
    idx = rng.integers(0, 20, (64, 8))
    w = rng.uniform(size=(64, 8)).astype(np.float32)

    def loss(fn, p, n, t):
        k = idx.shape[1]
        return jnp.sum(fn(jnp.broadcast_to(p[:, None], (64, k, 3)),
                          jnp.broadcast_to(n[:, None], (64, k, 3)), t[idx]) * w)

    with jax.enable_x64(True):
        want = jax.grad(lambda p, n, t: loss(pairs_reference, p, n, t), argnums=(0, 1, 2))(
            *(x.astype(np.float64) for x in (points, normals, tri)))
    jax_pairs = lambda p, n, t: ff._pairs(p, n, t, native=False)  # noqa: E731
    for fn in (vlmfit.internal.form_factor_pairs, jax_pairs):
        got = jax.jit(jax.grad(lambda p, n, t, fn=fn: loss(fn, p, n, t), argnums=(0, 1, 2)))(
            points, normals, tri)
        for g, r in zip(got, want):
            assert np.all(np.isfinite(np.asarray(g)))
            assert rel_err(g, r) <= 2e-4


def _pairs_loss(fn):
    return lambda p, n, t: jnp.sum(fn(p, n, t))


_GRAD_PAIRS = jax.jit(jax.grad(_pairs_loss(vlmfit.internal.form_factor_pairs), argnums=(0, 1, 2)))
_GRAD_PAIRS_JAX = jax.jit(jax.grad(
    _pairs_loss(lambda p, n, t: ff._pairs(p, n, t, native=False)), argnums=(0, 1, 2)))
_GRAD_PAIRS_REF = jax.jit(jax.grad(_pairs_loss(pairs_reference), argnums=(0, 1, 2)))

finite = st.floats(-2.0, 2.0, allow_nan=False, width=32)


@settings(derandomize=True, max_examples=40, deadline=None)
@given(v=st.lists(finite, min_size=15 * 8, max_size=15 * 8), lattice=st.booleans())
def test_hypothesis_gradients_finite_and_exact(v, lattice):
    """Batches of 8 pairs (continuous, or snapped to a coarse lattice where coplanar,
    collinear, coincident and on-horizon cases abound): the kernel's and the JAX
    sweep's float32 gradients are finite, and the sweep in float64 equals float64
    autodiff of the formula."""
    v = np.asarray(v, np.float64).reshape(8, 15)
    if lattice:
        v = np.round(v * 2) / 2
    p, n, t = v[:, 0:3], v[:, 3:6], v[:, 6:15].reshape(8, 3, 3)
    args32 = [x.astype(np.float32) for x in (p, n, t)]
    for fn in (_GRAD_PAIRS, _GRAD_PAIRS_JAX):
        for g in fn(*args32):
            assert np.all(np.isfinite(np.asarray(g)))
    with jax.enable_x64(True):
        args = [x.astype(np.float32).astype(np.float64) for x in (p, n, t)]
        want = _GRAD_PAIRS_REF(*args)
        got = _GRAD_PAIRS_JAX(*args)
    for g, r in zip(got, want):
        g, r = np.asarray(g), np.asarray(r)
        assert g.dtype == np.float64
        scale = np.abs(r).max(axis=tuple(range(1, r.ndim)), keepdims=True)
        assert np.all(np.abs(g - r) <= 1e-9 * np.maximum(scale, 1.0))


def test_public_autodiff_reference_and_availability():
    """`vlmfit.internal.form_factor_autodiff` is the form factor with JAX's own derivatives (no
    custom call), equal in value and gradient to the one-pass rule;
    `compiled_gradients_available` says which path the derivatives take."""
    assert vlmfit.compiled_gradients_available() == native.available()
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (64, 3)).astype(np.float32)
    n = np.tile(np.float32([0, 0, 1]), (64, 1))
    t = (rng.uniform(-1, 1, (16, 3, 3)) + np.float32([0, 0, 1.5])).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(vlmfit.internal.form_factor_autodiff(p, n, t)),
                                  np.asarray(vlmfit.form_factor(p, n, t)))
    hlo = jax.jit(jax.grad(lambda t: vlmfit.internal.form_factor_autodiff(p, n, t).sum())).lower(
        t).as_text()
    assert "vlmfit_form_factor" not in hlo
    g_ref = jax.grad(lambda t: vlmfit.internal.form_factor_autodiff(p, n, t).sum())(t)
    g = jax.grad(lambda t: vlmfit.form_factor(p, n, t).sum())(t)
    assert rel_err(g, g_ref) <= 1e-5
