"""Bernstein algebra against independent oracles.

Oracles: ``scipy.interpolate.BPoly`` (its own Bernstein implementation), direct power-basis
evaluation with integer binomial expansion, ``scipy.integrate.quad``, finite differences and
dense sampling. Every symbolic entry point is also checked by evaluating a CasADi ``Function``
against the numpy result.
"""

from __future__ import annotations

from math import comb
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import polynomial as P
from scipy.integrate import quad
from scipy.interpolate import BPoly

from companion.maths import bernstein as bz

values = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)


@st.composite
def intervals(draw: st.DrawFn) -> tuple[float, float]:
    t0 = draw(st.floats(min_value=-50.0, max_value=50.0))
    length = draw(st.floats(min_value=0.05, max_value=40.0))
    return t0, t0 + length


@st.composite
def control_points(draw: st.DrawFn, min_order: int = 0, max_order: int = 12,
                   dim: int | None = None) -> np.ndarray:
    m = draw(st.integers(min_value=min_order, max_value=max_order))
    shape: tuple[int, ...] = (m + 1,) if dim is None else (m + 1, dim)
    n = int(np.prod(shape))
    return np.array(draw(st.lists(values, min_size=n, max_size=n)), dtype=float).reshape(shape)


@st.composite
def times_in(draw: st.DrawFn, interval: tuple[float, float], n: int = 7) -> np.ndarray:
    """Times inside the interval, always including both ends."""
    t0, tf = interval
    fr = draw(st.lists(st.floats(min_value=0.0, max_value=1.0), min_size=n, max_size=n))
    return np.array([t0, tf, *(t0 + f * (tf - t0) for f in fr)])


def power_basis_eval(cp: np.ndarray, t: np.ndarray, t0: float, tf: float) -> np.ndarray:
    """sum_j c_j C(m,j) tau^j (1-tau)^(m-j), expanded with exact integer coefficients."""
    m = cp.shape[0] - 1
    coeffs = np.zeros((m + 1,) + cp.shape[1:])
    for j in range(m + 1):
        for k in range(m - j + 1):
            coeffs[j + k] += comb(m, j) * comb(m - j, k) * (-1) ** k * cp[j]
    tau = (np.asarray(t, dtype=float) - t0) / (tf - t0)
    out = P.polyval(tau, coeffs)  # shape (..., len(t)) for vector coefficients
    return np.moveaxis(np.atleast_2d(out), -1, 0) if cp.ndim == 2 else out


def bpoly(cp: np.ndarray, t0: float, tf: float) -> BPoly:
    c = cp[:, None] if cp.ndim == 1 else cp[:, None, :]
    return BPoly(c, [t0, tf])


def scale(cp: np.ndarray) -> float:
    return 1.0 + float(np.max(np.abs(cp)))


# ------------------------------------------------------------------------------------------
# Evaluation
# ------------------------------------------------------------------------------------------


@given(control_points(), intervals(), st.data())
def test_evaluate_matches_bpoly_and_power_basis(cp: np.ndarray, iv: tuple[float, float],
                                                data: st.DataObject) -> None:
    t0, tf = iv
    t = data.draw(times_in(iv))
    got = bz.evaluate(cp, t, t0, tf)
    np.testing.assert_allclose(got, bpoly(cp, t0, tf)(t), rtol=0, atol=1e-9 * scale(cp))
    np.testing.assert_allclose(got, power_basis_eval(cp, t, t0, tf), rtol=0,
                               atol=1e-7 * scale(cp))


@given(control_points(dim=2), intervals(), st.data())
def test_evaluate_vector_control_points(cp: np.ndarray, iv: tuple[float, float],
                                        data: st.DataObject) -> None:
    t0, tf = iv
    t = data.draw(times_in(iv))
    got = bz.evaluate(cp, t, t0, tf)
    assert got.shape == (t.size, 2)
    np.testing.assert_allclose(got, bpoly(cp, t0, tf)(t), rtol=0, atol=1e-9 * scale(cp))


@given(st.integers(0, 25), intervals(), st.data())
def test_basis_partition_of_unity_and_nonnegative(m: int, iv: tuple[float, float],
                                                  data: st.DataObject) -> None:
    t0, tf = iv
    t = data.draw(times_in(iv, n=20))
    b = bz.basis(m, t, t0, tf)
    assert b.shape == (t.size, m + 1)
    assert np.all(b >= 0.0)
    np.testing.assert_allclose(b.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    # end-point interpolation: only the first/last basis function is non-zero at the ends
    np.testing.assert_allclose(b[0], np.eye(m + 1)[0], atol=1e-15)
    np.testing.assert_allclose(b[1], np.eye(m + 1)[m], atol=1e-15)


@given(control_points(dim=2), intervals(), st.data())
def test_de_casteljau_equals_evaluate_equals_basis(cp: np.ndarray, iv: tuple[float, float],
                                                   data: st.DataObject) -> None:
    t0, tf = iv
    t = data.draw(times_in(iv))
    by_basis = bz.basis(cp.shape[0] - 1, t, t0, tf) @ cp
    by_eval = bz.evaluate(cp, t, t0, tf)
    by_dc = np.array([bz.de_casteljau(cp, (tk - t0) / (tf - t0)) for tk in t])
    tol = 1e-9 * scale(cp)
    np.testing.assert_allclose(by_eval, by_basis, rtol=0, atol=tol)
    np.testing.assert_allclose(by_dc, by_basis, rtol=0, atol=tol)
    # 1-D control points go through the scalar branch of de Casteljau
    by_dc_1d = np.array([bz.de_casteljau(cp[:, 0], (tk - t0) / (tf - t0)) for tk in t])
    np.testing.assert_allclose(by_dc_1d, by_basis[:, 0], rtol=0, atol=tol)


def test_evaluate_hand_example() -> None:
    # p(t) = (1-t)^2 * 1 + 2 t (1-t) * 3 + t^2 * 2 at t = 0.5 -> 0.25 + 1.5 + 0.5
    assert bz.evaluate([1.0, 3.0, 2.0], [0.5])[0] == pytest.approx(2.25)
    # same polynomial stretched over [2, 6]: t = 4 is the midpoint
    assert bz.evaluate([1.0, 3.0, 2.0], [4.0], 2.0, 6.0)[0] == pytest.approx(2.25)


# ------------------------------------------------------------------------------------------
# Derivative, elevation, product, integral
# ------------------------------------------------------------------------------------------


@given(control_points(min_order=1), intervals(), st.data())
def test_derivative_matrix_matches_bpoly_derivative(cp: np.ndarray, iv: tuple[float, float],
                                                    data: st.DataObject) -> None:
    t0, tf = iv
    m = cp.shape[0] - 1
    t = data.draw(times_in(iv))
    d = bz.derivative_matrix(m, t0, tf)
    assert d.shape == (m + 1, m)
    dcp = d.T @ cp
    np.testing.assert_allclose(dcp, bz.derivative(cp, t0, tf), rtol=1e-12, atol=1e-12)
    want = bpoly(cp, t0, tf).derivative()(t)
    got = bz.evaluate(dcp, t, t0, tf)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * scale(cp) * m / (tf - t0))


@given(st.lists(st.floats(0.0, 1.0), min_size=2, max_size=40), intervals())
def test_derivative_of_monotone_control_points_is_nonnegative(steps: list[float],
                                                              iv: tuple[float, float]) -> None:
    # the density estimator relies on this: a non-decreasing CDF gives a density >= 0, and
    # repeated control points (flat ECDF stretches, hover) give an exactly zero derivative
    cp = np.cumsum(np.round(np.array(steps), 1)) / 3.0
    d = bz.derivative(cp, *iv)
    assert np.all(d >= 0.0)
    assert np.all(d[np.diff(cp) == 0.0] == 0.0)
    np.testing.assert_array_equal(bz.derivative(np.full((5, 2), 0.1), *iv), np.zeros((4, 2)))


@given(control_points(min_order=1, max_order=8), intervals(), st.floats(0.05, 0.95))
def test_derivative_matches_finite_differences(cp: np.ndarray, iv: tuple[float, float],
                                               frac: float) -> None:
    t0, tf = iv
    t = t0 + frac * (tf - t0)
    h = 1e-5 * (tf - t0)
    fd = (bz.evaluate(cp, [t + h], t0, tf) - bz.evaluate(cp, [t - h], t0, tf)) / (2 * h)
    got = bz.evaluate(bz.derivative(cp, t0, tf), [t], t0, tf)
    # truncation ~ h^2 |p'''| and rounding ~ eps |p| / h, both relative to the derivative scale
    m = cp.shape[0] - 1
    np.testing.assert_allclose(got, fd, rtol=0, atol=1e-5 * scale(cp) * (m + 1) ** 3 / (tf - t0))


def test_derivative_hand_example() -> None:
    # p = t^2 on [0, 1] has control points (0, 0, 1); p' = 2t has (0, 2)
    np.testing.assert_allclose(bz.derivative(np.array([0.0, 0.0, 1.0])), [0.0, 2.0])
    # on [0, 2] with the same control points, p(t) = (t/2)^2, p' = t/2 -> (0, 1)
    np.testing.assert_allclose(bz.derivative(np.array([0.0, 0.0, 1.0]), 0.0, 2.0), [0.0, 1.0])


@given(control_points(dim=2, max_order=10), st.integers(0, 15), intervals(), st.data())
def test_elevation_is_exact_and_convex(cp: np.ndarray, extra: int, iv: tuple[float, float],
                                       data: st.DataObject) -> None:
    t0, tf = iv
    m = cp.shape[0] - 1
    m_el = m + extra
    e = bz.elevation_matrix(m, m_el)
    assert e.shape == (m + 1, m_el + 1)
    assert np.all(e >= 0.0)
    np.testing.assert_allclose(e.sum(axis=0), 1.0, rtol=0, atol=1e-12)
    el = bz.elevate(cp, m_el)
    assert el.shape == (m_el + 1, 2)
    t = data.draw(times_in(iv))
    np.testing.assert_allclose(bz.evaluate(el, t, t0, tf), bz.evaluate(cp, t, t0, tf),
                               rtol=0, atol=1e-9 * scale(cp))
    # convex combinations: each elevated point lies within the range of the originals
    tol = 1e-12 * scale(cp)
    assert np.all(el >= cp.min(axis=0) - tol)
    assert np.all(el <= cp.max(axis=0) + tol)
    # end points are preserved
    np.testing.assert_allclose(el[[0, -1]], cp[[0, -1]], rtol=0, atol=tol)


def test_elevation_by_one_hand_example() -> None:
    # elevation m -> m+1: c'_k = k/(m+1) c_{k-1} + (1 - k/(m+1)) c_k
    cp = np.array([0.0, 3.0, 6.0])
    np.testing.assert_allclose(bz.elevate(cp, 3), [0.0, 2.0, 4.0, 6.0])
    np.testing.assert_allclose(bz.elevation_matrix(2, 2), np.eye(3))


@given(control_points(max_order=8), control_points(max_order=8), intervals(), st.data())
def test_product_is_pointwise_product(f: np.ndarray, g: np.ndarray, iv: tuple[float, float],
                                      data: st.DataObject) -> None:
    t0, tf = iv
    t = data.draw(times_in(iv))
    fg = bz.product_np(f, g)
    assert fg.shape == (f.shape[0] + g.shape[0] - 1,)
    want = bz.evaluate(f, t, t0, tf) * bz.evaluate(g, t, t0, tf)
    np.testing.assert_allclose(bz.evaluate(fg, t, t0, tf), want, rtol=0,
                               atol=1e-9 * scale(f) * scale(g))
    assert bz.product(f, g)[0] == pytest.approx(f[0] * g[0])


@given(control_points(), intervals())
def test_integral_matches_quad(cp: np.ndarray, iv: tuple[float, float]) -> None:
    t0, tf = iv
    want, _err = quad(lambda t: float(bz.evaluate(cp, [t], t0, tf)[0]), t0, tf, epsabs=1e-11,
                      epsrel=1e-11, limit=200)
    assert bz.integral(cp, t0, tf) == pytest.approx(want, rel=1e-8, abs=1e-8 * scale(cp) * (tf - t0))
    # and against scipy's own antiderivative
    assert bz.integral(cp, t0, tf) == pytest.approx(bpoly(cp, t0, tf).integrate(t0, tf),
                                                    rel=1e-9, abs=1e-9 * scale(cp) * (tf - t0))


# ------------------------------------------------------------------------------------------
# Squared norms used as constraints (speed, acceleration, obstacle distance)
# ------------------------------------------------------------------------------------------


def dense(horizon: float, n: int = 401) -> np.ndarray:
    return np.linspace(0.0, horizon, n)


@given(control_points(min_order=1, max_order=9, dim=2), st.floats(0.2, 30.0))
def test_speed_squared_matches_samples_and_bounds_them(cp: np.ndarray, horizon: float) -> None:
    t = dense(horizon)
    vel = bpoly(cp, 0.0, horizon).derivative()(t)
    want = np.sum(vel**2, axis=1)
    s2 = bz.speed_squared(cp, horizon)
    m = cp.shape[0] - 1
    assert s2.shape == (2 * (m - 1) + 1,)
    got = bz.evaluate(s2, t, 0.0, horizon)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * (1.0 + want.max()))
    # convex hull property: the coefficients bound the polynomial on the interval
    assert want.max() <= s2.max() + 1e-9 * (1.0 + abs(s2.max()))
    assert want.min() >= s2.min() - 1e-9 * (1.0 + abs(s2.max()))


@given(control_points(min_order=2, max_order=9, dim=2), st.floats(0.2, 30.0))
def test_accel_squared_matches_samples_and_bounds_them(cp: np.ndarray, horizon: float) -> None:
    t = dense(horizon)
    acc = bpoly(cp, 0.0, horizon).derivative(2)(t)
    want = np.sum(acc**2, axis=1)
    a2 = bz.accel_squared(cp, horizon)
    m = cp.shape[0] - 1
    assert a2.shape == (2 * (m - 2) + 1,)
    got = bz.evaluate(a2, t, 0.0, horizon)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * (1.0 + want.max()))
    assert want.max() <= a2.max() + 1e-9 * (1.0 + abs(a2.max()))


@given(control_points(max_order=9, dim=2), st.tuples(values, values), st.floats(0.2, 30.0))
def test_distance_squared_matches_samples_and_bounds_them(cp: np.ndarray,
                                                          centre: tuple[float, float],
                                                          horizon: float) -> None:
    c = np.array(centre)
    t = dense(horizon)
    pos = bpoly(cp, 0.0, horizon)(t)
    want = np.sum((pos - c) ** 2, axis=1)
    d2 = bz.distance_squared(cp, c)
    assert d2.shape == (2 * (cp.shape[0] - 1) + 1,)
    got = bz.evaluate(d2, t, 0.0, horizon)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * (1.0 + want.max()))
    # lower bound (what an obstacle constraint relies on): min coefficient <= min distance^2
    assert want.min() >= d2.min() - 1e-9 * (1.0 + want.max())
    assert want.max() <= d2.max() + 1e-9 * (1.0 + want.max())


@given(control_points(min_order=1, max_order=9, dim=2), st.floats(0.2, 30.0),
       st.integers(0, 20))
def test_elevated_speed_bound_is_tighter_but_still_a_bound(cp: np.ndarray, horizon: float,
                                                           extra: int) -> None:
    s2 = bz.speed_squared(cp, horizon)
    el = bz.elevate(s2, s2.shape[0] - 1 + extra)
    true_max = bz.evaluate(s2, dense(horizon, 1001), 0.0, horizon).max()
    tol = 1e-9 * (1.0 + abs(s2.max()))
    assert true_max <= el.max() + tol
    assert el.max() <= s2.max() + tol


# ------------------------------------------------------------------------------------------
# CasADi inputs give the same numbers
# ------------------------------------------------------------------------------------------


def _f(inputs: list[ca.SX], out: ca.SX | list[ca.SX]) -> ca.Function:
    expr = ca.vertcat(*out) if isinstance(out, list) else out
    return ca.Function("f", inputs, [expr])


CASADI_SEEDS = range(8)


@pytest.mark.parametrize("seed", CASADI_SEEDS)
def test_casadi_matches_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(2, 9))
    cp = rng.uniform(-5.0, 5.0, size=(m + 1, 2))
    horizon = float(rng.uniform(0.5, 20.0))
    tau = float(rng.uniform(0.0, 1.0))
    centre = rng.uniform(-5.0, 5.0, size=2)
    g = rng.uniform(-5.0, 5.0, size=int(rng.integers(1, 6)))

    c = ca.SX.sym("c", m + 1, 2)
    h = ca.SX.sym("h")
    s = ca.SX.sym("s")
    z = ca.SX.sym("z", 2)
    gs = ca.SX.sym("g", g.size)

    def num(fn: ca.Function, *args: object) -> np.ndarray:
        out: Any = fn(*args)
        return np.array(out.full()).squeeze()

    def near(got: np.ndarray, want: Any) -> None:
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-10)

    near(num(_f([c, s], bz.de_casteljau(c, s)), cp, tau),
         bz.de_casteljau(cp, tau))
    near(num(_f([c, h], bz.derivative(c, 0.0, h)), cp, horizon),
         bz.derivative(cp, 0.0, horizon))
    near(num(_f([c], bz.elevate(c, 2 * m + 3)), cp),
         bz.elevate(cp, 2 * m + 3))
    near(num(_f([c, gs], bz.product(c[:, 0], gs)), cp, g),
         bz.product_np(cp[:, 0], g))
    near(num(_f([c, h], bz.integral(c, 0.0, h)), cp, horizon),
         bz.integral(cp, 0.0, horizon))
    near(num(_f([c], bz.squared_norm(c)), cp), bz.squared_norm(cp))
    near(num(_f([c, h], bz.speed_squared(c, h)), cp, horizon),
         bz.speed_squared(cp, horizon))
    near(num(_f([c, h], bz.accel_squared(c, h)), cp, horizon),
         bz.accel_squared(cp, horizon))
    near(num(_f([c, z], bz.distance_squared(c, z)), cp, centre),
         bz.distance_squared(cp, centre))
    # numeric centre with symbolic control points
    near(num(_f([c], bz.distance_squared(c, centre)), cp),
         bz.distance_squared(cp, centre))
    # constant sampling matrix times symbolic control points
    tk = np.linspace(0.0, horizon, 9)
    bmat = bz.basis(m, tk, 0.0, horizon)
    near(num(_f([c], ca.mtimes(ca.DM(bmat), c)), cp), bz.evaluate(cp, tk, 0.0, horizon))


# ------------------------------------------------------------------------------------------
# Invalid arguments
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call",
    [
        pytest.param(lambda: bz.basis(-1, [0.5]), id="basis-negative-order"),
        pytest.param(lambda: bz.basis(3, [0.5], 1.0, 1.0), id="basis-empty-interval"),
        pytest.param(lambda: bz.basis(3, [0.5], 2.0, 1.0), id="basis-reversed-interval"),
        pytest.param(lambda: bz.basis(3, [0.5], 0.0, float("nan")), id="basis-nan-interval"),
        pytest.param(lambda: bz.evaluate([1.0, 2.0], [0.5], 1.0, 1.0), id="evaluate-empty-interval"),
        pytest.param(lambda: bz.evaluate([1.0, 2.0], [0.5], 3.0, 1.0), id="evaluate-reversed"),
        pytest.param(lambda: bz.derivative_matrix(0), id="derivative-matrix-order-0"),
        pytest.param(lambda: bz.derivative_matrix(3, 1.0, 1.0), id="derivative-matrix-empty"),
        pytest.param(lambda: bz.derivative(np.array([1.0])), id="derivative-constant-order-0"),
        pytest.param(lambda: bz.derivative(np.array([1.0, 2.0]), 1.0, 1.0), id="derivative-empty"),
        pytest.param(lambda: bz.derivative(np.array([1.0, 2.0]), 2.0, 1.0), id="derivative-reversed"),
        pytest.param(lambda: bz.elevation_matrix(3, 2), id="elevate-down"),
        pytest.param(lambda: bz.elevation_matrix(-1, 2), id="elevate-negative-order"),
        pytest.param(lambda: bz.elevate(np.zeros(4), 1), id="elevate-cp-down"),
        pytest.param(lambda: bz.speed_squared(np.zeros((3, 2)), 0.0), id="speed-zero-horizon"),
    ],
)
def test_invalid_arguments_raise_value_error(call: object) -> None:
    with pytest.raises(ValueError):
        call()  # type: ignore[operator]


def test_cached_matrices_are_read_only() -> None:
    # builders are lru_cached: a caller writing into one would corrupt every later user
    with pytest.raises(ValueError):
        bz.elevation_matrix(3, 7)[0, 0] = 5.0
    # derivative_matrix divides the cached unit matrix, so callers get a fresh array
    d = bz.derivative_matrix(4)
    d[0, 0] = 5.0
    assert bz.derivative_matrix(4)[0, 0] == -4.0


@settings(max_examples=20)
@given(st.integers(1, 30))
def test_derivative_matrix_structure(m: int) -> None:
    d = bz.derivative_matrix(m, 0.0, 2.0)
    # each column has -m/T at j and +m/T at j+1: the derivative of a constant is zero
    np.testing.assert_allclose(d.sum(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.diag(d), -m / 2.0)
