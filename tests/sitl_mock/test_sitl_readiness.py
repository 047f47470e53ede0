"""Boot-time readiness: arming is refused until the flavour's pre-arm checks pass
(--ready-after, simulated seconds after boot), and SYS_STATUS / HEARTBEAT say so."""

from __future__ import annotations

import pytest
from sitl_support import POS_ONLY, Harness, M

from sitl_mock import Flavour, MockConfig
from sitl_mock.cli import build_parser, config_from_args

ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
GPS = M.MAV_SYS_STATUS_SENSOR_GPS
AHRS = M.MAV_SYS_STATUS_AHRS


def _last(h: Harness, mtype: str) -> object:
    got = h.of(mtype)
    assert got, f"no {mtype}"
    return got[-1]


def _texts(h: Harness) -> list[str]:
    """STATUSTEXTs received, chunks joined (MAVLink 2: same non-zero id, chunk_seq 0, 1, ...)."""
    out: list[str] = []
    parts: dict[int, list[str]] = {}
    for m in h.of("STATUSTEXT"):
        if m.id == 0:
            out.append(m.text)
            continue
        parts.setdefault(m.id, []).append(m.text)
        if len(m.text) < 50:
            out.append("".join(parts.pop(m.id)))
    return out


def test_px4_denies_arming_until_its_prearm_checks_pass() -> None:
    """As in px4_sitl_companion_arm_rejected.tlog: position and home exist, ARM is
    TEMPORARILY_REJECTED ("Arming denied: Resolve system health failures first"); SYS_STATUS
    sets the pre-arm bit in health only, and the GPS turns present, when the checks pass."""
    h = Harness(MockConfig(flavour=Flavour.PX4, beacon=None))  # ready after 3 s
    h.run(2.2)
    assert h.of("LOCAL_POSITION_NED") and h.of("HOME_POSITION")  # position and home are there
    status = _last(h, "SYS_STATUS")
    assert not status.onboard_control_sensors_health & PREARM
    assert not status.onboard_control_sensors_present & (PREARM | GPS)
    assert _last(h, "HEARTBEAT").system_status == M.MAV_STATE_UNINIT
    assert not h.ap.ready_to_arm
    assert h.command(ARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    chunks = h.of("STATUSTEXT")
    assert [(c.chunk_seq, c.severity) for c in chunks] == [(0, 2), (1, 2)]  # 51 chars: 2 chunks
    assert chunks[0].id == chunks[1].id != 0
    assert _texts(h) == ["Arming denied: Resolve system health failures first"]
    assert not h.ap.armed

    h.run(0.9)  # 3.1 s
    status = _last(h, "SYS_STATUS")
    assert status.onboard_control_sensors_health & PREARM
    assert status.onboard_control_sensors_present & GPS
    assert not (status.onboard_control_sensors_present | status.onboard_control_sensors_enabled) \
        & PREARM
    assert _last(h, "HEARTBEAT").system_status == M.MAV_STATE_STANDBY
    assert h.ap.ready_to_arm
    assert h.command(ARM, 1) == M.MAV_RESULT_ACCEPTED


def test_px4_ready_after_zero_arms_as_soon_as_the_position_is_valid() -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4, beacon=None, ready_after_s=0.0))
    h.run(0.5)
    assert h.command(ARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no position yet (1 s)
    h.run(0.6)
    assert _last(h, "SYS_STATUS").onboard_control_sensors_health & PREARM
    assert h.command(ARM, 1) == M.MAV_RESULT_ACCEPTED


def test_px4_prearm_bit_is_can_arm_in_the_current_mode() -> None:
    """PX4's pre-arm bit is can_arm for the current mode: OFFBOARD with its signal (a setpoint
    within COM_OF_LOSS_T) can arm; the Descend its loss fails over to cannot, nor arm."""
    h = Harness(MockConfig(flavour=Flavour.PX4, beacon=None))
    h.until_ready()
    h.setpoint(POS_ONLY, (0, 0, 0))
    assert h.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED  # disarmed, on the ground
    h.run(0.5)
    assert _last(h, "SYS_STATUS").onboard_control_sensors_health & PREARM
    assert h.ap.ready_to_arm
    h.take()
    h.run(1.0)  # no setpoint for COM_OF_LOSS_T: the failsafe, Descend (reported AUTO.LAND)
    assert h.ap.mode.name == "AUTO.LAND"
    assert not _last(h, "SYS_STATUS").onboard_control_sensors_health & PREARM
    assert _last(h, "HEARTBEAT").system_status == M.MAV_STATE_UNINIT
    assert h.command(ARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert h.set_mode_px4(4, 3) == M.MAV_RESULT_ACCEPTED  # Hold
    assert h.command(ARM, 1) == M.MAV_RESULT_ACCEPTED


def test_ardupilot_names_the_failing_prearm_check() -> None:
    """ArduPilot: MAV_RESULT_FAILED with "PreArm: AHRS: Not healthy" until --ready-after (2 s),
    then "PreArm: Need Position Estimate" until the EKF has a position (3 s). SYS_STATUS:
    PREARM_CHECK present and enabled throughout, healthy once the checks pass; the AHRS bit
    present, enabled and healthy from --ready-after; EKF_STATUS_REPORT aligning meanwhile."""
    h = Harness(MockConfig(flavour=Flavour.ARDUPILOT, beacon=None))
    h.send(h.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1))
    h.run(1.0)
    assert h.command(ARM, 1) == M.MAV_RESULT_FAILED
    assert _texts(h) == ["PreArm: AHRS: Not healthy"]
    h.run(0.5)
    status = _last(h, "SYS_STATUS")
    assert status.onboard_control_sensors_present & status.onboard_control_sensors_enabled \
        & PREARM
    assert not status.onboard_control_sensors_health & PREARM
    assert status.onboard_control_sensors_present & AHRS
    assert not (status.onboard_control_sensors_enabled | status.onboard_control_sensors_health) \
        & AHRS

    h.run(0.7)  # 2.2 s: AHRS healthy, EKF aligning, no position yet
    status = _last(h, "SYS_STATUS")
    assert status.onboard_control_sensors_enabled & status.onboard_control_sensors_health & AHRS
    assert not status.onboard_control_sensors_health & PREARM
    ekf = _last(h, "EKF_STATUS_REPORT").flags
    assert ekf & M.EKF_ATTITUDE and not ekf & M.EKF_POS_HORIZ_ABS
    assert h.command(ARM, 1) == M.MAV_RESULT_FAILED
    assert _texts(h) == ["PreArm: Need Position Estimate"]

    h.run(1.0)  # 3.2 s
    assert _last(h, "SYS_STATUS").onboard_control_sensors_health & PREARM
    assert _last(h, "EKF_STATUS_REPORT").flags & M.EKF_POS_HORIZ_ABS
    assert h.command(ARM, 1) == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_readiness_restarts_with_a_reboot(flavour: Flavour) -> None:
    h = Harness(MockConfig(flavour=flavour, beacon=None, ready_after_s=2.0, ekf_delay_s=0.5))
    h.run(3.0)
    assert h.ap.ready_to_arm
    h.ap.reboot()
    h.run(1.0)
    assert not h.ap.ready_to_arm
    refused = (M.MAV_RESULT_TEMPORARILY_REJECTED if flavour is Flavour.PX4
               else M.MAV_RESULT_FAILED)
    assert h.command(ARM, 1) == refused
    h.run(1.1)
    assert h.command(ARM, 1) == M.MAV_RESULT_ACCEPTED


def test_cli_ready_after_reaches_the_config_and_is_checked() -> None:
    parser = build_parser()
    cfg = config_from_args(parser.parse_args(["--connect", "udpin:127.0.0.1:0",
                                              "--ready-after", "0.5"]))
    assert cfg.effective_ready_after_s == 0.5
    default = config_from_args(parser.parse_args(["--connect", "udpin:127.0.0.1:0",
                                                  "--flavour", "ardupilot"]))
    assert default.ready_after_s is None and default.effective_ready_after_s == 2.0
    assert MockConfig(flavour=Flavour.PX4).effective_ready_after_s == 3.0
    with pytest.raises(ValueError, match="ready_after_s"):
        config_from_args(parser.parse_args(["--connect", "udpin:127.0.0.1:0",
                                            "--ready-after", "-1"]))
