"""Several simulated beacons: ids on the wire (names, DISTANCE_SENSOR ids), one noise stream each,
and beacon 0 unchanged by the others."""

from __future__ import annotations

import math

import numpy as np
from sitl_support import Harness

from sitl_mock import BeaconConfig, BeaconKind, Flavour, MockConfig
from sitl_mock.cli import build_parser, config_from_args

TARGETS = ((30.0, 40.0), (-20.0, 10.0), (0.0, -35.0))


def _by_key(config: MockConfig, n_s: float = 100.0) -> dict[object, list[float]]:
    h = Harness(config)
    h.run(n_s)
    out: dict[object, list[float]] = {}
    for m in h.received:
        if m.get_srcComponent() != 158:
            continue
        if m.get_type() == "NAMED_VALUE_FLOAT":
            out.setdefault(m.name, []).append(m.value)
        elif m.get_type() == "DISTANCE_SENSOR":
            out.setdefault(m.id, []).append(m.current_distance / 100.0)
    return out


def test_each_beacon_has_its_name_and_its_range() -> None:
    sigma = 0.3
    cfg = MockConfig(flavour=Flavour.PX4, seed=5, target_ned_m=TARGETS[0], more_targets_ned_m=TARGETS[1:],
                     beacon=BeaconConfig(kind=BeaconKind.RANGE, sigma=sigma))
    got = _by_key(cfg)
    assert set(got) == {"BCN_RNG", "BCN_RNG1", "BCN_RNG2"}
    for name, (n, e) in zip(("BCN_RNG", "BCN_RNG1", "BCN_RNG2"), TARGETS, strict=True):
        v = np.asarray(got[name])
        assert 199 <= len(v) <= 201  # 2 Hz each over 100 s
        assert abs(v.mean() - math.hypot(n, e)) < 4.0 * sigma / math.sqrt(len(v))  # vehicle at the origin
    # their own noise streams: the residuals of two beacons are not the same draws
    r0 = np.asarray(got["BCN_RNG"]) - math.hypot(*TARGETS[0])
    r1 = np.asarray(got["BCN_RNG1"]) - math.hypot(*TARGETS[1])
    assert abs(np.corrcoef(r0, r1)[0, 1]) < 0.3


def test_beacon_zero_is_the_same_with_or_without_others() -> None:
    one = MockConfig(seed=9, target_ned_m=TARGETS[0])
    three = MockConfig(seed=9, target_ned_m=TARGETS[0], more_targets_ned_m=TARGETS[1:])
    assert _by_key(one, 30.0)["BCN_RNG"] == _by_key(three, 30.0)["BCN_RNG"]


def test_rss_and_distance_sensor_ids() -> None:
    rss = _by_key(MockConfig(seed=2, target_ned_m=TARGETS[0], more_targets_ned_m=TARGETS[1:2],
                             beacon=BeaconConfig(kind=BeaconKind.RSS, sigma=1.0)), 10.0)
    assert set(rss) == {"BCN_RSS", "BCN_RSS1"}
    ds = _by_key(MockConfig(seed=2, target_ned_m=TARGETS[0], more_targets_ned_m=TARGETS[1:],
                            beacon=BeaconConfig(kind=BeaconKind.DISTANCE_SENSOR, sigma=0.1)), 10.0)
    assert set(ds) == {0, 1, 2}  # with several beacons the sensor id is the beacon id
    assert abs(np.mean(ds[2]) - math.hypot(*TARGETS[2])) < 0.2
    single = _by_key(MockConfig(seed=2, target_ned_m=TARGETS[0],
                                beacon=BeaconConfig(kind=BeaconKind.DISTANCE_SENSOR, sigma=0.1)), 10.0)
    assert set(single) == {1}  # one beacon: the configured distance_sensor_id, as before


def test_cli_target_is_repeatable() -> None:
    args = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", "--target", "20,-10",
                                      "--target", "-15,25", "--target=-28,-20"])
    cfg = config_from_args(args)
    assert cfg.targets_ned_m == ((20.0, -10.0), (-15.0, 25.0), (-28.0, -20.0))
