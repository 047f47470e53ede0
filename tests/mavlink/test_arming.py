"""Arming as soon as the autopilot allows: its pre-arm bit, a bounded retry, its own reason.

The recorded flight ``px4_sitl_companion_arm_rejected.tlog`` (tests/data/README.md) is the
companion started together with PX4 SITL: it sent ARM 0.1 s after HOME_POSITION, got
MAV_RESULT_TEMPORARILY_REJECTED and gave up. Its autopilot frames, replayed into the gate on the
log's clock, must end in an ARM once PX4's pre-arm checks pass, not in a failure.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from fake_autopilot import WAIT_S, FakeAutopilot, T, connected
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.app.recorder import tlog_frames
from companion.errors import CommandRejected
from companion.mavlink.arming import FIRST_BACKOFF_S, MAX_BACKOFF_S, TRY_ANYWAY_S, ArmGate
from companion.mavlink.autopilot import autopilot_for
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import CommandAck, SensorStatus, StatusText

DATA = Path(__file__).resolve().parents[1] / "data"
PREARM = 0x10000000


def _sensors(ok: bool) -> SensorStatus:
    return SensorStatus(system=1, component=1, received_s=0.0, present=0, enabled=0,
                        health=PREARM if ok else 0)


def test_the_gate_waits_for_the_pre_arm_bit_then_arms() -> None:
    gate = ArmGate(start_s=0.0, timeout_s=60.0, autopilot=(1, 1))
    assert gate.next_step(0.0).action == "arm"  # nothing said yet: the autopilot decides
    gate.observe(_sensors(False))
    step = gate.next_step(0.1)
    assert step.action == "wait" and step.until_s == pytest.approx(1.1)
    gate.observe(_sensors(True))
    assert gate.next_step(0.2).action == "arm"


def test_a_refusal_that_may_lift_backs_off_and_one_that_will_not_gives_up() -> None:
    gate = ArmGate(start_s=0.0, timeout_s=60.0, autopilot=(1, 1))
    t, waits = 0.0, []
    for _ in range(6):
        gate.sent(t)
        gate.refused("MAV_RESULT_TEMPORARILY_REJECTED", t)
        step = gate.next_step(t)
        assert step.action == "wait"
        waits.append(step.until_s - t)
        t = step.until_s
        assert gate.next_step(t).action == "arm"
    assert waits == [FIRST_BACKOFF_S, 1.0, 2.0, MAX_BACKOFF_S, MAX_BACKOFF_S, MAX_BACKOFF_S]
    gate.refused("MAV_RESULT_DENIED", t)
    step = gate.next_step(t)
    assert step.action == "give_up" and "MAV_RESULT_DENIED" in step.reason


def test_giving_up_names_the_autopilots_reason() -> None:
    gate = ArmGate(start_s=0.0, timeout_s=5.0, autopilot=(1, 1))
    gate.observe(_sensors(False))
    gate.observe(StatusText(1, 1, 0.0, 3, "PreArm: Need 3D Fix", 0, 0))
    gate.observe(StatusText(1, 100, 0.0, 3, "camera: not ready", 0, 0))  # not the autopilot
    assert gate.next_step(4.9).action == "wait"
    step = gate.next_step(5.0)
    assert step.action == "give_up" and "PreArm: Need 3D Fix" in step.reason and "camera" not in step.reason


def test_with_the_bit_clear_it_still_tries_now_and_then() -> None:
    gate = ArmGate(start_s=0.0, timeout_s=60.0, autopilot=(1, 1))
    gate.observe(_sensors(False))
    assert gate.next_step(TRY_ANYWAY_S - 0.1).action == "wait"
    assert gate.next_step(TRY_ANYWAY_S).action == "arm"


def test_the_recorded_arm_rejection_replayed_ends_in_a_retry_not_a_failure() -> None:
    records = list(tlog_frames(DATA / "px4_sitl_companion_arm_rejected.tlog"))
    ep = Endpoint()
    t0 = records[0][0]
    gate: ArmGate | None = None
    decisions: list[tuple[float, str]] = []
    bit_at = rejected_at = None
    for stamp, raw in records:
        t = stamp - t0
        for ev in ep.receive_data(raw, t):
            if (getattr(ev, "system", None), getattr(ev, "component", None)) != (1, 1):
                continue  # the companion's own frames and the beacon's
            if gate is None:
                gate = ArmGate(start_s=t, timeout_s=60.0, autopilot=(1, 1))
            gate.observe(ev)
            if isinstance(ev, SensorStatus) and ev.prearm_ok and bit_at is None:
                bit_at = t
            if isinstance(ev, CommandAck) and ev.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                rejected_at = t
                assert ev.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                gate.sent(t)
                gate.refused("MAV_RESULT_TEMPORARILY_REJECTED", t)
        if gate is not None:
            step = gate.next_step(t)
            if not decisions or decisions[-1][1] != step.action:
                decisions.append((t, step.action))
    assert gate is not None and bit_at is not None and rejected_at is not None
    assert rejected_at < bit_at  # the log's ARM came before PX4 was ready
    actions = [a for _, a in decisions]
    assert "give_up" not in actions
    first_arm_after = [t for t, a in decisions if a == "arm" and t > rejected_at]
    assert first_arm_after and first_arm_after[0] >= bit_at - 1e-9  # not before PX4 said ready
    assert first_arm_after[0] - bit_at < 0.5  # and as soon as it did


def _run(body):  # type: ignore[no-untyped-def]
    asyncio.run(asyncio.wait_for(body(), timeout=30))


def test_arm_when_ready_retries_a_temporary_rejection_until_the_autopilot_allows() -> None:
    async def body() -> None:
        rej = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        fake = FakeAutopilot(replies={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: [rej, rej, 0]})
        async with connected(fake) as link:
            ap = autopilot_for(link, "px4", command_timeout_s=4 * T, mode_confirm_timeout_s=WAIT_S)
            await ap.arm_when_ready(timeout_s=WAIT_S)
            assert fake.armed
        assert len(fake.received_of("COMMAND_LONG")) == 3

    _run(body)


def test_arm_when_ready_gives_up_at_its_deadline_with_the_reason() -> None:
    async def body() -> None:
        denied = [mavlink.MAV_RESULT_TEMPORARILY_REJECTED] * 50
        fake = FakeAutopilot(replies={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: denied})
        text = b"Arming denied: Resolve system health failures"
        fake.extra_outgoing = [fake.mav.statustext_encode(4, text, 0, 0)]
        async with connected(fake) as link:
            ap = autopilot_for(link, "px4", command_timeout_s=4 * T)
            with pytest.raises(CommandRejected) as exc:
                await ap.arm_when_ready(timeout_s=1.5)
        assert "TEMPORARILY_REJECTED" in exc.value.detail and "Resolve system health" in exc.value.detail
        assert not fake.armed

    _run(body)
