"""Beacon identity on the wire: NAMED_VALUE_FLOAT names BCN_RNG / BCN_RNG1..9 and DISTANCE_SENSOR
ids, decoded from frames packed by pymavlink (bytes in, events out)."""

from __future__ import annotations

import pytest
from mavlink_support import peer
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import config_from_dict
from companion.errors import ConfigError
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import BeaconInputSpec, BeaconMeasurement

BEACON = peer(1, 158)


def pack(msg: mavlink.MAVLink_message, codec: mavlink.MAVLink = BEACON) -> bytes:
    raw = msg.pack(codec)
    codec.seq = (codec.seq + 1) % 256
    return bytes(raw)


def nvf(name: bytes, value: float, t_ms: int = 2000) -> bytes:
    return pack(BEACON.named_value_float_encode(t_ms, name, value))


def ds(sensor_id: int, cm: int, t_ms: int = 2000) -> bytes:
    return pack(BEACON.distance_sensor_encode(t_ms, 10, 65000, cm, 0, sensor_id, 25, 0))


def beacons(ep: Endpoint, data: bytes) -> list[tuple[str, int, float]]:
    return [(e.kind, e.beacon_id, e.value) for e in ep.receive_data(data, 1.0)
            if isinstance(e, BeaconMeasurement)]


def test_default_is_one_beacon_and_other_ids_are_counted_and_dropped() -> None:
    ep = Endpoint(beacon=BeaconInputSpec())
    got = beacons(ep, nvf(b"BCN_RNG", 10.0) + nvf(b"BCN_RNG1", 11.0) + nvf(b"BCN_RSS2", -60.0)
                  + nvf(b"BCN_RNG0", 3.0) + nvf(b"BCN_RNG12", 3.0) + nvf(b"BCN_RNGX", 3.0))
    assert got == [("range", 0, 10.0)]
    assert ep.stats.unknown_beacon_ids == 2  # BCN_RNG1, BCN_RSS2; the others are not beacon names


def test_names_carry_the_beacon_id() -> None:
    ep = Endpoint(beacon=BeaconInputSpec(ids=(0, 1, 9)))
    got = beacons(ep, nvf(b"BCN_RNG", 10.0) + nvf(b"BCN_RNG1", 11.0) + nvf(b"BCN_RNG9", 19.0)
                  + nvf(b"BCN_RSS1", -61.0) + nvf(b"BCN_RNG4", 14.0))
    assert got == [("range", 0, 10.0), ("range", 1, 11.0), ("range", 9, 19.0), ("rss", 1, -61.0)]
    assert ep.stats.unknown_beacon_ids == 1


def test_auto_takes_every_id() -> None:
    ep = Endpoint(beacon=BeaconInputSpec(ids=None))
    got = beacons(ep, nvf(b"BCN_RNG3", 13.0) + nvf(b"BCN_RNG", 10.0) + nvf(b"BCN_RNG7", 17.0))
    assert got == [("range", 3, 13.0), ("range", 0, 10.0), ("range", 7, 17.0)]
    assert ep.stats.unknown_beacon_ids == 0


def test_distance_sensor_id_is_the_beacon_id_with_several() -> None:
    single = Endpoint(beacon=BeaconInputSpec(source="distance_sensor", sensor_id=7))
    assert beacons(single, ds(7, 1234) + ds(1, 999)) == [("range", 0, 12.34)]  # sensor 7 is beacon 0
    multi = Endpoint(beacon=BeaconInputSpec(source="distance_sensor", sensor_id=7, ids=(0, 1, 2)))
    assert beacons(multi, ds(0, 1000) + ds(2, 2000) + ds(7, 1234) + ds(1, 1500)) == [
        ("range", 0, 10.0), ("range", 2, 20.0), ("range", 1, 15.0)]
    assert multi.stats.unknown_beacon_ids == 1


def test_the_same_stamp_from_two_beacons_is_not_a_duplicate() -> None:
    ep = Endpoint(beacon=BeaconInputSpec(ids=(0, 1)))
    data = nvf(b"BCN_RNG", 10.0, 500) + nvf(b"BCN_RNG1", 10.0, 500) + nvf(b"BCN_RNG1", 10.0, 500)
    assert beacons(ep, data) == [("range", 0, 10.0), ("range", 1, 10.0)]
    assert ep.stats.duplicate_measurements == 1


@pytest.mark.parametrize("ids", [(), (0, 0), (10,)])
def test_spec_rejects_bad_ids(ids: tuple[int, ...]) -> None:
    with pytest.raises(ValueError):
        BeaconInputSpec(ids=ids)


def test_config_ids() -> None:
    assert config_from_dict({}).beacon.id_list == (0,)
    assert config_from_dict({"beacon": {"ids": "auto"}}).beacon.id_list is None
    assert config_from_dict({"beacon": {"ids": [2, 0]}}).beacon.id_list == (2, 0)
    for bad, why in (([1, 1], "repeat"), ([12], "0..9"), ("all", "auto"), ([], "at least one")):
        with pytest.raises(ConfigError, match=why) as exc:
            config_from_dict({"beacon": {"ids": bad}})
        assert exc.value.path == "beacon.ids"
