"""The simulated beacon: message forms, noise statistics (fixed seeds), dropouts, outliers."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink import mavutil
from scipy import stats as sps
from sitl_support import Harness, M, free_port
from timescale import mock_speedup, wall_s

from sitl_mock import BeaconConfig, BeaconKind, Flavour, MockConfig, MockSitlThread, Simulation, Window
from sitl_mock.beacon import rss_dbm


def test_plain_pymavlink_client_receives_range_with_configured_noise() -> None:
    sigma, target = 0.5, (30.0, 40.0)  # vehicle on the ground at the origin: true range 50 m
    config = MockConfig(flavour=Flavour.PX4, speedup=mock_speedup(25.0), seed=7, target_ned_m=target,
                        beacon=BeaconConfig(kind=BeaconKind.RANGE, sigma=sigma))
    port = free_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    values: list[float] = []
    stamps: list[int] = []
    try:
        with MockSitlThread(config, f"udpout:127.0.0.1:{port}"):
            deadline = time.monotonic() + wall_s(30.0)
            while len(values) < 300 and time.monotonic() < deadline:
                m = conn.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=wall_s(1.0))
                if m is None:
                    continue
                assert (m.get_srcSystem(), m.get_srcComponent()) == (1, 158)
                assert m.name == "BCN_RNG"
                values.append(m.value)
                stamps.append(m.time_boot_ms)
    finally:
        conn.close()
    assert len(values) == 300
    v = np.asarray(values)
    n = len(v)
    assert abs(v.mean() - 50.0) < 4.0 * sigma / math.sqrt(n)
    lo, hi = sps.chi2.ppf([0.0005, 0.9995], n - 1)  # 99.9 % interval of the sample variance
    assert lo * sigma**2 / (n - 1) < v.var(ddof=1) < hi * sigma**2 / (n - 1)
    assert sps.kstest((v - 50.0) / sigma, "norm").pvalue > 0.001
    assert np.median(np.diff(stamps)) == 500  # 2 Hz of simulated time


def _samples(kind: BeaconKind, sigma: float, n_s: float = 200.0, seed: int = 3,
             **kw: object) -> list[object]:
    cfg = MockConfig(flavour=Flavour.ARDUPILOT, seed=seed, target_ned_m=(60.0, -80.0),
                     beacon=BeaconConfig(kind=kind, sigma=sigma, **kw))  # type: ignore[arg-type]
    h = Harness(cfg)
    h.run(n_s)
    return [m for m in h.take() if m.get_srcComponent() == 158]


def test_rss_log_distance_model_and_noise() -> None:
    sigma_db = 4.0
    msgs = _samples(BeaconKind.RSS, sigma_db, rss_p0_dbm=-35.0, rss_n=2.5)
    vals = np.asarray([m.value for m in msgs if m.name == "BCN_RSS"])  # type: ignore[attr-defined]
    assert len(vals) == pytest.approx(400, abs=2)
    expected = -35.0 - 25.0 * math.log10(100.0)
    assert expected == pytest.approx(rss_dbm(100.0, -35.0, 2.5))
    assert abs(vals.mean() - expected) < 4 * sigma_db / math.sqrt(len(vals))
    assert vals.std(ddof=1) == pytest.approx(sigma_db, rel=0.15)


def test_distance_sensor_form_with_id() -> None:
    msgs = _samples(BeaconKind.DISTANCE_SENSOR, 0.2, n_s=20.0, distance_sensor_id=7)
    assert msgs and all(m.get_type() == "DISTANCE_SENSOR" and m.id == 7  # type: ignore[attr-defined]
                        for m in msgs)
    cm = np.asarray([m.current_distance for m in msgs])  # type: ignore[attr-defined]
    assert abs(cm.mean() - 10000) < 4 * 20 / math.sqrt(len(cm)) + 1


def test_dropouts_and_outliers() -> None:
    cfg = MockConfig(flavour=Flavour.PX4, seed=5, target_ned_m=(0.0, 10.0),
                     beacon=BeaconConfig(sigma=0.1, dropouts=(Window(10.0, 20.0),),
                                         outlier_prob=0.1, outlier_min=10.0, outlier_max=20.0))
    sim = Simulation(cfg)
    sim.advance(60.0)
    assert sim.beacon is not None
    samples = sim.beacon.samples
    assert not [s for s in samples if 10.0 <= s.t_s <= 20.0]
    assert len(samples) == pytest.approx(2 * 50, abs=2)
    out = [s for s in samples if s.outlier]
    assert 3 <= len(out) <= 20
    assert all(s.value - s.true_range_m >= 9.0 for s in out)
    assert all(abs(s.value - s.true_range_m) < 0.6 for s in samples if not s.outlier)


def test_a_beacon_silent_after_a_time_sends_nothing_more_and_the_others_go_on() -> None:
    cfg = MockConfig(flavour=Flavour.PX4, seed=5, target_ned_m=(0.0, 10.0),
                     more_targets_ned_m=((10.0, 0.0), (-10.0, 0.0)),
                     beacon=BeaconConfig(sigma=0.1, silent_after_s=((1, 12.0),)))
    sim = Simulation(cfg)
    sim.advance(30.0)
    assert sim.beacon is not None
    b1, b2 = sim.more_beacons
    assert b1.beacon_id == 1 and b1.samples and max(s.t_s for s in b1.samples) < 12.0
    assert len(b1.samples) == pytest.approx(2 * 12, abs=2)
    for b in (sim.beacon, b2):
        assert len(b.samples) == pytest.approx(2 * 30, abs=2) and max(s.t_s for s in b.samples) > 29.0


@pytest.mark.parametrize("bad", [((10, 5.0),), ((1, -1.0),), ((1, math.inf),)])
def test_silent_after_refuses_a_bad_id_or_time(bad: tuple[tuple[int, float], ...]) -> None:
    with pytest.raises(ValueError, match="silent after"):
        BeaconConfig(silent_after_s=bad)


def test_same_seed_same_bytes_different_seed_different_noise() -> None:
    def run(seed: int) -> list[bytes]:
        sim = Simulation(MockConfig(flavour=Flavour.PX4, seed=seed, pos_noise_m=0.5))
        out: list[bytes] = []
        for k in range(1, 301):
            sim.advance(k * 0.02)
            out += sim.data_to_send()
        return out

    a, b, c = run(11), run(11), run(12)
    assert a == b
    assert a != c


def test_beacon_heartbeat_optional() -> None:
    h = Harness(MockConfig(beacon=BeaconConfig(send_heartbeat=True)))
    h.run(2.5)
    hbs = [m for m in h.take("HEARTBEAT") if m.get_srcComponent() == 158]
    assert len(hbs) == 3 and hbs[0].autopilot == M.MAV_AUTOPILOT_INVALID
    h2 = Harness(MockConfig())
    h2.run(2.5)
    assert not [m for m in h2.take("HEARTBEAT") if m.get_srcComponent() == 158]


def test_rss_shadowing_adds_a_field_of_the_position_to_the_same_model() -> None:
    from sitl_mock.beacon import Beacon
    from sitl_mock.shadowing import ShadowingField

    def readings(shadowing_db: float) -> tuple[list[float], Beacon]:
        cfg = BeaconConfig(kind=BeaconKind.RSS, sigma=0.0, rss_p0_dbm=-46.0, rss_n=2.4,
                           shadowing_db=shadowing_db, shadowing_m=3.0)
        b = Beacon(cfg, (14.0, -23.0), np.random.default_rng(5))
        out = []
        for k in range(40):
            pos = (0.5 * k, -0.7 * k, -10.0)
            b.step(0.5 * k, pos)
            out.append(b.samples[-1].value)
        return out, b

    plain, b0 = readings(0.0)
    shadowed, b1 = readings(4.0)
    assert b0.shadowing is None and isinstance(b1.shadowing, ShadowingField)
    model = [rss_dbm(s.true_range_m, -46.0, 2.4) for s in b0.samples]
    assert plain == pytest.approx(model, abs=1e-9)  # the unshadowed model is unchanged
    field = [b1.shadowing.value_db((0.5 * k, -0.7 * k, -10.0)) for k in range(40)]
    assert np.array(shadowed) - np.array(plain) == pytest.approx(field, abs=1e-9)
    assert np.std(field) > 0.5
    with pytest.raises(ValueError, match="shadowing_m"):
        BeaconConfig(kind=BeaconKind.RSS, shadowing_db=2.0, shadowing_m=0.0)
