"""The mission's guards against what a real link brings, against a fake autopilot on real UDP.

- positions of another system (a second vehicle or a simulator behind the same router) never
  reach the vehicle track;
- mission time is monotonic: a step of the wall clock (NTP or gpsd setting the time of a board
  without a real-time clock after the service started) does not drop positions;
- the pilot wins during the final action too: a mode change while the vehicle flies the last
  metre to the estimate (``on_localized: hover``) stops the stream, and no mode command follows;
- no handover and no engagement outside the search area (the first setpoint would be a step of
  tens of metres to the area's edge);
- ArduPilot's local frame origin is GPS_GLOBAL_ORIGIN, not HOME_POSITION (whose x, y, z are 0),
  so the target's latitude and longitude are right when home is away from the EKF origin.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest
from fake_autopilot import WAIT_S, FakeAutopilot, connected
from mission_support import NoPlanner, in_loop
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.app.mission import Mission
from companion.app.supervisor import State
from companion.cli.main import DEFAULT_CONFIG
from companion.config import replace_path
from companion.config.loader import load_config
from companion.estimation import Measurement
from companion.mavlink.autopilot import autopilot_for
from companion.mavlink.events import GpsGlobalOrigin, HomePosition
from companion.mavlink.link import Link
from companion.planning import PlanRequest, PlanResult, brake_trajectory
from companion.search.tracking import TrackPoint

PX4_OFFBOARD = 6 << 16
PX4_POSCTL = 3 << 16
ORIGIN = (46.55, 7.98, 2000.0)


class _SlowMove(NoPlanner):
    """The final move to the estimate: a 1-2 s brake from 0.3 m/s."""

    def plan(self, req: PlanRequest) -> PlanResult:
        start = np.array(req.position_ne_m)
        traj = brake_trajectory(start, np.array([0.3, 0.0]), req.t_start_s, 0.2, 7, -10.0)
        return PlanResult(traj, True, "ok", 0.01, 5, 0.0)


def _mission(tmp_path: Path, planner: type[NoPlanner] = NoPlanner, **overrides: Any) -> Mission:
    cfg = load_config(DEFAULT_CONFIG)
    for key, value in overrides.items():
        cfg = replace_path(cfg, key, value)
    return Mission(cfg, log_dir=tmp_path, planner=planner(cfg))  # type: ignore[arg-type]


def _local_position(mav: mavlink.MAVLink, t_ms: int, north_m: float, east_m: float) -> Any:
    return mav.local_position_ned_encode(t_ms, north_m, east_m, -10.0, 0.0, 0.0, 0.0)


async def _until(predicate: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():  # noqa: ASYNC110 - polled state of the mission under test
            await asyncio.sleep(0.01)


def _send_as(fake: FakeAutopilot, mav: mavlink.MAVLink, msg: Any) -> None:
    assert fake.transport is not None and fake.peer is not None
    fake.transport.sendto(msg.pack(mav), fake.peer)


@in_loop
async def test_positions_of_another_system_never_reach_the_track(tmp_path: Path) -> None:
    m = _mission(tmp_path)
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD)
    other = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)  # a second vehicle on the router
    async with connected(fake) as link:
        m.link = link
        task = asyncio.create_task(m._ingest_positions(link))
        try:
            for k in range(20):
                fake.send(_local_position(fake.mav, 1000 + 50 * k, 1.0 + 0.01 * k, 2.0))
                _send_as(fake, other, _local_position(other, 1000 + 50 * k, 400.0, -300.0))
                await asyncio.sleep(0.01)
            await _until(lambda: m.track.last is not None and m.track.last.north_m >= 1.19)
            await asyncio.sleep(0.1)  # the other system's last position has arrived too
        finally:
            task.cancel()
    last = m.track.last
    assert last is not None and (last.north_m, last.east_m) == pytest.approx((1.19, 2.0))
    assert all(north_m < 2.0 for _, north_m, _ in m.path)


def test_mission_time_is_monotonic(tmp_path: Path) -> None:
    m = _mission(tmp_path)
    assert m.epoch + m.now() == pytest.approx(time.monotonic(), abs=0.5)


@in_loop
async def test_a_wall_clock_step_does_not_drop_positions(tmp_path: Path) -> None:
    """Mission and link on the monotonic clock, the wall clock stepping back 30 s mid-flight."""
    step = [0.0]
    cfg = load_config(DEFAULT_CONFIG)
    m = Mission(cfg, log_dir=tmp_path, planner=NoPlanner(cfg),  # type: ignore[arg-type]
                wall_clock=lambda: time.time() + step[0])
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD)
    async with connected(fake, clock=m.clock) as link:
        m.link = link
        task = asyncio.create_task(m._ingest_positions(link))
        try:
            for k in range(40):
                if k == 20:
                    step[0] = -30.0
                fake.send(_local_position(fake.mav, 1000 + 50 * k, 0.05 * k, 0.0))
                await asyncio.sleep(0.02)
            await _until(lambda: m.track.last is not None and m.track.last.north_m >= 1.94)
        finally:
            task.cancel()
    assert m.track.out_of_order == 0
    last = m.track.last
    assert last is not None and 0.0 <= m.now() - last.time_s < 1.0  # fresh: the stale-position check works


@in_loop
async def test_the_pilot_wins_during_the_final_move(tmp_path: Path) -> None:
    m = _mission(tmp_path, _SlowMove, **{"mission.on_localized": "hover", "mission.action_timeout_s": 2.0})
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD)
    async with connected(fake) as link:
        m.link = link
        ap = autopilot_for(link, "px4", command_timeout_s=0.3)
        m.ap = ap
        for k in range(12):  # an estimate near (1, 0) to move over
            n, e = 5.0 * np.cos(k), 5.0 * np.sin(k)
            rng = float(np.sqrt((n - 1.0) ** 2 + e**2 + 100.0))
            m.search.add_paired(Measurement(time_s=float(k), sensor_north_m=n, sensor_east_m=e,
                                            sensor_down_m=-10.0, value=rng, kind="range"))
        m.track.add(TrackPoint(m.now(), 0.0, 0.0, -10.0))
        m.sup.state = State.LOCALIZED
        action = asyncio.create_task(m.phases.final_action(ap, "hover"))
        await asyncio.sleep(0.3)
        assert not action.done() and m.streams_now()  # flying the last metre
        fake.custom_mode = PX4_POSCTL  # the pilot takes the vehicle
        switched = len(fake.received)
        async with asyncio.timeout(WAIT_S):
            await action
        await asyncio.sleep(0.3)
        assert not m.streams_now()
        m.sup.step(m.observe.facts())  # the supervisor ends the action as the pilot's
    commands = [msg for msg in fake.received[switched:] if msg.get_type() in ("COMMAND_LONG", "SET_MODE")]
    assert commands == [], [(c.get_type(), getattr(c, "command", None)) for c in commands]
    assert m.sup.state is State.DONE and m.counters.overrides == 1


def _outside(m: Mission) -> None:
    a = m.cfg.area
    t = m.now()
    for dt in (0.1, 0.0):  # hovering at 10 m, 60 m beyond the area's north-east corner
        m.track.add(TrackPoint(t - dt, a.north_max_m + 60.0, a.east_max_m + 25.0, -10.0))


async def _hand_over_outside(m: Mission, link: Link, state: State) -> None:
    ap = autopilot_for(link, "px4", command_timeout_s=0.3)
    m.ap = ap
    m.track.add(TrackPoint(m.now() - 1.0, 0.0, 0.0, -10.0))  # inside a second ago, holding there
    m.commanded.hold_here()
    _outside(m)
    m.sup.state, m.sup.entered_s = state, m.now()
    async with asyncio.timeout(WAIT_S):
        if state is State.ENGAGING:
            await m.phases.engage(ap, offered=True)
        await m.decide_until_done()


@pytest.mark.parametrize("state", [State.WAIT_HANDOVER, State.ENGAGING])
@in_loop
async def test_no_handover_and_no_engagement_outside_the_area(tmp_path: Path, state: State) -> None:
    m = _mission(tmp_path, **{"mission.handover_timeout_s": 0.5})
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD)  # armed, airborne, in our mode
    async with connected(fake) as link:
        m.link = link
        await _hand_over_outside(m, link, state)
        assert not m.streams_now() and m.commanded.current is None  # no step to the edge, nor the old hold
    assert m.sup.state is State.DONE
    assert "outside the search area" in m.reason or state is State.WAIT_HANDOVER
    assert not any(msg.get_type() == "COMMAND_LONG" for msg in fake.received)


async def _origin_seen(tmp_path: Path, autopilot: int, flavour: str,
                       messages: list[Any]) -> tuple[Mission, tuple[float, float, float] | None]:
    m = _mission(tmp_path)
    fake = FakeAutopilot(autopilot=autopilot)
    fake.extra_outgoing = messages
    async with connected(fake) as link:
        m.link = link
        ap = autopilot_for(link, flavour)
        await _until(lambda: link.latest(HomePosition) is not None)
        if any(msg.get_type() == "GPS_GLOBAL_ORIGIN" for msg in messages):
            await _until(lambda: link.latest(GpsGlobalOrigin) is not None)
        return m, m.observe.frame_origin(ap)


def _home_message(mav: mavlink.MAVLink, home_ned: tuple[float, float, float],
                  local_xyz: tuple[float, float, float]) -> Any:
    lat, lon, alt = pymap3d.ned2geodetic(*home_ned, *ORIGIN)
    return mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                    *local_xyz, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0)


@in_loop
async def test_ardupilot_frame_origin_is_gps_global_origin_not_home(tmp_path: Path) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    home = _home_message(mav, (80.0, 30.0, 0.0), (0.0, 0.0, 0.0))  # as ArduPilot sends it
    origin = mav.gps_global_origin_encode(int(round(ORIGIN[0] * 1e7)), int(round(ORIGIN[1] * 1e7)),
                                          int(round(ORIGIN[2] * 1000)), 0)
    ap_auto = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    m, got = await _origin_seen(tmp_path / "only-home", ap_auto, "ardupilot", [home])
    assert got is None  # home alone does not say where ArduPilot's local origin is
    m, got = await _origin_seen(tmp_path / "with-origin", ap_auto, "ardupilot", [home, origin])
    assert got == pytest.approx(ORIGIN, abs=1e-6)
    m.origin = got
    lat, lon = m.latlon(80.0, 30.0)  # home's local position: its own latitude and longitude
    assert (lat, lon) == pytest.approx(pymap3d.ned2geodetic(80.0, 30.0, 0.0, *ORIGIN)[:2], abs=1e-7)


@in_loop
async def test_px4_frame_origin_from_home_position(tmp_path: Path) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    home = _home_message(mav, (80.0, 30.0, 0.0), (80.0, 30.0, 0.0))  # PX4: home's local x, y, z
    _, got = await _origin_seen(tmp_path, mavlink.MAV_AUTOPILOT_PX4, "px4", [home])
    assert got is not None
    assert got[:2] == pytest.approx(ORIGIN[:2], abs=1e-6) and got[2] == pytest.approx(ORIGIN[2], abs=0.01)


@in_loop
async def test_the_final_action_streams_until_the_autopilot_accepts_the_mode(tmp_path: Path) -> None:
    """PX4 leaves OFFBOARD on a gap: the stream stops on the autopilot's ACK of the mode command,
    not on any accepted COMMAND_ACK a router forwards (a ground station's, another command's)."""
    m = _mission(tmp_path, **{"mission.action_timeout_s": 3.0})
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD,
                         replies={mavlink.MAV_CMD_DO_SET_MODE: [None] * 20})  # answers when told to
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    async with connected(fake) as link:
        m.link = link
        ap = autopilot_for(link, "px4", command_timeout_s=0.2)
        m.ap = ap
        final = asyncio.create_task(m.phases.hand_back(ap, "hover"))
        try:
            await fake.wait_received("COMMAND_LONG")
            _send_as(fake, gcs, gcs.command_ack_encode(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 1, 191))
            fake.send(fake.mav.command_ack_encode(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 1, 191))
            # the autopilot accepting a ground station's mode command, addressed to it
            fake.send(fake.mav.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 0, 255, 190))
            await asyncio.sleep(0.3)
            assert m.streams_now() and not final.done()
            fake.send(fake.mav.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 0, 1, 191))
            await _until(lambda: not m.streams_now(), 1.0)
            assert not final.done()  # stopped by the ACK, not by the end of the action
        finally:
            final.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await final
