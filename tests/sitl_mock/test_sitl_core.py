"""Sans-I/O tests of the mock autopilot: heartbeat, commands, streams, parameters, setpoints."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from sitl_support import POS_ONLY, POS_VEL, Harness, M

from sitl_mock import FaultConfig, Flavour, MockConfig, Window
from sitl_mock.flavours import px4_custom_mode

PX4 = MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0)
AP = MockConfig(flavour=Flavour.ARDUPILOT, ekf_delay_s=1.0)

SUPPORTED = {
    M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_COMPONENT_ARM_DISARM,
    M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
}
ALL_KNOWN_COMMANDS = sorted(v for k, v in vars(M).items()
                            if k.startswith("MAV_CMD_") and isinstance(v, int)
                            and not k.endswith("ENUM_END") and v not in SUPPORTED)


def test_px4_heartbeat_identity_and_boot_mode() -> None:
    h = Harness(PX4)
    h.run(2.5)
    hbs = h.take("HEARTBEAT")
    assert len(hbs) == 3  # 1 Hz: t = 0, 1, 2
    hb = hbs[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == 0x03040000  # AUTO.LOITER, as recorded from PX4 v1.16
    assert hb.base_mode == 29  # as recorded: custom|stabilize|guided|auto, disarmed


def test_ardupilot_heartbeat_and_only_heartbeat_streams_by_default() -> None:
    h = Harness(AP)
    h.run(3.0)
    got = {m.get_type() for m in h.take() if m.get_srcComponent() == 1}  # not the beacon
    assert got <= {"HEARTBEAT", "STATUSTEXT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"}
    assert "LOCAL_POSITION_NED" not in got
    h.run(1.0)
    hb = h.take("HEARTBEAT")[-1]
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0  # STABILIZE
    assert hb.base_mode == 81  # as recorded from ArduCopter SITL


def test_px4_streams_by_default_at_configured_rates() -> None:
    h = Harness(PX4)
    h.run(1.0)  # position valid after 1 s
    h.take()
    h.run(2.0)
    counts: dict[str, int] = {}
    for m in h.take():
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    for name in ("SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED",
                 "GLOBAL_POSITION_INT", "ATTITUDE", "HOME_POSITION", "GPS_RAW_INT", "ALTITUDE"):
        assert counts.get(name, 0) > 0, name
    assert counts["LOCAL_POSITION_NED"] == pytest.approx(20, abs=1)  # 10 Hz
    assert counts["HEARTBEAT"] == pytest.approx(2, abs=1)


def test_ardupilot_request_data_stream_and_set_message_interval() -> None:
    h = Harness(AP)
    h.run(1.5)
    h.send(h.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION, 10, 1))
    h.take()
    h.run(1.0)
    assert len(h.of("LOCAL_POSITION_NED")) == pytest.approx(10, abs=1)
    assert not h.of("ATTITUDE")
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 50_000) == 0
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                     -1) == 0
    h.run(1.0)
    assert len(h.of("ATTITUDE")) == pytest.approx(20, abs=1)
    assert not h.of("LOCAL_POSITION_NED")
    h.send(h.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0))
    h.take()
    h.run(1.0)
    assert {m.get_type() for m in h.take() if m.get_srcComponent() == 1} <= {"HEARTBEAT",
                                                                              "STATUSTEXT"}


def test_ekf_status_becomes_good_after_delay_and_lpn_starts() -> None:
    h = Harness(MockConfig(flavour=Flavour.ARDUPILOT, ekf_delay_s=4.0))
    h.send(h.tx.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1))
    h.run(1.0)
    assert h.take("EKF_STATUS_REPORT")[-1].flags & M.EKF_UNINITIALIZED
    h.run(2.5)
    early = h.take()
    flags = [m.flags for m in early if m.get_type() == "EKF_STATUS_REPORT"]
    assert not any(f & M.EKF_POS_HORIZ_ABS for f in flags)
    assert not [m for m in early if m.get_type() == "LOCAL_POSITION_NED"]
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert any("PreArm" in m.text for m in h.of("STATUSTEXT"))
    h.run(1.0)
    late = h.take()
    f = [m.flags for m in late if m.get_type() == "EKF_STATUS_REPORT"][-1]
    good = M.EKF_POS_HORIZ_ABS | M.EKF_PRED_POS_HORIZ_ABS | M.EKF_POS_HORIZ_REL
    assert f & good == good and not f & (M.EKF_UNINITIALIZED | M.EKF_GPS_GLITCHING)
    assert [m for m in late if m.get_type() == "LOCAL_POSITION_NED"]
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
def test_every_unsupported_command_gets_unsupported_ack(flavour: Flavour) -> None:
    h = Harness(MockConfig(flavour=flavour, ekf_delay_s=0.0))
    h.run(0.1)
    for cmd in ALL_KNOWN_COMMANDS:
        assert h.command(cmd, 1, 2, 3) == M.MAV_RESULT_UNSUPPORTED, cmd
    # Unknown ids too, and via COMMAND_INT
    assert h.command(60000) == M.MAV_RESULT_UNSUPPORTED
    h.received = []
    h.send(h.tx.command_int_encode(1, 1, 0, 60001, 0, 0, 0, 0, 0, 0, 0, 0, 0.0))
    acks = h.of("COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [(60001, M.MAV_RESULT_UNSUPPORTED)]
    assert acks[0].target_system == 1 and acks[0].target_component == 191
    assert h.ap.stats().commands_unsupported == len(ALL_KNOWN_COMMANDS) + 2


@given(st.integers(min_value=0, max_value=65535).filter(lambda c: c not in SUPPORTED))
def test_any_command_id_is_acked_unsupported(cmd: int) -> None:
    h = Harness(PX4)
    assert h.command(cmd) == M.MAV_RESULT_UNSUPPORTED


def test_commands_for_other_systems_are_ignored() -> None:
    h = Harness(PX4)
    h.send(h.tx.command_long_encode(2, 1, 60000, 0, 0, 0, 0, 0, 0, 0, 0))
    h.send(h.tx.command_long_encode(1, 158, 60000, 0, 0, 0, 0, 0, 0, 0, 0))
    assert not h.of("COMMAND_ACK")


def test_request_message_autopilot_version_and_home() -> None:
    h = Harness(PX4)
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == \
        M.MAV_RESULT_TEMPORARILY_REJECTED  # home not set yet
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = h.of("AUTOPILOT_VERSION")
    assert len(av) == 1 and av[0].capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert av[0].flight_sw_version >> 16 == (1 << 8) | 16  # v1.16
    assert h.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0
    assert len(h.of("AUTOPILOT_VERSION")) == 1
    h.run(1.1)
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    home = h.of("HOME_POSITION")[0]
    assert home.latitude == round(46.55e7) and home.altitude == 2_000_000
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_DENIED


def test_bad_frames_are_counted_not_raised() -> None:
    h = Harness(PX4)
    good = h.tx.heartbeat_encode(18, 8, 0, 0, 4, 3).pack(h.tx)
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # bad CRC
    h.sim.receive_data(bytes(corrupt) + b"\x00garbage" + good, 0.0)
    st_ = h.ap.stats()
    assert st_.bad_frames >= 1
    assert st_.companion_heartbeats == 1


# ------------------------------------------------------------------ parameters

def _param_values(h: Harness) -> dict[str, object]:
    return {m.param_id: m for m in h.take("PARAM_VALUE")}


def test_px4_params_bytewise_int_encoding_and_set() -> None:
    h = Harness(PX4)
    h.send(h.tx.param_request_list_encode(1, 1))
    values = _param_values(h)
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RCL_EXCEPT", "MPC_XY_VEL_MAX"} <= set(values)
    act = values["COM_OBL_RC_ACT"]
    assert act.param_type == M.MAV_PARAM_TYPE_INT32  # type: ignore[attr-defined]
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)  # type: ignore[attr-defined]
    assert act.param_count == len(values)  # type: ignore[attr-defined]
    # set COM_OBL_RC_ACT = 5 with the int32 bytes in the float
    wire = struct.unpack("<f", struct.pack("<i", 5))[0]
    h.send(h.tx.param_set_encode(1, 1, b"COM_OBL_RC_ACT", wire, M.MAV_PARAM_TYPE_INT32))
    echo = h.take("PARAM_VALUE")[0]
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 5
    assert h.ap.params.get("COM_OBL_RC_ACT") == 5
    h.send(h.tx.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    assert h.take("PARAM_VALUE")[0].param_value == pytest.approx(1.0)


def test_ardupilot_params_c_cast_encoding_and_unknown_ignored() -> None:
    h = Harness(AP)
    h.send(h.tx.param_request_read_encode(1, 1, b"GUID_TIMEOUT", -1))
    v = h.take("PARAM_VALUE")[0]
    assert v.param_value == pytest.approx(3.0) and v.param_type == M.MAV_PARAM_TYPE_REAL32
    h.send(h.tx.param_set_encode(1, 1, b"FENCE_ENABLE", 1.0, M.MAV_PARAM_TYPE_INT8))
    v = h.take("PARAM_VALUE")[0]
    assert v.param_value == 1.0 and v.param_type == M.MAV_PARAM_TYPE_INT8
    h.send(h.tx.param_set_encode(1, 1, b"WPNAV_SPEED", 800.0, M.MAV_PARAM_TYPE_REAL32))
    assert h.ap.limits.max_speed_h_m_s == pytest.approx(8.0)
    h.take()
    h.send(h.tx.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    h.send(h.tx.param_request_read_encode(1, 1, b"", 0))
    assert [m.param_id for m in h.take("PARAM_VALUE")] == ["GUID_TIMEOUT"]  # index 0


# ------------------------------------------------------------------ PX4 offboard rules

def _px4_flying(config: MockConfig = PX4) -> Harness:
    """PX4 flavour: armed, hovering at 10 m in AUTO.LOITER."""
    h = Harness(config)
    h.until_ready()
    h.send(h.tx.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 10.0, M.MAV_PARAM_TYPE_REAL32))
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == 0
    h.run(12.0)
    assert h.ap.mode.name == "AUTO.LOITER"
    assert h.position()[2] == pytest.approx(-10.0, abs=0.3)
    return h


def test_px4_offboard_needs_a_setpoint_within_com_of_loss_t() -> None:
    """PX4's offboard check: a setpoint within COM_OF_LOSS_T (1 s) makes OFFBOARD available."""
    h = _px4_flying()
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoint at all
    h.setpoint(POS_ONLY, (0, 0, -10))
    h.run(1.1)
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED  # the last one is too old
    h.setpoint(0b110111111111, (0, 0, -10))  # ignores position, velocity and acceleration
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED  # is no offboard signal
    assert h.ap.mode.name == "AUTO.LOITER"
    h.setpoint(POS_ONLY, (0, 0, -10))  # one setpoint, then the switch at once (MAVSDK's way)
    assert h.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    h.run(1.0, every_s=0.1, each=lambda: h.setpoint(POS_ONLY, (0, 0, -10)))
    hb = h.take("HEARTBEAT")[-1]
    assert hb.custom_mode == px4_custom_mode(6) and hb.base_mode == 145  # as recorded


def test_px4_offboard_com_of_loss_t_zero_never_has_a_signal() -> None:
    """PX4's check is now < last setpoint + COM_OF_LOSS_T: with 0 no setpoint is recent enough,
    not even one that arrived after the last physics step (age 0, never negative)."""
    h = _px4_flying(MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0,
                               params={"COM_OF_LOSS_T": 0.0}))
    h.setpoint(POS_ONLY, (0, 0, -10))
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    h.sim.receive_data(h.tx.set_position_target_local_ned_encode(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_ONLY, 0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0).pack(h.tx),
        h.t + 0.01)  # arrives between two steps
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert h.ap.mode.name == "AUTO.LOITER"


def test_px4_refused_switch_statustext_goes_to_a_ground_station_only() -> None:
    """Commander::printRejectMode: for DO_SET_MODE only when sent by component 190 (a GCS,
    MAVSDK's default), at most once a second; the ACK is TEMPORARILY_REJECTED either way."""
    h = _px4_flying()
    h.take()
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED  # from 191, the companion
    assert not h.of("STATUSTEXT")
    h.tx = M.MAVLink(None, srcSystem=255, srcComponent=190)  # now a ground station sends
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert [m.text for m in h.of("STATUSTEXT")] == [
        "Switching to Offboard is currently not available"]
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert not h.of("STATUSTEXT")  # within a second of the last one
    h.run(1.1)
    assert h.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert [m.severity for m in h.of("STATUSTEXT")] == [M.MAV_SEVERITY_CRITICAL]


def _px4_offboard_then_stop(config: MockConfig) -> Harness:
    h = _px4_flying(config)
    stream = lambda: h.setpoint(POS_VEL, (20, 0, -10), (3.0, 0, 0))  # noqa: E731
    h.run(0.2, every_s=0.05, each=stream)
    assert h.set_mode_px4(6) == 0
    h.run(3.0, every_s=0.05, each=stream)
    assert h.ap.mode.name == "OFFBOARD"
    h.take()
    return h


def test_px4_offboard_loss_default_action_descends_without_horizontal_hold() -> None:
    cfg = MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0, wind_ned_m_s=(0.0, 4.0, 0.0))
    h = _px4_offboard_then_stop(cfg)
    t_stop = h.t
    h.run(0.9)  # COM_OF_LOSS_T = 1 s: still OFFBOARD
    assert h.ap.mode.name == "OFFBOARD"
    h.run(0.3)
    assert h.ap.mode.name == "AUTO.LAND"  # PX4 reports Descend as AUTO.LAND
    assert any("offboard" in m.text.lower() for m in h.of("STATUSTEXT"))
    h.run(1.0)
    fs_hb = [m for m in h.of("HEARTBEAT") if m.custom_mode == px4_custom_mode(4, 6)]
    assert fs_hb, "failover must show in HEARTBEAT"
    assert h.t - t_stop < 2.5
    e0, z0 = h.position()[1], h.position()[2]
    h.run(5.0)
    e1, z1 = h.position()[1], h.position()[2]
    assert z1 - z0 == pytest.approx(0.7 * 5.0, rel=0.2)  # slow descent at MPC_LAND_SPEED
    assert e1 - e0 > 2.0  # no horizontal hold: the wind carries it east


def test_px4_offboard_loss_hold_action_loiters_in_place() -> None:
    cfg = MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0, params={"COM_OBL_RC_ACT": 5})
    h = _px4_offboard_then_stop(cfg)
    h.run(1.5)
    assert h.ap.mode.name == "AUTO.LOITER"
    p0 = h.position()
    h.run(6.0)
    p1 = h.position()
    assert abs(p1[2] - p0[2]) < 0.2  # no descent
    assert h.ap.state.vel_ned_m_s[0] == pytest.approx(0.0, abs=0.05)  # stopped
    assert p1[0] - p0[0] < 3.0  # braked near where the stream stopped


def test_px4_offboard_loss_timeout_follows_param() -> None:
    h = _px4_offboard_then_stop(MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0,
                                           params={"COM_OF_LOSS_T": 3.0}))
    h.run(2.5)
    assert h.ap.mode.name == "OFFBOARD"
    h.run(1.0)
    assert h.ap.mode.name == "AUTO.LAND"


# ------------------------------------------------------------------ setpoints

def test_type_mask_velocity_only_px4_flies_at_velocity() -> None:
    h = _px4_flying()
    vel_only = 0b110111000111  # position and accel ignored
    s = lambda: h.setpoint(vel_only, (999, 999, 999), (0.0, 2.0, 0.0))  # noqa: E731
    h.run(1.2, every_s=0.05, each=s)
    assert h.set_mode_px4(6) == 0
    h.run(4.0, every_s=0.05, each=s)
    v = h.ap.state.vel_ned_m_s
    assert v[1] == pytest.approx(2.0, abs=0.1) and abs(v[0]) < 0.1
    assert h.position()[0] < 5.0  # the ignored x = 999 was not used
    ptl = h.take("POSITION_TARGET_LOCAL_NED")[-1]
    assert ptl.type_mask == vel_only and math.isnan(ptl.x) and ptl.vy == pytest.approx(2.0)


def test_ardupilot_partial_vector_is_ignored() -> None:
    """ArduPilot needs all three axes: one ignore bit drops the whole position vector."""
    h = Harness(AP)
    h.run(1.1)
    assert h.set_mode_ap(4) == 0
    h.setpoint(0b110111111000, (1, 2, -5))  # whole position: accepted
    h.setpoint(0b110111111100, (10, 20, -5))  # z ignored only: the vector is dropped
    sp = h.ap.setpoint
    assert sp is not None and sp.pos_ned_m == (1.0, 2.0, -5.0)
    assert h.ap.stats().setpoints_rejected == 1
    h.setpoint(0b110111000100, (10, 20, -5), (1, 0, 0))  # velocity survives, position dropped
    sp = h.ap.setpoint
    assert sp is not None and all(math.isnan(x) for x in sp.pos_ned_m)
    assert sp.vel_ned_m_s == (1.0, 0.0, 0.0)


def test_non_finite_and_wrong_frame_setpoints_are_counted_and_not_flown() -> None:
    h = _px4_flying()
    s = lambda: h.setpoint(POS_ONLY, (5, 0, -10))  # noqa: E731
    h.run(1.2, every_s=0.05, each=s)
    assert h.set_mode_px4(6) == 0
    h.setpoint(POS_ONLY, (math.nan, 0, -10))
    h.setpoint(POS_ONLY, (math.inf, 0, -10))
    h.setpoint(POS_ONLY, (1, 2, 3), frame=M.MAV_FRAME_GLOBAL_INT)  # not a local frame
    h.setpoint(POS_ONLY | 0b111000, (math.nan, 0, -10))  # ignore bits don't make NaN legal
    st_ = h.ap.stats()
    assert st_.setpoints_non_finite == 3
    assert st_.setpoints_unsupported_frame == 1
    assert h.ap.setpoint is not None and h.ap.setpoint.pos_ned_m == (5.0, 0.0, -10.0)
    h.run(0.5, every_s=0.05, each=s)
    assert h.ap.mode.name == "OFFBOARD"


def test_stats_record_limits_bbox_and_gaps() -> None:
    h = Harness(PX4)
    pts = [((1.0, -2.0, -10.0), (3.0, 4.0, 0.0), (0.5, 0.0, 0.0)),
           ((7.0, 5.0, -12.0), (0.0, 1.0, 2.0), (0.0, 0.0, 2.0))]
    for p, v, a in pts:
        h.setpoint(3072, p, v, a)
        h.run(0.1)
    h.run(0.4)
    for p, v, a in pts:
        h.setpoint(3072, p, v, a)
        h.run(0.1)
    for _ in range(3):
        h.send(h.tx.heartbeat_encode(18, 8, 0, 0, 4, 3))
        h.run(1.0)
    st_ = h.ap.stats()
    assert st_.setpoints_received == 4 and st_.setpoints_non_finite == 0
    assert st_.max_commanded_speed_m_s == pytest.approx(5.0)
    assert st_.max_commanded_horizontal_speed_m_s == pytest.approx(5.0)
    assert st_.max_commanded_accel_m_s2 == pytest.approx(2.0)
    assert st_.commanded_position_bbox is not None
    assert st_.commanded_position_bbox.min_ned_m == (1.0, -2.0, -12.0)
    assert st_.commanded_position_bbox.max_ned_m == (7.0, 5.0, -10.0)
    assert st_.setpoint_gap.count == 3
    assert st_.setpoint_gap.max_s == pytest.approx(0.5, abs=0.03)
    assert st_.setpoint_gap.median_s == pytest.approx(0.1, abs=0.03)
    assert st_.companion_heartbeats == 3
    assert st_.companion_heartbeat_gap.median_s == pytest.approx(1.0, abs=0.03)
    assert st_.type_masks == {3072: 4}


# ------------------------------------------------------------------ ArduPilot GUIDED

def test_ardupilot_guided_needs_takeoff_then_timeout_holds_target() -> None:
    h = Harness(AP)
    h.until_ready()
    assert h.set_mode_ap(4) == 0
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    h.run(2.0, every_s=0.1, each=lambda: h.setpoint(POS_VEL, (20, 0, -10), (1, 0, 0)))
    assert h.position() == (0.0, 0.0, 0.0)  # landed: setpoints don't move it
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0
    h.run(8.0)
    assert h.position()[2] == pytest.approx(-10.0, abs=0.3)
    assert h.horizontal_distance(0, 0) < 0.1
    # position + velocity stream moving north; then it stops
    t0 = h.t
    stream = lambda: h.setpoint(POS_VEL, (min(2.0 * (h.t - t0), 12.0), 0, -10),  # noqa: E731
                                (2.0 if h.t - t0 < 6 else 0.0, 0, 0))
    h.run(6.0, every_s=0.1, each=stream)
    last = h.ap.setpoint
    assert last is not None
    h.run(10.0)  # GUID_TIMEOUT = 3 s: velocity zeroed, last position target held
    assert h.horizontal_distance(last.pos_ned_m[0], 0.0) < 0.3
    assert math.hypot(*h.ap.state.vel_ned_m_s[:2]) < 0.05
    assert h.ap.mode.name == "GUIDED"


def test_ardupilot_takeoff_refused_outside_guided_or_disarmed() -> None:
    h = Harness(AP)
    h.run(1.1)
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    assert h.set_mode_ap(4) == 0
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    assert h.set_mode_ap(3) == M.MAV_RESULT_FAILED  # AUTO: no mission support
    assert h.set_mode_ap(99) == M.MAV_RESULT_FAILED


def test_ardupilot_set_mode_message_acked_with_its_id() -> None:
    h = Harness(AP)
    h.run(1.1)
    h.send(h.tx.set_mode_encode(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5))
    ack = h.of("COMMAND_ACK")[0]
    assert ack.command == M.MAVLINK_MSG_ID_SET_MODE and ack.result == 0
    assert h.ap.mode.name == "LOITER"


# ------------------------------------------------------------------ land / rtl / faults

def test_px4_land_then_auto_disarm() -> None:
    h = _px4_flying()
    assert h.command(M.MAV_CMD_NAV_LAND) == 0
    h.run(3.0)
    assert h.take("EXTENDED_SYS_STATE")[-1].landed_state == M.MAV_LANDED_STATE_LANDING
    h.run(20.0)
    assert h.ap.state.on_ground
    assert not h.ap.armed
    assert h.take("EXTENDED_SYS_STATE")[-1].landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_rtl_returns_home_and_lands() -> None:
    h = _px4_flying()
    s = lambda: h.setpoint(POS_ONLY, (30, 10, -10))  # noqa: E731
    h.run(1.2, every_s=0.05, each=s)
    assert h.set_mode_px4(6) == 0
    h.run(12.0, every_s=0.05, each=s)
    assert h.horizontal_distance(30, 10) < 0.5
    assert h.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == 0
    h.run(90.0)
    assert h.horizontal_distance(0, 0) < 0.5 and h.ap.state.on_ground and not h.ap.armed


def test_gps_loss_fault_invalidates_position_and_fails_safe() -> None:
    cfg = MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0,
                     faults=FaultConfig(gps_loss=(Window(20.0, 30.0),)))
    h = _px4_flying(cfg)
    h.run(20.5 - h.t)
    h.take()
    h.run(1.0)
    got = h.take()
    assert not [m for m in got if m.get_type() == "LOCAL_POSITION_NED"]
    assert [m for m in got if m.get_type() == "GPS_RAW_INT"][-1].fix_type == M.GPS_FIX_TYPE_NO_FIX
    assert h.ap.mode.behaviour.name == "DESCEND"


def test_pilot_mode_change_and_reboot_faults() -> None:
    cfg = MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0,
                     faults=FaultConfig(pilot_mode_changes=((15.0, "POSCTL"),),
                                        reboot_at_s=(40.0,)))
    h = _px4_flying(cfg)
    h.run(15.5 - h.t)
    assert h.ap.mode.name == "POSCTL"
    h.run(10.0)
    assert h.command(M.MAV_CMD_NAV_LAND) == 0
    h.run(40.5 - h.t)
    hb = h.take("HEARTBEAT")
    assert h.ap.time_boot_ms < 1000  # restarted
    assert hb[-1].custom_mode == px4_custom_mode(4, 3) and not h.ap.armed


def test_link_faults_loss_latency_outage() -> None:
    lossy = Harness(MockConfig(flavour=Flavour.PX4, seed=4, beacon=None,
                               faults=FaultConfig(loss=0.5)))
    lossy.run(200.0)
    n = len([m for m in lossy.take("HEARTBEAT")])
    assert 70 < n < 130  # ~100 of 200

    slow = Harness(MockConfig(flavour=Flavour.PX4, faults=FaultConfig(latency_s=0.2)))
    slow.run(0.1)
    slow.received = []
    slow.send(slow.tx.command_long_encode(1, 1, 60000, 0, 0, 0, 0, 0, 0, 0, 0))
    sent_t = slow.t
    while not slow.of("COMMAND_ACK"):
        slow.run(0.02)
    assert slow.t - sent_t == pytest.approx(0.4, abs=0.05)  # 0.2 s each way

    down = Harness(MockConfig(flavour=Flavour.PX4, faults=FaultConfig(outages=(Window(2, 5),))))
    down.run(2.0)
    down.take()
    down.run(2.9)
    assert not [m for m in down.take() if m.get_srcComponent() == 1]
    down.run(2.0)
    assert down.take("HEARTBEAT")
