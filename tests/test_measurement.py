"""Measurement models: predictions against hand geometry, Jacobians against finite differences,
inversion round trips, and the rejection table."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.errors import InputError
from companion.maths.measurement import (
    MeasurementModel,
    RangeModel,
    RssModel,
    horizontal_range_from_slant,
    slant_range,
)

RANGE = RangeModel(sigma_m=0.5, max_range_m=200.0)
RSS = RssModel(p0_dbm=-40.0, path_loss_exponent=2.0, d0_m=1.0, sigma_db=2.0, max_range_m=200.0)
RSS_UNKNOWN = RssModel(p0_dbm=-40.0, path_loss_exponent=2.0, d0_m=1.0, sigma_db=2.0, max_range_m=200.0,
                       p0_spread_db=6.0, path_loss_exponent_spread=0.5)
MODELS: list[MeasurementModel] = [RANGE, RSS]

coord = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)
altitude = st.floats(min_value=1.0, max_value=50.0, allow_nan=False)


def test_models_satisfy_protocol() -> None:
    for model in MODELS:
        assert isinstance(model, MeasurementModel)
    assert RANGE.kind == "range" and RANGE.sigma == 0.5
    assert RSS.kind == "rss" and RSS.sigma == 2.0


def test_slant_range_is_pythagoras_with_altitude() -> None:
    # sensor 10 m up (down = -10), target 3 m north and 4 m east of it -> d = 5, r = sqrt(125)
    sensor = np.array([1.0, 2.0, -10.0])
    target = np.array([4.0, 6.0])
    assert slant_range(sensor, target) == pytest.approx(math.sqrt(125.0))
    assert RANGE.predict(sensor, target) == pytest.approx(math.sqrt(125.0))
    # RSS at r: P0 - 20 log10(r)
    assert RSS.predict(sensor, target) == pytest.approx(-40.0 - 20.0 * math.log10(math.sqrt(125)))


def test_rss_at_reference_distance_is_p0() -> None:
    sensor = np.array([0.0, 0.0, -1.0])  # 1 m straight above the target
    assert RSS.predict(sensor, np.zeros(2)) == pytest.approx(RSS.p0_dbm)


@settings(max_examples=150, deadline=None)
@given(sn=coord, se=coord, h=altitude, tn=coord, te=coord)
def test_jacobian_matches_finite_differences(
    sn: float, se: float, h: float, tn: float, te: float
) -> None:
    sensor = np.array([sn, se, -h])
    target = np.array([tn, te])
    eps = 1e-6
    for model in MODELS:
        jac = model.jacobian(sensor, target)
        assert jac.shape == (2,)
        num = np.empty(2)
        for i in range(2):
            dt = np.zeros(2)
            dt[i] = eps
            num[i] = (model.predict(sensor, target + dt) - model.predict(sensor, target - dt)) / (
                2 * eps
            )
        np.testing.assert_allclose(jac, num, rtol=1e-5, atol=1e-7)


def test_jacobian_closed_forms_used_by_fim() -> None:
    # range: H = Δᵀ/r ; RSS: H = -10 n / ln10 Δᵀ / r²
    sensor = np.array([0.0, 0.0, -5.0])
    target = np.array([6.0, -8.0])
    delta = target - sensor[:2]
    r = math.sqrt(100.0 + 25.0)
    np.testing.assert_allclose(RANGE.jacobian(sensor, target), delta / r)
    np.testing.assert_allclose(
        RSS.jacobian(sensor, target), -20.0 / math.log(10.0) * delta / r**2
    )


@settings(max_examples=50, deadline=None)
@given(
    sensors=st.lists(st.tuples(coord, coord, altitude), min_size=1, max_size=20),
    tn=coord,
    te=coord,
)
def test_vectorised_forms_match_scalar(
    sensors: list[tuple[float, float, float]], tn: float, te: float
) -> None:
    s = np.array([[a, b, -h] for a, b, h in sensors])
    target = np.array([tn, te])
    for model in MODELS:
        pm = model.predict_many(s, target)
        jm = model.jacobian_many(s, target)
        assert pm.shape == (len(sensors),) and jm.shape == (len(sensors), 2)
        for k in range(len(sensors)):
            assert pm[k] == pytest.approx(model.predict(s[k], target), rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(jm[k], model.jacobian(s[k], target), rtol=1e-12, atol=0)


@settings(max_examples=100, deadline=None)
@given(r=st.floats(min_value=0.01, max_value=1e4, allow_nan=False))
def test_inversion_round_trip(r: float) -> None:
    for model in MODELS:
        assert model.to_range(model.from_range(r)) == pytest.approx(r, rel=1e-10)


def test_rss_inversion_formula() -> None:
    model = RssModel(p0_dbm=-30.0, path_loss_exponent=3.0, d0_m=2.0, sigma_db=1.0, max_range_m=500)
    # d = d0 10^((P0 - RSS)/(10 n)): RSS = -60 -> 2 * 10^(30/30) = 20 m
    assert model.to_range(-60.0) == pytest.approx(20.0)


@pytest.mark.parametrize(
    ("model", "z", "ok"),
    [
        (RANGE, 10.0, True),
        (RANGE, 200.0, True),
        (RANGE, math.nan, False),
        (RANGE, math.inf, False),
        (RANGE, -math.inf, False),
        (RANGE, 0.0, False),
        (RANGE, -1.0, False),
        (RANGE, 200.01, False),
        (RSS, -60.0, True),
        (RSS, -40.0, True),
        (RSS, math.nan, False),
        (RSS, math.inf, False),
        (RSS, -math.inf, False),
        (RSS, 80.0, False),  # absurdly strong
        (RSS, -200.0, False),  # below any receiver floor
        # prediction at max range is -40 - 20 log10(200) = -86.0 dBm; 4 sigma fade allowed
        (RSS, -93.9, True),
        (RSS, -94.2, False),
        # stronger than P0 + 30 dB (-10 dBm): not this beacon at any range, though under +30 dBm
        (RSS, -10.5, True),
        (RSS, -9.5, False),
        (RSS, 25.0, False),
        # with P0 and n unknown (spreads 6 dB, 0.5) the edge is at the weakest prior corner,
        # 3 spreads out: -40 - 18 - 10 * 3.5 * log10(200) - 8 = -146.5 dBm
        (RSS_UNKNOWN, -146.0, True),
        (RSS_UNKNOWN, -147.0, False),
        (RSS_UNKNOWN, -9.5, False),
    ],
)
def test_rejection_table(model: MeasurementModel, z: float, ok: bool) -> None:
    reason = model.reject_reason(z)
    assert (reason is None) == ok, reason
    if ok:
        assert model.check(z) == z
    else:
        assert isinstance(reason, str) and reason
        with pytest.raises(InputError):
            model.check(z)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"sigma_m": 0.0, "max_range_m": 10.0},
        {"sigma_m": -1.0, "max_range_m": 10.0},
        {"sigma_m": math.nan, "max_range_m": 10.0},
        {"sigma_m": 1.0, "max_range_m": 0.0},
        {"sigma_m": 1.0, "max_range_m": math.inf},
    ],
)
def test_range_model_validation(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        RangeModel(**kwargs)


@pytest.mark.parametrize(
    "change",
    [
        {"p0_dbm": math.nan},
        {"p0_dbm": 100.0},
        {"path_loss_exponent": 0.0},
        {"d0_m": -1.0},
        {"sigma_db": 0.0},
        {"max_range_m": 0.5},  # not beyond d0
        {"p0_spread_db": -1.0},
        {"p0_spread_db": math.nan},
        {"path_loss_exponent_spread": -0.1},
        {"path_loss_exponent_spread": math.inf},
    ],
)
def test_rss_model_validation(change: dict[str, float]) -> None:
    kwargs = {
        "p0_dbm": -40.0,
        "path_loss_exponent": 2.0,
        "d0_m": 1.0,
        "sigma_db": 2.0,
        "max_range_m": 100.0,
    }
    kwargs.update(change)
    with pytest.raises(ValueError):
        RssModel(**kwargs)


def test_models_are_frozen_and_keyword_only() -> None:
    with pytest.raises(AttributeError):
        RANGE.sigma_m = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        RangeModel(0.5, 100.0)  # type: ignore[call-arg]


def test_bad_dimensions_raise_value_error() -> None:
    with pytest.raises(ValueError):
        RANGE.predict(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError):
        RSS.jacobian(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        RANGE.predict_many(np.zeros((4, 2)), np.zeros(2))


@pytest.mark.parametrize(
    ("slant", "alt", "expected"),
    [
        (5.0, 3.0, 4.0),
        (5.0, -3.0, 4.0),  # sign of altitude ignored
        (3.0, 3.0, 0.0),
        (2.9, 3.0, 0.0),  # slant below altitude (noise): clamp, directly below
        (7.0, 0.0, 7.0),
    ],
)
def test_horizontal_range_from_slant(slant: float, alt: float, expected: float) -> None:
    assert horizontal_range_from_slant(slant, alt) == pytest.approx(expected)


def test_horizontal_range_from_slant_rejects_bad_input() -> None:
    with pytest.raises(InputError):
        horizontal_range_from_slant(math.nan, 1.0)
    with pytest.raises(InputError):
        horizontal_range_from_slant(-1.0, 1.0)
    with pytest.raises(ValueError):
        horizontal_range_from_slant(5.0, math.inf)


@settings(max_examples=100, deadline=None)
@given(sn=coord, se=coord, h=altitude, tn=coord, te=coord,
       p0=st.floats(min_value=-90.0, max_value=0.0), n=st.floats(min_value=1.0, max_value=5.0))
def test_full_jacobian_matches_finite_differences(
    sn: float, se: float, h: float, tn: float, te: float, p0: float, n: float
) -> None:
    """∂z/∂[north, east, P0, n] of the extended RSS state, against central differences."""
    sensor = np.array([[sn, se, -h]])
    theta = np.array([tn, te, p0, n])

    def z(t: np.ndarray) -> float:
        return float(RSS.predict_with(sensor, t[:2], t[2], t[3])[0])

    jac = RSS.jacobian_full_many(sensor, theta[:2], p0, n)[0]
    num = np.empty(4)
    for i in range(4):
        d = np.zeros(4)
        d[i] = 1e-6
        num[i] = (z(theta + d) - z(theta - d)) / 2e-6
    np.testing.assert_allclose(jac, num, rtol=1e-5, atol=1e-6)
    # with the model's own P0 and n the position columns are the 2-D Jacobian
    np.testing.assert_allclose(
        RSS.jacobian_full_many(sensor, theta[:2], RSS.p0_dbm, RSS.path_loss_exponent)[0, :2],
        RSS.jacobian(sensor[0], theta[:2]), rtol=1e-12)


def test_spreads_default_to_known_and_replace_keeps_them() -> None:
    assert not RSS.unknown_p0 and not RSS.unknown_path_loss_exponent
    assert RSS_UNKNOWN.unknown_p0 and RSS_UNKNOWN.unknown_path_loss_exponent
    other = RSS_UNKNOWN.with_path_loss(-50.0, 3.0)
    assert (other.p0_dbm, other.path_loss_exponent) == (-50.0, 3.0)
    assert (other.p0_spread_db, other.path_loss_exponent_spread) == (6.0, 0.5)
    # known parameters: the "beyond max range" edge is today's
    assert RSS.min_plausible_dbm == pytest.approx(-40.0 - 20.0 * math.log10(200.0) - 8.0)
