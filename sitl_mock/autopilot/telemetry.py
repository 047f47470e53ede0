"""Telemetry: the messages the autopilot sends and the streams that carry them.

The message builders (HEARTBEAT, SYS_STATUS, positions, GPS, estimator status, AUTOPILOT_VERSION,
...), each returning None while it has nothing to report (e.g. no position yet); the streams
with their intervals (each flavour's defaults, SET_MESSAGE_INTERVAL, ArduPilot's
REQUEST_DATA_STREAM groups); the commands that read or request them (GET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import dynamics
from sitl_mock.autopilot.commands import Arming, BadParam, Command, iparam
from sitl_mock.autopilot.guidance import Guidance
from sitl_mock.autopilot.vehicle import Vehicle

M = mavlink2

_SENSORS_PRESENT = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
_NEEDS_POSITION = M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL

_EKF_GOOD = (
    M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL
    | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS | M.EKF_PRED_POS_HORIZ_REL
    | M.EKF_PRED_POS_HORIZ_ABS
)
_EKF_ALIGNING = (
    M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS
    | M.EKF_CONST_POS_MODE
)

# PX4 ESTIMATOR_STATUS flags (EKF2's solution status; ESTIMATOR_STATUS_FLAGS in MAVLink common):
# good = GPS fused; aligning = attitude and baro height, no horizontal aiding (constant position).
_EST_GOOD = (
    M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_HORIZ | M.ESTIMATOR_VELOCITY_VERT
    | M.ESTIMATOR_POS_HORIZ_REL | M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_POS_VERT_ABS
    | M.ESTIMATOR_PRED_POS_HORIZ_REL | M.ESTIMATOR_PRED_POS_HORIZ_ABS
)
_EST_ALIGNING = (
    M.ESTIMATOR_ATTITUDE | M.ESTIMATOR_VELOCITY_VERT | M.ESTIMATOR_POS_VERT_ABS
    | M.ESTIMATOR_CONST_POS_MODE
)

# The simulated GPS receiver's 1-sigma accuracies (GPS_RAW_INT h_acc / v_acc).
GPS_H_ACC_M = 0.9
GPS_V_ACC_M = 1.8
# ESTIMATOR_STATUS accuracy while the estimator has no absolute position (the mock's choice).
NO_POSITION_ACCURACY_M = 100.0

# ArduPilot REQUEST_DATA_STREAM groups (subset of what ArduCopter puts in each).
AP_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    M.MAV_DATA_STREAM_POSITION: (
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    ),
}

# Default stream rates (Hz) of the PX4 flavour, close to PX4 v1.16 on its API link.
PX4_DEFAULT_STREAMS_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
}
AP_DEFAULT_STREAMS_HZ: dict[int, float] = {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0}
# Rate used for "default rate" (interval 0) requests of messages not streamed by default.
FALLBACK_RATE_HZ = 4.0


@dataclass(slots=True)
class _Stream:
    interval_s: float
    next_t_s: float


def _clamp_int(x: float, lo: int, hi: int) -> int:
    if not math.isfinite(x):
        return 0
    return max(lo, min(hi, int(round(x))))


class Telemetry:
    """Message builders by id, and the streams due at each step."""

    def __init__(self, vehicle: Vehicle, guidance: Guidance, arming: Arming) -> None:
        self._v = vehicle
        self._guidance = guidance
        self._arming = arming
        self._generators: dict[int, Callable[[], Any]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._msg_heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._msg_sys_status,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._msg_battery_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._msg_extended_sys_state,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._msg_local_position_ned,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._msg_global_position_int,
            M.MAVLINK_MSG_ID_ATTITUDE: self._msg_attitude,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._msg_home_position,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._msg_gps_raw_int,
            M.MAVLINK_MSG_ID_ALTITUDE: self._msg_altitude,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._msg_position_target,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._msg_autopilot_version,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._msg_gps_global_origin,
        }
        if vehicle.is_px4:
            self._generators[M.MAVLINK_MSG_ID_ESTIMATOR_STATUS] = self._msg_estimator_status
        else:
            self._generators[M.MAVLINK_MSG_ID_EKF_STATUS_REPORT] = self._msg_ekf_status
        self.boot(0.0)

    def boot(self, t_s: float) -> None:
        """The flavour's default streams, the first of each due at t_s."""
        defaults = PX4_DEFAULT_STREAMS_HZ if self._v.is_px4 else AP_DEFAULT_STREAMS_HZ
        self._streams: dict[int, _Stream] = {
            mid: _Stream(1.0 / hz, t_s) for mid, hz in defaults.items()
        }

    # ------------------------------------------------------------------ streams

    def _set_stream(self, mid: int, interval_s: float | None, now_s: float) -> None:
        if interval_s is None or not math.isfinite(interval_s) or interval_s <= 0:
            self._streams.pop(mid, None)
        else:
            self._streams[mid] = _Stream(interval_s, now_s)

    def emit(self, now_s: float) -> None:
        """Send every stream due at now_s."""
        for mid, s in list(self._streams.items()):
            if now_s + 1e-9 >= s.next_t_s:
                msg = self._generators[mid]()
                if msg is not None:
                    self._v.send(msg)
                s.next_t_s += s.interval_s
                if s.next_t_s < now_s:  # fell behind: do not burst
                    s.next_t_s = now_s + s.interval_s

    def send_origin_and_home(self) -> None:
        """GPS_GLOBAL_ORIGIN then HOME_POSITION, once each (ArduPilot, when the EKF is ready)."""
        for gen in (self._msg_gps_global_origin, self._msg_home_position):
            m = gen()
            if m is not None:
                self._v.send(m)

    def on_request_data_stream(self, msg: Any, now_s: float) -> None:
        v = self._v
        if v.is_px4 or not v.for_us(msg.target_system, msg.target_component):
            return  # PX4 ignores REQUEST_DATA_STREAM
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            groups = list(AP_STREAM_GROUPS)
        else:
            groups = [msg.req_stream_id] if msg.req_stream_id in AP_STREAM_GROUPS else []
        on = msg.start_stop == 1 and msg.req_message_rate > 0
        for g in groups:
            for mid in AP_STREAM_GROUPS[g]:
                self._set_stream(mid, 1.0 / msg.req_message_rate if on else None, now_s)

    # ------------------------------------------------------------------ commands

    def cmd_set_message_interval(self, cmd: Command) -> int:
        v = self._v
        mid, interval_us = iparam(cmd, 0), cmd.params[1]
        if not math.isfinite(interval_us):
            raise BadParam(f"param2 (interval) is {interval_us}")
        if mid not in self._generators:
            return M.MAV_RESULT_DENIED
        if interval_us < 0:
            self._set_stream(mid, None, v.t_s)
        elif interval_us == 0:
            defaults = PX4_DEFAULT_STREAMS_HZ if v.is_px4 else AP_DEFAULT_STREAMS_HZ
            self._set_stream(mid, 1.0 / defaults.get(mid, FALLBACK_RATE_HZ), v.t_s)
        else:
            self._set_stream(mid, interval_us / 1e6, v.t_s)
        return M.MAV_RESULT_ACCEPTED

    def cmd_get_message_interval(self, cmd: Command) -> int:
        mid = iparam(cmd, 0)
        if mid not in self._generators:
            interval = 0
        else:
            s = self._streams.get(mid)
            interval = -1 if s is None else int(s.interval_s * 1e6)
        self._after_ack(self._v.mav.message_interval_encode(mid, interval))
        return M.MAV_RESULT_ACCEPTED

    def cmd_request_message(self, cmd: Command) -> int:
        mid = iparam(cmd, 0)
        gen = self._generators.get(mid)
        if gen is None:
            return M.MAV_RESULT_DENIED
        msg = gen()
        if msg is None:  # e.g. HOME_POSITION before home is set
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._after_ack(msg)
        return M.MAV_RESULT_ACCEPTED

    def cmd_request_capabilities(self, cmd: Command) -> int:
        if cmd.params[0] != 1:
            return M.MAV_RESULT_ACCEPTED
        self._after_ack(self._msg_autopilot_version())
        return M.MAV_RESULT_ACCEPTED

    def _after_ack(self, msg: Any) -> None:
        self._v.after_ack.append(functools.partial(self._v.send, msg))

    # ------------------------------------------------------------------ message builders

    def _msg_heartbeat(self) -> Any:
        v = self._v
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | v.mode.base_flags
        if v.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if v.armed:
            status = M.MAV_STATE_ACTIVE
        elif v.is_px4:
            # PX4 reports STANDBY once its pre-flight checks pass, UNINIT before (HEARTBEAT
            # stream, src/modules/mavlink/streams/HEARTBEAT.hpp; in both recorded PX4 SITL
            # flights system_status goes 0 -> 3 with the SYS_STATUS pre-arm bit)
            status = (M.MAV_STATE_STANDBY if self._arming.prearm_ok(v.t_s)
                      else M.MAV_STATE_UNINIT)
        elif not v.position_valid(v.t_s) and (v.t_s - v.boot_t) < 2.0:
            status = M.MAV_STATE_BOOT
        else:
            status = M.MAV_STATE_STANDBY
        autopilot = M.MAV_AUTOPILOT_PX4 if v.is_px4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
        return v.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, autopilot, base,
                                      v.mode.custom_mode, status, 3)

    def _msg_sys_status(self) -> Any:
        """SYS_STATUS sensor bits; MAV_SYS_STATUS_PREARM_CHECK in health when arming's checks
        pass now (`Arming.prearm_ok`), clear before --ready-after.

        PX4 (src/modules/mavlink/streams/SYS_STATUS.hpp) sets PREARM_CHECK in health only,
        never in present/enabled (so in both recorded PX4 logs); its present bits come from
        the commander's health report, and in the recorded logs the GPS turns present, and the
        local position (XY_POSITION_CONTROL) healthy, in the same report that passes the
        pre-arm checks: the mock reports them from --ready-after on. (MAVSDK's
        `health.is_global_position_ok` is GPS present and healthy; without a GPS bit in present
        MAVSDK falls back on GPS_RAW_INT: 3D fix and >= 8 satellites.) ArduPilot has
        PREARM_CHECK in present and enabled and sets it in health when its pre-arm checks pass;
        its AHRS bit is present but neither enabled nor healthy until then (recorded
        ArduCopter SITL: both flip together, the pre-arm bit a second later)."""
        v = self._v
        now = v.t_s
        ready = v.prearm_ready(now)
        present = _SENSORS_PRESENT
        if v.is_px4:
            present &= ~M.MAV_SYS_STATUS_PREARM_CHECK
            if not ready:
                present &= ~M.MAV_SYS_STATUS_SENSOR_GPS
        enabled = present
        health = present & ~M.MAV_SYS_STATUS_PREARM_CHECK
        if not v.position_valid(now):
            health &= ~_NEEDS_POSITION
        if not ready:
            if v.is_px4:
                health &= ~M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            else:
                enabled &= ~M.MAV_SYS_STATUS_AHRS
                health &= ~M.MAV_SYS_STATUS_AHRS
        if self._arming.prearm_ok(now):
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        remaining = self._battery_remaining()
        return v.mav.sys_status_encode(present, enabled, health, 200,
                                       16200, 500 if v.armed else 50, remaining,
                                       0, 0, 0, 0, 0, 0)

    def _battery_remaining(self) -> int:
        v = self._v
        used = (v.t_s - v.arm_t) * 0.05 if v.armed else 0.0
        return max(0, int(round(100.0 - used)))

    def _msg_battery_status(self) -> Any:
        v = self._v
        return v.mav.battery_status_encode(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767,
            [16200] + [65535] * 9, 500 if v.armed else 50, -1, -1,
            self._battery_remaining(), 0, M.MAV_BATTERY_CHARGE_STATE_OK)

    def _msg_extended_sys_state(self) -> Any:
        v = self._v
        return v.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state)

    def _msg_local_position_ned(self) -> Any:
        v = self._v
        if not v.position_valid(v.t_s):
            return None
        p = v.reported_pos()
        vel = v.state.vel_ned_m_s
        return v.mav.local_position_ned_encode(v.time_boot_ms, p[0], p[1], p[2],
                                               vel[0], vel[1], vel[2])

    def _msg_global_position_int(self) -> Any:
        v = self._v
        if not v.position_valid(v.t_s):
            return None
        p = v.reported_pos()
        g = v.geo(p)
        vel = v.state.vel_ned_m_s
        home = v.home_ned or (0.0, 0.0, 0.0)
        hdg = int(round(math.degrees(v.state.yaw_rad) * 100.0)) % 36000
        return v.mav.global_position_int_encode(
            v.time_boot_ms, int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)),
            int(round(g.alt_m * 1000.0)), int(round((home[2] - p[2]) * 1000.0)),
            _clamp_int(vel[0] * 100, -32768, 32767), _clamp_int(vel[1] * 100, -32768, 32767),
            _clamp_int(vel[2] * 100, -32768, 32767), hdg)

    def _msg_attitude(self) -> Any:
        v = self._v
        roll, pitch = dynamics.attitude_from_accel(v.state)
        return v.mav.attitude_encode(v.time_boot_ms, roll, pitch, v.state.yaw_rad,
                                     0.0, 0.0, 0.0)

    def _msg_home_position(self) -> Any:
        v = self._v
        g = v.home_geo()
        if g is None or v.home_ned is None:
            return None
        # PX4 sends home's local position; ArduPilot's send_home_position() passes x = y = z = 0
        # (its local frame is the EKF origin, announced by GPS_GLOBAL_ORIGIN)
        h = v.home_ned if v.is_px4 else (0.0, 0.0, 0.0)
        return v.mav.home_position_encode(
            int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), int(round(g.alt_m * 1000)),
            h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            int((v.t_s - v.boot_t) * 1e6))

    def _msg_gps_global_origin(self) -> Any:
        v = self._v
        if v.home_ned is None:
            return None
        g = v.config.home
        return v.mav.gps_global_origin_encode(int(round(g.lat_deg * 1e7)),
                                              int(round(g.lon_deg * 1e7)),
                                              int(round(g.alt_m * 1000)),
                                              int((v.t_s - v.boot_t) * 1e6))

    def _msg_gps_raw_int(self) -> Any:
        v = self._v
        t_us = int((v.t_s - v.boot_t) * 1e6)
        if v.gps_lost(v.t_s):
            return v.mav.gps_raw_int_encode(t_us, M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535,
                                            65535, 0, 0, 0)
        g = v.geo(v.reported_pos())
        vel = v.state.vel_ned_m_s
        speed = math.hypot(vel[0], vel[1])
        cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100.0)) % 36000
        fix = M.GPS_FIX_TYPE_3D_FIX if v.position_valid(v.t_s) else M.GPS_FIX_TYPE_2D_FIX
        alt_mm = int(round(g.alt_m * 1000))
        return v.mav.gps_raw_int_encode(
            t_us, fix, int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), alt_mm, 70, 110,
            _clamp_int(speed * 100, 0, 65534), cog, 10, alt_mm, int(GPS_H_ACC_M * 1000),
            int(GPS_V_ACC_M * 1000), 400, 0, 0)

    def _msg_altitude(self) -> Any:
        v = self._v
        if not v.position_valid(v.t_s):
            return None
        z = v.reported_pos()[2]
        home_z = v.home_ned[2] if v.home_ned is not None else 0.0
        amsl = v.config.home.alt_m - z
        return v.mav.altitude_encode(int((v.t_s - v.boot_t) * 1e6), amsl, amsl, -z,
                                     home_z - z, -z, -z)

    def _msg_position_target(self) -> Any:
        v = self._v
        sp = self._guidance.setpoint
        if sp is None:
            return None

        def out(x: float) -> float:
            return x if math.isfinite(x) else (math.nan if v.is_px4 else 0.0)

        return v.mav.position_target_local_ned_encode(
            v.time_boot_ms, M.MAV_FRAME_LOCAL_NED, sp.type_mask,
            *(out(x) for x in sp.pos_ned_m + sp.vel_ned_m_s + sp.acc_ned_m_s2),
            out(sp.yaw_rad), out(sp.yaw_rate_rad_s))

    def _msg_ekf_status(self) -> Any:
        v = self._v
        since = v.t_s - v.boot_t
        delay = v.config.effective_ekf_delay_s
        if v.gps_lost(v.t_s):
            flags = _EKF_ALIGNING | M.EKF_GPS_GLITCHING
        elif since >= delay:
            flags = _EKF_GOOD
        elif since >= delay / 2.0:
            flags = _EKF_ALIGNING
        else:
            flags = M.EKF_UNINITIALIZED
        return v.mav.ekf_status_report_encode(flags, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0)

    def _msg_estimator_status(self) -> Any:
        """PX4's ESTIMATOR_STATUS: flags 0 (uninitialised) for the first half of the EKF delay,
        then attitude and height only (constant position mode), then the absolute horizontal
        position (POS_HORIZ_ABS, PRED_POS_HORIZ_ABS, ...) while the position is valid; with the
        GPS lost, back to constant position mode with GPS_GLITCH. Accuracies: the GPS receiver's
        (or --pos-noise if larger) while the flag for that axis is set, else
        NO_POSITION_ACCURACY_M."""
        v = self._v
        since = v.t_s - v.boot_t
        if v.gps_lost(v.t_s):
            flags = _EST_ALIGNING | M.ESTIMATOR_GPS_GLITCH
        elif v.position_valid(v.t_s):
            flags = _EST_GOOD
        elif since >= v.config.effective_ekf_delay_s / 2.0:
            flags = _EST_ALIGNING
        else:
            flags = 0
        noise = v.config.pos_noise_m
        horiz = bool(flags & M.ESTIMATOR_POS_HORIZ_ABS)
        h_acc = max(GPS_H_ACC_M, noise) if horiz else NO_POSITION_ACCURACY_M
        v_acc = (max(GPS_V_ACC_M, noise) if flags & M.ESTIMATOR_POS_VERT_ABS
                 else NO_POSITION_ACCURACY_M)
        gps_ratio = 0.1 if horiz else 0.0  # innovation test ratios (< 1 passes); 0: not fused
        return v.mav.estimator_status_encode(
            int(since * 1e6), flags, gps_ratio, gps_ratio, 0.1 if flags else 0.0,
            0.05 if flags else 0.0, 0.0, 0.0, h_acc, v_acc)

    def _msg_autopilot_version(self) -> Any:
        v = self._v
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        if v.is_px4:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (16 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        else:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (7 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_DEV
        return v.mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5349544C4D4F434B + v.config.system_id, [0] * 18)
