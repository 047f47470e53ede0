"""Stopping a mission (SIGTERM / Ctrl-C: ``request_stop`` and a cancel of ``run()``, as
``app_cli.run_mission`` does) at the awkward moments, against a fake PX4 on real UDP.

The vehicle must never be left in OFFBOARD without a stream: the stop hands it to the hold mode
(or carries out the final action it interrupted), waits for a HEARTBEAT in our mode when the
stop comes while engaging, and a second stop still ends ``run()`` with a result.
(The whole process, signals and report: tests/integration/test_integration_stop.py.)
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from fake_autopilot import FakeAutopilot
from mission_support import NoPlanner, in_loop
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.app.mission import Mission, MissionResult
from companion.app.supervisor import State
from companion.cli.main import DEFAULT_CONFIG
from companion.config import replace_path
from companion.config.loader import load_config
from companion.mavlink.autopilot import Autopilot, autopilot_for
from companion.mavlink.link import Link
from companion.search.tracking import TrackPoint

PX4_OFFBOARD, PX4_POSCTL = 6 << 16, 3 << 16
PX4_LOITER = (4.0, 3.0)  # DO_SET_MODE param2, param3: AUTO.LOITER
PX4_LAND = (4.0, 6.0)


Scene = Callable[[Mission, Link, Autopilot], Awaitable[None]]


async def _mission_in(tmp_path: Path, fake: FakeAutopilot, scene: Scene,
                      **overrides: Any) -> tuple[Mission, asyncio.Task[MissionResult], asyncio.Event]:
    """A real ``Mission.run()`` on a link to ``fake``, its supervisor replaced by ``scene``."""
    port = await fake.start()
    cfg = replace_path(load_config(DEFAULT_CONFIG), "link.url", f"udpout:127.0.0.1:{port}")
    for key, value in overrides.items():
        cfg = replace_path(cfg, key, value)
    m = Mission(cfg, log_dir=tmp_path, planner=NoPlanner(cfg))  # type: ignore[arg-type]
    reached = asyncio.Event()

    async def supervise(link: Link) -> None:
        await link.wait_link_up(5.0)
        ap = autopilot_for(link, "px4", command_timeout_s=0.3)
        m.ap = ap
        m.track.add(TrackPoint(m.now(), 0.0, 0.0, -10.0))
        m.commanded.hold_here()
        reached.set()
        await scene(m, link, ap)
        await asyncio.sleep(100)

    m._supervise = supervise  # type: ignore[method-assign]
    return m, asyncio.create_task(m.run()), reached


def _stop(m: Mission, task: asyncio.Task[MissionResult]) -> None:
    m.request_stop("SIGTERM")
    task.cancel()


Stopped = tuple[MissionResult, int, list[tuple[float, float]]]  # result, setpoints, DO_SET_MODEs


async def _stopped_when(tmp_path: Path, fake: FakeAutopilot, scene: Scene,
                        ready: Callable[[], Awaitable[Any]], **overrides: Any) -> Stopped:
    """Run ``scene``, stop the mission once ``ready()`` returns; what the fake got after the stop."""
    m, task, reached = await _mission_in(tmp_path, fake, scene, **overrides)
    try:
        await reached.wait()
        await ready()
        n0 = len(fake.received)
        _stop(m, task)
        res = await task
        return (res, *_sent_after(fake, n0))
    finally:
        await fake.stop()


async def _command_sent(fake: FakeAutopilot) -> None:
    await fake.wait_received("COMMAND_LONG")
    await asyncio.sleep(0.05)


def _main_sub(fake: FakeAutopilot) -> tuple[int, int]:
    """PX4 custom_mode = sub << 24 | main << 16."""
    return (fake.custom_mode >> 16) & 0xFF, (fake.custom_mode >> 24) & 0xFF


def _sent_after(fake: FakeAutopilot, n0: int) -> tuple[int, list[tuple[float, float]]]:
    after = fake.received[n0:]
    setpoints = sum(1 for x in after if x.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    modes = [(x.param2, x.param3) for x in after
             if x.get_type() == "COMMAND_LONG" and x.command == mavlink.MAV_CMD_DO_SET_MODE]
    return setpoints, modes


@in_loop
async def test_a_stop_while_searching_hands_the_vehicle_to_hold(tmp_path: Path) -> None:
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD)

    async def searching(m: Mission, link: Link, ap: Autopilot) -> None:
        m.sup.state = State.SEARCH

    res, _, modes = await _stopped_when(tmp_path, fake, searching, lambda: asyncio.sleep(0.3))
    assert modes == [PX4_LOITER] and _main_sub(fake) == (4, 3)
    assert res.stopped_by == "SIGTERM" and res.reason == "stopped (SIGTERM)"


@in_loop
async def test_a_stop_during_the_final_action_carries_it_out(tmp_path: Path) -> None:
    """The stop comes while LAND is unanswered (its first command lost): LAND is sent again,
    with the stream going on until it is accepted, not dropped with the vehicle in OFFBOARD."""
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD)

    async def landing(m: Mission, link: Link, ap: Autopilot) -> None:
        m.sup.state = State.LOCALIZED
        fake.replies[mavlink.MAV_CMD_DO_SET_MODE] = [None]  # the first LAND is lost
        await m.phases.hand_back(ap, "land")

    res, _, modes = await _stopped_when(tmp_path, fake, landing, lambda: _command_sent(fake),
                                        **{"mission.action_timeout_s": 5.0})
    assert modes and set(modes) == {PX4_LAND}, modes
    assert _main_sub(fake) == (4, 6)  # AUTO.LAND
    assert res.stopped_by == "SIGTERM"


@in_loop
async def test_a_stop_while_engaging_waits_for_the_mode_then_hands_back(tmp_path: Path) -> None:
    """OFFBOARD accepted, the HEARTBEAT showing it 0.4 s later: the stop must not conclude from
    the last HEARTBEAT (POSCTL) that the pilot has the vehicle."""
    fake = FakeAutopilot(armed=True, custom_mode=PX4_POSCTL, mode_switch_delay_beats=8)

    async def engaging(m: Mission, link: Link, ap: Autopilot) -> None:
        m.sup.state = State.ENGAGING
        await m.phases.engage(ap, offered=True)

    # stopped once DO_SET_MODE OFFBOARD went out (and was accepted at once)
    _, setpoints, modes = await _stopped_when(tmp_path, fake, engaging, lambda: _command_sent(fake),
                                              **{"mission.prestream_s": 1.0})
    assert modes == [PX4_LOITER] and setpoints > 0
    assert _main_sub(fake) == (4, 3)  # AUTO.LOITER: not left in OFFBOARD without a stream


@in_loop
async def test_a_stop_while_engaging_a_vehicle_the_pilot_keeps_sends_no_mode(tmp_path: Path) -> None:
    fake = FakeAutopilot(armed=True, custom_mode=PX4_POSCTL,
                         replies={mavlink.MAV_CMD_DO_SET_MODE: [mavlink.MAV_RESULT_DENIED] * 20})

    async def engaging(m: Mission, link: Link, ap: Autopilot) -> None:
        m.sup.state = State.ENGAGING
        await m.phases.engage(ap, offered=True)

    _, _, modes = await _stopped_when(tmp_path, fake, engaging, lambda: _command_sent(fake),
                                      **{"mission.prestream_s": 1.0})
    assert modes == [] and fake.custom_mode == PX4_POSCTL


@in_loop
async def test_a_second_stop_still_ends_with_a_result(tmp_path: Path) -> None:
    fake = FakeAutopilot(armed=True, custom_mode=PX4_OFFBOARD,
                         replies={mavlink.MAV_CMD_DO_SET_MODE: [None] * 50})  # the hold is never answered

    async def searching(m: Mission, link: Link, ap: Autopilot) -> None:
        m.sup.state = State.SEARCH

    m, task, reached = await _mission_in(tmp_path, fake, searching, **{"mission.action_timeout_s": 10.0})
    try:
        await reached.wait()
        _stop(m, task)
        await fake.wait_received("COMMAND_LONG")  # the hand-back under way
        task.cancel()  # the second Ctrl-C
        res = await asyncio.wait_for(task, 2.0)
    finally:
        await fake.stop()
    assert res.final_state == "DONE" and res.stopped_by == "SIGTERM"
