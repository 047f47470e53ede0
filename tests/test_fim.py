"""Fisher information: entries against finite-difference Jacobians of the measurement
functions (written here, independently of companion.maths.measurement), the determinant against the
paper's pairwise Cauchy-Binet sum and numpy, PSD, degenerate geometry and noise scaling."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from companion.maths.fim import (
    FimModel,
    fim_det,
    fim_det_closed_form,
    fim_entries,
    fim_from_jacobians,
    fim_matrix,
)

P0_DBM = -40.0
D0_M = 1.0

coord = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False, allow_infinity=False)
altitudes = st.one_of(st.just(0.0), st.floats(min_value=0.5, max_value=60.0))
models = st.one_of(
    st.builds(FimModel, st.just("range"), st.floats(0.01, 10.0)),
    st.builds(FimModel, st.just("rss"), st.floats(0.1, 10.0), st.floats(1.0, 5.0)),
)


@st.composite
def geometries(draw: st.DrawFn, min_k: int = 2, max_k: int = 15
               ) -> tuple[np.ndarray, np.ndarray, float]:
    k = draw(st.integers(min_value=min_k, max_value=max_k))
    pts = np.array(draw(st.lists(st.tuples(coord, coord), min_size=k, max_size=k)))
    target = np.array(draw(st.tuples(coord, coord)))
    h = draw(altitudes)
    # a sensor directly over the target at zero height has no defined bearing
    assume(np.all(np.hypot(*(pts - target).T) ** 2 + h**2 >= 0.25))
    return pts, target, h


def measurement(model: FimModel, sensor: np.ndarray, target: np.ndarray, h: float) -> float:
    r = math.sqrt(float(np.sum((sensor - target) ** 2)) + h * h)
    if model.kind == "range":
        return r
    return P0_DBM - 10.0 * model.path_loss_exponent * math.log10(r / D0_M)


def fd_jacobians(model: FimModel, pts: np.ndarray, target: np.ndarray, h: float) -> np.ndarray:
    """Rows dg/dp* by central differences in the target position."""
    rows = []
    for p in pts:
        row = []
        for axis in range(2):
            step = 1e-6 * (1.0 + abs(float(target[axis])))
            e = np.zeros(2)
            e[axis] = step
            row.append((measurement(model, p, target + e, h) - measurement(model, p, target - e, h))
                       / (2 * step))
        rows.append(row)
    return np.array(rows)


def det_scale(info: np.ndarray) -> float:
    """Size of the terms that cancel in det = Ixx Iyy - Ixy^2."""
    return float(info[0, 0] * info[1, 1]) + 1e-300


@given(geometries(), models)
def test_fim_matrix_equals_finite_difference_jacobians(geom: tuple[np.ndarray, np.ndarray, float],
                                                       model: FimModel) -> None:
    pts, target, h = geom
    info = fim_matrix(pts, target, h, model)
    want = fim_from_jacobians(fd_jacobians(model, pts, target, h), model.sigma)
    scale = float(np.max(np.abs(want)))
    np.testing.assert_allclose(info, want, rtol=1e-5, atol=1e-6 * scale)


@given(geometries(), models)
def test_det_three_ways_agree(geom: tuple[np.ndarray, np.ndarray, float], model: FimModel) -> None:
    pts, target, h = geom
    info = fim_matrix(pts, target, h, model)
    d = float(fim_det(pts, target, h, model))
    tol = 1e-9 * det_scale(info)
    assert d == pytest.approx(fim_det_closed_form(pts, target, h, model), abs=tol)
    assert d == pytest.approx(float(np.linalg.det(info)), abs=tol)
    assert d >= -tol


@given(geometries(), models)
def test_closed_form_is_the_papers_sum(geom: tuple[np.ndarray, np.ndarray, float],
                                       model: FimModel) -> None:
    """Written out: sum_{k<j} (dx_k dy_j - dx_j dy_k)^2 / (w_k w_j), w = r^2 (range) or
    r^4 (RSS, the paper's 1/(r_k^4 r_j^4)), times (gain / sigma^2)^2."""
    pts, target, h = geom
    gain = 1.0 if model.kind == "range" else (10.0 * model.path_loss_exponent / math.log(10.0)) ** 2
    power = 2 if model.kind == "range" else 4
    total = 0.0
    for k in range(len(pts)):
        for j in range(k + 1, len(pts)):
            dk, dj = pts[k] - target, pts[j] - target
            rk = math.sqrt(dk @ dk + h * h)
            rj = math.sqrt(dj @ dj + h * h)
            total += (dk[0] * dj[1] - dj[0] * dk[1]) ** 2 / (rk**power * rj**power)
    want = (gain / model.sigma**2) ** 2 * total
    assert fim_det_closed_form(pts, target, h, model) == pytest.approx(want, rel=1e-10, abs=1e-300)


@given(geometries(), models)
def test_fim_is_symmetric_psd(geom: tuple[np.ndarray, np.ndarray, float], model: FimModel) -> None:
    pts, target, h = geom
    info = fim_matrix(pts, target, h, model)
    assert info[0, 1] == info[1, 0]
    eig = np.linalg.eigvalsh(info)
    assert eig.min() >= -1e-12 * max(eig.max(), 1e-300)
    ixx, ixy, iyy = fim_entries(pts, target, h, model)
    assert (ixx, ixy, iyy) == (info[0, 0], info[0, 1], info[1, 1])


@given(st.lists(st.floats(0.5, 80.0), min_size=2, max_size=12), st.tuples(coord, coord),
       st.floats(0.0, 2 * math.pi), altitudes, models)
def test_collinear_through_target_is_singular(dists: list[float], target: tuple[float, float],
                                              angle: float, h: float, model: FimModel) -> None:
    t = np.array(target)
    u = np.array([math.cos(angle), math.sin(angle)])
    # both sides of the target along one line: bearings are +-u, all information is along u
    signs = np.where(np.arange(len(dists)) % 2 == 0, 1.0, -1.0)
    pts = t + (signs * np.array(dists))[:, None] * u
    info = fim_matrix(pts, t, h, model)
    # the float points are collinear only up to rounding of t + s u: compare with trace^2
    # (det / trace^2 is 1/4 for isotropic information, 0 for a line)
    tol = 1e-9 * float(np.trace(info)) ** 2
    assert float(fim_det(pts, t, h, model)) == pytest.approx(0.0, abs=tol)
    assert fim_det_closed_form(pts, t, h, model) == pytest.approx(0.0, abs=tol)
    # no information across the line
    n = np.array([-u[1], u[0]])
    assert n @ info @ n == pytest.approx(0.0, abs=1e-9 * float(np.trace(info)))


def test_off_line_point_makes_it_regular() -> None:
    model = FimModel("range", 1.0)
    pts = np.array([[1.0, 0.0], [2.0, 0.0], [-3.0, 0.0]])
    assert fim_det(pts, np.zeros(2), 0.0, model) == pytest.approx(0.0, abs=1e-15)
    pts = np.vstack([pts, [0.0, 1.0]])
    assert fim_det(pts, np.zeros(2), 0.0, model) > 0.5


@given(geometries(), models, st.floats(0.1, 10.0))
def test_scaling_with_sigma(geom: tuple[np.ndarray, np.ndarray, float], model: FimModel,
                            factor: float) -> None:
    pts, target, h = geom
    scaled = FimModel(model.kind, model.sigma * factor, model.path_loss_exponent)
    i1 = fim_matrix(pts, target, h, model)
    i2 = fim_matrix(pts, target, h, scaled)
    np.testing.assert_allclose(i2 * factor**2, i1, rtol=1e-12, atol=1e-300)
    d1 = fim_det_closed_form(pts, target, h, model)
    d2 = fim_det_closed_form(pts, target, h, scaled)
    assert d2 * factor**4 == pytest.approx(d1, rel=1e-10, abs=1e-300)


def test_hand_example_orthogonal_bearings() -> None:
    # sensors 3 m north and 4 m east of the target at 0 altitude: I = diag(1, 1) / sigma^2
    model = FimModel("range", 0.5)
    pts = np.array([[3.0, 0.0], [0.0, 4.0]])
    np.testing.assert_allclose(fim_matrix(pts, np.zeros(2), 0.0, model), np.eye(2) * 4.0)
    assert fim_det(pts, np.zeros(2), 0.0, model) == pytest.approx(16.0)
    # with altitude h the bearing shrinks by d / r: a_k = (d_k / r_k^2) e_k
    h = 4.0
    i = fim_matrix(pts, np.zeros(2), h, model)
    np.testing.assert_allclose(np.diag(i), [4.0 * 9.0 / 25.0, 4.0 * 16.0 / 32.0])
    assert i[0, 1] == 0.0


def test_prior_is_added() -> None:
    model = FimModel("rss", 2.0, 3.0)
    pts = np.array([[3.0, 1.0], [-2.0, 4.0], [5.0, -5.0]])
    target = np.array([0.5, -0.5])
    prior = np.array([[0.3, 0.1], [0.1, 0.2]])
    want = np.linalg.det(prior + fim_matrix(pts, target, 10.0, model))
    assert float(fim_det(pts, target, 10.0, model, prior)) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_casadi_inputs_give_the_same_numbers(seed: int) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(2, 12))
    pts = rng.uniform(-50.0, 50.0, size=(k, 2))
    target = rng.uniform(-20.0, 20.0, size=2)
    h = float(rng.uniform(1.0, 30.0))
    prior = np.diag(rng.uniform(0.0, 1.0, size=2))
    p_sym = ca.SX.sym("p", k, 2)
    t_sym = ca.SX.sym("t", 2)
    h_sym = ca.SX.sym("h")
    for model in (FimModel("range", 0.3), FimModel("rss", 2.0, 2.5)):
        f = ca.Function("det", [p_sym, t_sym, h_sym],
                        [fim_det(p_sym, t_sym, h_sym, model, ca.DM(prior))])
        got = float(f(pts, target, h))
        assert got == pytest.approx(float(fim_det(pts, target, h, model, prior)), rel=1e-10)
        e = ca.Function("entries", [p_sym, t_sym, h_sym],
                        list(fim_entries(p_sym, t_sym, h_sym, model)))
        got_entries = [float(x) for x in e(pts, target, h)]
        np.testing.assert_allclose(got_entries, fim_entries(pts, target, h, model), rtol=1e-10)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"kind": "bearing", "sigma": 1.0},
        {"kind": "range", "sigma": 0.0},
        {"kind": "range", "sigma": -1.0},
        {"kind": "range", "sigma": float("nan")},
        {"kind": "rss", "sigma": 1.0, "path_loss_exponent": 0.0},
        {"kind": "rss", "sigma": 1.0, "path_loss_exponent": float("nan")},
    ],
)
def test_model_rejects_invalid(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        FimModel(**kwargs)  # type: ignore[arg-type]


def test_model_gain_and_power() -> None:
    assert FimModel("range", 1.0).gain == 1.0 and FimModel("range", 1.0).range_power == 2
    rss = FimModel("rss", 1.0, 2.0)
    assert rss.gain == pytest.approx((20.0 / math.log(10.0)) ** 2) and rss.range_power == 4


@pytest.mark.parametrize("shape", [(3,), (3, 3), (2, 2, 1)])
def test_fim_from_jacobians_rejects_bad_shape(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError):
        fim_from_jacobians(np.zeros(shape), 1.0)
