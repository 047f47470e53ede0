"""Only the autopilot's HEARTBEAT decides the parameter encoding (review finding).

Before the fix any HEARTBEAT of the target system whose autopilot field was not
MAV_AUTOPILOT_INVALID set it: a camera on a PX4 vehicle reporting MAV_AUTOPILOT_GENERIC switched
PX4's bytewise integers to C-cast, so COM_OBL_RC_ACT = 5 read as 0 and a PARAM_SET of 5 carried
float 5.0 (which PX4 stores as int32 1084227584). Real pymavlink frames into the endpoint.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import ParamValue

INT32 = mavlink.MAV_PARAM_TYPE_INT32


def _frame(system: int, component: int, msg_of: Callable[[Any], Any]) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    return bytes(msg_of(mav).pack(mav))


def _heartbeat(system: int, component: int, vehicle_type: int, autopilot: int) -> bytes:
    return _frame(system, component, lambda m: m.heartbeat_encode(vehicle_type, autopilot, 0, 0, 4))


def _read_int32(ep: Endpoint, raw: float) -> int | float:
    frame = _frame(1, 1, lambda m: m.param_value_encode(b"COM_OBL_RC_ACT", raw, INT32, 1000, 1))
    (event,) = ep.receive_data(frame, 0.0)
    assert isinstance(event, ParamValue)
    return event.value


def _wire_value(frame: bytes) -> float:
    msg = mavlink.MAVLink(None).decode(bytearray(frame))
    return float(msg.param_value)


BYTEWISE_5 = struct.unpack("<f", struct.pack("<i", 5))[0]  # PX4's INT32 5 in PARAM_VALUE


@pytest.mark.parametrize(
    ("vehicle_type", "autopilot"),
    [
        (mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_GENERIC),
        (mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA),
        (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_GENERIC),
    ],
)
def test_other_component_of_a_px4_vehicle_keeps_bytewise(vehicle_type: int, autopilot: int) -> None:
    ep = Endpoint()
    ep.receive_data(_heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4), 0.0)
    assert ep.param_bytewise and _read_int32(ep, BYTEWISE_5) == 5
    ep.receive_data(_heartbeat(1, 100, vehicle_type, autopilot), 0.0)
    assert ep.param_bytewise
    assert _read_int32(ep, BYTEWISE_5) == 5
    assert _wire_value(ep.param_set("COM_OBL_RC_ACT", 5, INT32)) == BYTEWISE_5


def test_px4_reporting_component_does_not_switch_an_ardupilot_vehicle_to_bytewise() -> None:
    ep = Endpoint()
    ep.receive_data(_heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), 0.0)
    ep.receive_data(_heartbeat(1, 154, mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_PX4), 0.0)
    assert not ep.param_bytewise
    assert _read_int32(ep, 5.0) == 5
    assert _wire_value(ep.param_set("SYSID_MYGCS", 5, INT32)) == 5.0


def test_the_autopilot_itself_still_decides() -> None:
    ep = Endpoint()
    assert not ep.param_bytewise
    ep.receive_data(_heartbeat(1, 1, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4), 0.0)
    assert ep.param_bytewise and ep.autopilot_id == (1, 1)
    ep.receive_data(_heartbeat(2, 1, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), 0.0)
    assert ep.param_bytewise  # another vehicle's autopilot does not decide either
