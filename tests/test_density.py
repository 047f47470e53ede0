"""Bernstein density estimator: ECDF against brute force, CDF/PDF shape properties, the
paper's order, exact fixed-size elevation, and the symbolic evaluator against the numeric one."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.integrate import quad

from companion.maths import bernstein
from companion.maths.density import (
    AxisDensity,
    Density2D,
    axis_density,
    ecdf,
    estimate_density,
    paper_order,
    pdf_symbolic,
)

LO, HI = -40.0, 40.0

# samples on a coarse grid so that ties (and ties with the evaluation points) are common
grid_values = st.integers(min_value=-45, max_value=45).map(lambda k: k * 1.0)
inside = st.floats(min_value=LO, max_value=HI, allow_nan=False)


@given(st.lists(grid_values, min_size=1, max_size=60),
       st.lists(st.one_of(grid_values, st.floats(-50.0, 50.0)), min_size=1, max_size=20))
def test_ecdf_matches_brute_force_count(samples: list[float], z: list[float]) -> None:
    s = np.array(samples)
    zz = np.array(z)
    want = np.array([sum(1 for x in samples if x <= zk) / len(samples) for zk in z])
    np.testing.assert_array_equal(ecdf(s, zz), want)


@st.composite
def axis_cases(draw: st.DrawFn, allow_outside: bool = True) -> tuple[np.ndarray, int]:
    values = st.one_of(inside, grid_values) if allow_outside else inside
    samples = np.array(draw(st.lists(values, min_size=1, max_size=80)))
    order = draw(st.integers(min_value=1, max_value=60))
    return samples, order


@given(axis_cases())
def test_cdf_control_points_are_a_cdf(case: tuple[np.ndarray, int]) -> None:
    samples, order = case
    ad = axis_density(samples, LO, HI, order)
    assert ad.cdf_cp.shape == (order + 1,) and ad.pdf_cp.shape == (order,)
    assert np.all(np.diff(ad.cdf_cp) >= 0.0)
    assert ad.cdf_cp[0] == 0.0 and ad.cdf_cp[-1] == 1.0
    assert np.all((ad.cdf_cp >= 0.0) & (ad.cdf_cp <= 1.0))
    assert ad.cdf(HI)[0] == pytest.approx(1.0, abs=1e-12)
    assert ad.cdf(LO)[0] == pytest.approx(0.0, abs=1e-12)
    # clamped outside the domain
    assert ad.cdf(HI + 5.0)[0] == pytest.approx(1.0, abs=1e-12)
    assert ad.cdf(LO - 5.0)[0] == pytest.approx(0.0, abs=1e-12)
    # the interior control points are the ECDF at the Bernstein nodes (paper eq. BernsteinEstimator)
    nodes = LO + np.arange(order + 1) / order * (HI - LO)
    np.testing.assert_array_equal(ad.cdf_cp[1:-1], ecdf(samples, nodes[1:-1]))


@given(axis_cases())
def test_pdf_is_nonnegative_and_integrates_to_one(case: tuple[np.ndarray, int]) -> None:
    samples, order = case
    ad = axis_density(samples, LO, HI, order)
    z = np.linspace(LO, HI, 801)
    assert np.all(ad.pdf_cp >= 0.0)
    assert np.all(ad.pdf(z) >= 0.0)
    assert bernstein.integral(ad.pdf_cp, LO, HI) == pytest.approx(1.0, abs=1e-12)
    mass, _err = quad(lambda x: float(ad.pdf(x)[0]), LO, HI, limit=200)
    assert mass == pytest.approx(1.0, abs=1e-6)
    # the pdf is the derivative of the cdf
    h = 1e-4
    zi = z[5:-5:40]
    fd = (ad.cdf(zi + h) - ad.cdf(zi - h)) / (2 * h)
    np.testing.assert_allclose(ad.pdf(zi), fd, rtol=1e-4, atol=1e-6)
    # zero outside the domain
    np.testing.assert_array_equal(ad.pdf(np.array([LO - 1.0, HI + 1.0])), [0.0, 0.0])
    assert ad.peak == float(np.max(ad.pdf_cp)) >= float(np.max(ad.pdf(z))) - 1e-12


def test_samples_outside_the_domain_keep_unit_mass() -> None:
    # half of the estimates below the domain: the density still integrates to one
    ad = axis_density(np.array([-5.0, -5.0, 0.2, 0.5]), 0.0, 1.0, 5)
    assert ad.cdf_cp[0] == 0.0
    assert bernstein.integral(ad.pdf_cp, 0.0, 1.0) == pytest.approx(1.0)


@given(st.floats(-30.0, 30.0), st.integers(0, 2**32 - 1))
def test_peak_moves_to_the_cluster(centre: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 200
    est = np.column_stack([rng.normal(centre, 1.0, n), rng.normal(-centre / 2, 1.0, n)])
    dens = estimate_density(est, (LO, HI), (LO, HI), max_order=48)
    z = np.linspace(LO, HI, 1601)
    for ax, c in ((dens.north, centre), (dens.east, -centre / 2)):
        pdf = ax.pdf(z)
        # the Bernstein kernel has width ~ (HI - LO) sqrt(tau (1 - tau) / m): a few metres
        assert abs(z[np.argmax(pdf)] - c) < 4.0
        # most of the mass lies near the cluster
        assert ax.cdf(c + 10.0)[0] - ax.cdf(c - 10.0)[0] > 0.9
    m = dens.marginals(np.array([centre, -centre / 2]))
    away = 25.0 if centre <= 0 else -25.0  # stays inside the domain on both axes
    far = dens.marginals(np.array([centre + away, -centre / 2 + away]))
    assert np.all(m > far)


@given(st.lists(st.tuples(inside, inside), min_size=1, max_size=120), st.integers(4, 60),
       st.integers(0, 40), st.lists(inside, min_size=1, max_size=10))
def test_fixed_size_parameters_elevation_is_exact(est: list[tuple[float, float]], max_order: int,
                                                  extra: int, z: list[float]) -> None:
    dens = estimate_density(np.array(est), (LO, HI), (LO, HI), max_order)
    size = max_order + extra
    params = dens.fixed_size_parameters(size)
    assert params.shape == (2, size)
    zz = np.array(z)
    for row, ax in zip(params, (dens.north, dens.east), strict=True):
        np.testing.assert_allclose(bernstein.evaluate(row, zz, LO, HI), ax.pdf(zz), rtol=1e-9,
                                   atol=1e-12)
        assert row.max() <= ax.pdf_cp.max() + 1e-15  # elevated points are convex combinations
        assert pdf_symbolic(row, zz, LO, HI) == pytest.approx(ax.pdf(zz), rel=1e-9, abs=1e-12)


def test_fixed_size_parameters_rejects_a_smaller_size() -> None:
    dens = estimate_density(np.zeros((200, 2)), (LO, HI), (LO, HI), 40)
    assert dens.order == 40
    with pytest.raises(ValueError):
        dens.fixed_size_parameters(39)
    assert dens.fixed_size_parameters(40).shape == (2, 40)


def paper_order_exact(n: int) -> int:
    """Smallest integer m with m >= n^(3/4) + 2, i.e. (m - 2)^4 >= n^3, in integers."""
    k = 0
    while k**4 < n**3:
        k += 1
    return k + 2


@pytest.mark.parametrize(("n", "m"), [(1, 3), (2, 4), (3, 5), (10, 8), (16, 10), (81, 29),
                                      (100, 34), (400, 92), (10000, 1002)])
def test_paper_order_table(n: int, m: int) -> None:
    assert paper_order(n) == m == math.ceil(n**0.75 + 2)


@given(st.integers(1, 20000))
def test_paper_order_matches_integer_oracle(n: int) -> None:
    assert paper_order(n) == paper_order_exact(n)


@pytest.mark.parametrize("n", [0, -1])
def test_paper_order_rejects_no_estimates(n: int) -> None:
    with pytest.raises(ValueError):
        paper_order(n)


@given(st.integers(1, 400), st.integers(1, 60))
def test_order_is_paper_order_capped(n: int, max_order: int) -> None:
    est = np.linspace(-10.0, 10.0, 2 * n).reshape(n, 2)
    dens = estimate_density(est, (LO, HI), (LO, HI), max_order)
    assert isinstance(dens, Density2D)
    assert dens.n_estimates == n
    assert dens.order == min(paper_order(n), max_order)
    assert dens.north.cdf_cp.shape == (dens.order + 1,)
    assert dens.east.pdf_cp.shape == (dens.order,)


@pytest.mark.parametrize("seed", range(5))
def test_pdf_symbolic_matches_pdf_with_casadi(seed: int) -> None:
    rng = np.random.default_rng(seed)
    samples = rng.normal(rng.uniform(-20.0, 20.0), rng.uniform(1.0, 10.0), size=int(rng.integers(5, 300)))
    order = min(paper_order(samples.size), 48)
    ad = axis_density(samples, LO, HI, order)
    z = rng.uniform(LO, HI, size=8)
    np.testing.assert_allclose(pdf_symbolic(ad.pdf_cp, z, LO, HI), ad.pdf(z), rtol=1e-9, atol=1e-12)
    cp = ca.SX.sym("cp", ad.pdf_cp.shape[0])
    zs = ca.SX.sym("z")
    f = ca.Function("pdf", [cp, zs], [pdf_symbolic(cp, zs, LO, HI)])
    got = np.array([float(f(ad.pdf_cp, zk)) for zk in [LO, HI, *z]])
    np.testing.assert_allclose(got, ad.pdf(np.array([LO, HI, *z])), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(
    ("samples", "lo", "hi", "order"),
    [
        pytest.param(np.array([0.0]), 0.0, 1.0, 0, id="order 0"),
        pytest.param(np.array([0.0]), 1.0, 1.0, 3, id="empty domain"),
        pytest.param(np.array([0.0]), 2.0, 1.0, 3, id="reversed domain"),
        pytest.param(np.array([]), 0.0, 1.0, 3, id="no samples"),
        pytest.param(np.array([0.1, np.nan]), 0.0, 1.0, 3, id="nan sample"),
        pytest.param(np.array([0.1, np.inf]), 0.0, 1.0, 3, id="inf sample"),
    ],
)
def test_axis_density_rejects_invalid(samples: np.ndarray, lo: float, hi: float, order: int) -> None:
    with pytest.raises(ValueError):
        axis_density(samples, lo, hi, order)


def test_control_points_are_read_only() -> None:
    ad = axis_density(np.array([0.2, 0.4]), 0.0, 1.0, 4)
    assert isinstance(ad, AxisDensity)
    with pytest.raises(ValueError):
        ad.pdf_cp[0] = 1.0
    with pytest.raises(ValueError):
        ad.cdf_cp[0] = 1.0
