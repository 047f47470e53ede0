"""RSS beacons as they come in the field: an unknown path loss, the search area as a prior, an
honest covariance when the model is only roughly right, bad samples, and high rates.

Each test says what it would catch. Scenarios are simulated with seeded generators: a spiral
out from near the beacon (the vehicle's first minutes), 10 m up, 2 Hz unless stated.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rss_beacon import ALT_M, AREA, PRIORS, TARGET, TRUTH, FloatArray, spiral

from companion.estimation import EkfEstimator, Estimate, LeastSquaresEstimator, Measurement, make_estimator
from companion.estimation.gauss_newton import correlation_time, full_covariance
from companion.estimation.state import StateModel, position_information, profile_params
from companion.maths.measurement import RangeModel, RssModel


def readings(sensors: FloatArray, z: FloatArray, rate_hz: float = 2.0) -> list[Measurement]:
    return [
        Measurement(time_s=k / rate_hz, sensor_north_m=float(s[0]), sensor_east_m=float(s[1]),
                    sensor_down_m=float(s[2]), value=float(v), kind="rss")
        for k, (s, v) in enumerate(zip(sensors, z, strict=True))
    ]


def feed(est: LeastSquaresEstimator | EkfEstimator, ms: list[Measurement]) -> Estimate:
    for m in ms:
        est.update(m)
    e = est.estimate()
    assert e is not None
    return e


def error(e: Estimate, target: FloatArray = TARGET) -> float:
    return float(np.hypot(e.north_m - target[0], e.east_m - target[1]))


def d2(e: Estimate, target: FloatArray = TARGET) -> float:
    """Squared Mahalanobis distance of the error: χ²(2) if the covariance is right (3 σ: 11.83)."""
    err = e.position_ne - target
    return float(err @ np.linalg.solve(e.cov, err))


CHI2_2_3SIGMA = 11.83  # P(χ²(2) <= 11.83) = 99.73 %, the 2-D "within 3 σ"


def shadowing_field(rng: np.random.Generator, sigma_db: float, length_m: float, m: int = 64):
    """A Gaussian random field of log-normal shadowing fixed to the ground (random Fourier
    features: squared-exponential correlation of length ``length_m``)."""
    w = rng.normal(0.0, 1.0 / length_m, (m, 2))
    phase = rng.uniform(0.0, 2.0 * math.pi, m)
    return lambda ne: sigma_db * math.sqrt(2.0 / m) * np.cos(ne @ w.T + phase).sum(axis=1)


# --------------------------------------------------------------------------------------------
# Known path loss: today's estimator, bit for bit
# --------------------------------------------------------------------------------------------


def _golden_scenario(kind: str) -> tuple[RssModel | RangeModel, list[Measurement]]:
    rng = np.random.default_rng(3)
    sensors = spiral(240)
    model: RssModel | RangeModel = (
        RssModel(p0_dbm=-40.0, path_loss_exponent=2.2, d0_m=1.0, sigma_db=2.0, max_range_m=300.0)
        if kind == "rss" else RangeModel(sigma_m=0.5, max_range_m=300.0))
    z = model.predict_many(sensors, TARGET) + rng.normal(0.0, model.sigma, len(sensors))
    return model, [
        Measurement(time_s=k / 2.0, sensor_north_m=float(s[0]), sensor_east_m=float(s[1]),
                    sensor_down_m=float(s[2]), value=float(v), kind=kind)
        for k, (s, v) in enumerate(zip(sensors, z, strict=True))
    ]


#: (north, east, cov_nn, cov_ne, cov_ee) after the golden scenario, from the estimator before the
#: path loss became an unknown (commit 74cf468; tools: the same scenario on that checkout).
GOLDEN = {
    ("range", "nls"): (9.028525961774239, -13.933435672596113, 0.003326511248077304,
                       0.0005365512245351029, 0.00265094099990231),
    ("range", "ekf"): (8.997764708748397, -14.363058842553874, 0.0034759065540352183,
                       8.740477979495196e-05, 0.002420416691872141),
    ("rss", "nls"): (9.128792681330747, -14.657363407672106, 0.27077231545083325,
                     -0.0011640695217150399, 0.23823399785576355),
    ("rss", "ekf"): (10.272984017003056, -16.211790198317885, 0.2064135135720863,
                     0.03699445416821231, 0.35543137021084475),
}


@pytest.mark.parametrize(("kind", "estimator"), sorted(GOLDEN))
def test_known_path_loss_and_range_reproduce_the_estimator_before(kind: str, estimator: str) -> None:
    """Spreads 0 (and range input) must stay the 2-D estimator: same fix, same covariance.

    Catches any change of arithmetic on the path the paper results and today's RSS configs
    take (asserted to 1e-12 relative so that another BLAS does not fail it; on this venv the
    trace is bit-identical, see docs/rss.md)."""
    model, ms = _golden_scenario(kind)
    e = feed(make_estimator(estimator, model), ms)  # type: ignore[arg-type]
    got = (e.north_m, e.east_m, float(e.cov[0, 0]), float(e.cov[0, 1]), float(e.cov[1, 1]))
    assert got == pytest.approx(GOLDEN[(kind, estimator)], rel=1e-12, abs=1e-15)
    if kind == "rss":
        assert (e.p0_dbm, e.path_loss_exponent) == (-40.0, 2.2)
        assert (e.p0_sigma_db, e.path_loss_exponent_sigma) == (0.0, 0.0)
    else:
        assert e.p0_dbm is None and e.path_loss_exponent is None
    assert not e.outside_area_pull and e.cov_scale == 1.0


def test_state_follows_the_spreads() -> None:
    """The unknowns are the position plus each parameter whose spread is > 0, in order."""
    base = dict(p0_dbm=-40.0, path_loss_exponent=2.5, d0_m=1.0, sigma_db=3.0, max_range_m=300.0)
    assert StateModel.of(RssModel(**base)).free == ()
    assert StateModel.of(RssModel(**base, p0_spread_db=8.0)).free == ("p0",)
    assert StateModel.of(RssModel(**base, path_loss_exponent_spread=0.5)).free == ("n",)
    both = StateModel.of(RssModel(**base, p0_spread_db=8.0, path_loss_exponent_spread=0.5))
    assert both.free == ("p0", "n") and both.dim == 4
    assert StateModel.of(RangeModel(sigma_m=1.0, max_range_m=100.0)).dim == 2


# --------------------------------------------------------------------------------------------
# Unknown path loss
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_issue_14_case_unknown_path_loss_localizes(seed: int) -> None:
    """Issue #14: beacon P0 −46 dBm, n 2.4; configured −40 ± 8, 2.5 ± 0.6.

    Before, with P0 and n taken as known (−40, 2.0), the fix after 240 s was 69 m off with a
    1-σ of 5.9 m. Now the estimate is within a few metres, within 3 σ of its own covariance, and
    P0 and n are estimated within 3 σ of the beacon's."""
    rng = np.random.default_rng(seed)
    sensors = spiral(480)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, TRUTH.sigma_db, len(sensors))
    est = LeastSquaresEstimator(PRIORS, area=AREA, inflate_covariance=True)
    e = feed(est, readings(sensors, z))
    assert error(e) < 4.0
    assert d2(e) < CHI2_2_3SIGMA
    assert e.p0_dbm is not None and e.p0_sigma_db is not None and e.p0_sigma_db > 0
    assert e.path_loss_exponent is not None and e.path_loss_exponent_sigma is not None
    assert abs(e.p0_dbm - TRUTH.p0_dbm) < 3.0 * e.p0_sigma_db
    assert abs(e.path_loss_exponent - TRUTH.path_loss_exponent) < 3.0 * e.path_loss_exponent_sigma
    assert not e.ambiguous and not e.outside_area_pull


def test_issue_14_case_known_wrong_model_is_held_in_the_area_and_reported(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The same data with the path loss taken as known and wrong: the data pull the fix far out
    of the area (69 m in the issue). With the area as a prior it stays within the box, is
    flagged ``outside_area_pull`` (not converged) and a warning is logged, once."""
    rng = np.random.default_rng(0)
    sensors = spiral(480)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, TRUTH.sigma_db, len(sensors))
    wrong = RssModel(p0_dbm=-40.0, path_loss_exponent=2.0, d0_m=1.0, sigma_db=3.0, max_range_m=300.0)
    free = feed(LeastSquaresEstimator(wrong), readings(sensors, z))
    assert not (AREA[0] <= free.north_m <= AREA[1] and AREA[2] <= free.east_m <= AREA[3])
    est = LeastSquaresEstimator(wrong, area=AREA, inflate_covariance=True)
    pulled_any = False
    with caplog.at_level(logging.WARNING, logger="companion.estimation.least_squares"):
        for m in readings(sensors, z):
            est.update(m)
            e = est.estimate()
            assert e is not None
            assert AREA[0] <= e.north_m <= AREA[1] and AREA[2] <= e.east_m <= AREA[3]
            pulled_any |= e.outside_area_pull
    e = est.estimate()
    assert e is not None and e.outside_area_pull and not e.converged
    assert pulled_any
    warnings = [r for r in caplog.records if "beacon outside the search area?" in r.getMessage()]
    assert len(warnings) == 1
    # and with the path loss unknown the same data do not pull at all
    e_unknown = feed(LeastSquaresEstimator(PRIORS, area=AREA, inflate_covariance=True),
                     readings(sensors, z))
    assert not e_unknown.outside_area_pull


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), b=st.floats(-10.0, 10.0))
def test_p0_offset_moves_the_p0_estimate_by_the_offset(seed: int, b: float) -> None:
    """Readings b dB stronger and a prior b dB higher: the same position, P0̂ + b.

    z is linear in P0 and the prior moves with it, so the cost is the same function of
    (x, P0 − b): catches a P0 that is not a true unknown (e.g. fixed somewhere to the nominal)."""
    rng = np.random.default_rng(seed)
    sensors = spiral(100)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, 3.0, len(sensors))
    shifted = RssModel(p0_dbm=PRIORS.p0_dbm + b, path_loss_exponent=2.5, d0_m=1.0, sigma_db=3.0,
                       max_range_m=300.0, p0_spread_db=8.0, path_loss_exponent_spread=0.6)
    e0 = feed(LeastSquaresEstimator(PRIORS), readings(sensors, z))
    e1 = feed(LeastSquaresEstimator(shifted), readings(sensors, z + b))
    assert e0.p0_dbm is not None and e1.p0_dbm is not None
    assert e1.p0_dbm - e0.p0_dbm == pytest.approx(b, abs=1e-3)
    assert error(e1, e0.position_ne) < 1e-3
    assert e1.path_loss_exponent == pytest.approx(e0.path_loss_exponent, abs=1e-4)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_nearly_known_p0_is_the_known_estimator(seed: int) -> None:
    """P0 unknown with a prior of 1e-4 dB and n known: the 3-unknown solve must land where the
    2-D one does, within the solver's tolerance (each stops within 1 % of the 1-σ of the
    minimum). Catches a Jacobian column, prior or Schur error in the extended state that the 2-D
    path does not share."""
    rng = np.random.default_rng(seed)
    sensors = spiral(100)
    known = RssModel(p0_dbm=-46.0, path_loss_exponent=2.4, d0_m=1.0, sigma_db=3.0, max_range_m=300.0)
    tight = RssModel(p0_dbm=-46.0, path_loss_exponent=2.4, d0_m=1.0, sigma_db=3.0, max_range_m=300.0,
                     p0_spread_db=1e-4)
    z = known.predict_many(sensors, TARGET) + rng.normal(0.0, 3.0, len(sensors))
    e2 = feed(LeastSquaresEstimator(known), readings(sensors, z))
    e3 = feed(LeastSquaresEstimator(tight), readings(sensors, z))
    assert error(e3, e2.position_ne) < 0.02 * e2.sigma_m + 1e-4
    np.testing.assert_allclose(e3.cov, e2.cov, rtol=0.02, atol=1e-9)
    assert e3.p0_dbm == pytest.approx(-46.0, abs=1e-3)


def test_position_covariance_is_the_marginal_and_wider_than_the_conditional() -> None:
    """Estimate.cov is the position block of the full inverse information (the Schur
    complement's inverse), and never narrower than the covariance with P0 and n known at their
    estimates: not knowing them costs position information."""
    rng = np.random.default_rng(4)
    sensors = spiral(300)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, 3.0, len(sensors))
    est = LeastSquaresEstimator(PRIORS)  # no inflation: the information itself
    e = feed(est, readings(sensors, z))
    full = est.state_estimate()
    assert full is not None
    theta, cov_full = full
    np.testing.assert_allclose(e.cov, cov_full[:2, :2], rtol=1e-12)
    reg = est.state_model.regulariser()
    info = np.linalg.inv(cov_full) - reg
    np.testing.assert_allclose(np.linalg.inv(position_information(info) + reg[:2, :2]), e.cov, rtol=1e-6)
    conditional = np.linalg.inv(info[:2, :2] + reg[:2, :2])
    assert np.linalg.eigvalsh(e.cov - conditional)[0] >= -1e-12
    assert np.trace(e.cov) > 1.2 * np.trace(conditional)
    assert e.p0_sigma_db == pytest.approx(math.sqrt(cov_full[2, 2]))
    assert e.path_loss_exponent_sigma == pytest.approx(math.sqrt(cov_full[3, 3]))
    assert (e.p0_dbm, e.path_loss_exponent) == (theta[2], theta[3])


def test_profiled_parameters_are_the_linear_least_squares() -> None:
    """profile_params (the seeds' P0 and n) against numpy's lstsq on the augmented system."""
    rng = np.random.default_rng(6)
    sensors = spiral(80)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, 3.0, len(sensors))
    state = StateModel.of(PRIORS)
    lam, eta, c = state.param_prior()
    positions = np.array([[9.0, -14.0], [0.0, 0.0], [5.0, 5.0]])  # n stays inside its bounds
    got = profile_params(state, sensors, z, positions, (lam, eta, c))
    for pos, theta in zip(positions, got, strict=True):
        r = np.sqrt(((sensors[:, :2] - pos) ** 2).sum(axis=1) + ALT_M**2)
        loss = 10.0 * np.log10(r)
        a = np.vstack([np.stack((np.ones_like(loss), -loss), axis=1) / 3.0,
                       np.diag(1.0 / state.spreads())])
        b = np.concatenate((z / 3.0, state.nominal() / state.spreads()))
        ref, *_ = np.linalg.lstsq(a, b, rcond=None)
        np.testing.assert_allclose(theta[2:], ref, rtol=1e-9)
        np.testing.assert_array_equal(theta[:2], pos)


def test_ekf_with_unknown_path_loss() -> None:
    """The EKF runs on the same extended state and agrees with least squares."""
    rng = np.random.default_rng(1)
    sensors = spiral(480)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, 3.0, len(sensors))
    e_ekf = feed(EkfEstimator(PRIORS, area=AREA, inflate_covariance=True), readings(sensors, z))
    e_nls = feed(LeastSquaresEstimator(PRIORS, area=AREA, inflate_covariance=True), readings(sensors, z))
    assert error(e_ekf) < 4.0 and d2(e_ekf) < CHI2_2_3SIGMA
    assert error(e_ekf, e_nls.position_ne) < 2.0
    assert e_ekf.p0_dbm is not None and abs(e_ekf.p0_dbm - TRUTH.p0_dbm) < 3 * (e_ekf.p0_sigma_db or 0)


# --------------------------------------------------------------------------------------------
# An honest covariance when the model is only roughly right
# --------------------------------------------------------------------------------------------


def _roughly_right(seed: int, inflate: bool, *, white_db: float, shadow_db: float,
                   pattern_db: float, n: int = 240) -> Estimate:
    rng = np.random.default_rng(seed)
    sensors = spiral(n)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, white_db, n)
    if shadow_db:
        z += shadowing_field(rng, shadow_db, 6.0)(sensors[:, :2])
    if pattern_db:  # an antenna pattern: a bias that depends on the bearing from the beacon
        bearing = np.arctan2(sensors[:, 1] - TARGET[1], sensors[:, 0] - TARGET[0])
        z += pattern_db * np.cos(bearing - rng.uniform(0.0, 2.0 * math.pi))
    return feed(LeastSquaresEstimator(PRIORS, area=AREA, inflate_covariance=inflate),
                readings(sensors, z))


def test_noise_larger_than_configured_is_absorbed_by_the_chi2_scale() -> None:
    """The beacon's noise is 6 dB, the configuration says 3: χ²/dof ≈ 4 widens the covariance
    by about that, and the errors are within 3 σ again (they are not without the scale)."""
    inflated = [_roughly_right(s, True, white_db=6.0, shadow_db=0.0, pattern_db=0.0) for s in range(5)]
    plain = [_roughly_right(s, False, white_db=6.0, shadow_db=0.0, pattern_db=0.0) for s in range(5)]
    scales = [e.cov_scale for e in inflated]
    assert all(2.5 < s < 6.0 for s in scales), scales
    assert sum(d2(e) < CHI2_2_3SIGMA for e in inflated) == 5
    assert float(np.mean([d2(e) for e in inflated])) < 4.0
    assert float(np.mean([d2(e) for e in plain])) > 1.5 * float(np.mean([d2(e) for e in inflated]))


def test_shadowing_and_antenna_pattern_keep_the_covariance_honest() -> None:
    """Log-normal shadowing fixed to the ground (3 dB, 6 m correlation) and a 2 dB antenna
    pattern on 2 dB noise, configured σ 3 dB: the residuals are correlated along the track and
    the correlation time widens the covariance. Without it most fixes are far outside 3 σ (the
    errors are metres, the 1-σ decimetres); with it most are within."""
    seeds = range(5)
    inflated = [_roughly_right(s, True, white_db=2.0, shadow_db=3.0, pattern_db=2.0) for s in seeds]
    plain = [_roughly_right(s, False, white_db=2.0, shadow_db=3.0, pattern_db=2.0) for s in seeds]
    d2_inflated, d2_plain = [d2(e) for e in inflated], [d2(e) for e in plain]
    assert sum(v < CHI2_2_3SIGMA for v in d2_inflated) >= 4, d2_inflated
    assert sum(v < CHI2_2_3SIGMA for v in d2_plain) <= 2, d2_plain
    assert np.median(d2_plain) > 3.0 * np.median(d2_inflated)
    assert sum(e.cov_scale > 3.0 for e in inflated) >= 3  # (the others: a wide fix already)


def test_correct_model_is_not_widened() -> None:
    """White noise of the configured σ: the scale stays 1 (χ²/dof ≤ 1, no correlation beyond
    chance), so a right model localizes as fast as without the inflation."""
    for seed in range(3):
        e = _roughly_right(seed, True, white_db=3.0, shadow_db=0.0, pattern_db=0.0)
        assert e.cov_scale < 1.15, (seed, e.cov_scale)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(50, 600))
def test_correlation_time_of_white_noise_is_one(seed: int, n: int) -> None:
    """White residuals: τ = 1 unless one lag beats its 2-σ threshold by chance (then barely)."""
    e = np.random.default_rng(seed).normal(size=n)
    assert 1.0 <= correlation_time(e) < 1.0 + 8.0 / math.sqrt(n)


def test_correlation_time_of_an_ar1_process() -> None:
    """AR(1) with coefficient a: τ = (1 + a)/(1 − a) (19 at a = 0.9); capped."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(0)
    for a in (0.5, 0.8, 0.9):
        e = lfilter([1.0], [1.0, -a], rng.normal(size=100_000))  # e_k = a e_(k-1) + w_k
        assert correlation_time(e) == pytest.approx((1 + a) / (1 - a), rel=0.1)
    assert correlation_time(np.ones(400)) == 50.0  # a constant offset: as correlated as it gets


# --------------------------------------------------------------------------------------------
# The search area as a prior, for range too
# --------------------------------------------------------------------------------------------


def test_area_box_changes_nothing_when_the_fix_is_inside() -> None:
    """Range (the paper's case) with the area as a box: while no iterate reaches the edge, the
    bounded solve is the unbounded one, bit for bit."""
    model, ms = _golden_scenario("range")
    free = LeastSquaresEstimator(model)
    boxed = LeastSquaresEstimator(model, area=AREA)
    for m in ms:
        free.update(m)
        boxed.update(m)
        a, b = free.estimate(), boxed.estimate()
        assert a is not None and b is not None
        assert (a.north_m, a.east_m) == (b.north_m, b.east_m)
        np.testing.assert_array_equal(a.cov, b.cov)


def test_bad_area_is_refused() -> None:
    model = RangeModel(sigma_m=1.0, max_range_m=100.0)
    for bad in ((0.0, -1.0, 0.0, 1.0), (0.0, 1.0, 2.0, 2.0), (0.0, math.nan, 0.0, 1.0)):
        with pytest.raises(ValueError):
            LeastSquaresEstimator(model, area=bad)


# --------------------------------------------------------------------------------------------
# Bad samples
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["nls", "ekf"])
def test_nan_inf_and_too_strong_rss_are_counted_and_dropped(kind: str) -> None:
    """NaN, +inf and readings above P0 + 30 dB never reach the solver: each is rejected as
    invalid with a reason, counted, and the fix is the clean run's, bit for bit."""
    rng = np.random.default_rng(2)
    sensors = spiral(120)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, 3.0, len(sensors))
    ms = readings(sensors, z)
    clean = feed(make_estimator(kind, PRIORS, area=AREA), ms)  # type: ignore[arg-type]
    est = make_estimator(kind, PRIORS, area=AREA)  # type: ignore[arg-type]
    bad = [math.nan, math.inf, PRIORS.p0_dbm + 30.5, 25.0]
    n_bad = 0
    for k, m in enumerate(ms):
        est.update(m)
        if k % 15 == 7:
            v = bad[n_bad % len(bad)]
            r = est.update(Measurement(time_s=m.time_s, sensor_north_m=m.sensor_north_m,
                                       sensor_east_m=m.sensor_east_m, sensor_down_m=m.sensor_down_m,
                                       value=v, kind="rss"))
            n_bad += 1
            assert not r.accepted and r.reason == "invalid" and r.detail
    e = est.estimate()
    assert e is not None
    assert est.rejected_invalid == n_bad and e.rejected == n_bad
    assert (e.north_m, e.east_m, e.p0_dbm) == (clean.north_m, clean.east_m, clean.p0_dbm)


# --------------------------------------------------------------------------------------------
# Beacons at 10 Hz: bounded work
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("offset_m", [10.0, 0.0])
def test_ten_hertz_for_ten_minutes_keeps_the_working_set_bounded(offset_m: float) -> None:
    """6000 readings at 10 Hz with P0 and n unknown, on a circle of 12 m radius whose centre is
    ``offset_m`` from the beacon: the working set stays within window + reservoir, the rest is
    folded into the prior (4 × 4 information and the 5 × 5 bilinear term), and the fix is good
    and honest. Off-centre the range varies (2-22 m) and n is learnt; centred on the beacon the
    range is constant and n is never told apart from P0 (its 1-σ stays near the prior's): the
    fold, exact in the path loss, must not pretend otherwise."""
    rng = np.random.default_rng(8)
    n = 6000
    t = np.arange(n) / 10.0
    ang = 0.05 * t
    sensors = np.stack((TARGET[0] + offset_m + 12.0 * np.cos(ang), TARGET[1] + 12.0 * np.sin(ang),
                        np.full(n, -ALT_M)), axis=1)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, 3.0, n)
    est = LeastSquaresEstimator(PRIORS, window_size=400, reservoir_size=64, area=AREA,
                                inflate_covariance=True)
    biggest = 0
    for m in readings(sensors, z, rate_hz=10.0):
        est.update(m)
        biggest = max(biggest, est.working_set_size)
    assert biggest <= 464
    assert est.prior_count > 4000
    assert est.prior_information.shape == (4, 4)
    e = est.estimate()
    assert e is not None and error(e) < 1.0 and d2(e) < CHI2_2_3SIGMA
    assert e.path_loss_exponent_sigma is not None
    if offset_m:
        assert e.path_loss_exponent_sigma < 0.2
    else:
        assert e.path_loss_exponent_sigma > 0.3


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_folded_readings_are_exact_in_the_path_loss(seed: int) -> None:
    """A reading folded in at θ_lin (bilinear_row) reproduces its residual exactly for any P0 and
    n at the linearisation position, and to first order in the position away from it; the
    fold's cost is Σ of those residuals squared."""
    from companion.estimation.state import bilinear_row, bilinear_terms

    rng = np.random.default_rng(seed)
    state = StateModel.of(PRIORS)
    sensors = np.column_stack((rng.uniform(-30, 30, (20, 2)), np.full(20, -ALT_M)))
    z = rng.uniform(-90.0, -50.0, 20)
    x_lin = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), -46.0, 2.4])
    rows = np.array([bilinear_row(state, s, float(v), x_lin) for s, v in zip(sensors, z, strict=True)])
    m = rows.T @ rows
    theta = np.array([x_lin[0], x_lin[1], rng.uniform(-60, -30), rng.uniform(1.5, 4.0)])
    exact = z - state.predict_many(sensors, theta)  # σ·e at θ
    u, _ = bilinear_terms(state, theta)
    np.testing.assert_allclose(rows @ u, exact, rtol=1e-9, atol=1e-9)
    assert float(u @ m @ u) == pytest.approx(float(exact @ exact), rel=1e-9)
    # a step of 1 cm in position: first-order agreement
    theta2 = theta + np.array([0.01, -0.01, 0.0, 0.0])
    u2, _ = bilinear_terms(state, theta2)
    np.testing.assert_allclose(rows @ u2, z - state.predict_many(sensors, theta2), atol=1e-3)


def test_full_covariance_of_a_position_state_is_the_2d_one() -> None:
    info = np.array([[3.0, 0.5], [0.5, 2.0]])
    state = StateModel.of(RangeModel(sigma_m=1.0, max_range_m=100.0))
    np.testing.assert_array_equal(full_covariance(info, state),
                                  0.5 * (np.linalg.inv(info + np.eye(2) / 1e4)
                                         + np.linalg.inv(info + np.eye(2) / 1e4).T))
