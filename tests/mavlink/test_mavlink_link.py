"""The asyncio link over real loopback UDP against a pymavlink fake autopilot.

Every duration is a multiple of one time unit ``T``; assertions are about what happened (ACKs,
counts, states), never about how long it took.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
from fake_autopilot import WAIT_S, FakeAutopilot, FakeParam, T, connected
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import wall_s

from companion.errors import CommandRejected, CommandTimeout, LinkLost
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import CommandAck, LocalPosition, Setpoint
from companion.mavlink.link import Link, LinkState, LinkStatus


def run(body: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(body(), timeout=wall_s(30)))


def test_command_accepted() -> None:
    async def body() -> None:
        fake = FakeAutopilot()
        async with connected(fake) as link:
            ack = await link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, timeout_s=10 * T)
        assert isinstance(ack, CommandAck) and ack.result == mavlink.MAV_RESULT_ACCEPTED
        (cmd,) = fake.received_of("COMMAND_LONG")
        assert (cmd.command, cmd.param1, cmd.param2, cmd.confirmation) == (176, 1.0, 6.0, 0)

    run(body)


def test_command_retried_with_increasing_confirmation() -> None:
    async def body() -> None:
        fake = FakeAutopilot(replies={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: [None, None, 0]})
        async with connected(fake) as link:
            await link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=4 * T, retries=3)
        assert [c.confirmation for c in fake.received_of("COMMAND_LONG")] == [0, 1, 2]

    run(body)


def test_command_timeout_after_all_attempts() -> None:
    async def body() -> None:
        fake = FakeAutopilot(accept_unscripted=False)
        async with connected(fake) as link:
            with pytest.raises(CommandTimeout) as info:
                await link.command(mavlink.MAV_CMD_NAV_LAND, timeout_s=2 * T, retries=2)
        assert (info.value.command, info.value.attempts) == ("MAV_CMD_NAV_LAND", 3)
        assert len(fake.received_of("COMMAND_LONG")) == 3

    run(body)


def test_command_rejected_names_command_and_result() -> None:
    async def body() -> None:
        fake = FakeAutopilot(replies={mavlink.MAV_CMD_NAV_TAKEOFF: [mavlink.MAV_RESULT_DENIED]})
        async with connected(fake) as link:
            with pytest.raises(CommandRejected) as info:
                await link.command(mavlink.MAV_CMD_NAV_TAKEOFF, timeout_s=10 * T)
        assert (info.value.command, info.value.result) == ("MAV_CMD_NAV_TAKEOFF", "MAV_RESULT_DENIED")
        assert len(fake.received_of("COMMAND_LONG")) == 1  # a refusal is not retried here

    run(body)


def test_command_in_progress_waits_for_final_ack_without_resending() -> None:
    async def body() -> None:
        in_progress_then_accepted = [mavlink.MAV_RESULT_IN_PROGRESS, mavlink.MAV_RESULT_ACCEPTED]
        replies: dict[int, list[Any]] = {
            mavlink.MAV_CMD_PREFLIGHT_CALIBRATION: [in_progress_then_accepted]
        }
        fake = FakeAutopilot(replies=replies)
        async with connected(fake) as link:
            ack = await link.command(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, timeout_s=10 * T)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        assert len(fake.received_of("COMMAND_LONG")) == 1

    run(body)


def test_get_and_set_params_px4_bytewise() -> None:
    async def body() -> None:
        fake = FakeAutopilot(params={
            "COM_OF_LOSS_T": FakeParam(1.0),
            "COM_OBL_RC_ACT": FakeParam(0, mavlink.MAV_PARAM_TYPE_INT32),
        })  # fmt: skip
        async with connected(fake) as link:
            loss = await link.get_param("COM_OF_LOSS_T", timeout_s=10 * T)
            action = await link.get_param("COM_OBL_RC_ACT", timeout_s=10 * T)
            assert (loss.value, action.value, action.type) == (1.0, 0, mavlink.MAV_PARAM_TYPE_INT32)
            echo = await link.set_param("COM_OBL_RC_ACT", 5, timeout_s=10 * T)
            assert echo.value == 5
            with pytest.raises(CommandTimeout):
                await link.get_param("NO_SUCH_PARAM", timeout_s=2 * T, retries=1)
        assert fake.params["COM_OBL_RC_ACT"].value == 5

    run(body)


def test_set_param_rejected_when_echo_differs() -> None:
    async def body() -> None:
        fake = FakeAutopilot(
            autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            params={"FENCE_ACTION": FakeParam(0, mavlink.MAV_PARAM_TYPE_INT8)},
            reject_param_values={"FENCE_ACTION": 0},
        )
        async with connected(fake) as link:
            with pytest.raises(CommandRejected, match="FENCE_ACTION"):
                await link.set_param("FENCE_ACTION", 1, timeout_s=10 * T)

    run(body)


def test_heartbeat_sent_only_while_healthy() -> None:
    async def body() -> None:
        healthy = [True]
        fake = FakeAutopilot()
        async with connected(fake, healthy=lambda: healthy[0]) as link:
            await fake.wait_received("HEARTBEAT", 3, WAIT_S)
            healthy[0] = False
            await asyncio.sleep(2 * T)  # let any heartbeat already in flight arrive
            before = len(fake.received_of("HEARTBEAT"))
            sent = link.heartbeats_sent
            await asyncio.sleep(8 * T)
            assert len(fake.received_of("HEARTBEAT")) == before and link.heartbeats_sent == sent
            healthy[0] = True
            await fake.wait_received("HEARTBEAT", before + 1, WAIT_S)
        hb = fake.received_of("HEARTBEAT")[0]
        assert (hb.type, hb.autopilot, hb.get_srcComponent()) == (18, 8, 191)

    run(body)


def test_link_loss_and_reacquisition() -> None:
    async def body() -> None:
        fake = FakeAutopilot()
        async with connected(fake) as link:
            assert link.state is LinkState.UP
            with link.subscribe(LinkStatus, maxsize=4) as statuses:
                fake.heartbeat_on = False
                lost = await statuses.get(WAIT_S)
                assert lost.state is LinkState.LOST and link.state is LinkState.LOST
                with pytest.raises(LinkLost):
                    await link.wait_link_up(2 * T)
                fake.heartbeat_on = True
                up = await statuses.get(WAIT_S)
                assert up.state is LinkState.UP and (up.autopilot_system, up.autopilot_component) == (1, 1)

    run(body)


def test_no_autopilot_raises_link_lost() -> None:
    async def body() -> None:
        async with Link(Endpoint(), "udpout:127.0.0.1:9", heartbeat_period_s=T) as link:
            with pytest.raises(LinkLost):
                await link.wait_link_up(3 * T)
            assert link.state is LinkState.WAITING

    run(body)


def test_latest_values_and_setpoint_stream() -> None:
    async def body() -> None:
        fake = FakeAutopilot()
        fake.extra_outgoing.append(fake.mav.local_position_ned_encode(100, 1.0, 2.0, -3.0, 0, 0, 0))
        async with connected(fake) as link:
            with link.subscribe(LocalPosition, maxsize=1) as positions:
                pos = await positions.get(WAIT_S)
            assert pos == link.latest(LocalPosition) and pos.down_m == -3.0
            assert link.age_s(LocalPosition) < math.inf
            link.send_setpoint(Setpoint(1.0, 2.0, -10.0, vn_m_s=0.5))
            link.statustext(6, "beacon search started")
            await fake.wait_received("STATUSTEXT", 1, WAIT_S)
        (sp,) = fake.received_of("SET_POSITION_TARGET_LOCAL_NED")
        assert (sp.x, sp.y, sp.z, sp.vx, sp.type_mask) == (1.0, 2.0, -10.0, 0.5, 3072)

    run(body)


def test_subscription_drops_oldest_and_counts() -> None:
    async def body() -> None:
        link = Link(Endpoint(), "udpout:127.0.0.1:9")
        sub = link.subscribe(LinkStatus, maxsize=2)
        for i in range(5):
            link._dispatch(LinkStatus(LinkState.UP, float(i), 1, 1))
        assert sub.dropped == 3
        assert [(await sub.get(T)).time_s for _ in range(2)] == [3.0, 4.0]
        sub.close()
        link._dispatch(LinkStatus(LinkState.UP, 9.0, 1, 1))
        assert sub.queue.empty()
        with pytest.raises(ValueError):
            link.subscribe(LinkStatus, maxsize=0)

    run(body)


def test_any_frame_of_the_autopilot_keeps_the_link_up_and_silence_loses_it() -> None:
    """A lossy radio may drop a few 1 Hz HEARTBEATs in a row while positions keep arriving at
    20 Hz: those are signs of life too; only silence for the whole timeout is a lost link."""

    async def body() -> None:
        fake = FakeAutopilot()
        async with connected(fake, link_timeout_s=6 * T) as link:
            fake.heartbeat_on = False
            for k in range(60):  # 3 s of positions only: 10 link timeouts without a HEARTBEAT
                fake.send(fake.mav.local_position_ned_encode(k, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0))
                await asyncio.sleep(T)
                assert link.state is LinkState.UP, k
            assert link.quiet_s() < 3 * T
            await asyncio.sleep(10 * T)  # nothing at all now
            assert link.state is LinkState.LOST
            fake.heartbeat_on = True  # the next HEARTBEAT re-acquires
            await asyncio.wait_for(link.wait_link_up(WAIT_S), WAIT_S)

    run(body)


def test_frames_of_another_component_are_no_sign_of_the_autopilots_life() -> None:
    async def body() -> None:
        fake = FakeAutopilot()
        camera = mavlink.MAVLink(None, srcSystem=1, srcComponent=100)
        async with connected(fake, link_timeout_s=6 * T) as link:
            fake.heartbeat_on = False
            assert fake.transport is not None and fake.peer is not None
            for k in range(20):
                msg = camera.local_position_ned_encode(k, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0)
                fake.transport.sendto(msg.pack(camera), fake.peer)  # packed as component 100
                await asyncio.sleep(T)
            assert link.state is LinkState.LOST

    run(body)
