"""Bad measurements (issue #7 item 2), through the endpoint and into the estimator.

The estimator-level range case (10 % gross outliers: final error within 10 % or 0.2 m of the
clean run on the same seed, seeds 21-23, NLS and EKF) is
``tests/test_estimator.py::test_gross_outliers_barely_change_the_result``, and invalid values at
the estimator are ``test_invalid_values_rejected_and_counted``. Added here: the same comparison
with the measurements arriving as NAMED_VALUE_FLOAT frames through ``Endpoint.receive_data``
(with NaN/inf among them, which the endpoint must drop and count, and negative, zero and
beyond-max-range values, which the estimator must reject and count), for range and RSS, over
five seeds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.estimation import Measurement, make_estimator
from companion.maths.measurement import MeasurementModel, RangeModel, RssModel
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import BeaconInputSpec, BeaconMeasurement

TARGET = np.array([5.0, -3.0])
RATE_HZ = 2.0
ALT_M = 10.0


def circle(n: int, radius: float = 20.0, speed: float = 2.0) -> NDArray[np.float64]:
    t = np.arange(n) / RATE_HZ
    w = speed / radius
    return np.stack((radius * np.cos(w * t), radius * np.sin(w * t), np.full(n, -ALT_M)), axis=1)


def beacon_values(model: MeasurementModel, sensors: NDArray[np.float64], seed: int,
                  outliers: bool) -> NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    z = model.predict_many(sensors, TARGET) + rng.normal(0.0, model.sigma, len(sensors))
    if outliers:  # 10 % wildly wrong: multipath, longer range / weaker signal by 5..40 units
        bad = rng.random(len(sensors)) < 0.1
        sign = 1.0 if model.kind == "range" else -1.0
        z[bad] += sign * rng.uniform(5.0, 40.0, int(bad.sum()))
    return z


def frames(name: bytes, values: list[float]) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=158)
    return b"".join(bytes(mav.named_value_float_encode(500 * k, name, v).pack(mav))
                    for k, v in enumerate(values))


def through_endpoint(model: MeasurementModel, sensors: NDArray[np.float64], values: list[float],
                     invalid: list[float]) -> tuple[Endpoint, object, int]:
    """Frames -> endpoint -> estimator; ``invalid`` values are interleaved every 7th sample."""
    name = b"BCN_RNG" if model.kind == "range" else b"BCN_RSS"
    stream: list[float] = []
    index: list[int] = []
    for k, v in enumerate(values):
        stream.append(v)
        index.append(k)
        if invalid and k % 7 == 3:
            stream.append(invalid[(k // 7) % len(invalid)])
            index.append(k)
    ep = Endpoint(beacon=BeaconInputSpec())
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=158)
    est = make_estimator("nls", model)
    for v, k in zip(stream, index, strict=True):
        frame = bytes(mav.named_value_float_encode(500 * k, name, v).pack(mav))
        for e in ep.receive_data(frame, k / RATE_HZ):
            assert isinstance(e, BeaconMeasurement) and math.isfinite(e.value)
            s = sensors[k]
            est.update(Measurement(time_s=k / RATE_HZ, sensor_north_m=float(s[0]),
                                   sensor_east_m=float(s[1]), sensor_down_m=float(s[2]),
                                   value=e.value, kind=model.kind))
    e = est.estimate()
    assert e is not None
    return ep, est, int(round(math.hypot(e.north_m - TARGET[0], e.east_m - TARGET[1]) * 1e6))


def test_named_value_float_nan_and_inf_dropped_and_counted_at_the_endpoint() -> None:
    ep = Endpoint(beacon=BeaconInputSpec())
    values = [12.5, math.nan, math.inf, -math.inf, 13.0, -4.0, 0.0, 1e30]
    events = ep.receive_data(frames(b"BCN_RNG", values), 0.0)
    got = [e.value for e in events if isinstance(e, BeaconMeasurement)]
    assert got == pytest.approx([12.5, 13.0, -4.0, 0.0, 1e30], rel=1e-6)  # float32 on the wire
    assert ep.stats.invalid_values == 3 and ep.stats.frames == len(values)


MODELS = {
    "range": RangeModel(sigma_m=0.5, max_range_m=200.0),
    "rss": RssModel(p0_dbm=-40.0, path_loss_exponent=2.0, d0_m=1.0, sigma_db=2.0, max_range_m=300.0),
}
INVALID = {  # NaN/inf: the endpoint; the rest: the estimator (<= 0, beyond max range)
    "range": [math.nan, math.inf, -math.inf, -3.0, 0.0, 250.0, 1e30],
    "rss": [math.nan, math.inf, -math.inf, 50.0, -500.0, -120.0],  # -120 dBm: beyond 300 m
}


@pytest.mark.parametrize("kind", ["range", "rss"])
@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_outliers_and_invalid_values_through_the_endpoint(kind: str, seed: int) -> None:
    model = MODELS[kind]
    n = 300 if kind == "range" else 600
    sensors = circle(n)
    clean = beacon_values(model, sensors, seed, outliers=False)
    dirty = beacon_values(model, sensors, seed, outliers=True)  # same noise draw, plus outliers
    _, _, err_clean_um = through_endpoint(model, sensors, list(clean), [])
    ep, est, err_dirty_um = through_endpoint(model, sensors, list(dirty), INVALID[kind])
    err_clean, err_dirty = err_clean_um / 1e6, err_dirty_um / 1e6
    assert err_dirty <= max(1.1 * err_clean, err_clean + 0.2), (err_clean, err_dirty)
    n_inserted = len([k for k in range(n) if k % 7 == 3])
    n_non_finite = sum(1 for k in range(n) if k % 7 == 3
                       and not math.isfinite(INVALID[kind][(k // 7) % len(INVALID[kind])]))
    assert ep.stats.invalid_values == n_non_finite > 0
    # (some RSS outliers are so weak they imply a range beyond max_range_m: invalid too)
    assert est.rejected_invalid >= n_inserted - n_non_finite > 0  # type: ignore[attr-defined]
    assert est.rejected_gated > 10  # type: ignore[attr-defined]  # the outliers were gated
