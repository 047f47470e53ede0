"""Log-normal shadowing fields (the mock's, sitl_mock/shadowing.py, and companion sim's,
companion/study/shadowing.py, two implementations of one model): the same seed gives the same
field; over the draws of a field the value at a point has variance sigma^2 and the correlation
at lag d is exp(-d / L); and companion sim adds it to the RSS only when asked."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.config import replace_path
from companion.config.schema import config_from_dict
from companion.errors import ConfigError
from companion.study.shadowing import Shadowing
from companion.study.sim import simulate
from sitl_mock.shadowing import ShadowingField

Field = Callable[[np.ndarray], np.ndarray]


def _companion(sigma: float, corr: float, seed: int) -> Field:
    return Shadowing(sigma, corr, np.random.default_rng(seed)).at


def _mock(sigma: float, corr: float, seed: int) -> Field:
    return ShadowingField(sigma, corr, np.random.default_rng(seed)).values_db


IMPLEMENTATIONS = pytest.mark.parametrize("make", [_companion, _mock], ids=["companion", "sitl_mock"])


@IMPLEMENTATIONS
def test_same_seed_same_field(make: Callable[[float, float, int], Field]) -> None:
    pts = np.random.default_rng(0).uniform(-50.0, 50.0, (200, 3))
    a, b, c = make(3.0, 4.0, 11)(pts), make(3.0, 4.0, 11)(pts), make(3.0, 4.0, 12)(pts)
    assert np.array_equal(a, b)
    assert np.std(a - c) > 1.0  # another seed, another field


@IMPLEMENTATIONS
def test_variance_and_exponential_correlation(make: Callable[[float, float, int], Field]) -> None:
    sigma, corr = 4.0, 5.0
    rng = np.random.default_rng(1)
    n_fields, n_pts = 300, 40
    lags = (0.5 * corr, corr, 2.0 * corr, 4.0 * corr)
    base = rng.uniform(-1e4, 1e4, (n_fields, n_pts, 3))  # points far apart: nearly independent
    u = rng.standard_normal((n_fields, n_pts, 3))
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    x0: list[np.ndarray] = []
    xs: dict[float, list[np.ndarray]] = {d: [] for d in lags}
    for k in range(n_fields):
        f = make(sigma, corr, 1000 + k)
        x0.append(f(base[k]))
        for d in lags:
            xs[d].append(f(base[k] + d * u[k]))
    v0 = np.concatenate(x0)
    assert abs(np.mean(v0)) < 0.1 * sigma
    assert np.var(v0) == pytest.approx(sigma**2, rel=0.08)
    for d in lags:
        rho = np.corrcoef(v0, np.concatenate(xs[d]))[0, 1]
        assert rho == pytest.approx(math.exp(-d / corr), abs=0.05), d
    # one field: its spread over space is sigma, and close points read alike
    f = make(sigma, corr, 7)
    p = rng.uniform(-100.0, 100.0, (2000, 3))
    assert np.std(f(p)) == pytest.approx(sigma, rel=0.12)
    assert np.std(f(p + 0.05 * corr * u[0, 0]) - f(p)) < 0.45 * sigma  # 2 sigma^2 (1 - e^-0.05): 0.31


@IMPLEMENTATIONS
def test_bad_parameters_are_refused(make: Callable[[float, float, int], Field]) -> None:
    for sigma, corr in ((-1.0, 5.0), (1.0, 0.0), (math.nan, 5.0), (1.0, math.inf)):
        with pytest.raises(ValueError):
            make(sigma, corr, 1)


def test_sim_adds_shadowing_only_when_asked_and_refuses_bad_keys() -> None:
    cfg = config_from_dict({
        "measurement": {"kind": "rss", "rss": {"p0_spread_db": 0.0, "path_loss_exponent_spread": 0.0}},
        "termination": {"max_time_s": 12.0}, "estimator": {"kind": "nls"},
        "planner": {"solver": {"max_wall_time_s": 60.0}}})
    plain = simulate(cfg, (14.0, -23.0), 3)
    zero = simulate(replace_path(cfg, "sim.truth_shadowing_m", 2.0), (14.0, -23.0), 3)
    assert np.array_equal(plain.estimates_ne_m, zero.estimates_ne_m, equal_nan=True)  # 0 dB: the same
    shadowed_cfg = replace_path(cfg, "sim.truth_shadowing_db", 6.0)
    a = simulate(shadowed_cfg, (14.0, -23.0), 3)
    b = simulate(shadowed_cfg, (14.0, -23.0), 3)
    assert np.array_equal(a.estimates_ne_m, b.estimates_ne_m, equal_nan=True)
    assert not np.array_equal(a.estimates_ne_m, plain.estimates_ne_m, equal_nan=True)
    for key, value, words in (("sim.truth_shadowing_db", -1.0, "must be >= 0"),
                              ("sim.truth_shadowing_m", 0.0, "must be > 0")):
        with pytest.raises(ConfigError, match=f"{key}: {words}"):
            replace_path(cfg, key, value)
