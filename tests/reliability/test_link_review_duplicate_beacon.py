"""A beacon frame delivered twice is one measurement (review finding).

A router loop or two routes to the companion deliver the same NAMED_VALUE_FLOAT / DISTANCE_SENSOR
frame twice; before the fix both copies reached the estimator, which then claimed ~41 % less
uncertainty from the same data. Real UDP sockets, real pymavlink frames, a real :class:`Link`.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import wall_s

from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import BeaconInputSpec, BeaconMeasurement, StatusText
from companion.mavlink.link import Link

TIMEOUT_S = wall_s(5.0)


def _udp_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


async def _deliver(endpoint: Endpoint, datagrams: list[tuple[int, bytes]]) -> list[BeaconMeasurement]:
    """Send each (route, datagram) to a udpin Link; return the beacon measurements it published.

    A STATUSTEXT sent last on every route marks the end, so the wait does not depend on timing.
    """
    async with Link(endpoint, "udpin:127.0.0.1:0") as link:
        addr = link.transport.local_address
        assert addr is not None
        routes = [_udp_socket() for _ in range(1 + max(r for r, _ in datagrams))]
        marker_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        try:
            with link.subscribe(BeaconMeasurement) as got, link.subscribe(StatusText) as done:
                for route, data in datagrams:
                    routes[route].sendto(data, ("127.0.0.1", addr[1]))
                marker = marker_mav.statustext_encode(6, b"end").pack(marker_mav)
                for sock in routes:
                    sock.sendto(marker, ("127.0.0.1", addr[1]))
                for _ in routes:
                    await done.get(TIMEOUT_S)
                out: list[BeaconMeasurement] = []
                while not got.queue.empty():
                    out.append(got.queue.get_nowait())
                return out
        finally:
            for sock in routes:
                sock.close()


class Beacon:
    def __init__(self, system: int = 1, component: int = 158) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)

    def pack(self, msg: Any) -> bytes:
        raw = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256  # pack() does not advance it
        return raw

    def range(self, time_boot_ms: int, range_m: float) -> bytes:
        return self.pack(self.mav.named_value_float_encode(time_boot_ms, b"BCN_RNG", range_m))

    def rss(self, time_boot_ms: int, rss_dbm: float) -> bytes:
        return self.pack(self.mav.named_value_float_encode(time_boot_ms, b"BCN_RSS", rss_dbm))

    def distance(self, time_boot_ms: int, distance_cm: int, sensor_id: int = 3) -> bytes:
        return self.pack(self.mav.distance_sensor_encode(
            time_boot_ms, 10, 4000, distance_cm, mavlink.MAV_DISTANCE_SENSOR_UNKNOWN, sensor_id,
            mavlink.MAV_SENSOR_ROTATION_NONE, 0,
        ))  # fmt: skip


@pytest.mark.parametrize("routes", [(0, 0), (0, 1)], ids=["same-route-twice", "two-routes"])
def test_one_range_frame_delivered_twice_is_one_measurement(
    routes: tuple[int, int], caplog: pytest.LogCaptureFixture
) -> None:
    beacon = Beacon()
    frame = beacon.range(12345, 20.0)
    later = beacon.range(12845, 21.0)
    ep = Endpoint()
    with caplog.at_level(logging.DEBUG, logger="companion.mavlink.endpoint"):
        got = asyncio.run(_deliver(ep, [(routes[0], frame), (routes[1], frame), (0, later)]))
    assert [(m.kind, m.value, m.time_boot_s) for m in got] == [
        ("range", 20.0, 12.345), ("range", 21.0, 12.845),
    ]  # fmt: skip
    assert ep.stats.duplicate_measurements == 1
    assert sum("duplicate" in r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING) == 1


def test_distance_sensor_duplicate_is_dropped() -> None:
    beacon = Beacon()
    ep = Endpoint(beacon=BeaconInputSpec(source="distance_sensor", sensor_id=3, component=158))
    frame = beacon.distance(500, 1234)
    got = asyncio.run(_deliver(ep, [(0, frame), (1, frame), (0, beacon.distance(1000, 1234))]))
    assert [(m.value, m.time_boot_s) for m in got] == [(12.34, 0.5), (12.34, 1.0)]
    assert ep.stats.duplicate_measurements == 1


def test_repeats_that_are_not_duplicates_are_kept() -> None:
    """Same value at a new time, same time from another source or of another kind: all kept;
    a sender without timestamps (time_boot_ms 0) is never taken for a duplicate."""
    a, b = Beacon(component=158), Beacon(component=159)
    no_stamp = a.range(0, 7.0)
    datagrams = [
        (0, a.range(1000, 20.0)),
        (0, a.range(1500, 20.0)),  # hovering: same range, new time
        (0, b.range(1500, 20.0)),  # another receiver
        (0, a.rss(1500, 20.0)),  # the RSS beside the range
        (0, a.range(1500, 20.0)),  # between its RSS and this, still the range's repeat: dropped
        (0, no_stamp),
        (1, no_stamp),  # no timestamp: a repeat cannot be told from a new reading, kept
    ]
    ep = Endpoint()
    got = asyncio.run(_deliver(ep, datagrams))
    assert [(m.component, m.kind, m.value, m.time_boot_s) for m in got] == [
        (158, "range", 20.0, 1.0),
        (158, "range", 20.0, 1.5),
        (159, "range", 20.0, 1.5),
        (158, "rss", 20.0, 1.5),
        (158, "range", 7.0, 0.0),
        (158, "range", 7.0, 0.0),
    ]
    assert ep.stats.duplicate_measurements == 1
