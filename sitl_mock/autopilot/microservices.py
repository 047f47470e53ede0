"""MAVLink microservices besides commands: missions, parameters, time synchronisation.

`Missions`: download answered (PX4 no items; ArduPilot one, item 0 = home, as ArduPilot does),
uploads refused except an empty one (see README, "Missions"). `Parameters`: PARAM_REQUEST_LIST,
PARAM_REQUEST_READ and PARAM_SET answered with PARAM_VALUE in the flavour's encoding; unknown
names get no answer. `Timesync`: TIMESYNC requests answered with the boot clock.
"""

from __future__ import annotations

import logging
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.autopilot.vehicle import Vehicle
from sitl_mock.params import decode_value, encode_value

log = logging.getLogger(__name__)

M = mavlink2


class Missions:
    """The mission protocol: download answered, uploads refused."""

    def __init__(self, vehicle: Vehicle) -> None:
        self._v = vehicle

    def _count(self, mission_type: int) -> int:
        """PX4: no mission. ArduPilot: one item, item 0 is home (fence and rally: none)."""
        if self._v.is_px4 or mission_type != M.MAV_MISSION_TYPE_MISSION:
            return 0
        return 1

    def _ack(self, msg: Any, result: int, mission_type: int) -> None:
        v = self._v
        v.send(v.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                        result, mission_type))

    def on_mission_request_list(self, msg: Any, now_s: float) -> None:
        v = self._v
        if not v.for_us(msg.target_system, msg.target_component):
            return
        mt = msg.mission_type
        v.send(v.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                          self._count(mt), mt))

    def on_mission_request_int(self, msg: Any, now_s: float) -> None:
        self._send_item(msg, as_int=True)

    def on_mission_request(self, msg: Any, now_s: float) -> None:  # deprecated float form
        self._send_item(msg, as_int=False)

    def _send_item(self, msg: Any, *, as_int: bool) -> None:
        v = self._v
        if not v.for_us(msg.target_system, msg.target_component):
            return
        mt = msg.mission_type
        if msg.seq >= self._count(mt):
            self._ack(msg, M.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        p = v.state.pos_ned_m  # home not set yet: where the vehicle stands
        g = v.home_geo() or v.geo((p[0], p[1], 0.0))
        lat: float = g.lat_deg
        lon: float = g.lon_deg
        encode = v.mav.mission_item_encode
        if as_int:
            lat, lon, encode = int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), (
                v.mav.mission_item_int_encode)
        v.send(encode(msg.get_srcSystem(), msg.get_srcComponent(), msg.seq,
                      M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                      lat, lon, g.alt_m, mt))

    def on_mission_clear_all(self, msg: Any, now_s: float) -> None:
        if self._v.for_us(msg.target_system, msg.target_component):
            self._ack(msg, M.MAV_MISSION_ACCEPTED, msg.mission_type)

    def on_mission_count(self, msg: Any, now_s: float) -> None:
        """An upload: an empty one is accepted (it clears), anything else is refused."""
        if not self._v.for_us(msg.target_system, msg.target_component):
            return
        if msg.count == 0:
            self._ack(msg, M.MAV_MISSION_ACCEPTED, msg.mission_type)
        else:
            log.info("mission upload of %d items refused (unsupported)", msg.count)
            self._ack(msg, M.MAV_MISSION_UNSUPPORTED, msg.mission_type)


class Parameters:
    """The parameter protocol over `Vehicle.params`; PARAM_SET refreshes the speed limits."""

    def __init__(self, vehicle: Vehicle) -> None:
        self._v = vehicle

    def _value(self, index: int) -> Any:
        params = self._v.params
        spec = params.spec(index)
        wire = encode_value(params.value_at(index), spec.param_type, params.encoding)
        return self._v.mav.param_value_encode(spec.name.encode("ascii"), wire, spec.param_type,
                                              len(params), index)

    def on_param_request_list(self, msg: Any, now_s: float) -> None:
        if self._v.for_us(msg.target_system, msg.target_component):
            for i in range(len(self._v.params)):
                self._v.send(self._value(i))

    def on_param_request_read(self, msg: Any, now_s: float) -> None:
        v = self._v
        if not v.for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(v.params):
                v.send(self._value(msg.param_index))
            return
        name = msg.param_id
        if name in v.params:
            v.send(self._value(v.params.index_of(name)))
        else:
            log.info("PARAM_REQUEST_READ of unknown %r ignored", name)

    def on_param_set(self, msg: Any, now_s: float) -> None:
        v = self._v
        if not v.for_us(msg.target_system, msg.target_component):
            return
        name = msg.param_id
        if name not in v.params:
            log.info("PARAM_SET of unknown %r ignored", name)
            return
        i = v.params.index_of(name)
        value = decode_value(msg.param_value, v.params.spec(i).param_type, v.params.encoding)
        if not v.params.set(name, value):
            log.warning("PARAM_SET %s=%r rejected", name, value)
        v.limits = v.limits_from_params()
        v.send(self._value(i))


class Timesync:
    def __init__(self, vehicle: Vehicle) -> None:
        self._v = vehicle

    def on_timesync(self, msg: Any, now_s: float) -> None:
        """A request (tc1 == 0) is answered with tc1 = our clock (simulated ns since boot, as
        PX4's and ArduPilot's boot clocks) and ts1 echoed; a reply (tc1 != 0) needs nothing."""
        if msg.tc1 != 0:
            return
        v = self._v
        now_ns = max(1, int(round((now_s - v.boot_t) * 1e9)))
        v.send(v.mav.timesync_encode(now_ns, msg.ts1))
