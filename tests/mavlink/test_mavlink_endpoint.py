"""Bytes-in/bytes-out tests of the sans-I/O endpoint, with frames packed by pymavlink here."""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mavlink_support import decode_all, peer
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import (
    BatteryStatus,
    BeaconInputSpec,
    BeaconMeasurement,
    CommandAck,
    Direction,
    EkfStatus,
    ExtendedSysState,
    GlobalPosition,
    Heartbeat,
    LandedState,
    LocalPosition,
    ParamValue,
    SensorStatus,
    Setpoint,
    StatusText,
)
from companion.mavlink.wire import decode_param, encode_param, message_id

AP = peer(1, 1)


def pack(msg: mavlink.MAVLink_message, codec: mavlink.MAVLink = AP) -> bytes:
    raw = msg.pack(codec)
    codec.seq = (codec.seq + 1) % 256
    return bytes(raw)


def hb(custom_mode: int = 0, armed: bool = False, autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> bytes:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    )
    return pack(AP.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode, 4))


def lpos(x: float = 1.0, y: float = 2.0, z: float = -3.0) -> bytes:
    return pack(AP.local_position_ned_encode(1500, x, y, z, 0.5, -0.5, 0.1))


def nvf(name: bytes, value: float, component: int = 158) -> bytes:
    return pack(peer(1, component).named_value_float_encode(2000, name, value), peer(1, component))


def test_heartbeat_event_carries_mode_and_armed_flag() -> None:
    ep = Endpoint()
    (ev,) = ep.receive_data(hb(custom_mode=6 << 16, armed=True), now_s=10.0)
    assert ev == Heartbeat(
        system=1, component=1, received_s=10.0, autopilot=mavlink.MAV_AUTOPILOT_PX4,
        vehicle_type=mavlink.MAV_TYPE_QUADROTOR, base_mode=129, custom_mode=6 << 16,
        system_status=4, armed=True,
    )  # fmt: skip
    assert ep.stats.frames == 1 and ep.stats.by_message == {"HEARTBEAT": 1}


def test_local_position_in_si_units_and_nan_dropped_and_counted() -> None:
    ep = Endpoint()
    (ev,) = ep.receive_data(lpos(), 0.0)
    assert isinstance(ev, LocalPosition)
    assert (ev.time_boot_s, ev.north_m, ev.east_m, ev.down_m) == (1.5, 1.0, 2.0, -3.0)
    assert ev.ve_m_s == pytest.approx(-0.5)
    assert ep.receive_data(lpos(x=math.nan), 0.0) == []
    assert ep.receive_data(lpos(z=math.inf), 0.0) == []
    assert ep.stats.invalid_values == 2 and ep.stats.frames == 3


def test_global_position_scaling_and_out_of_range_latitude() -> None:
    ep = Endpoint()
    raw = pack(AP.global_position_int_encode(1000, 473977432, 85455951, 489785, 10500, 150, -250, 30, 65535))
    (ev,) = ep.receive_data(raw, 0.0)
    assert isinstance(ev, GlobalPosition)
    assert ev.lat_deg == pytest.approx(47.3977432) and ev.alt_m == pytest.approx(489.785)
    assert ev.relative_alt_m == pytest.approx(10.5) and ev.vd_m_s == pytest.approx(0.3)
    assert ev.heading_deg is None
    bad = pack(AP.global_position_int_encode(1000, 95 * 10**7, 0, 0, 0, 0, 0, 0, 0))
    assert ep.receive_data(bad, 0.0) == [] and ep.stats.invalid_values == 1


def test_battery_from_sys_status_and_battery_status() -> None:
    ep = Endpoint()
    prearm = 0x10000000
    sys_status = pack(AP.sys_status_encode(0, 0, prearm, 500, 16200, 1234, 76, 0, 0, 0, 0, 0, 0))
    cells = [4050, 4050, 4050, 4050] + [65535] * 6
    battery = pack(AP.battery_status_encode(0, 0, 0, 2500, cells, -1, -1, -1, -1))
    ev1, sensors, ev2 = ep.receive_data(sys_status + battery, 0.0)
    assert ev1 == BatteryStatus(system=1, component=1, received_s=0.0, source="SYS_STATUS",
                                voltage_v=16.2, current_a=12.34, remaining_frac=0.76)
    assert sensors == SensorStatus(system=1, component=1, received_s=0.0, present=0, enabled=0,
                                   health=prearm) and sensors.prearm_ok
    assert isinstance(ev2, BatteryStatus) and ev2.voltage_v == pytest.approx(16.2)
    assert ev2.current_a is None and ev2.remaining_frac is None


def test_ekf_status_report_flags() -> None:
    ep = Endpoint()
    flags = mavlink.EKF_ATTITUDE | mavlink.EKF_POS_HORIZ_ABS | mavlink.EKF_PRED_POS_HORIZ_ABS
    (ev,) = ep.receive_data(pack(AP.ekf_status_report_encode(flags, 0, 0, 0, 0, 0)), 0.0)
    assert isinstance(ev, EkfStatus)
    assert ev.pos_horiz_abs_ok and ev.pred_pos_horiz_abs_ok and not ev.uninitialized
    (ev,) = ep.receive_data(pack(AP.ekf_status_report_encode(mavlink.EKF_UNINITIALIZED, 0, 0, 0, 0, 0)), 0.0)
    assert isinstance(ev, EkfStatus) and ev.uninitialized and not ev.pos_horiz_abs_ok


def test_extended_sys_state_command_ack_statustext() -> None:
    ep = Endpoint()
    data = (
        pack(AP.extended_sys_state_encode(0, 2))
        + pack(AP.command_ack_encode(400, 4, 0, 0, 1, 191))
        + pack(AP.statustext_encode(4, b"Preflight Fail: no GPS"))
    )
    ext, ack, text = ep.receive_data(data, 0.0)
    assert isinstance(ext, ExtendedSysState) and ext.landed_state is LandedState.IN_AIR
    assert isinstance(ack, CommandAck) and (ack.command, ack.result, ack.target_component) == (400, 4, 191)
    assert isinstance(text, StatusText) and text.text == "Preflight Fail: no GPS" and text.severity == 4


def test_beacon_named_value_float_by_name_and_component() -> None:
    ep = Endpoint(beacon=BeaconInputSpec(component=158))
    evs = ep.receive_data(
        nvf(b"BCN_RNG", 12.5) + nvf(b"BCN_RSS", -71.0) + nvf(b"BCN_RNG", 9.0, component=42)
        + nvf(b"OTHER", 1.0) + nvf(b"BCN_RNG", math.nan),
        3.0,
    )  # fmt: skip
    assert evs == [
        BeaconMeasurement(system=1, component=158, received_s=3.0, kind="range", value=12.5, time_boot_s=2.0),
        BeaconMeasurement(system=1, component=158, received_s=3.0, kind="rss", value=-71.0, time_boot_s=2.0),
    ]
    assert ep.stats.invalid_values == 1
    assert len(Endpoint().receive_data(nvf(b"BCN_RNG", 9.0, component=42), 0.0)) == 1  # None = any


def test_beacon_from_distance_sensor_in_metres() -> None:
    spec = BeaconInputSpec(source="distance_sensor", sensor_id=7)
    ep = Endpoint(beacon=spec)
    evs = ep.receive_data(
        pack(AP.distance_sensor_encode(500, 10, 5000, 1234, 0, 7, 25, 0))
        + pack(AP.distance_sensor_encode(500, 10, 5000, 999, 0, 3, 25, 0))
        + pack(AP.distance_sensor_encode(500, 10, 5000, 65535, 0, 7, 25, 0)),
        0.0,
    )
    assert [(e.kind, e.value) for e in evs if isinstance(e, BeaconMeasurement)] == [("range", 12.34)]
    assert ep.stats.invalid_values == 1
    assert ep.receive_data(nvf(b"BCN_RNG", 1.0), 0.0) == []  # not the configured source


@pytest.mark.parametrize("kwargs", [{"range_name": "X" * 11}, {"rss_name": ""}, {"component": 300},
                                    {"source": "udp"}])  # fmt: skip
def test_beacon_spec_rejects_bad_config(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        BeaconInputSpec(**kwargs)  # type: ignore[arg-type]


def test_byte_at_a_time_equals_whole() -> None:
    data = hb() + lpos() + nvf(b"BCN_RNG", 5.0) + pack(AP.command_ack_encode(176, 0))
    whole = Endpoint().receive_data(data, 1.0)
    ep = Endpoint()
    one_by_one = [e for i in range(len(data)) for e in ep.receive_data(data[i : i + 1], 1.0)]
    assert one_by_one == whole and len(whole) == 4


def test_bad_crc_frame_does_not_lose_the_next_ones() -> None:
    good = lpos()
    bad = bytearray(hb())
    bad[-1] ^= 0xFF
    ep = Endpoint()
    evs = ep.receive_data(bytes(bad) + good + good, 0.0)
    assert [type(e) for e in evs] == [LocalPosition, LocalPosition]
    assert ep.stats.bad_frames == 1


def test_corrupted_length_byte_does_not_swallow_following_frames() -> None:
    # A length byte that claims far more than the frame: pymavlink's parser would skip it all.
    broken = bytearray(hb())
    broken[1] = 200
    tail = lpos() + lpos(x=5.0)
    ep = Endpoint()
    evs = ep.receive_data(bytes(broken) + tail + b"\x00" * 200, 0.0)
    assert [e.north_m for e in evs if isinstance(e, LocalPosition)] == [1.0, 5.0]
    assert ep.stats.bad_frames >= 1


def test_unknown_message_id_skipped_and_counted() -> None:
    frame = bytearray(hb())
    frame[7:10] = (410).to_bytes(3, "little")  # PX4 EVENT: not in the stock dialect
    ep = Endpoint()
    evs = ep.receive_data(bytes(frame) + lpos(), 0.0)
    assert [type(e) for e in evs] == [LocalPosition]
    stats = ep.stats
    assert (stats.unknown_frames, stats.bad_frames, stats.by_message["UNKNOWN_410"]) == (1, 0, 1)


def test_junk_between_frames_is_one_bad_region() -> None:
    ep = Endpoint()
    evs = ep.receive_data(b"\x01\x02\x03" + lpos() + b"hello" + lpos(), 0.0)
    assert len(evs) == 2 and ep.stats.bad_frames == 2


def test_mavlink1_frames_are_parsed() -> None:
    raw = AP.heartbeat_encode(2, 3, 0, 5, 4).pack(AP, force_mavlink1=True)
    (ev,) = Endpoint().receive_data(bytes(raw), 0.0)
    assert isinstance(ev, Heartbeat) and ev.autopilot == 3 and ev.custom_mode == 5


# ----------------------------------------------------------------------------- outbound


def test_companion_heartbeat() -> None:
    ep = Endpoint(system_id=1, component_id=191)
    (msg,) = decode_all(ep.heartbeat())
    assert msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 191
    assert (msg.type, msg.autopilot) == (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID)


def test_sequence_numbers_increment() -> None:
    ep = Endpoint()
    seqs = [decode_all(ep.heartbeat())[0].get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2]


@pytest.mark.parametrize(("yaw", "mask"), [(None, 3072), (1.25, 2048)])
def test_setpoint_local_ned_encoding(yaw: float | None, mask: int) -> None:
    clock = iter([100.0, 102.5]).__next__
    ep = Endpoint(target_system=1, target_component=1, clock=clock)
    sp = Setpoint(1.0, 2.0, -10.0, 0.5, -0.5, 0.1, 0.01, 0.02, 0.03, yaw_rad=yaw)
    (msg,) = decode_all(ep.setpoint_local_ned(sp))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.coordinate_frame, msg.type_mask) == (mavlink.MAV_FRAME_LOCAL_NED, mask)
    assert msg.time_boot_ms == 2500
    assert (msg.target_system, msg.target_component) == (1, 1)
    assert (msg.x, msg.y, msg.z) == (1.0, 2.0, -10.0)
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.5, -0.5, 0.1))
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx((0.01, 0.02, 0.03))
    assert msg.yaw == pytest.approx(yaw or 0.0)


@pytest.mark.parametrize("name", [f.name for f in dataclasses.fields(Setpoint)])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_setpoint_refuses_non_finite(name: str, bad: float) -> None:
    values = {"north_m": 0.0, "east_m": 0.0, "down_m": -5.0}
    values[name] = bad
    with pytest.raises(ValueError, match=name):
        Setpoint(**values)  # type: ignore[arg-type]


def test_command_long_and_message_interval() -> None:
    ep = Endpoint(target_system=1, target_component=1)
    (msg,) = decode_all(ep.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, confirmation=2))
    assert (msg.command, msg.param1, msg.param2, msg.param3, msg.confirmation) == (176, 1.0, 6.0, 0.0, 2)
    (msg,) = decode_all(ep.set_message_interval(message_id("LOCAL_POSITION_NED"), 0.05))
    assert (msg.command, msg.param1, msg.param2) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32.0, 50000.0)
    with pytest.raises(ValueError):
        ep.command_long(1, *range(8))
    with pytest.raises(ValueError):
        message_id("NO_SUCH_MESSAGE")


def test_command_int_request_data_stream_set_mode_param_requests() -> None:
    ep = Endpoint()
    (ci,) = decode_all(ep.command_int(mavlink.MAV_CMD_DO_REPOSITION, frame=6, params=(-1,),
                                      x=473977432, y=85455951, z=10.0))  # fmt: skip
    assert (ci.command, ci.frame, ci.x, ci.y, ci.z, ci.param1) == (192, 6, 473977432, 85455951, 10.0, -1.0)
    (rds,) = decode_all(ep.request_data_stream(mavlink.MAV_DATA_STREAM_POSITION, 10))
    assert (rds.req_stream_id, rds.req_message_rate, rds.start_stop) == (6, 10, 1)
    (sm,) = decode_all(ep.set_mode(1, 4))
    assert (sm.base_mode, sm.custom_mode) == (1, 4)
    (rr,) = decode_all(ep.param_request_read("COM_OF_LOSS_T"))
    assert (rr.param_id, rr.param_index) == ("COM_OF_LOSS_T", -1)
    assert decode_all(ep.param_request_list())[0].get_type() == "PARAM_REQUEST_LIST"
    with pytest.raises(ValueError):
        ep.param_request_read("X" * 17)


def test_statustext_chunks_long_text() -> None:
    ep = Endpoint()
    (short,) = [decode_all(f)[0] for f in ep.statustext(6, "beacon found")]
    assert (short.text, short.id) == ("beacon found", 0)
    text = "".join(chr(ord("a") + i % 26) for i in range(120))
    chunks = [decode_all(f)[0] for f in ep.statustext(4, text)]
    assert [c.chunk_seq for c in chunks] == [0, 1, 2] and len({c.id for c in chunks}) == 1
    assert chunks[0].id != 0 and "".join(c.text for c in chunks) == text
    exact = [decode_all(f)[0] for f in ep.statustext(4, "x" * 100)]
    assert [len(c.text) for c in exact] == [50, 50, 0]


def test_param_encoding_follows_autopilot_heartbeat() -> None:
    ep = Endpoint()
    ep.receive_data(hb(autopilot=mavlink.MAV_AUTOPILOT_PX4), 0.0)
    assert ep.param_bytewise
    (msg,) = decode_all(ep.param_set("COM_OBL_RC_ACT", 5, mavlink.MAV_PARAM_TYPE_INT32))
    assert struct.pack("<f", msg.param_value) == struct.pack("<i", 5)
    raw = struct.unpack("<f", struct.pack("<i", 5))[0]
    (pv,) = ep.receive_data(pack(AP.param_value_encode(b"COM_OBL_RC_ACT", raw, 6, 900, 12)), 0.0)
    assert isinstance(pv, ParamValue) and pv.value == 5 and (pv.index, pv.count) == (12, 900)
    ep.receive_data(hb(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), 0.0)
    assert not ep.param_bytewise
    (msg,) = decode_all(ep.param_set("FENCE_ENABLE", 1, mavlink.MAV_PARAM_TYPE_INT8))
    assert msg.param_value == 1.0


@given(
    st.sampled_from(sorted(k for k in range(1, 7))),
    st.integers(min_value=-(2**31), max_value=2**31 - 1),
    st.booleans(),
)
def test_param_encoding_round_trip(param_type: int, value: int, bytewise: bool) -> None:
    fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}[param_type]
    size = struct.calcsize(fmt)
    lo, hi = (0, 2 ** (8 * size) - 1) if fmt.isupper() else (-(2 ** (8 * size - 1)), 2 ** (8 * size - 1) - 1)
    v = min(max(value, lo), hi)
    wire = encode_param(v, param_type, bytewise=bytewise)
    if not bytewise and abs(v) > 2**24:
        return  # a C cast through float32 is not exact beyond 2**24: the protocol's limitation
    on_wire = float(struct.unpack("<f", struct.pack("<f", wire))[0])
    assert decode_param(on_wire, param_type, bytewise=bytewise) == v


def test_on_frame_hook_sees_both_directions() -> None:
    seen: list[tuple[Direction, bytes, float]] = []
    ep = Endpoint(on_frame=lambda d, raw, t: seen.append((d, raw, t)), clock=lambda: 42.0)
    inbound = lpos()
    ep.receive_data(inbound, 7.0)
    out = ep.heartbeat()
    assert seen == [(Direction.IN, inbound, 7.0), (Direction.OUT, out, 42.0)]


def test_stats_is_a_frozen_snapshot() -> None:
    ep = Endpoint()
    before = ep.stats
    ep.receive_data(lpos(), 0.0)
    assert before.frames == 0 and ep.stats.frames == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        before.frames = 3  # type: ignore[misc]
