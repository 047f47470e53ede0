"""MAVSDK (the native `mavsdk` 4.x binding) drives the PX4-flavour mock over UDP.

Like PX4 SITL, the mock sends to udpout 127.0.0.1:PORT and MAVSDK listens there (udpin).
After the first `Offboard.set_*()` MAVSDK 4.x streams the last setpoint by itself at ~20 Hz of
real time, before and after `start()`; the mock, like PX4, accepts OFFBOARD when a setpoint
arrived within COM_OF_LOSS_T, so `start()` right after the first `set_*()` is accepted
(MAVSDK-Python's examples/offboard_position_ned.py does exactly that). MAVSDK maps PX4's
TEMPORARILY_REJECTED (and DENIED) to COMMAND_DENIED (offboard_impl.cpp,
`offboard_result_from_command_result`), and refuses `start()` itself, without asking the
autopilot, before any `set_*()` (NO_SETPOINT_SET, `OffboardImpl::start`).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from typing import Any, TypeVar

import pytest
from sitl_support import free_port
from timescale import mock_speedup, wall_s

from sitl_mock import Flavour, MockConfig, MockSitl

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    OffboardError,
    OffboardResult,
    PositionNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

pytestmark = [pytest.mark.mavsdk, pytest.mark.timeout(120)]

SPEEDUP = mock_speedup(3.0)  # BEACON_TEST_TIME_SCALE up to about 8: MAVSDK's own 3 s link timeout
T = TypeVar("T")


async def first(gen: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float) -> T:
    """The first item of a MAVSDK subscription that satisfies pred."""
    async with asyncio.timeout(wall_s(timeout_s)):
        async for item in gen:
            if pred(item):
                return item
    raise AssertionError("subscription ended")  # pragma: no cover


async def _fly() -> None:
    port = free_port()
    config = MockConfig(flavour=Flavour.PX4, speedup=SPEEDUP, seed=1)
    async with MockSitl(config, f"udpout:127.0.0.1:{port}") as sitl:
        conf = mavsdk_asyncio.Configuration.create_with_component_type(
            mavsdk_asyncio.ComponentType.GROUND_STATION)
        async with mavsdk_asyncio.Mavsdk(conf) as mav:
            await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mav.first_autopilot(timeout_s=wall_s(10.0))
            assert system is not None, "MAVSDK did not discover the mock autopilot"
            tel, act = TelemetryAsync(system), ActionAsync(system)
            off, par = OffboardAsync(system), ParamAsync(system)

            await first(tel.subscribe_health(),
                        lambda h: h.is_armable and h.is_local_position_ok
                        and h.is_global_position_ok and h.is_home_position_ok, 20.0)
            pos = await first(tel.subscribe_position(), lambda p: True, 5.0)
            assert pos.latitude_deg == pytest.approx(46.55, abs=1e-6)
            assert pos.longitude_deg == pytest.approx(7.98, abs=1e-6)
            assert pos.absolute_altitude_m == pytest.approx(2000.0, abs=0.1)

            # parameters through MAVSDK (PX4 bytewise int encoding)
            assert await par.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
            assert await par.get_param_int("COM_OBL_RC_ACT") == 0

            await act.set_takeoff_altitude(10.0)
            await act.arm()
            await act.takeoff()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD
                        and sitl.autopilot.state.pos_ned_m[2] < -9.0, 30.0)
            pv = await first(tel.subscribe_position_velocity_ned(), lambda p: True, 5.0)
            assert pv.position.down_m == pytest.approx(-10.0, abs=0.4)
            assert await tel.in_air()

            # OFFBOARD right after the first setpoint is accepted, as on PX4 (its offboard
            # check wants a setpoint within COM_OF_LOSS_T, nothing more)
            await off.set_position_ned(PositionNedYaw(0.0, 0.0, -10.0, 0.0))
            await off.start()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10.0)

            await off.set_position_ned(PositionNedYaw(10.0, 5.0, -10.0, 0.0))
            pv = await first(
                tel.subscribe_position_velocity_ned(),
                lambda p: math.hypot(p.position.north_m - 10.0, p.position.east_m - 5.0) < 0.3
                and abs(p.velocity.north_m_s) < 0.2, 40.0)
            assert pv.position.down_m == pytest.approx(-10.0, abs=0.3)
            true = sitl.autopilot.state.pos_ned_m
            assert math.hypot(true[0] - 10.0, true[1] - 5.0) < 0.5
            assert sitl.autopilot.mode.name == "OFFBOARD"

            stats = sitl.stats()
            assert stats.setpoints_received > 20 and stats.setpoints_non_finite == 0
            assert stats.commanded_position_bbox is not None
            assert stats.commanded_position_bbox.max_ned_m[:2] == (10.0, 5.0)
            assert stats.setpoint_gap.count == stats.setpoints_received - 1
            await off.stop()


def test_mavsdk_arms_takes_off_and_flies_offboard_to_a_position() -> None:
    asyncio.run(_fly())


async def _connect(mav: Any, port: int) -> Any:
    await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await mav.first_autopilot(timeout_s=10.0)
    assert system is not None, "MAVSDK did not discover the mock autopilot"
    return system


def _gcs() -> Any:
    return mavsdk_asyncio.Configuration.create_with_component_type(
        mavsdk_asyncio.ComponentType.GROUND_STATION)  # component 190, as the example's System()


# MAVSDK-Python examples/offboard_position_ned.py: its set_position_ned() points after the
# initial (0, 0, 0, 0) setpoint (north, east, down m, yaw deg); it sleeps 10-15 s at each, the
# test waits until the mock's vehicle is there
EXAMPLE_POINTS = ((0.0, 0.0, -5.0, 0.0), (5.0, 0.0, -5.0, 90.0), (5.0, 10.0, -5.0, 90.0),
                  (0.0, 10.0, 0.0, 180.0))


async def _until_there(sitl: MockSitl, point: tuple[float, float, float, float],
                       timeout_sim_s: float) -> None:
    n, e, d, yaw_deg = point
    end = sitl.sim_time_s + timeout_sim_s
    ap = sitl.autopilot
    while sitl.sim_time_s < end:
        p = ap.state.pos_ned_m
        dyaw = math.remainder(ap.state.yaw_rad - math.radians(yaw_deg), math.tau)
        if math.dist(p, (n, e, d)) < 0.3 and abs(dyaw) < 0.05:
            return
        await asyncio.sleep(0.02)
    raise AssertionError(f"not at {point} after {timeout_sim_s} s: {ap.state.pos_ned_m}, "
                         f"yaw {math.degrees(ap.state.yaw_rad):.0f} deg, mode {ap.mode.name}")


async def _offboard_example() -> None:
    port = free_port()
    # pre-arm checks at 6 s (the default is 3 s), well after MAVSDK has connected
    config = MockConfig(flavour=Flavour.PX4, speedup=SPEEDUP, seed=1, ready_after_s=6.0,
                        beacon=None)
    async with (MockSitl(config, f"udpout:127.0.0.1:{port}") as sitl,
                mavsdk_asyncio.Mavsdk(_gcs()) as mav):
        system = await _connect(mav, port)
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        ap = sitl.autopilot
        # an arm() before the pre-arm checks pass is refused: TEMPORARILY_REJECTED, to MAVSDK
        # COMMAND_DENIED
        assert sitl.sim_time_s < 5.5, "MAVSDK took too long to connect"
        with pytest.raises(ActionError) as refused:
            await act.arm()
        assert refused.value.result == ActionResult.COMMAND_DENIED
        assert not ap.armed

        # the example: "Waiting for drone to have a global position estimate..."; MAVSDK's
        # is_global_position_ok is SYS_STATUS's GPS present and healthy, which PX4 (and the
        # mock) reports with the health report that passes the pre-arm checks
        health = await first(tel.subscribe_health(), lambda h: h.is_global_position_ok
                             and h.is_home_position_ok, 20.0)
        assert sitl.sim_time_s >= 6.0 and health.is_armable

        # the example, unchanged: arm at once, one setpoint, start() at once
        await act.arm()
        await off.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
        for point in EXAMPLE_POINTS:
            await off.set_position_ned(PositionNedYaw(*point))
            await _until_there(sitl, point, 20.0)
            assert ap.mode.name == "OFFBOARD"
        # the last point is on the ground: during the example's 10 s there the vehicle lands
        # and disarms (COM_DISARM_LAND 2 s)
        await first(tel.subscribe_armed(), lambda armed: not armed, 10.0)
        assert ap.state.on_ground
        await off.stop()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)

        stats = sitl.stats()
        assert stats.setpoints_received > 50 and stats.setpoints_non_finite == 0
        assert stats.commanded_position_bbox is not None
        assert stats.commanded_position_bbox.min_ned_m == pytest.approx((0.0, 0.0, -5.0))
        assert stats.commanded_position_bbox.max_ned_m == pytest.approx((5.0, 10.0, 0.0))
        assert math.dist(ap.state.pos_ned_m, (0.0, 10.0, 0.0)) < 0.3 and not ap.armed


@pytest.mark.slow
def test_mavsdk_offboard_example_flies_its_points() -> None:
    """MAVSDK-Python's offboard_position_ned example against the PX4-flavour mock: wait for
    health (global position, home ok), arm, set_position_ned then start() at once, its four
    points (with yaw), stop(). An arm() before the pre-arm checks pass is refused."""
    asyncio.run(_offboard_example())


async def _offboard_refused() -> None:
    port = free_port()
    config = MockConfig(flavour=Flavour.PX4, speedup=SPEEDUP, seed=1, beacon=None)
    async with (MockSitl(config, f"udpout:127.0.0.1:{port}") as sitl,
                mavsdk_asyncio.Mavsdk(_gcs()) as mav):
        system = await _connect(mav, port)
        tel, act = TelemetryAsync(system), ActionAsync(system)
        off, par = OffboardAsync(system), ParamAsync(system)
        await first(tel.subscribe_health(), lambda h: h.is_armable, 20.0)
        await act.arm()

        # no set_*() before start(): MAVSDK refuses by itself, the mock is not asked
        commands = sitl.stats().commands_received
        with pytest.raises(OffboardError) as refused:
            await off.start()
        assert refused.value.result == OffboardResult.NO_SETPOINT_SET
        assert sitl.stats().commands_received == commands

        # no setpoint within COM_OF_LOSS_T: with COM_OF_LOSS_T = 0 none ever is (PX4's check
        # is now < setpoint + COM_OF_LOSS_T), so the switch is refused: TEMPORARILY_REJECTED,
        # which MAVSDK reports as COMMAND_DENIED, and the text to a ground station (190)
        text = asyncio.create_task(first(
            tel.subscribe_status_text(),
            lambda st: st.text == "Switching to Offboard is currently not available", 10.0))
        await par.set_param_float("COM_OF_LOSS_T", 0.0)
        await off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
        with pytest.raises(OffboardError) as refused:
            await off.start()
        assert refused.value.result == OffboardResult.COMMAND_DENIED
        assert sitl.autopilot.mode.name == "AUTO.LOITER"
        await text

        await par.set_param_float("COM_OF_LOSS_T", 1.0)  # MAVSDK still streams the setpoint
        await off.start()
        await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)


def test_mavsdk_offboard_start_is_refused_without_a_recent_setpoint() -> None:
    asyncio.run(_offboard_refused())


async def _download_mission(flavour: Flavour) -> list[Any]:
    port = free_port()
    async with MockSitl(MockConfig(flavour=flavour, speedup=SPEEDUP, seed=1),
                        f"udpout:127.0.0.1:{port}"):
        conf = mavsdk_asyncio.Configuration.create_with_component_type(
            mavsdk_asyncio.ComponentType.GROUND_STATION)
        async with mavsdk_asyncio.Mavsdk(conf) as mav:
            await mav.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mav.first_autopilot(timeout_s=wall_s(10.0))
            assert system is not None
            return list(await asyncio.wait_for(MissionRawAsync(system).download_mission(),
                                               20.0))


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_mavsdk_mission_raw_download(flavour: Flavour) -> None:
    """AUTOPILOT_VERSION advertises MISSION_INT: the download must complete (it timed out)."""
    items = asyncio.run(_download_mission(flavour))
    if flavour is Flavour.PX4:
        assert items == []
    else:  # ArduPilot's item 0 is home
        assert len(items) == 1 and items[0].seq == 0 and items[0].frame == 0
        assert items[0].x == round(46.55 * 1e7) and items[0].y == round(7.98 * 1e7)
