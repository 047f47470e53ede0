"""PX4 / ArduPilot specifics: mode decoding (pure) and sequences against the fake autopilot."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
from fake_autopilot import WAIT_S, FakeAutopilot, FakeParam, T, connected
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import wall_s

from companion.errors import CommandRejected, VehicleError
from companion.mavlink.autopilot import (
    ArduCopter,
    Flavour,
    Px4,
    autopilot_for,
    flavour_of,
    is_companion_mode,
    mode_name,
)
from companion.mavlink.events import EkfStatus, Heartbeat, HomePosition, LocalPosition

PX4 = mavlink.MAV_AUTOPILOT_PX4
APM = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
FAST = {"mode_confirm_timeout_s": 20 * T, "retry_delay_s": T, "command_timeout_s": 10 * T}


def heartbeat(autopilot: int, custom_mode: int, armed: bool = False) -> Heartbeat:
    return Heartbeat(system=1, component=1, received_s=0.0, autopilot=autopilot, vehicle_type=2,
                     base_mode=1, custom_mode=custom_mode, system_status=4, armed=armed)  # fmt: skip


@pytest.mark.parametrize(
    ("autopilot", "custom_mode", "name"),
    [
        (PX4, 6 << 16, "OFFBOARD"), (PX4, 3 << 16, "POSCTL"), (PX4, 2 << 16, "ALTCTL"),
        (PX4, 1 << 16, "MANUAL"), (PX4, 4 << 16 | 3 << 24, "AUTO.LOITER"),
        (PX4, 4 << 16 | 2 << 24, "AUTO.TAKEOFF"), (PX4, 4 << 16 | 4 << 24, "AUTO.MISSION"),
        (PX4, 4 << 16 | 5 << 24, "AUTO.RTL"), (PX4, 4 << 16 | 6 << 24, "AUTO.LAND"),
        (PX4, 4 << 16 | 1 << 24, "AUTO.READY"), (PX4, 99 << 16, "MODE_99"),
        (APM, 0, "STABILIZE"), (APM, 2, "ALT_HOLD"), (APM, 3, "AUTO"), (APM, 4, "GUIDED"),
        (APM, 5, "LOITER"), (APM, 6, "RTL"), (APM, 9, "LAND"), (APM, 17, "BRAKE"), (APM, 200, "MODE_200"),
    ],
)  # fmt: skip
def test_mode_names(autopilot: int, custom_mode: int, name: str) -> None:
    hb = heartbeat(autopilot, custom_mode)
    assert mode_name(hb) == name
    assert is_companion_mode(hb) == (name in ("OFFBOARD", "GUIDED"))


def test_flavour_from_heartbeat_and_override() -> None:
    assert flavour_of(heartbeat(PX4, 0)) is Flavour.PX4
    assert flavour_of(heartbeat(APM, 0)) is Flavour.ARDUPILOT
    with pytest.raises(VehicleError):
        flavour_of(heartbeat(mavlink.MAV_AUTOPILOT_GENERIC, 0))
    assert mode_name(heartbeat(mavlink.MAV_AUTOPILOT_GENERIC, 4), Flavour.ARDUPILOT) == "GUIDED"


def run(body: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(body(), timeout=wall_s(30)))


def commands(fake: FakeAutopilot) -> list[tuple[int, tuple[float, ...]]]:
    return [(m.command, (m.param1, m.param2, m.param3, m.param7)) for m in fake.received_of("COMMAND_LONG")]


def test_px4_offboard_retries_refusals_and_confirms_by_heartbeat() -> None:
    async def body() -> None:
        fake = FakeAutopilot(replies={mavlink.MAV_CMD_DO_SET_MODE: [TEMP_REJECTED, TEMP_REJECTED]})
        async with connected(fake) as link:
            ap = autopilot_for(link, **FAST)
            assert isinstance(ap, Px4)
            await ap.enter_offboard()
            assert ap.is_companion_mode() and ap.mode_name() == "OFFBOARD"
        assert commands(fake) == [(176, (1.0, 6.0, 0.0, 0.0))] * 3

    run(body)


def test_px4_offboard_gives_up_after_bounded_attempts() -> None:
    async def body() -> None:
        fake = FakeAutopilot(replies={mavlink.MAV_CMD_DO_SET_MODE: [TEMP_REJECTED] * 10})
        async with connected(fake) as link:
            with pytest.raises(CommandRejected) as info:
                await Px4(link, mode_attempts=3, **FAST).enter_offboard()
        assert info.value.result == "MAV_RESULT_TEMPORARILY_REJECTED"
        assert len(commands(fake)) == 3

    run(body)


def test_mode_accepted_but_never_shown_is_an_error() -> None:
    async def body() -> None:
        fake = FakeAutopilot(mode_switch_delay_beats=10_000)
        async with connected(fake) as link:
            ap = Px4(link, mode_attempts=2, mode_confirm_timeout_s=4 * T, retry_delay_s=T)
            with pytest.raises(CommandRejected, match="not confirmed by HEARTBEAT"):
                await ap.hold()

    run(body)


def test_px4_takeoff_uses_amsl_altitude_from_home() -> None:
    async def body() -> None:
        fake = FakeAutopilot()
        home = fake.mav.home_position_encode(473977432, 85455951, 489785, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
        fake.extra_outgoing.append(home)
        async with connected(fake) as link:
            with link.subscribe(HomePosition, maxsize=1) as homes:
                await homes.get(WAIT_S)
            await Px4(link, **FAST).takeoff(10.0)
            assert link.autopilot is not None and link.autopilot.armed
        (arm, takeoff) = commands(fake)
        assert arm[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and arm[1][0] == 1.0
        assert takeoff[0] == mavlink.MAV_CMD_NAV_TAKEOFF
        assert takeoff[1][3] == pytest.approx(499.785, abs=1e-3)

    run(body)


def test_ardupilot_takeoff_sequence_guided_arm_relative_altitude() -> None:
    async def body() -> None:
        fake = FakeAutopilot(autopilot=APM)
        async with connected(fake) as link:
            ap = autopilot_for(link, **FAST)
            assert isinstance(ap, ArduCopter)
            await ap.takeoff(10.0)
        assert [c for c, _ in commands(fake)] == [176, 400, 22]
        assert commands(fake)[0][1][:2] == (1.0, 4.0) and commands(fake)[2][1][3] == 10.0

    run(body)


def test_ardupilot_falls_back_to_set_mode_when_do_set_mode_unsupported() -> None:
    async def body() -> None:
        unsupported = {mavlink.MAV_CMD_DO_SET_MODE: [mavlink.MAV_RESULT_UNSUPPORTED]}
        fake = FakeAutopilot(autopilot=APM, replies=unsupported)
        async with connected(fake) as link:
            await ArduCopter(link, **FAST).land()
            assert link.autopilot is not None and mode_name(link.autopilot) == "LAND"
        assert fake.received_of("SET_MODE")[0].custom_mode == 9

    run(body)


def test_px4_safety_params_warn_and_fix() -> None:
    async def body() -> None:
        fake = FakeAutopilot(params={
            "COM_OF_LOSS_T": FakeParam(1.0),
            "COM_OBL_RC_ACT": FakeParam(0, mavlink.MAV_PARAM_TYPE_INT32),
            "COM_RCL_EXCEPT": FakeParam(4, mavlink.MAV_PARAM_TYPE_INT32),
        })  # fmt: skip
        async with connected(fake) as link:
            ap = Px4(link, **FAST)
            report = await ap.read_safety_params()
            assert report.values == {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "COM_RCL_EXCEPT": 4.0}
            (warning,) = report.warnings
            assert warning.startswith("COM_OBL_RC_ACT=0 with no RC") and "5 (Hold)" in warning
            fixed = await ap.read_safety_params(fix=True)
            assert fixed.fixed == ("COM_OBL_RC_ACT: 0 -> 5",) and fixed.warnings == ()
        assert fake.params["COM_OBL_RC_ACT"].value == 5

    run(body)


def test_ardupilot_safety_params_unreadable_is_a_warning() -> None:
    async def body() -> None:
        fake = FakeAutopilot(autopilot=APM, params={
            "GUID_TIMEOUT": FakeParam(3.0), "FENCE_ENABLE": FakeParam(0, mavlink.MAV_PARAM_TYPE_INT8),
            "FENCE_ACTION": FakeParam(1, mavlink.MAV_PARAM_TYPE_INT8),
        })  # fmt: skip
        async with connected(fake) as link:
            report = await ArduCopter(link, command_timeout_s=2 * T).read_safety_params()
        assert report.warnings == ("FENCE_ENABLE=0: no geofence backs up the companion",
                                   "FENCE_RADIUS: could not be read")  # fmt: skip

    run(body)


def test_ardupilot_position_trust_needs_absolute_ekf_position() -> None:
    async def body() -> None:
        fake = FakeAutopilot(autopilot=APM)
        fake.extra_outgoing.append(fake.mav.local_position_ned_encode(100, 1.0, 2.0, -3.0, 0, 0, 0))
        uninitialized = fake.mav.ekf_status_report_encode(mavlink.EKF_UNINITIALIZED, 0, 0, 0, 0, 0)
        fake.extra_outgoing.append(uninitialized)
        async with connected(fake) as link:
            ap = ArduCopter(link)
            with link.subscribe(EkfStatus, maxsize=1) as ekf:
                await ekf.get(WAIT_S)
            with link.subscribe(LocalPosition, maxsize=1) as pos:
                await pos.get(WAIT_S)
            assert not ap.position_trusted().ok
            good = mavlink.EKF_ATTITUDE | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_PRED_POS_HORIZ_ABS
            fake.extra_outgoing[1] = fake.mav.ekf_status_report_encode(good, 0, 0, 0, 0, 0)
            with link.subscribe(EkfStatus, maxsize=1, predicate=lambda e: e.pos_horiz_abs_ok) as ekf:
                await ekf.get(WAIT_S)
            trust = ap.position_trusted()
            assert trust.ok, trust.reason

    run(body)


def test_an_arm_whose_acks_are_lost_is_done_when_the_heartbeat_shows_it_armed() -> None:
    """The armed flag confirms the arm at once: the retries do not run on (40 % loss, seen in a
    run: the vehicle armed, five more ARMs, ArduPilot disarmed 10 s later before the takeoff)."""
    async def body() -> None:
        fake = FakeAutopilot(autopilot=APM, ack_lost={mavlink.MAV_CMD_COMPONENT_ARM_DISARM})
        async with connected(fake) as link:
            ap = ArduCopter(link, command_retries=6, **FAST)
            t0 = asyncio.get_running_loop().time()
            await ap.arm()
            took = asyncio.get_running_loop().time() - t0
            assert fake.armed and link.autopilot is not None and link.autopilot.armed
            arms = [m for m in fake.received_of("COMMAND_LONG")
                    if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
            assert len(arms) == 1, len(arms)  # one ARM: its effect came before the first retry
            assert took < FAST["command_timeout_s"], took

    run(body)


def test_a_stream_that_does_not_arrive_is_asked_for_again_with_a_growing_wait() -> None:
    """keep_streams: LOCAL_POSITION_NED arrives, so it is not asked for; GLOBAL_POSITION_INT
    does not until it is sent, so it is asked for every check, then every 2, 4, ... checks."""
    async def body() -> None:
        fake = FakeAutopilot(autopilot=PX4)
        fake.extra_outgoing.append(fake.mav.local_position_ned_encode(100, 1.0, 2.0, -3.0, 0, 0, 0))
        check = 2 * T

        def asked(msg_id: int) -> list[float]:
            return [m.param2 for m in fake.received_of("COMMAND_LONG")
                    if m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and int(m.param1) == msg_id]

        async with connected(fake) as link:
            ap = Px4(link, **FAST)
            keep = asyncio.create_task(ap.keep_streams(check_s=check))
            await asyncio.sleep(16 * check)  # requests due at checks 1, 2, 4, 8, 16 (waits 1, 2, 4, 8)
            n = len(asked(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
            assert 3 <= n <= 6, n  # a growing wait, not one a check
            assert asked(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)[0] == 200_000.0  # 5 Hz
            assert asked(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == []  # it arrives
            fake.extra_outgoing.append(fake.mav.global_position_int_encode(100, 0, 0, 0, 0, 0, 0, 0, 0))
            await asyncio.sleep(3 * check)
            n = len(asked(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT))
            await asyncio.sleep(8 * check)
            assert len(asked(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)) == n  # it came: no more
            keep.cancel()

    run(body)


def test_ardupilot_requests_data_streams_and_intervals() -> None:
    async def body() -> None:
        fake = FakeAutopilot(autopilot=APM)
        async with connected(fake) as link:
            assert await ArduCopter(link, **FAST).request_streams() == []
        streams = {m.req_stream_id for m in fake.received_of("REQUEST_DATA_STREAM")}
        assert streams == {mavlink.MAV_DATA_STREAM_POSITION, mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
                           mavlink.MAV_DATA_STREAM_EXTRA3}  # fmt: skip
        intervals: dict[int, Any] = {int(m.param1): m.param2 for m in fake.received_of("COMMAND_LONG")}
        assert intervals[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == 50_000.0
        assert mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT in intervals

    run(body)
