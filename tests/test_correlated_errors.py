"""Errors correlated over the receiver's position (companion/estimation/correlated.py): the
variance components the residuals show, the sandwich covariance, and an estimator fed readings
whose errors are correlated along its track.

Each test says what it would catch.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rss_beacon import AREA, PRIORS, TARGET, TRUTH, FloatArray, spiral
from scipy.signal import lfilter

from companion.config.schema import config_from_dict
from companion.errors import ConfigError
from companion.estimation import Estimate, LeastSquaresEstimator, Measurement
from companion.estimation.correlated import exponential_kernel, sandwich_extra, variance_components
from companion.search.models import make_estimator_from_config, measurement_model

CHI2_2_3SIGMA = 11.829  # 2-D chi-square at the 3-sigma (99.73 %) level


def smooth_regressors(x: FloatArray) -> FloatArray:
    """Columns like an RSS fix's Jacobian on the track: P0 (1), the position (north, east over
    the range²) and n (log range): smooth over the track, so they take a share of a field."""
    r2 = x[:, 0] ** 2 + x[:, 1] ** 2 + x[:, 2] ** 2
    return np.column_stack((np.ones(len(x)), x[:, 0] / r2 * 10.0, x[:, 1] / r2 * 10.0, 0.5 * np.log(r2)))


def fit_residuals(noise: FloatArray, j: FloatArray) -> tuple[FloatArray, ...]:
    """A linear least-squares fit on the regressors j: (ψ = R ε, J, (JᵀJ)⁻¹)."""
    cov = np.linalg.inv(j.T @ j)
    psi = noise - j @ (cov @ (j.T @ noise))
    return psi, j, cov


# --------------------------------------------------------------------------------------------
# Variance components and the sandwich
# --------------------------------------------------------------------------------------------


def test_kernel_is_the_exponential_correlation() -> None:
    x = np.array([[0.0, 0.0, -10.0], [3.0, 4.0, -10.0], [0.0, 0.0, -10.0]])
    k = exponential_kernel(x, 5.0)
    np.testing.assert_allclose(k, [[1, math.exp(-1), 1], [math.exp(-1), 1, math.exp(-1)],
                                   [1, math.exp(-1), 1]])
    with pytest.raises(ValueError):
        exponential_kernel(x, 0.0)


@pytest.mark.parametrize("n", [60, 150, 400])
def test_white_residuals_rarely_show_a_shared_share(n: int) -> None:
    """White errors of variance 1 through a 4-parameter fit, 200 seeds: ĉ_s is significant (above
    2 of its white-noise standard deviations, the estimator's rule) in at most 8 % of them (a
    false alarm widens a right model's covariance; measured 3.7-5.0 %, a one-sided 2-sigma
    Gaussian tail being 2.3 %), and v̂_w averages 1 (a per-seed bound would be a tail event:
    a search over seeds finds one beyond any fixed number of standard deviations)."""
    x = spiral(n)
    kernel, regressors = exponential_kernel(x, 5.0), smooth_regressors(x)
    alarms, white = 0, []
    for seed in range(200):
        psi, j, cov = fit_residuals(np.random.default_rng(seed).normal(size=n), regressors)
        vc = variance_components(psi, j, cov, kernel)
        alarms += bool(vc.significant)
        white.append(vc.white)
    assert alarms <= 16, alarms
    assert abs(float(np.mean(white)) - 1.0) < 0.05


def test_shared_share_is_recovered_though_the_fit_absorbs_part_of_it() -> None:
    """Errors v_w I + c_s K (c_s 0.5, L 5 m) on the spiral: ĉ_s is unbiased (mean over seeds
    within 20 % of 0.5) and significant in most; the plain pair average Σ K ψψ / Σ K², blind to
    what the fit took, is much lower."""
    n = 240
    x = spiral(n)
    k = exponential_kernel(x, 5.0)
    chol = np.linalg.cholesky(k + 1e-9 * np.eye(n))
    est, naive, significant = [], [], 0
    for seed in range(40):
        rng = np.random.default_rng(seed)
        noise = rng.normal(size=n) + math.sqrt(0.5) * chol @ rng.normal(size=n)
        psi, j, cov = fit_residuals(noise, smooth_regressors(x))
        vc = variance_components(psi, j, cov, k)
        est.append(vc.shared)
        significant += vc.significant
        off = k - np.eye(n)
        naive.append(0.5 * psi @ off @ psi / (0.5 * np.sum(off * off)))
    assert float(np.mean(est)) == pytest.approx(0.5, rel=0.2)
    assert significant >= 28
    assert float(np.mean(naive)) < 0.6 * float(np.mean(est))


def test_sandwich_extra_is_the_brute_force_product() -> None:
    rng = np.random.default_rng(1)
    g = rng.normal(size=(50, 4))
    a = g.T @ g + np.eye(4)
    cov = np.linalg.inv(a)
    k = exponential_kernel(spiral(50), 5.0)
    np.testing.assert_allclose(sandwich_extra(cov, g, k), cov @ g.T @ k @ g @ cov, rtol=1e-10)


# --------------------------------------------------------------------------------------------
# The estimator with errors correlated along its track
# --------------------------------------------------------------------------------------------


def readings(sensors: FloatArray, z: FloatArray) -> list[Measurement]:
    return [Measurement(time_s=k / 2.0, sensor_north_m=float(s[0]), sensor_east_m=float(s[1]),
                        sensor_down_m=float(s[2]), value=float(v), kind="rss")
            for k, (s, v) in enumerate(zip(sensors, z, strict=True))]


def run(seed: int, inflate: bool, ar: float, *, n: int = 240) -> Estimate:
    """The spiral with white 2 dB noise plus an AR(1) error of 3 dB (coefficient ``ar`` a
    reading, i.e. correlated over −0.5 m / ln ar … −1.3 m / ln ar along the track)."""
    rng = np.random.default_rng(seed)
    sensors = spiral(n)
    z = TRUTH.predict_many(sensors, TARGET) + rng.normal(0.0, 2.0, n)
    if ar:
        innov = rng.normal(0.0, 3.0 * math.sqrt(1.0 - ar * ar), n)
        z = z + lfilter([1.0], [1.0, -ar], innov)
    est = LeastSquaresEstimator(PRIORS, area=AREA, inflate_covariance=inflate)
    for m in readings(sensors, z):
        est.update(m)
    e = est.estimate()
    assert e is not None
    return e


def d2(e: Estimate) -> float:
    d = np.array([e.north_m - TARGET[0], e.east_m - TARGET[1]])
    return float(d @ np.linalg.solve(e.cov, d))


def test_ar_correlated_errors_are_covered_by_the_widened_covariance() -> None:
    """AR(1) errors with a = 0.9 (≈ 5 m along the track): with the inflation most fixes are
    within 3 σ; without it most are not."""
    seeds = range(10)
    inflated = [d2(run(s, True, 0.9)) for s in seeds]
    plain = [d2(run(s, False, 0.9)) for s in seeds]
    assert sum(v < CHI2_2_3SIGMA for v in inflated) >= 8, inflated
    assert sum(v < CHI2_2_3SIGMA for v in plain) <= 6, plain
    assert float(np.median(plain)) > 2.0 * float(np.median(inflated))


def test_white_errors_leave_the_covariance_as_it_was() -> None:
    """White errors (no AR term) of σ below the configured 3 dB: no shared share is found, the
    covariance is the plain one in most seeds and within a few percent in all."""
    scales = [run(s, True, 0.0).cov_scale for s in range(10)]
    assert sum(s == 1.0 for s in scales) >= 8, scales
    assert max(scales) < 1.1, scales


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rss", "path", "words"),
    [
        ({"shadowing_m": 0.0}, "measurement.rss.shadowing_m", "> 0"),
        ({"shadowing_m": 5000.0}, "measurement.rss.shadowing_m", "<= 1000"),
        ({"shadowing_db": -1.0}, "measurement.rss.shadowing_db", ">= 0"),
        ({"shadowing_db": 25.0}, "measurement.rss.shadowing_db", "<= 20"),
        ({"shadowing": 3.0}, "measurement.rss.shadowing", "unknown key"),
    ],
)
def test_shadowing_keys_are_validated_with_their_path(rss: dict[str, float], path: str, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict({"measurement": {"kind": "rss", "rss": rss}})
    assert info.value.path == path
    assert words in str(info.value)


def test_shadowing_keys_reach_the_rss_estimator_only() -> None:
    cfg = config_from_dict({"measurement": {"kind": "rss", "rss": {"shadowing_m": 8.0, "shadowing_db": 1.5}}})
    est = make_estimator_from_config(cfg, measurement_model(cfg))
    assert isinstance(est, LeastSquaresEstimator)
    assert (est.shadowing_m, est.shadowing_db) == (8.0, 1.5)
    rng = config_from_dict({"measurement": {"rss": {"shadowing_db": 1.5}}})  # range input
    est = make_estimator_from_config(rng, measurement_model(rng))
    assert isinstance(est, LeastSquaresEstimator)
    assert not est.inflate_covariance and est.shadowing_db == 0.0
