"""The clipped point-to-triangle form factor against independent truth.

Truth: Howell's catalogue of configuration factors (closed forms), an independent
float64 numpy implementation (tests/_ff_reference.py: Sutherland-Hodgman clipping +
Lambert's formula with arccos), the hemisphere identity (a closed box seen from inside
sums to 1), and float64 central differences for gradients.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import vlmfit
from vlmfit._formfactor import form_factor as ff

from . import _ff_reference as ref

# ----------------------------------------------------------------------------- helpers


def rect_triangles(o, u, v):
    """Rectangle `o + s u + t v` (s, t in [0, 1]) as 2 triangles emitting along `u x v`."""
    o, u, v = (np.asarray(w, np.float64) for w in (o, u, v))
    p = [o, o + u, o + u + v, o + v]
    return np.array([[p[0], p[1], p[2]], [p[0], p[2], p[3]]])


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def ff32(points, normals, triangles):
    return np.asarray(vlmfit.form_factor(np.asarray(points, np.float32),
                                         np.asarray(normals, np.float32),
                                         np.asarray(triangles, np.float32)), np.float64)


def howell_parallel(a, b, c):
    """Howell: element to a parallel a x b rectangle at distance c, normal through a corner."""
    x, y = a / c, b / c
    return (x / math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x))
            + y / math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y))) / (2 * math.pi)


def howell_perpendicular(a, b, c):
    """Howell: element to a rectangle in a perpendicular plane, opposite its corner.

    The rectangle is `a` long along the direction it shares with the element's plane,
    `b` high (perpendicular to that plane, one edge in it), at distance `c`."""
    x, y = b / a, c / a
    s = math.sqrt(x * x + y * y)
    return (math.atan(1 / y) - y / s * math.atan(1 / s)) / (2 * math.pi)


ASPECTS = [(1.0, 1.0, 1.0), (2.0, 0.5, 1.0), (0.3, 2.0, 1.0), (5.0, 5.0, 1.0), (0.2, 0.2, 1.0),
           (1.0, 3.0, 0.4), (10.0, 1.0, 2.0)]


# ------------------------------------------------------------------- Howell's catalogue


@pytest.mark.parametrize("a,b,c", ASPECTS)
def test_howell_parallel_rectangle(a, b, c):
    rng = np.random.default_rng(int(1000 * (a + 3 * b + 7 * c)))
    truth = howell_parallel(a, b, c)
    # element at the origin facing +z; rectangle [0, a] x [0, b] at z = c emitting -z
    tri = rect_triangles((0, 0, c), (0, b, 0), (a, 0, 0))
    for rot, shift in ((np.eye(3), np.zeros(3)), (random_rotation(rng), rng.uniform(-1, 1, 3))):
        got = ff32(shift[None], rot[:, 2][None], tri @ rot.T + shift).sum()
        assert abs(got - truth) <= 1e-5 * max(truth, 0.01), (got, truth)
        assert abs(ref.form_factor(shift[None], rot[:, 2][None], tri @ rot.T + shift).sum()
                   - truth) < 1e-12


@pytest.mark.parametrize("a,b,c", ASPECTS)
def test_howell_perpendicular_rectangle(a, b, c):
    rng = np.random.default_rng(int(1000 * (2 * a + b + 5 * c)))
    truth = howell_perpendicular(a, b, c)
    # element at the origin facing +z; rectangle in the plane y = c, x in [0, a],
    # z in [0, b] (its lower edge lies in the element's plane), emitting towards -y
    tri = rect_triangles((0, c, 0), (a, 0, 0), (0, 0, b))
    for rot, shift in ((np.eye(3), np.zeros(3)), (random_rotation(rng), rng.uniform(-1, 1, 3))):
        got = ff32(shift[None], rot[:, 2][None], tri @ rot.T + shift).sum()
        assert abs(got - truth) <= 1e-5 * max(truth, 0.01), (got, truth)
        assert abs(ref.form_factor(shift[None], rot[:, 2][None], tri @ rot.T + shift).sum()
                   - truth) < 1e-12


def test_howell_unit_square_value():
    # the classic number: unit square at unit height above a corner
    assert abs(howell_parallel(1, 1, 1) - 0.138532) < 1e-6
    tri = rect_triangles((0, 0, 1), (0, 1, 0), (1, 0, 0))
    assert abs(ff32([[0, 0, 0]], [[0, 0, 1]], tri).sum() - 0.1385316) < 2e-7


# --------------------------------------------------------- against the float64 reference


def random_configurations(rng, m):
    """Matched pairs near each other: many straddle the receiver's horizon."""
    points = rng.uniform(-1, 1, (m, 3))
    normals = rng.normal(size=(m, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    centre = points + rng.normal(size=(m, 3)) * rng.choice([0.3, 1.0, 3.0], (m, 1))
    size = rng.choice([0.05, 0.5, 2.0], (m, 1, 1))
    tri = centre[:, None, :] + size * rng.normal(size=(m, 3, 3))
    return points, normals, tri


def test_matches_float64_reference_pairs():
    rng = np.random.default_rng(7)
    points, normals, tri = random_configurations(rng, 3000)
    truth = ref.form_factor_pairs(points, normals, tri)
    assert ref.clipped_fraction(points, normals, tri) > 0.25
    assert (truth > 0).mean() > 0.3
    got = np.asarray(vlmfit.internal.form_factor_pairs(points.astype(np.float32),
                                              normals.astype(np.float32),
                                              tri.astype(np.float32)), np.float64)
    # compare against the reference at the float32-rounded inputs
    truth32 = ref.form_factor_pairs(points.astype(np.float32), normals.astype(np.float32),
                                    tri.astype(np.float32))
    assert np.abs(got - truth32).max() <= 1e-6
    assert np.abs(got - truth).max() <= 5e-6  # input rounding included


def test_dense_matches_reference_and_pairs():
    rng = np.random.default_rng(8)
    points = rng.uniform(-1, 1, (60, 3)).astype(np.float32)
    normals = rng.normal(size=(60, 3))
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    tri = rng.uniform(-1, 1, (40, 3, 3)).astype(np.float32)
    dense = np.asarray(vlmfit.form_factor(points, normals, tri), np.float64)
    truth = ref.form_factor(points, normals, tri)
    assert dense.shape == (60, 40)
    assert np.abs(dense - truth).max() <= 1e-6
    pairs = np.asarray(vlmfit.internal.form_factor_pairs(
        np.broadcast_to(points[:, None], (60, 40, 3)),
        np.broadcast_to(normals[:, None], (60, 40, 3)),
        np.broadcast_to(tri[None], (60, 40, 3, 3))))
    assert np.abs(pairs - dense).max() <= 1e-6
    comp = np.asarray(ff.form_factor_components(
        tuple(points[:, None, k] for k in range(3)), tuple(normals[:, None, k] for k in range(3)),
        *(tuple(tri[None, :, v, k] for k in range(3)) for v in range(3))))
    assert np.abs(comp - dense).max() <= 1e-6  # eager vs fused rounding


def test_float64_evaluation_matches_reference():
    rng = np.random.default_rng(9)
    points, normals, tri = random_configurations(rng, 500)
    with jax.enable_x64(True):
        got = np.asarray(vlmfit.internal.form_factor_pairs(points, normals, tri))
        assert got.dtype == np.float64
    assert np.abs(got - ref.form_factor_pairs(points, normals, tri)).max() <= 1e-12


# --------------------------------------------------------------- physical properties


def test_one_sided_bounds_and_reversal():
    rng = np.random.default_rng(10)
    points, normals, tri = random_configurations(rng, 4000)
    f = np.asarray(vlmfit.internal.form_factor_pairs(points.astype(np.float32),
                                                     normals.astype(np.float32),
                                                     tri.astype(np.float32)))
    back = np.asarray(vlmfit.internal.form_factor_pairs(points.astype(np.float32),
                                               normals.astype(np.float32),
                                               tri[:, ::-1].astype(np.float32)))
    assert np.all(f >= 0) and np.all(f <= 1) and np.all(back >= 0)
    # a receiver sees at most one side: reversing a visible triangle gives exactly 0
    assert (f > 0).sum() > 1000
    assert np.all(back[f > 1e-7] == 0)
    assert np.all(f[back > 1e-7] == 0)
    # a receiver behind the plane of the triangle gets 0 whatever its normal
    t = rect_triangles((0, 0, 1), (0, 1, 0), (1, 0, 0))  # emits towards -z
    behind = ff32([[0.5, 0.5, 2.0]] * 3, [[0, 0, 1], [0, 0, -1], [1, 0, 0]], t)
    assert np.all(behind == 0)
    # fully below the horizon: 0
    assert ff32([[0.5, 0.5, 0.0]], [[0, 0, -1.0]], t).sum() == 0


def inward_cube(half=1.0, centre=(0.0, 0.0, 0.0)):
    c = np.asarray(centre, np.float64)
    tris = []
    e = np.eye(3)
    for axis in range(3):
        u, v = e[(axis + 1) % 3], e[(axis + 2) % 3]
        for sign in (-1.0, 1.0):
            o = c + sign * half * e[axis] - half * u - half * v
            du, dv = 2 * half * u, 2 * half * v
            # emit towards the centre: (du x dv) is +e[axis]; flip for the + face
            tris.append(rect_triangles(o, du, dv) if sign < 0 else rect_triangles(o, dv, du))
    return np.concatenate(tris)


def test_closed_box_covers_the_hemisphere():
    rng = np.random.default_rng(11)
    cube = inward_cube(1.0, (0.2, -0.1, 0.3))
    points = (np.array([0.2, -0.1, 0.3]) + rng.uniform(-0.9, 0.9, (200, 3)))
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    total = ff32(points, normals, cube).sum(axis=1)
    assert np.abs(total - 1.0).max() < 2e-6
    # a finely subdivided box too (many small, many clipped triangles)
    fine = vlmfit.internal.subdivide_triangles(cube, 3)
    total = ff32(points[:40], normals[:40], fine).sum(axis=1)
    assert np.abs(total - 1.0).max() < 2e-5


def test_irradiance_scale_pi_l_f():
    # pi * L * F: a huge emitting plane at radiance L gives irradiance pi * L
    big = rect_triangles((-1e3, -1e3, 1.0), (0, 2e3, 0), (2e3, 0, 0))
    f = ff32([[0, 0, 0]], [[0, 0, 1]], big).sum()
    assert abs(f - 1.0) < 2e-3  # 1 - cos^2 of the half-angle of the finite plane


# ------------------------------------------------------------------------- gradients

TRI = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0]])  # emits -z


def degenerate_cases():
    """(name, point, normal, triangle) for the configurations the issue lists."""
    a, b, c = TRI
    up = np.array([0.0, 0.0, 1.0])
    cases = [
        ("generic", [0.2, 0.2, 0.0], up, TRI),
        ("on_plane_inside", [0.2, 0.2, 1.0], up, TRI),
        ("on_plane_outside", [2.0, 2.0, 1.0], up, TRI),
        ("at_vertex", a, up, TRI),
        ("at_vertex_b", b, [0.0, 0.6, 0.8], TRI),
        ("on_edge", (a + b) / 2, up, TRI),
        ("on_edge_line_outside", a + 2.0 * (b - a), up, TRI),
        ("edge_on_normal_in_plane", [0.2, 0.2, 0.0], [1.0, 0.0, 0.0], TRI),
        ("crossing_horizon", [0.3, 0.3, 0.5], [1.0, 0.0, 0.0], TRI),
        ("crossing_two_above", [0.3, 0.3, 0.5], [-0.6, 0.0, 0.8], TRI),
        ("vertex_on_horizon", [0.0, 0.0, 0.0], [0.0, -1.0, 0.0], TRI + [0, 0, 0]),
        ("edge_in_horizon", [0.0, 0.0, 1.0 - 1e-3], [0.0, -1.0, 0.0], TRI),
        ("fully_below", [0.2, 0.2, 0.0], -up, TRI),
        ("behind", [0.2, 0.2, 2.0], up, TRI),
        ("behind_facing", [0.2, 0.2, 2.0], -up, TRI),
        ("zero_area_collinear", [0.2, 0.2, 0.0], up, np.array([a, (a + b) / 2, b])),
        ("repeated_vertex", [0.2, 0.2, 0.0], up, np.array([a, a, c])),
        ("all_same_vertex", [0.2, 0.2, 0.0], up, np.array([a, a, a])),
        ("point_at_repeated_vertex", a, up, np.array([a, a, c])),
        ("zero_normal", [0.2, 0.2, 0.0], [0.0, 0.0, 0.0], TRI),
        ("tiny_triangle_far", [0.0, 0.0, -50.0], up, TRI * 1e-3 + [0, 0, 1.0]),
    ]
    return [(n, np.asarray(p, float), np.asarray(q, float), np.asarray(t, float))
            for n, p, q, t in cases]


def _loss(fn):
    def loss(p, n, t, w):
        return jnp.sum(fn(p, n, t) * w)
    return loss


def _pairs(p, n, t):
    return vlmfit.internal.form_factor_pairs(
        jnp.broadcast_to(p[:, None], (p.shape[0], t.shape[0], 3)),
        jnp.broadcast_to(n[:, None], (p.shape[0], t.shape[0], 3)),
        jnp.broadcast_to(t[None], (p.shape[0],) + t.shape))


# The derivative paths: the public custom VJP and the components' custom JVP (dense
# and matched pairs), each with the compiled CPU kernel (float32) and with the JAX
# adjoint sweep ("_jax": the kernel not allowed); "dense_autodiff" is JAX's
# own reverse mode of the kernel formula, the reference.
GRAD_FNS = {
    "dense_autodiff": lambda p, n, t: ff._dense_autodiff(p, n, t),
    "dense_public": lambda p, n, t: vlmfit.form_factor(p, n, t),
    "dense_components": lambda p, n, t: ff._dense_forward(p, n, t),
    "pairs": _pairs,
    "dense_public_jax": lambda p, n, t: ff._dense(p, n, t, False),
    "dense_components_jax": lambda p, n, t: ff._dense_forward(p, n, t, native=False),
    "pairs_jax": lambda p, n, t: ff._pairs(
        jnp.broadcast_to(p[:, None], (p.shape[0], t.shape[0], 3)),
        jnp.broadcast_to(n[:, None], (p.shape[0], t.shape[0], 3)),
        jnp.broadcast_to(t[None], (p.shape[0],) + t.shape), native=False),
}
CUSTOM_FNS = tuple(k for k in GRAD_FNS if k != "dense_autodiff")


_GRAD_JIT = {name: jax.jit(jax.grad(_loss(fn), argnums=(0, 1, 2))) for name, fn in GRAD_FNS.items()}
_VALUE_JIT = {name: jax.jit(fn) for name, fn in GRAD_FNS.items()}


def _grads(fn, p, n, t, dtype=np.float32, w=None):
    p, n, t = (np.asarray(x, dtype) for x in (p, n, t))
    w = np.ones((p.shape[0], t.shape[0]), dtype) if w is None else np.asarray(w, dtype)
    return [np.asarray(g) for g in _GRAD_JIT[fn](p, n, t, w)]


def _values(fn, p, n, t, dtype):
    return np.asarray(_VALUE_JIT[fn](*(np.asarray(x, dtype) for x in (p, n, t))))


@pytest.mark.parametrize("fn", list(GRAD_FNS), ids=list(GRAD_FNS))
@pytest.mark.parametrize("case", degenerate_cases(), ids=lambda c: c[0])
def test_gradients_finite_in_degenerate_configurations(case, fn):
    name, p, n, t = case
    for dtype in (np.float32, np.float64):
        with jax.enable_x64(dtype == np.float64):
            f = _values(fn, p[None], n[None], t[None], dtype)
            assert np.all(np.isfinite(f)) and np.all(f >= 0) and np.all(f <= 1), (name, f)
            for g in _grads(fn, p[None], n[None], t[None], dtype):
                assert np.all(np.isfinite(g)), (name, dtype, g)


def test_degenerate_values():
    cases = {c[0]: c for c in degenerate_cases()}
    for name in ("behind", "behind_facing", "fully_below", "on_plane_inside", "on_plane_outside",
                 "zero_area_collinear", "repeated_vertex", "all_same_vertex", "zero_normal",
                 "at_vertex", "on_edge"):
        _, p, n, t = cases[name]
        assert ff32(p[None], n[None], t[None])[0, 0] == 0.0, name
    _, p, n, t = cases["generic"]
    assert ff32(p[None], n[None], t[None])[0, 0] > 0.01


_PAIRS64 = jax.jit(vlmfit.internal.form_factor_pairs)


def central_difference(args, eps):
    """Float64 central differences of the form factor of one pair `(p (1,3), n (1,3),
    t (1,3,3))` w.r.t. each argument, all 30 evaluations in one batched call."""
    flat = np.concatenate([np.asarray(a, np.float64).reshape(-1) for a in args])  # 15
    steps = np.concatenate([np.eye(15), -np.eye(15)]) * eps + flat
    f = np.asarray(_PAIRS64(steps[:, 0:3], steps[:, 3:6], steps[:, 6:15].reshape(-1, 3, 3)))
    g = (f[:15] - f[15:]) / (2 * eps)
    return [g[0:3].reshape(1, 3), g[3:6].reshape(1, 3), g[6:15].reshape(1, 3, 3)]


def check_gradient_matches(p, n, t, fns=GRAD_FNS):
    """Where the function is smooth at (p, n, t), analytic gradients (float64 and
    float32) match float64 central differences. Returns False if not smooth there."""
    with jax.enable_x64(True):
        args = [np.asarray(x, np.float64) for x in (p, n, t)]
        cd = central_difference(args, 1e-6)
        cd2 = central_difference(args, 2e-6)
        scale = max(1.0, max(np.abs(c).max() for c in cd))
        if any(np.abs(a - b).max() > 1e-6 * scale for a, b in zip(cd, cd2)):
            return False  # a kink (horizon, gate) within the stencil: not smooth here
        for fn in fns:
            g64 = _grads(fn, *args, dtype=np.float64)
            for a, b in zip(g64, cd):
                assert np.abs(a - b).max() <= 1e-6 * scale, (fn, a, b)
    for fn in fns:
        g32 = _grads(fn, p, n, t, dtype=np.float32)
        for a, b in zip(g32, cd):
            assert np.abs(a - b).max() <= 2e-3 * scale, (fn, a, b)
    return True


def test_gradients_match_central_differences_hand_picked():
    cases = {c[0]: c for c in degenerate_cases()}
    smooth = 0
    for name in ("generic", "crossing_horizon", "crossing_two_above", "tiny_triangle_far",
                 "fully_below", "behind"):
        _, p, n, t = cases[name]
        smooth += check_gradient_matches(p[None], n[None], t[None])
    assert smooth >= 5


def test_gradients_match_central_differences_random():
    rng = np.random.default_rng(12)
    points, normals, tri = random_configurations(rng, 40)
    smooth = clipped = 0
    for k in range(40):
        h = (tri[k] - points[k]) @ normals[k]
        ok = check_gradient_matches(points[k:k + 1], normals[k:k + 1], tri[k:k + 1])
        smooth += ok
        clipped += ok and h.max() > 0 > h.min()
    assert smooth >= 30 and clipped >= 5


coord = st.sampled_from([-1.0, -0.5, 0.0, 0.5, 1.0])
vec = st.tuples(coord, coord, coord)


@settings(derandomize=True, max_examples=80, deadline=None)
@given(p=vec, n=vec, a=vec, b=vec, c=vec)
def test_hypothesis_grid_configurations_finite(p, n, a, b, c):
    """Lattice points: coplanar, collinear, coincident and on-horizon cases abound."""
    args = (np.array([p]), np.array([n]), np.array([[a, b, c]]))
    for fn in GRAD_FNS:
        f = _values(fn, *args, np.float32)
        assert np.all(np.isfinite(f)) and np.all(f >= 0) and np.all(f <= 1)
        for g in _grads(fn, *args):
            assert np.all(np.isfinite(g)), (fn, args, g)
    nn = np.linalg.norm(n)
    if nn > 0:
        unit = np.array([n]) / nn
        got = ff32(args[0], unit, args[2])[0, 0]
        assert abs(got - ref.form_factor_one(p, unit[0], a, b, c)) <= 1e-6


finite = st.floats(-2.0, 2.0, allow_nan=False, width=32)


@settings(derandomize=True, max_examples=40, deadline=None)
@given(v=st.lists(finite, min_size=15, max_size=15))
def test_hypothesis_continuous_configurations(v):
    v = np.asarray(v, np.float64)
    p, n, t = v[0:3][None], v[3:6][None], v[6:15].reshape(1, 3, 3)
    if np.linalg.norm(n) < 1e-3:
        n = np.array([[0.0, 0.0, 1.0]])
    n = n / np.linalg.norm(n)
    for g in _grads("dense_autodiff", p, n, t):
        assert np.all(np.isfinite(g))
    got = ff32(p, n, t)[0, 0]
    assert abs(got - ref.form_factor_one(p[0].astype(np.float32), n[0].astype(np.float32),
                                         *t[0].astype(np.float32))) <= 1e-6
    if got > 1e-4:
        check_gradient_matches(p, n, t)


def test_public_gradient_modes_agree():
    """Every derivative path equals plain reverse mode, also when only the triangles or
    only the normals need a gradient."""
    rng = np.random.default_rng(13)
    p = rng.uniform(-1, 1, (30, 3)).astype(np.float32)
    n = rng.normal(size=(30, 3))
    n = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)
    t = rng.uniform(-1, 1, (12, 3, 3)).astype(np.float32)
    w = rng.uniform(0, 1, (30, 12)).astype(np.float32)
    cases = 0
    for argnums in ((2,), (1,)):
        want = jax.jit(jax.grad(_loss(GRAD_FNS["dense_autodiff"]), argnums=argnums))(p, n, t, w)
        for name in CUSTOM_FNS:
            got = jax.jit(jax.grad(_loss(GRAD_FNS[name]), argnums=argnums))(p, n, t, w)
            for a, b in zip(got, want):
                assert np.abs(np.asarray(b)).max() > 1e-3  # a gradient that is not all zero
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4,
                                           atol=1e-5 * float(np.abs(np.asarray(b)).max()))
                cases += 1
    assert cases == 2 * len(CUSTOM_FNS)
