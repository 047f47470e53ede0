"""Target estimators: convergence, mirror ambiguity, outliers, bounded working set, RSS domain,
EKF/NLS agreement, covariance consistency, and the pure predict/update forms.

Scenarios are simulated here with seeded generators; each test states what it would catch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from companion.errors import InputError
from companion.estimation import (
    EkfEstimator,
    Estimate,
    LeastSquaresEstimator,
    Measurement,
    TargetEstimator,
    ekf_predict,
    ekf_update,
    gauss_newton,
    innovation,
    make_estimator,
)
from companion.maths.measurement import MeasurementModel, RangeModel, RssModel

FloatArray = NDArray[np.float64]

RATE_HZ = 2.0
ALT_M = 10.0


# --------------------------------------------------------------------------------------------
# Scenario helpers
# --------------------------------------------------------------------------------------------


def circle_path(n: int, *, radius: float = 20.0, speed: float = 2.0) -> FloatArray:
    """Sensor positions (n, 3) on a circle around the origin at ALT_M, RATE_HZ samples."""
    t = np.arange(n) / RATE_HZ
    w = speed / radius
    return np.stack(
        (radius * np.cos(w * t), radius * np.sin(w * t), np.full(n, -ALT_M)), axis=1
    )


def line_then_turn(
    n_line: int, n_turn: int, rng: np.random.Generator, *, jitter_m: float = 0.05
) -> FloatArray:
    """Straight north along east = 0 (ambiguous), then a right-angle turn east."""
    step = 2.0 / RATE_HZ
    north = np.concatenate((-30.0 + step * np.arange(n_line), np.full(n_turn, -30.0 + step * (n_line - 1))))
    east = np.concatenate((np.zeros(n_line), step * np.arange(1, n_turn + 1)))
    p = np.stack((north, east, np.full(n_line + n_turn, -ALT_M)), axis=1)
    p[:, :2] += rng.normal(0.0, jitter_m, (len(p), 2))  # GNSS jitter: not exactly collinear
    return p


def measure(
    model: MeasurementModel,
    sensors: FloatArray,
    target: FloatArray,
    rng: np.random.Generator,
    *,
    outlier_fraction: float = 0.0,
) -> list[Measurement]:
    z = model.predict_many(sensors, target) + rng.normal(0.0, model.sigma, len(sensors))
    if outlier_fraction:
        bad = rng.random(len(sensors)) < outlier_fraction
        # gross errors: multipath (longer range / weaker RSS) of 5..40 units
        sign = 1.0 if model.kind == "range" else -1.0
        z[bad] += sign * rng.uniform(5.0, 40.0, int(bad.sum()))
    return [
        Measurement(
            time_s=k / RATE_HZ,
            sensor_north_m=float(s[0]),
            sensor_east_m=float(s[1]),
            sensor_down_m=float(s[2]),
            value=float(v),
            kind=model.kind,
        )
        for k, (s, v) in enumerate(zip(sensors, z, strict=True))
    ]


def feed(est: TargetEstimator, ms: list[Measurement]) -> Estimate:
    for m in ms:
        est.update(m)
    e = est.estimate()
    assert e is not None
    return e


def error(e: Estimate, target: FloatArray) -> float:
    return float(np.hypot(e.north_m - target[0], e.east_m - target[1]))


TARGET = np.array([5.0, -3.0])


# --------------------------------------------------------------------------------------------
# Convergence
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["nls", "ekf"])
@pytest.mark.parametrize(("sigma", "tol"), [(0.1, 0.1), (1.0, 0.5)])
def test_converges_on_circle_flight(kind: str, sigma: float, tol: float) -> None:
    model = RangeModel(sigma_m=sigma, max_range_m=200.0)
    rng = np.random.default_rng(7)
    ms = measure(model, circle_path(240), TARGET, rng)
    est = make_estimator(kind, model)  # type: ignore[arg-type]
    e = feed(est, ms)
    assert error(e, TARGET) < tol
    assert not e.ambiguous and e.converged
    assert e.n_measurements == 240 and est.accepted == 240
    assert e.sigma_m < tol  # and it knows it is good


def test_rss_domain_converges() -> None:
    model = RssModel(p0_dbm=-40.0, path_loss_exponent=2.0, d0_m=1.0, sigma_db=2.0, max_range_m=300.0)
    for kind in ("nls", "ekf"):
        rng = np.random.default_rng(11)
        ms = measure(model, circle_path(600), TARGET, rng)
        e = feed(make_estimator(kind, model), ms)
        # CRLB here is ~0.4 m; 1.5 m leaves room for the EKF's linearisation
        assert error(e, TARGET) < 1.5, kind
        assert error(e, TARGET) < 4.0 * e.sigma_m, kind


def test_rss_estimation_beats_range_inversion() -> None:
    """Estimating in dB is unbiased where inverting RSS to ranges first is not (DESIGN.md)."""
    model = RssModel(p0_dbm=-40.0, path_loss_exponent=2.0, d0_m=1.0, sigma_db=4.0, max_range_m=300.0)
    errs_rss, errs_inv = [], []
    for seed in range(4):
        rng = np.random.default_rng(100 + seed)
        sensors = circle_path(250, radius=30.0)
        ms = measure(model, sensors, TARGET, rng)
        errs_rss.append(error(feed(LeastSquaresEstimator(model), ms), TARGET))
        range_model = RangeModel(sigma_m=5.0, max_range_m=1e4)
        inverted = [
            Measurement(
                time_s=m.time_s,
                sensor_north_m=m.sensor_north_m,
                sensor_east_m=m.sensor_east_m,
                sensor_down_m=m.sensor_down_m,
                value=model.to_range(m.value),
                kind="range",
            )
            for m in ms
        ]
        errs_inv.append(error(feed(LeastSquaresEstimator(range_model), inverted), TARGET))
    assert np.median(errs_rss) < np.median(errs_inv)


# --------------------------------------------------------------------------------------------
# Mirror ambiguity and the first fix
# --------------------------------------------------------------------------------------------


def test_single_measurement_gives_circle_estimate() -> None:
    model = RangeModel(sigma_m=0.5, max_range_m=200.0)
    est = LeastSquaresEstimator(model)
    assert est.estimate() is None
    # 10 m up, 25 m slant -> horizontal radius sqrt(625 - 100)
    est.update(
        Measurement(
            time_s=3.0, sensor_north_m=4.0, sensor_east_m=-2.0, sensor_down_m=-10.0, value=25.0,
            kind="range",
        )
    )
    e = est.estimate()
    assert e is not None
    assert (e.north_m, e.east_m) == (4.0, -2.0)  # centre of the circle (documented policy)
    assert e.sigma_m == pytest.approx(math.sqrt(525.0))
    assert e.ambiguous and not e.converged
    assert e.time_s == 3.0 and e.n_measurements == 1


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("target_ne", [(15.0, 20.0), (15.0, -20.0), (-5.0, 12.0), (0.0, -30.0)])
@pytest.mark.parametrize("kind", ["nls", "ekf"])
def test_straight_line_is_ambiguous_then_resolves_to_true_side(
    seed: int, target_ne: tuple[float, float], kind: str
) -> None:
    target = np.array(target_ne)
    model = RangeModel(sigma_m=1.0, max_range_m=200.0)
    rng = np.random.default_rng(seed)
    n_line = 40
    ms = measure(model, line_then_turn(n_line, 30, rng), target, rng)
    est = make_estimator(kind, model)  # type: ignore[arg-type]
    mirror = np.array([target[0], -target[1]])  # across the line of travel (east = 0)
    for m in ms[:n_line]:
        est.update(m)
    e = est.estimate()
    assert e is not None
    assert e.ambiguous and not e.converged
    # the covariance reaches the mirror image: no covariance bound can call this certain
    assert e.sigma_m > 0.8 * abs(target[1])
    # both sides are on the table, whichever was picked
    picked = e.position_ne
    other = np.array(e.alternative_ne) if e.alternative_ne is not None else None
    assert other is not None
    near = sorted([np.hypot(*(picked - target)), np.hypot(*(picked - mirror))])[0]
    assert near < 5.0
    assert min(np.hypot(*(other - target)), np.hypot(*(other - mirror))) < 5.0
    for m in ms[n_line:]:
        est.update(m)
    e = est.estimate()
    assert e is not None
    assert not e.ambiguous
    assert error(e, target) < 1.5
    assert error(e, target) < np.hypot(*(e.position_ne - mirror))


def test_ambiguous_phase_longer_than_window_does_not_poison_prior() -> None:
    """With a tiny window the ambiguous phase is evicted; it must not be linearised on a side."""
    target = np.array([10.0, 18.0])
    model = RangeModel(sigma_m=0.5, max_range_m=200.0)
    rng = np.random.default_rng(5)
    ms = measure(model, line_then_turn(60, 40, rng), target, rng)
    est = LeastSquaresEstimator(model, window_size=20, reservoir_size=8)
    for m in ms[:60]:
        est.update(m)
        assert est.prior_count == 0  # never established while ambiguous
        assert est.working_set_size <= 28
    e = feed(est, ms[60:])
    assert not e.ambiguous
    assert error(e, target) < 1.0
    assert est.prior_count > 0  # eviction into the prior resumed once established


# --------------------------------------------------------------------------------------------
# Outliers and invalid values
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["nls", "ekf"])
@pytest.mark.parametrize("seed", [21, 22, 23])
def test_gross_outliers_barely_change_the_result(kind: str, seed: int) -> None:
    model = RangeModel(sigma_m=0.5, max_range_m=200.0)
    sensors = circle_path(300)
    clean = measure(model, sensors, TARGET, np.random.default_rng(seed))
    dirty = measure(model, sensors, TARGET, np.random.default_rng(seed), outlier_fraction=0.1)
    e_clean = feed(make_estimator(kind, model), clean)  # type: ignore[arg-type]
    est = make_estimator(kind, model)  # type: ignore[arg-type]
    e_dirty = feed(est, dirty)
    err_clean, err_dirty = error(e_clean, TARGET), error(e_dirty, TARGET)
    assert err_dirty <= max(1.1 * err_clean, err_clean + 0.2)
    assert est.rejected_gated > 10  # the gate did the work, and counted it
    assert e_dirty.rejected == est.rejected_gated + est.rejected_invalid


@pytest.mark.parametrize("kind", ["nls", "ekf"])
def test_invalid_values_rejected_and_counted(kind: str) -> None:
    model = RangeModel(sigma_m=0.2, max_range_m=100.0)
    rng = np.random.default_rng(3)
    ms = measure(model, circle_path(120), TARGET, rng)
    good = feed(make_estimator(kind, model), ms)  # type: ignore[arg-type]
    est = make_estimator(kind, model)  # type: ignore[arg-type]
    bad_values = [math.nan, math.inf, -math.inf, 0.0, -3.0, 150.0]
    n_bad = 0
    for k, m in enumerate(ms):
        est.update(m)
        if k % 10 == 5:
            v = bad_values[n_bad % len(bad_values)]
            r = est.update(
                Measurement(
                    time_s=m.time_s, sensor_north_m=m.sensor_north_m,
                    sensor_east_m=m.sensor_east_m, sensor_down_m=m.sensor_down_m, value=v,
                    kind="range",
                )
            )
            n_bad += 1
            assert not r.accepted and r.reason == "invalid" and r.detail
    r = est.update(
        Measurement(
            time_s=99.0, sensor_north_m=math.nan, sensor_east_m=0.0, sensor_down_m=-10.0,
            value=20.0, kind="range",
        )
    )
    assert not r.accepted and r.reason == "invalid"
    e = est.estimate()
    assert e is not None
    assert est.rejected_invalid == n_bad + 1 and est.accepted == len(ms)
    assert e.rejected == n_bad + 1
    # invalid values never reached the solver: bit-identical to the clean run
    assert (e.north_m, e.east_m) == (good.north_m, good.east_m)
    np.testing.assert_array_equal(e.cov, good.cov)


def test_wrong_kind_is_an_input_error() -> None:
    est = LeastSquaresEstimator(RangeModel(sigma_m=1.0, max_range_m=100.0))
    with pytest.raises(InputError):
        est.update(
            Measurement(
                time_s=0.0, sensor_north_m=0.0, sensor_east_m=0.0, sensor_down_m=-5.0,
                value=-60.0, kind="rss",
            )
        )


def test_update_result_keeps_innovation_for_logs() -> None:
    model = RangeModel(sigma_m=0.5, max_range_m=200.0)
    rng = np.random.default_rng(9)
    ms = measure(model, circle_path(60), TARGET, rng)
    est = LeastSquaresEstimator(model)
    feed(est, ms)
    e = est.estimate()
    assert e is not None and est.established
    m = ms[-1]
    outlier = Measurement(
        time_s=m.time_s + 0.5, sensor_north_m=m.sensor_north_m, sensor_east_m=m.sensor_east_m,
        sensor_down_m=m.sensor_down_m, value=model.predict(m.sensor_ned, TARGET) + 10.0,
        kind="range",
    )
    r = est.update(outlier)
    assert not r.accepted and r.reason == "gated"
    expected_nu = outlier.value - model.predict(outlier.sensor_ned, e.position_ne)
    assert r.innovation == pytest.approx(expected_nu)
    h = model.jacobian(outlier.sensor_ned, e.position_ne)
    assert r.innovation_var == pytest.approx(h @ e.cov @ h + 0.25)
    assert r.mahalanobis == pytest.approx(abs(expected_nu) / math.sqrt(r.innovation_var))
    assert est.last_result is r
    assert est.estimate() is not e  # a new value with the new rejected count ...
    assert e.rejected == 0  # ... the one handed out earlier did not change


def test_gate_lockout_recovers() -> None:
    """If the world disagrees with the fix for long, the estimator re-solves instead of locking."""
    model = RangeModel(sigma_m=0.3, max_range_m=200.0)
    rng = np.random.default_rng(4)
    first = measure(model, circle_path(80), TARGET, rng)
    moved = np.array([-6.0, 9.0])  # the beacon was moved (or the first fix was wrong)
    later = measure(model, circle_path(400)[80:], moved, rng)
    for kind in ("nls", "ekf"):
        est = make_estimator(kind, model, window_size=60)
        feed(est, first)
        e = feed(est, later)
        assert error(e, moved) < 1.0, kind
        assert est.lockout_recoveries >= 1, kind


# --------------------------------------------------------------------------------------------
# Bounded cost, determinism, covariance
# --------------------------------------------------------------------------------------------


def test_working_set_bounded_over_a_long_mission() -> None:
    model = RangeModel(sigma_m=0.5, max_range_m=300.0)
    rng = np.random.default_rng(12)
    ms = measure(model, circle_path(3600, radius=25.0), TARGET, rng)
    est = LeastSquaresEstimator(model, window_size=200, reservoir_size=32)
    sizes = []
    for m in ms:
        est.update(m)
        sizes.append(est.working_set_size)
    assert max(sizes) <= 232
    assert est.prior_count > 3000  # the rest is summarised, not dropped
    e = est.estimate()
    assert e is not None
    assert error(e, TARGET) < 0.1
    # the prior's information accounts for most of the confidence
    assert np.linalg.eigvalsh(est.prior_information)[0] > 0.5 * np.linalg.eigvalsh(
        np.linalg.inv(e.cov)
    )[0]


@pytest.mark.parametrize("kind", ["nls", "ekf"])
def test_deterministic(kind: str) -> None:
    model = RangeModel(sigma_m=1.0, max_range_m=200.0)
    ms = measure(model, line_then_turn(30, 30, np.random.default_rng(1)), TARGET,
                 np.random.default_rng(2), outlier_fraction=0.1)
    runs = []
    for _ in range(2):
        est = make_estimator(kind, model)  # type: ignore[arg-type]
        trace = []
        for m in ms:
            r = est.update(m)
            e = est.estimate()
            assert e is not None
            trace.append((r.accepted, e.north_m, e.east_m, e.cov.tobytes(), e.ambiguous))
        runs.append(trace)
    assert runs[0] == runs[1]
    est.reset()
    assert est.estimate() is None and est.accepted == 0 and est.rejected_gated == 0


def test_ekf_and_nls_agree_on_clean_data() -> None:
    model = RangeModel(sigma_m=0.3, max_range_m=200.0)
    for seed in range(3):
        ms = measure(model, circle_path(300), TARGET, np.random.default_rng(seed))
        e_nls = feed(LeastSquaresEstimator(model), ms)
        e_ekf = feed(EkfEstimator(model), ms)
        assert np.hypot(*(e_nls.position_ne - e_ekf.position_ne)) < 0.05
        np.testing.assert_allclose(e_ekf.cov, e_nls.cov, rtol=0.5, atol=1e-4)


def test_nls_covariance_is_consistent() -> None:
    """Errors vs the reported covariance over seeded trials (loose statistical check).

    In 2-D, d² = eᵀP⁻¹e is χ²(2) for a consistent covariance: E[d²] = 2, P(d² ≤ 1) ≈ 39 % (the
    1-σ ellipse), P(d² ≤ 2.28) ≈ 68 %, and each axis is within its 1-σ in ≈ 68 %. Bounds are
    ~3 binomial σ wide for 40 trials: an over-confident covariance (×1/4) fails the lower ones,
    a uselessly inflated one (×4) the upper ones. (200 trials give E[d²] ≈ 2.03.)
    """
    model = RangeModel(sigma_m=1.0, max_range_m=200.0)
    d2, per_axis = [], []
    for seed in range(40):
        rng = np.random.default_rng(1000 + seed)
        ms = measure(model, circle_path(80, radius=15.0), TARGET, rng)
        e = feed(LeastSquaresEstimator(model), ms)
        err = e.position_ne - TARGET
        d2.append(float(err @ np.linalg.solve(e.cov, err)))
        per_axis += list(np.abs(err) <= np.sqrt(np.diag(e.cov)))
    d2_arr = np.array(d2)
    assert 1.0 <= float(np.mean(d2_arr)) <= 3.5
    assert 0.15 <= np.mean(d2_arr <= 1.0) <= 0.65
    assert 0.45 <= np.mean(d2_arr <= 2.279) <= 0.9
    assert 0.55 <= np.mean(per_axis) <= 0.85


# --------------------------------------------------------------------------------------------
# Values, options, pure functions
# --------------------------------------------------------------------------------------------


def test_estimate_value() -> None:
    cov = np.array([[4.0, 1.0], [1.0, 2.0]])
    e = Estimate(
        north_m=1.0, east_m=2.0, cov=cov, n_measurements=3, time_s=1.5, converged=True, rejected=0
    )
    cov[0, 0] = 100.0  # the estimate holds its own copy
    assert e.cov[0, 0] == 4.0
    with pytest.raises(ValueError):
        e.cov[0, 0] = 1.0  # read-only
    assert e.sigma_m == pytest.approx(math.sqrt(np.linalg.eigvalsh([[4.0, 1.0], [1.0, 2.0]])[-1]))
    assert not e.ambiguous and e.alternative_ne is None
    with pytest.raises(ValueError):
        Estimate(
            north_m=0.0, east_m=0.0, cov=np.eye(3), n_measurements=0, time_s=0.0,
            converged=False, rejected=0,
        )


def test_factory_and_options() -> None:
    model = RangeModel(sigma_m=1.0, max_range_m=100.0)
    assert isinstance(make_estimator("nls", model), LeastSquaresEstimator)
    assert isinstance(make_estimator("ekf", model, process_noise_m2_s=0.0), EkfEstimator)
    assert isinstance(make_estimator("nls", model), TargetEstimator)
    with pytest.raises(ValueError):
        make_estimator("ukf", model)  # type: ignore[arg-type]
    for bad in ({"window_size": 1}, {"gate_k": 0.0}, {"huber_k": math.nan}, {"window_size": 2.5}):
        with pytest.raises(ValueError):
            LeastSquaresEstimator(model, **bad)
    with pytest.raises(ValueError):
        EkfEstimator(model, process_noise_m2_s=-1.0)
    with pytest.raises(TypeError):
        EkfEstimator(model, no_such_option=1)


def test_pure_ekf_update_matches_hand_equations() -> None:
    x = np.array([1.0, 2.0])
    p = np.array([[2.0, 0.3], [0.3, 1.0]])
    h = np.array([0.6, 0.8])
    r_var = 0.5
    z, z_pred = 10.0, 9.0
    step = ekf_update(x, p, z, z_pred=z_pred, h=h, r_var=r_var)
    s = h @ p @ h + r_var
    k = p @ h / s
    ikh = np.eye(2) - np.outer(k, h)
    np.testing.assert_allclose(step.x, x + k * (z - z_pred))
    np.testing.assert_allclose(step.p, ikh @ p @ ikh.T + r_var * np.outer(k, k))
    np.testing.assert_allclose(step.gain, k)
    assert step.innovation.nu == 1.0 and step.innovation.s == pytest.approx(s)
    assert step.innovation.mahalanobis == pytest.approx(1.0 / math.sqrt(s))
    x2, p2 = ekf_predict(x, p, 0.1 * np.eye(2))
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_allclose(p2, p + 0.1 * np.eye(2))


def test_pure_functions_reject_bad_dimensions() -> None:
    with pytest.raises(ValueError):
        ekf_update(np.zeros(3), np.eye(2), 1.0, z_pred=1.0, h=np.zeros(2), r_var=1.0)
    with pytest.raises(ValueError):
        ekf_update(np.zeros(2), np.eye(2), 1.0, z_pred=1.0, h=np.zeros(3), r_var=1.0)
    with pytest.raises(ValueError):
        ekf_predict(np.zeros(2), np.eye(3), np.eye(2))
    with pytest.raises(ValueError):
        innovation(1.0, 1.0, np.zeros(2), np.eye(3), 1.0)
    model = RangeModel(sigma_m=1.0, max_range_m=100.0)
    with pytest.raises(ValueError):
        gauss_newton(model, np.zeros((4, 2)), np.ones(4), np.zeros(2))
    with pytest.raises(ValueError):
        gauss_newton(model, np.zeros((4, 3)), np.ones(3), np.zeros(2))


def test_gauss_newton_against_scipy() -> None:
    """Reference oracle: scipy's least_squares with the same Huber loss finds the same point."""
    from scipy.optimize import least_squares

    model = RangeModel(sigma_m=0.5, max_range_m=200.0)
    rng = np.random.default_rng(8)
    sensors = circle_path(50)
    ms = measure(model, sensors, TARGET, rng, outlier_fraction=0.1)
    z = np.array([m.value for m in ms])
    ours = gauss_newton(model, sensors, z, np.array([1.0, 1.0]), huber_k=1.5)

    def resid(x: FloatArray) -> FloatArray:
        return (z - model.predict_many(sensors, x)) / model.sigma

    ref = least_squares(resid, np.array([1.0, 1.0]), loss="huber", f_scale=1.5, xtol=1e-12)
    assert ours.converged
    np.testing.assert_allclose(ours.x, ref.x, atol=1e-3)
