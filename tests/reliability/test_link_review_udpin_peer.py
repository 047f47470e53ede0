"""udpin sends to the autopilot, not to whoever sent the last datagram (review finding).

Before the fix the udpin transport replied to the source of the last datagram: a beacon receiver
(or a ground station) sending to the companion's port took the setpoint stream away from the
autopilot. Real UDP sockets on loopback, real pymavlink frames, a real :class:`Link`.
"""

from __future__ import annotations

import asyncio
import socket
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import wall_s

from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import BeaconMeasurement, Heartbeat, Setpoint
from companion.mavlink.link import Link, Subscription

TIMEOUT_S = wall_s(5.0)
SETPOINT = "SET_POSITION_TARGET_LOCAL_NED"


class Peer:
    """A MAVLink component with its own UDP socket (its own source port)."""

    def __init__(self, port: int, system: int, component: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.to = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.to)

    def heartbeat(self, vehicle_type: int = mavlink.MAV_TYPE_QUADROTOR,
                  autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> None:
        self.send(self.mav.heartbeat_encode(vehicle_type, autopilot, 0, 0, mavlink.MAV_STATE_ACTIVE))

    def beacon_range(self, time_boot_ms: int, range_m: float) -> None:
        self.send(self.mav.named_value_float_encode(time_boot_ms, b"BCN_RNG", range_m))

    def received(self) -> list[str]:
        out: list[str] = []
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return out
            out += [m.get_type() for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self.sock.close()


async def _wait(sub: Subscription[Any]) -> Any:
    return await sub.get(TIMEOUT_S)


async def _count_setpoints(peer: Peer, want: int) -> int:
    """Setpoints ``peer`` received, waiting up to 0.5 s beyond the first ``want``."""
    got = 0
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 0.5
    while loop.time() < deadline and got < want:
        got += peer.received().count(SETPOINT)
        await asyncio.sleep(0.01)
    await asyncio.sleep(0.05)
    return got + peer.received().count(SETPOINT)


def test_beacon_on_the_same_port_does_not_steal_the_setpoints() -> None:
    async def run() -> None:
        async with Link(Endpoint(), "udpin:127.0.0.1:0") as link:
            addr = link.transport.local_address
            assert addr is not None
            autopilot, beacon = Peer(addr[1], 1, 1), Peer(addr[1], 1, 158)
            try:
                with link.subscribe(Heartbeat) as hbs, link.subscribe(BeaconMeasurement) as ranges:
                    autopilot.heartbeat()
                    await _wait(hbs)
                    for k in range(20):
                        beacon.beacon_range(k * 200, 20.0)
                        await _wait(ranges)  # the beacon's datagram is the last one received
                        link.send_setpoint(Setpoint(0.0, 0.0, -10.0))
                assert await _count_setpoints(autopilot, 20) == 20
                assert beacon.received().count(SETPOINT) == 0
            finally:
                autopilot.close()
                beacon.close()

    asyncio.run(run())


def test_setpoints_follow_the_autopilot_to_its_new_address() -> None:
    """An autopilot that reboots comes back from another source port: follow its heartbeats."""

    async def run() -> None:
        async with Link(Endpoint(), "udpin:127.0.0.1:0") as link:
            addr = link.transport.local_address
            assert addr is not None
            before, beacon = Peer(addr[1], 1, 1), Peer(addr[1], 1, 158)
            after = Peer(addr[1], 1, 1)
            try:
                with link.subscribe(Heartbeat) as hbs, link.subscribe(BeaconMeasurement) as ranges:
                    before.heartbeat()
                    await _wait(hbs)
                    link.send_setpoint(Setpoint(0.0, 0.0, -10.0))
                    assert await _count_setpoints(before, 1) == 1
                    after.heartbeat()  # same system/component, new address
                    await _wait(hbs)
                    beacon.beacon_range(1000, 20.0)
                    await _wait(ranges)
                    for _ in range(5):
                        link.send_setpoint(Setpoint(0.0, 0.0, -10.0))
                assert await _count_setpoints(after, 5) == 5
                assert before.received().count(SETPOINT) == 0
                assert beacon.received().count(SETPOINT) == 0
            finally:
                for peer in (before, after, beacon):
                    peer.close()

    asyncio.run(run())


def test_before_any_autopilot_heartbeat_replies_go_to_the_last_sender() -> None:
    """Unchanged: with no autopilot heard yet, udpin answers whoever spoke last (a GCS here)."""

    async def run() -> None:
        async with Link(Endpoint(), "udpin:127.0.0.1:0") as link:
            addr = link.transport.local_address
            assert addr is not None
            gcs = Peer(addr[1], 255, 190)
            try:
                with link.subscribe(Heartbeat) as hbs:
                    gcs.heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
                    await _wait(hbs)
                    assert link.autopilot_id is None
                    link.send_setpoint(Setpoint(0.0, 0.0, -10.0))
                assert await _count_setpoints(gcs, 1) == 1
            finally:
                gcs.close()

    asyncio.run(run())


def test_other_components_of_the_vehicle_do_not_move_the_peer() -> None:
    """A camera on the autopilot's system id, heartbeating from its own port, is not followed."""

    rounds = 3

    async def run() -> None:
        async with Link(Endpoint(), "udpin:127.0.0.1:0") as link:
            addr = link.transport.local_address
            assert addr is not None
            autopilot, camera = Peer(addr[1], 1, 1), Peer(addr[1], 1, 100)
            try:
                with link.subscribe(Heartbeat) as hbs:
                    autopilot.heartbeat()
                    await _wait(hbs)
                    for _ in range(rounds):
                        camera.heartbeat(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID)
                        await _wait(hbs)
                        link.send_setpoint(Setpoint(0.0, 0.0, -10.0))
                assert await _count_setpoints(autopilot, rounds) == rounds
                assert camera.received().count(SETPOINT) == 0
            finally:
                autopilot.close()
                camera.close()

    asyncio.run(run())
