"""What each received message means: one decoder a message, each returning typed events (or
None for a value out of range, counted as invalid). Mixed into :class:`~companion.mavlink.endpoint.Endpoint`,
which owns the framing and calls them through its dispatch table."""

from __future__ import annotations

import logging
import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.events import (
    BatteryStatus,
    BeaconInputSpec,
    BeaconKind,
    BeaconMeasurement,
    CommandAck,
    EkfStatus,
    ExtendedSysState,
    GlobalPosition,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    LandedState,
    LocalPosition,
    ParamValue,
    SensorStatus,
    StatusText,
)
from companion.mavlink.wire import UINT16_MAX, decode_param, finite

log = logging.getLogger("companion.mavlink.endpoint")


class Decoders:
    """Received message -> event, for :class:`~companion.mavlink.endpoint.Endpoint`."""

    beacon: BeaconInputSpec
    _bytewise_auto: bool
    _duplicates: int
    _invalid: int
    _unknown_ids: int
    _last_beacon: dict[tuple[int, int, str, int], tuple[int, float]]

    def _identify_autopilot(self, hb: Heartbeat) -> bool:
        raise NotImplementedError

    @property
    def param_bytewise(self) -> bool:
        raise NotImplementedError

    def _drop(self, msg: Any, why: str) -> None:
        self._invalid += 1
        log.debug("dropped %s from %d/%d: %s", msg.get_type(), msg.get_srcSystem(),
                  msg.get_srcComponent(), why)

    @staticmethod
    def _src(msg: Any, now_s: float) -> dict[str, Any]:
        return {"system": msg.get_srcSystem(), "component": msg.get_srcComponent(), "received_s": now_s}

    def _heartbeat(self, msg: Any, now_s: float) -> Heartbeat:
        hb = Heartbeat(
            **self._src(msg, now_s),
            autopilot=msg.autopilot,
            vehicle_type=msg.type,
            base_mode=msg.base_mode,
            custom_mode=msg.custom_mode,
            system_status=msg.system_status,
            armed=bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
        )
        if self._identify_autopilot(hb) and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self._bytewise_auto = hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        return hb

    def _sys_status(self, msg: Any, now_s: float) -> tuple[BatteryStatus, SensorStatus]:
        src = self._src(msg, now_s)
        return BatteryStatus(
            **src,
            source="SYS_STATUS",
            voltage_v=None if msg.voltage_battery == UINT16_MAX else msg.voltage_battery / 1000.0,
            current_a=None if msg.current_battery < 0 else msg.current_battery / 100.0,
            remaining_frac=None if msg.battery_remaining < 0 else msg.battery_remaining / 100.0,
        ), SensorStatus(**src, present=msg.onboard_control_sensors_present,
                        enabled=msg.onboard_control_sensors_enabled,
                        health=msg.onboard_control_sensors_health)

    def _battery_status(self, msg: Any, now_s: float) -> BatteryStatus:
        # Cells at UINT16_MAX are unused; cell 0 alone may hold the pack voltage (BATTERY_STATUS).
        cells = [v for v in list(msg.voltages) + list(msg.voltages_ext or []) if 0 < v < UINT16_MAX]
        return BatteryStatus(
            **self._src(msg, now_s),
            source="BATTERY_STATUS",
            voltage_v=sum(cells) / 1000.0 if cells else None,
            current_a=None if msg.current_battery < 0 else msg.current_battery / 100.0,
            remaining_frac=None if msg.battery_remaining < 0 else msg.battery_remaining / 100.0,
        )

    def _local_position(self, msg: Any, now_s: float) -> LocalPosition | None:
        if not finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
            self._drop(msg, "non-finite position or velocity")
            return None
        return LocalPosition(
            **self._src(msg, now_s),
            time_boot_s=msg.time_boot_ms / 1000.0,
            north_m=msg.x, east_m=msg.y, down_m=msg.z,
            vn_m_s=msg.vx, ve_m_s=msg.vy, vd_m_s=msg.vz,
        )  # fmt: skip

    def _global_position(self, msg: Any, now_s: float) -> GlobalPosition | None:
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._drop(msg, f"latitude/longitude out of range: {lat}, {lon}")
            return None
        return GlobalPosition(
            **self._src(msg, now_s),
            time_boot_s=msg.time_boot_ms / 1000.0,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=msg.alt / 1000.0,
            relative_alt_m=msg.relative_alt / 1000.0,
            vn_m_s=msg.vx / 100.0,
            ve_m_s=msg.vy / 100.0,
            vd_m_s=msg.vz / 100.0,
            heading_deg=None if msg.hdg == UINT16_MAX else msg.hdg / 100.0,
        )

    def _home_position(self, msg: Any, now_s: float) -> HomePosition | None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or not finite(msg.x, msg.y, msg.z):
            self._drop(msg, "home position out of range or non-finite")
            return None
        return HomePosition(
            **self._src(msg, now_s),
            lat_deg=lat, lon_deg=lon, alt_m=msg.altitude / 1000.0,
            north_m=msg.x, east_m=msg.y, down_m=msg.z,
        )  # fmt: skip

    def _gps_global_origin(self, msg: Any, now_s: float) -> GpsGlobalOrigin | None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._drop(msg, "global origin out of range")
            return None
        return GpsGlobalOrigin(**self._src(msg, now_s), lat_deg=lat, lon_deg=lon, alt_m=msg.altitude / 1000.0)

    def _extended_sys_state(self, msg: Any, now_s: float) -> ExtendedSysState | None:
        try:
            landed = LandedState(msg.landed_state)
        except ValueError:
            self._drop(msg, f"unknown landed_state {msg.landed_state}")
            return None
        return ExtendedSysState(**self._src(msg, now_s), landed_state=landed, vtol_state=msg.vtol_state)

    def _ekf_status_report(self, msg: Any, now_s: float) -> EkfStatus:
        f = msg.flags
        return EkfStatus(
            **self._src(msg, now_s),
            source="EKF_STATUS_REPORT",
            flags=f,
            attitude_ok=bool(f & mavlink.EKF_ATTITUDE),
            vel_horiz_ok=bool(f & mavlink.EKF_VELOCITY_HORIZ),
            pos_horiz_rel_ok=bool(f & mavlink.EKF_POS_HORIZ_REL),
            pos_horiz_abs_ok=bool(f & mavlink.EKF_POS_HORIZ_ABS),
            pos_vert_abs_ok=bool(f & mavlink.EKF_POS_VERT_ABS),
            pred_pos_horiz_abs_ok=bool(f & mavlink.EKF_PRED_POS_HORIZ_ABS),
            const_pos_mode=bool(f & mavlink.EKF_CONST_POS_MODE),
            uninitialized=bool(f & mavlink.EKF_UNINITIALIZED),
            gps_glitch=bool(f & mavlink.EKF_GPS_GLITCHING),
        )

    def _estimator_status(self, msg: Any, now_s: float) -> EkfStatus:
        f = msg.flags
        return EkfStatus(
            **self._src(msg, now_s),
            source="ESTIMATOR_STATUS",
            flags=f,
            attitude_ok=bool(f & mavlink.ESTIMATOR_ATTITUDE),
            vel_horiz_ok=bool(f & mavlink.ESTIMATOR_VELOCITY_HORIZ),
            pos_horiz_rel_ok=bool(f & mavlink.ESTIMATOR_POS_HORIZ_REL),
            pos_horiz_abs_ok=bool(f & mavlink.ESTIMATOR_POS_HORIZ_ABS),
            pos_vert_abs_ok=bool(f & mavlink.ESTIMATOR_POS_VERT_ABS),
            pred_pos_horiz_abs_ok=bool(f & mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS),
            const_pos_mode=bool(f & mavlink.ESTIMATOR_CONST_POS_MODE),
            uninitialized=f == 0,
            gps_glitch=bool(f & mavlink.ESTIMATOR_GPS_GLITCH),
        )

    def _command_ack(self, msg: Any, now_s: float) -> CommandAck:
        return CommandAck(
            **self._src(msg, now_s),
            command=msg.command,
            result=msg.result,
            progress=msg.progress or 0,
            result_param2=msg.result_param2 or 0,
            target_system=msg.target_system or 0,
            target_component=msg.target_component or 0,
        )

    def _param_value(self, msg: Any, now_s: float) -> ParamValue:
        return ParamValue(
            **self._src(msg, now_s),
            name=msg.param_id,
            value=decode_param(msg.param_value, msg.param_type, bytewise=self.param_bytewise),
            raw_value=msg.param_value,
            type=msg.param_type,
            index=msg.param_index,
            count=msg.param_count,
        )

    def _statustext(self, msg: Any, now_s: float) -> StatusText:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        return StatusText(
            **self._src(msg, now_s),
            severity=msg.severity,
            text=text,
            chunk_id=msg.id or 0,
            chunk_seq=msg.chunk_seq or 0,
        )

    def _named_value_float(self, msg: Any, now_s: float) -> BeaconMeasurement | None:
        spec = self.beacon
        if spec.source != "named_value_float":
            return None
        if spec.component is not None and msg.get_srcComponent() != spec.component:
            return None
        name = msg.name if isinstance(msg.name, str) else bytes(msg.name).decode("ascii", "replace")
        named = _beacon_of_name(name, spec.range_name, spec.rss_name)
        if named is None:
            return None
        kind, beacon_id = named
        if not self._listened(beacon_id):
            return None
        if not math.isfinite(msg.value):
            self._drop(msg, f"non-finite {name}")
            return None
        if self._repeated(msg, kind, float(msg.value), beacon_id):
            return None
        return BeaconMeasurement(
            **self._src(msg, now_s), kind=kind, value=float(msg.value),
            time_boot_s=msg.time_boot_ms / 1000.0, beacon_id=beacon_id,
        )  # fmt: skip

    def _distance_sensor(self, msg: Any, now_s: float) -> BeaconMeasurement | None:
        spec = self.beacon
        if spec.source != "distance_sensor":
            return None
        if spec.single and msg.id != spec.sensor_id:
            return None
        if spec.component is not None and msg.get_srcComponent() != spec.component:
            return None
        beacon_id = 0 if spec.single else int(msg.id)
        if not self._listened(beacon_id):
            return None
        if msg.current_distance == UINT16_MAX:
            self._drop(msg, "current_distance unknown (UINT16_MAX)")
            return None
        if self._repeated(msg, "range", float(msg.current_distance), beacon_id):
            return None
        return BeaconMeasurement(
            **self._src(msg, now_s), kind="range", value=msg.current_distance / 100.0,
            time_boot_s=msg.time_boot_ms / 1000.0, beacon_id=beacon_id,
        )  # fmt: skip

    def _listened(self, beacon_id: int) -> bool:
        """Whether ``beacon_id`` is one of the beacons listened to; another is counted."""
        if self.beacon.beacon_listened(beacon_id):
            return True
        self._unknown_ids += 1
        level = logging.WARNING if self._unknown_ids == 1 else logging.DEBUG
        log.log(level, "dropped a measurement of beacon %d (not in beacon.ids %s); counted in "
                "stats.unknown_beacon_ids", beacon_id, self.beacon.ids)
        return False

    def _repeated(self, msg: Any, kind: BeaconKind, raw: float, beacon_id: int = 0) -> bool:
        """Whether this beacon frame repeats the previous one of ``kind`` and ``beacon_id`` from
        its source."""
        source = (msg.get_srcSystem(), msg.get_srcComponent(), kind, beacon_id)
        stamp = (msg.time_boot_ms, raw)
        if msg.time_boot_ms == 0 or self._last_beacon.get(source) != stamp:
            self._last_beacon[source] = stamp
            return False
        self._duplicates += 1
        level = logging.WARNING if self._duplicates == 1 else logging.DEBUG
        log.log(level, "dropped a duplicate %s from %d/%d (time_boot_ms %d, value %g): the frame "
                "arrived twice (router loop or two routes?); counted in stats.duplicate_measurements",
                kind, source[0], source[1], msg.time_boot_ms, raw)
        return True


def _beacon_of_name(name: str, range_name: str, rss_name: str) -> tuple[BeaconKind, int] | None:
    """(kind, beacon id) of a NAMED_VALUE_FLOAT name: ``range_name`` / ``rss_name`` is beacon 0,
    the name followed by one digit 1..9 that beacon; None for any other name."""
    kind: BeaconKind
    for base, kind in ((range_name, "range"), (rss_name, "rss")):
        if name == base:
            return kind, 0
        if len(name) == len(base) + 1 and name.startswith(base) and name[-1] in "123456789":
            return kind, int(name[-1])
    return None
