"""The mock autopilot: a sans-I/O state machine speaking MAVLink 2.

    ap = MockAutopilot(config)
    ap.receive_data(frame_bytes, now_s)     # decode, act, queue replies
    ap.step(now_s)                          # one physics step + timers + streams at now_s
    frames = ap.data_to_send()              # bytes to put on the wire

`now_s` is simulated seconds since the simulation started; the caller (`Simulation`) steps it at
the physics rate. Nothing here does I/O, sleeps or reads a clock. Undecodable frames are counted
(stats().bad_frames), never raised.

Behaviour per flavour is documented in README.md; the rules that matter to a companion:
- PX4: OFFBOARD is accepted only after SET_POSITION_TARGET_LOCAL_NED has streamed at > 2 Hz for
  OFFBOARD_PRESTREAM_S; in OFFBOARD a gap longer than COM_OF_LOSS_T triggers COM_OBL_RC_ACT
  (no RC: 0/1/2 -> Descend, reported as AUTO.LAND; 3 RTL; 4 Land; 5 Hold; 6/7 disarm).
- ArduPilot: streams only HEARTBEAT/STATUSTEXT until asked; GUIDED setpoints move the vehicle
  only after MAV_CMD_NAV_TAKEOFF; a setpoint older than GUID_TIMEOUT has its velocity and
  acceleration zeroed and the vehicle holds its position target.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import dynamics
from sitl_mock.config import Flavor, MockConfig
from sitl_mock.dynamics import NAN3, Limits, Reference, State, Vec3
from sitl_mock.flavors import (
    ARDUPILOT_MODES,
    PX4_DESCEND,
    Behaviour,
    ModeSpec,
    mode_by_custom,
    mode_by_name,
)
from sitl_mock.geo import GeoPoint, geodetic_to_ned, ned_to_geodetic
from sitl_mock.params import (
    ARDUPILOT_PARAMS,
    PX4_PARAMS,
    ParamEncoding,
    ParamTable,
    decode_value,
    encode_value,
)
from sitl_mock.signing import Signer
from sitl_mock.stats import MockStats, StatsRecorder

log = logging.getLogger(__name__)

M = mavlink2
COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER, for the heartbeat statistics
OFFBOARD_PRESTREAM_S = 1.0  # PX4: setpoints must have streamed this long before OFFBOARD
OFFBOARD_MAX_GAP_S = 0.5  # ... at > 2 Hz
TAKEOFF_DONE_TOL_M = 0.3
LAND_FAST_ABOVE_M = 10.0  # above this height LAND descends at the descent limit
FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2 to force

# type_mask ignore bits (POSITION_TARGET_TYPEMASK)
_POS_BITS = (1, 2, 4)
_VEL_BITS = (8, 16, 32)
_ACC_BITS = (64, 128, 256)
_FORCE_BIT = 512
_YAW_BIT = 1024
_YAW_RATE_BIT = 2048

# SET_POSITION_TARGET_LOCAL_NED frames flown (see MockAutopilot._to_local)
_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                 M.MAV_FRAME_BODY_OFFSET_NED)

_LANDED_ON_GROUND = M.MAV_LANDED_STATE_ON_GROUND
_LANDED_IN_AIR = M.MAV_LANDED_STATE_IN_AIR
_LANDED_TAKEOFF = M.MAV_LANDED_STATE_TAKEOFF
_LANDED_LANDING = M.MAV_LANDED_STATE_LANDING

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
_NEEDS_POSITION = (
    M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_PREARM_CHECK
)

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


@dataclass(frozen=True, slots=True)
class Setpoint:
    """An accepted SET_POSITION_TARGET_LOCAL_NED, with NaN where the mask ignores a field."""

    t_s: float
    type_mask: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float

    @property
    def has_pos(self) -> bool:
        return any(math.isfinite(x) for x in self.pos_ned_m)

    @property
    def has_vel_or_acc(self) -> bool:
        return any(math.isfinite(x) for x in self.vel_ned_m_s + self.acc_ned_m_s2)


@dataclass(frozen=True, slots=True)
class Command:
    command: int
    params: tuple[float, float, float, float, float, float, float]
    src_system: int
    src_component: int


@dataclass(slots=True)
class _Stream:
    interval_s: float
    next_t_s: float


class _BadParam(ValueError):
    """A command parameter the handler needs as a number is NaN or infinite."""


def _iparam(cmd: Command, index: int) -> int:
    """Command parameter `index` (0-based) as an int; _BadParam (-> DENIED) if not finite."""
    x = cmd.params[index]
    if not math.isfinite(x):
        raise _BadParam(f"param{index + 1} is {x}")
    return int(x)


def _cm(x: float) -> int:
    return int(round(x * 100.0))


def _clamp_int(x: float, lo: int, hi: int) -> int:
    if not math.isfinite(x):
        return 0
    return max(lo, min(hi, int(round(x))))


class _Framer:
    """One peer's byte stream -> decoded messages. A bad frame (CRC, length, unknown id, bad
    flags) costs one byte: the scan resumes at the next byte, so a good frame right after
    garbage is not lost (pymavlink's parser skips a bad frame's whole claimed length). A run of
    junk counts as one bad frame."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.in_junk = False

    def feed(self, data: bytes, codec: Any) -> tuple[list[Any], int]:
        buf = self.buf
        buf += data
        out: list[Any] = []
        bad = 0
        pos, n = 0, len(buf)
        while pos < n:
            if buf[pos] not in (0xFD, 0xFE):
                nxt = [i for i in (buf.find(0xFD, pos), buf.find(0xFE, pos)) if i >= 0]
                pos = min(nxt) if nxt else n
                bad, self.in_junk = bad + (not self.in_junk), True
                continue
            if n - pos < 3:
                break
            if buf[pos] == 0xFD:
                if buf[pos + 2] & ~0x01:
                    bad, self.in_junk = bad + (not self.in_junk), True
                    pos += 1
                    continue
                length = buf[pos + 1] + 12 + (13 if buf[pos + 2] & 0x01 else 0)
            else:
                length = buf[pos + 1] + 8
            if n - pos < length:
                break
            try:
                msg = codec.decode(bytearray(buf[pos:pos + length]))
            except Exception:  # generated code: any failure is one bad frame
                msg = None
            if msg is None or msg.get_type().startswith("UNKNOWN"):
                bad, self.in_junk = bad + (not self.in_junk), True
                pos += 1
                continue
            out.append(msg)
            self.in_junk = False
            pos += length
        del buf[:pos]
        return out, bad


class MockAutopilot:
    """One autopilot (system `config.system_id`, component `config.component_id`)."""

    def __init__(self, config: MockConfig, rng: np.random.Generator | None = None) -> None:
        self.config = config
        self.flavor = config.flavor
        self.is_px4 = config.flavor is Flavor.PX4
        self._rng = rng if rng is not None else np.random.default_rng(config.seed)
        self._mav = M.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
        self._mav.robust_parsing = True
        self.signer = Signer(config.signing, config.speedup) if config.signing is not None else None
        if self.signer is not None:
            self.signer.attach(self._mav)
            self.signer.advance(0.0)
        self._parsers: dict[Hashable, _Framer] = {}
        self._failed_kinds: set[str] = set()  # message types / commands whose handler raised
        self._bad_frames_seen: set[tuple[str, int]] = set()  # unsupported setpoint frames
        self._codec = M.MAVLink(None)  # decodes only, never signs nor checks signatures
        self._out: list[bytes] = []
        self._after_ack: list[Any] = []
        self._stats = StatsRecorder()
        encoding = ParamEncoding.BYTEWISE if self.is_px4 else ParamEncoding.C_CAST
        overrides = dict(config.params)
        if config.max_speed_m_s is not None:
            overrides.setdefault(*(("MPC_XY_VEL_MAX", config.max_speed_m_s) if self.is_px4
                                   else ("WPNAV_SPEED", config.max_speed_m_s * 100.0)))
        if config.max_accel_m_s2 is not None:
            overrides.setdefault(*(("MPC_ACC_HOR_MAX", config.max_accel_m_s2) if self.is_px4
                                   else ("WPNAV_ACCEL", config.max_accel_m_s2 * 100.0)))
        specs = PX4_PARAMS if self.is_px4 else ARDUPILOT_PARAMS
        unknown = sorted(set(overrides) - {s.name for s in specs})
        if unknown:
            raise ValueError(f"unknown {self.flavor.value} parameter(s): {', '.join(unknown)}")
        self.params = ParamTable(specs, encoding, overrides)
        self._gains = dynamics.Gains()
        self.state = State(pos_ned_m=(config.start_ned_m[0], config.start_ned_m[1], 0.0))
        self.t_s = 0.0
        self.statustexts: list[str] = []
        self._pending_pilot = sorted(config.faults.pilot_mode_changes)
        self._pending_reboots = sorted(config.faults.reboot_at_s)
        self._handlers: dict[int, Callable[[Command], int]] = {
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self._cmd_do_set_mode,
            M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
        }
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
        if self.is_px4:
            self._generators[M.MAVLINK_MSG_ID_ESTIMATOR_STATUS] = self._msg_estimator_status
        else:
            self._generators[M.MAVLINK_MSG_ID_EKF_STATUS_REPORT] = self._msg_ekf_status
        self._boot(0.0)

    # ------------------------------------------------------------------ lifecycle

    def _boot(self, t_s: float) -> None:
        self._boot_t = t_s
        self.armed = False
        self._arm_t = 0.0
        self._ground_since: float | None = t_s
        self._has_flown = False
        self.mode: ModeSpec = (mode_by_name(self.flavor, "AUTO.LOITER") if self.is_px4
                               else ARDUPILOT_MODES[0])  # type: ignore[assignment]
        self._mode_t = t_s
        self._hold_pos: Vec3 = self.state.pos_ned_m
        self._alt_hold_z = self.state.pos_ned_m[2]
        self._takeoff_z: float | None = None
        self._guided_takeoff_t: float | None = None
        self._rtl_phase = 0
        self.setpoint: Setpoint | None = None
        self._sp_stream_start: float | None = None
        self._home_ned: Vec3 | None = None
        self._was_pos_valid = False
        self._pos_lost_t: float | None = None  # GPS loss: when the position went invalid
        self._guid_timed_out = False
        self.landed_state = _LANDED_ON_GROUND
        defaults = PX4_DEFAULT_STREAMS_HZ if self.is_px4 else AP_DEFAULT_STREAMS_HZ
        self._streams: dict[int, _Stream] = {
            mid: _Stream(1.0 / hz, t_s) for mid, hz in defaults.items()
        }
        self._limits = self._limits_from_params()
        if not self.is_px4:
            self._statustext(M.MAV_SEVERITY_INFO, "ArduPilot Ready")

    def reboot(self) -> None:
        """Restart the autopilot: time_boot_ms restarts, disarmed, boot mode, default streams."""
        log.info("autopilot reboot at t=%.2f", self.t_s)
        self._boot(self.t_s)

    def set_pilot_mode(self, name: str) -> bool:
        """The pilot flips the mode switch: no checks, as RC wins."""
        spec = mode_by_name(self.flavor, name)
        if spec is None:
            log.warning("pilot mode change: unknown mode %r", name)
            return False
        log.info("pilot mode change to %s at t=%.2f", spec.name, self.t_s)
        self._enter_mode(spec)
        return True

    # ------------------------------------------------------------------ public I/O

    @property
    def time_boot_ms(self) -> int:
        return int((self.t_s - self._boot_t) * 1000.0) & 0xFFFFFFFF

    def receive_data(self, data: bytes, now_s: float, channel: Hashable = 0) -> None:
        """Feed bytes from one peer (each channel has its own buffer)."""
        state = self._parsers.get(channel)
        if state is None:
            state = self._parsers[channel] = _Framer()
        msgs, bad = state.feed(data, self._codec)
        self._stats.bad_frames += bad
        for msg in msgs:
            if self.signer is not None:
                why = self.signer.check(msg)
                if why is not None:
                    if why == "unsigned":
                        self._stats.unsigned_rejected += 1
                    else:
                        self._stats.bad_signature_rejected += 1
                    log.debug("%s %s from %d/%d dropped", why, msg.get_type(),
                              msg.get_srcSystem(), msg.get_srcComponent())
                    continue
            self.receive_message(msg, now_s)

    def receive_message(self, msg: Any, now_s: float) -> None:
        """Act on one decoded pymavlink message."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            self._stats.bad_frames += 1
            return
        self._stats.frames_received += 1
        if msg.get_srcSystem() == self.config.system_id and (
            msg.get_srcComponent() == self.config.component_id
        ):
            return  # our own echo through a router
        handler = getattr(self, f"_on_{mtype.lower()}", None)
        if handler is not None:
            try:
                handler(msg, now_s)
            except Exception:  # one bad message must not stop the others nor the sim
                self._log_failure(mtype)

    def _log_failure(self, kind: str) -> None:
        """Log a handler's exception: the first per kind as a WARNING with traceback, the rest
        at DEBUG (a client repeating a bad message at 20 Hz must not flood the log)."""
        self._stats.handler_errors += 1
        first = kind not in self._failed_kinds
        self._failed_kinds.add(kind)
        log.log(logging.WARNING if first else logging.DEBUG,
                "handling %s failed%s", kind,
                "" if first else " again", exc_info=True)

    def data_to_send(self) -> list[bytes]:
        out, self._out = self._out, []
        return out

    def stats(self, target_ned_m: Vec3 = (math.nan, math.nan, 0.0)) -> MockStats:
        return self._stats.snapshot(flavor=self.flavor.value, sim_time_s=self.t_s,
                                    target_ned_m=target_ned_m,
                                    final_position_ned_m=self.state.pos_ned_m)

    @property
    def position_valid(self) -> bool:
        return self._position_valid(self.t_s)

    @property
    def home_ned_m(self) -> Vec3 | None:
        return self._home_ned

    # ------------------------------------------------------------------ helpers

    def _send(self, msg: Any) -> None:
        self._out.append(msg.pack(self._mav))
        self._stats.frames_sent += 1

    def _statustext(self, severity: int, text: str) -> None:
        log.info("STATUSTEXT %s", text)
        self.statustexts.append(text)
        self._send(self._mav.statustext_encode(severity, text[:50].encode("ascii", "replace")))

    def _gps_lost(self, t_s: float) -> bool:
        return any(w.contains(t_s) for w in self.config.faults.gps_loss)

    def _position_valid(self, t_s: float) -> bool:
        return (t_s - self._boot_t) >= self.config.effective_ekf_delay_s and not self._gps_lost(t_s)

    def _limits_from_params(self) -> Limits:
        p = self.params.get
        if self.is_px4:
            return Limits(max_speed_h_m_s=p("MPC_XY_VEL_MAX"), max_speed_up_m_s=p("MPC_Z_VEL_MAX_UP"),
                          max_speed_down_m_s=p("MPC_Z_VEL_MAX_DN"),
                          max_accel_h_m_s2=p("MPC_ACC_HOR_MAX"))
        return Limits(max_speed_h_m_s=p("WPNAV_SPEED") / 100.0,
                      max_speed_up_m_s=p("WPNAV_SPEED_UP") / 100.0,
                      max_speed_down_m_s=p("WPNAV_SPEED_DN") / 100.0,
                      max_accel_h_m_s2=p("WPNAV_ACCEL") / 100.0)

    def _reported_pos(self) -> Vec3:
        p = self.state.pos_ned_m
        s = self.config.pos_noise_m
        if s <= 0.0:
            return p
        n = self._rng.normal(0.0, s, 3)
        return (p[0] + float(n[0]), p[1] + float(n[1]), p[2] + float(n[2]))

    def _geo(self, pos: Vec3) -> GeoPoint:
        return ned_to_geodetic(self.config.home, pos[0], pos[1], pos[2])

    def _home_geo(self) -> GeoPoint | None:
        return None if self._home_ned is None else self._geo(self._home_ned)

    def _px4_mode(self, name: str) -> ModeSpec:
        spec = mode_by_name(Flavor.PX4, name)
        if spec is None:  # pragma: no cover - table constant
            raise KeyError(name)
        return spec

    def _ap_mode(self, name: str) -> ModeSpec:
        spec = mode_by_name(Flavor.ARDUPILOT, name)
        if spec is None:  # pragma: no cover - table constant
            raise KeyError(name)
        return spec

    def _hold_mode(self) -> ModeSpec:
        return self._px4_mode("AUTO.LOITER") if self.is_px4 else self._ap_mode("BRAKE")

    # ------------------------------------------------------------------ modes

    def _enter_mode(self, spec: ModeSpec) -> None:
        if spec != self.mode:
            log.info("mode %s -> %s at t=%.2f", self.mode.name, spec.name, self.t_s)
        self.mode = spec
        self._mode_t = self.t_s
        p = self.state.pos_ned_m
        self._hold_pos = (p[0], p[1], p[2] if not self.state.on_ground else 0.0)
        self._alt_hold_z = p[2]
        self._rtl_phase = 0
        if spec.behaviour is not Behaviour.TAKEOFF:
            self._takeoff_z = None
        self._guided_takeoff_t = None
        self._guid_timed_out = False

    def _mode_change_refusal(self, spec: ModeSpec | None, now_s: float) -> str | None:
        """None if the mode may be entered now, else the reason."""
        if spec is None:
            return "unsupported mode"
        if spec.needs_position and not self._position_valid(now_s):
            return "no position estimate"
        if self.is_px4 and spec.name == "OFFBOARD" and not self._offboard_stream_ok(now_s):
            return "no offboard setpoint stream"
        return None

    def _request_mode(self, spec: ModeSpec | None, now_s: float) -> int:
        reason = self._mode_change_refusal(spec, now_s)
        if reason is not None:
            name = spec.name if spec else "?"
            if self.is_px4:
                self._statustext(M.MAV_SEVERITY_CRITICAL, f"Switching to {name} denied: {reason}")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self._statustext(M.MAV_SEVERITY_WARNING, f"Flight mode change failed: {reason}")
            return M.MAV_RESULT_FAILED
        assert spec is not None
        if spec != self.mode:
            self._enter_mode(spec)
        return M.MAV_RESULT_ACCEPTED

    def _offboard_stream_ok(self, now_s: float) -> bool:
        sp = self.setpoint
        if sp is None or self._sp_stream_start is None:
            return False
        return (now_s - sp.t_s <= OFFBOARD_MAX_GAP_S
                and now_s - self._sp_stream_start >= OFFBOARD_PRESTREAM_S - 1e-6)

    # ------------------------------------------------------------------ message handlers

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.config.system_id):
            return False
        return target_component is None or target_component in (0, self.config.component_id)

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        if msg.get_srcComponent() == COMPANION_COMPONENT_ID:
            self._stats.companion_heartbeat(now_s)

    def _on_command_long(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self._dispatch(Command(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent()),
                       now_s)

    def _on_command_int(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._dispatch(Command(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent()),
                       now_s)

    def _dispatch(self, cmd: Command, now_s: float) -> None:
        self._stats.commands_received += 1
        handler = self._handlers.get(cmd.command)
        if handler is None:
            self._stats.commands_unsupported += 1
            log.info("unsupported command %d", cmd.command)
            result = M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                result = handler(cmd)
            except _BadParam as exc:
                log.info("command %d denied: %s", cmd.command, exc)
                result, self._after_ack = M.MAV_RESULT_DENIED, []
            except Exception:  # a handler bug still answers, exactly once
                self._log_failure(f"command {cmd.command}")
                result, self._after_ack = M.MAV_RESULT_FAILED, []
        self._send(self._mav.command_ack_encode(cmd.command, result, 0, 0, cmd.src_system,
                                                cmd.src_component))
        after, self._after_ack = self._after_ack, []
        for m in after:
            if m == "reboot":
                self.reboot()
            else:
                self._send(m)

    def _on_set_mode(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg.target_system):
            return
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._request_mode(mode_by_custom(self.flavor, msg.custom_mode), now_s)
        else:
            result = M.MAV_RESULT_DENIED
        # ArduPilot acks SET_MODE with command = message id 11; PX4 turns it into a
        # DO_SET_MODE vehicle command, and its commander acks that (command 176)
        command = M.MAV_CMD_DO_SET_MODE if self.is_px4 else M.MAVLINK_MSG_ID_SET_MODE
        self._send(self._mav.command_ack_encode(command, result, 0, 0,
                                                msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_timesync(self, msg: Any, now_s: float) -> None:
        """A request (tc1 == 0) is answered with tc1 = our clock (simulated ns since boot, as
        PX4's and ArduPilot's boot clocks) and ts1 echoed; a reply (tc1 != 0) needs nothing."""
        if msg.tc1 != 0:
            return
        now_ns = max(1, int(round((now_s - self._boot_t) * 1e9)))
        self._send(self._mav.timesync_encode(now_ns, msg.ts1))

    def _on_request_data_stream(self, msg: Any, now_s: float) -> None:
        if self.is_px4 or not self._for_us(msg.target_system, msg.target_component):
            return  # PX4 ignores REQUEST_DATA_STREAM
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            groups = list(AP_STREAM_GROUPS)
        else:
            groups = [msg.req_stream_id] if msg.req_stream_id in AP_STREAM_GROUPS else []
        on = msg.start_stop == 1 and msg.req_message_rate > 0
        for g in groups:
            for mid in AP_STREAM_GROUPS[g]:
                self._set_stream(mid, 1.0 / msg.req_message_rate if on else None, now_s)

    def _unsupported_frame(self, msg: Any) -> None:
        self._stats.setpoints_received += 1
        self._stats.setpoints_unsupported_frame += 1
        self._stats.setpoints_rejected += 1
        kind = (msg.get_type(), msg.coordinate_frame)
        first = kind not in self._bad_frames_seen  # clients stream at 20 Hz: warn once
        self._bad_frames_seen.add(kind)
        log.log(logging.WARNING if first else logging.DEBUG,
                "%s in unsupported frame %d ignored%s", *kind,
                " (further ones logged at DEBUG)" if first else "")

    def _on_set_position_target_local_ned(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.coordinate_frame not in _LOCAL_FRAMES:
            self._unsupported_frame(msg)
            return
        self._take_setpoint(msg, (msg.x, msg.y, msg.z), now_s, msg.coordinate_frame)

    def _on_set_position_target_global_int(self, msg: Any, now_s: float) -> None:
        """lat/lon -> local NED around the origin (--home); alt per frame: GLOBAL(_INT) AMSL,
        GLOBAL_RELATIVE_ALT(_INT) above home, GLOBAL_TERRAIN_ALT(_INT) treated as relative (the
        ground is flat). Velocities and accelerations are NED already; type_mask as LOCAL_NED."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        f = msg.coordinate_frame
        if f in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            down = self.config.home.alt_m - msg.alt
        elif f in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                   M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            down = (self._home_ned[2] if self._home_ned is not None else 0.0) - msg.alt
        else:
            self._unsupported_frame(msg)
            return
        north, east, _ = geodetic_to_ned(
            self.config.home, GeoPoint(msg.lat_int / 1e7, msg.lon_int / 1e7, 0.0))
        self._take_setpoint(msg, (north, east, down), now_s)

    def _to_local(self, frame: int, pos: Vec3, vel: Vec3, acc: Vec3) -> tuple[Vec3, Vec3, Vec3]:
        """Offset/body frames -> LOCAL_NED, as ArduPilot Copter: BODY_NED and BODY_OFFSET_NED
        rotate x/y of position, velocity and acceleration by the current yaw; LOCAL_OFFSET_NED,
        BODY_NED and BODY_OFFSET_NED add the current position to the position."""
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(self.state.yaw_rad), math.sin(self.state.yaw_rad)

            def rot(v: Vec3) -> Vec3:
                return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

            pos, vel, acc = rot(pos), rot(vel), rot(acc)
        if frame != M.MAV_FRAME_LOCAL_NED:
            p = self.state.pos_ned_m
            pos = (pos[0] + p[0], pos[1] + p[1], pos[2] + p[2])
        return pos, vel, acc

    def _take_setpoint(self, msg: Any, raw_p: Vec3, now_s: float,
                       frame: int = M.MAV_FRAME_LOCAL_NED) -> None:
        """A SET_POSITION_TARGET_* with its position in `frame` (one of _LOCAL_FRAMES); the
        rest read from msg."""
        mask = msg.type_mask
        raw_v, raw_a = (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz)

        def pick(raw: Vec3, bits: tuple[int, int, int]) -> Vec3:
            if self.is_px4:  # per axis
                vals = [math.nan if mask & b else raw[i] for i, b in enumerate(bits)]
                return (vals[0], vals[1], vals[2])
            if mask & (bits[0] | bits[1] | bits[2]):  # ArduPilot: any ignore bit drops the vector
                return NAN3
            return raw

        pos, vel = pick(raw_p, _POS_BITS), pick(raw_v, _VEL_BITS)
        acc = NAN3 if mask & _FORCE_BIT else pick(raw_a, _ACC_BITS)
        pos, vel, acc = self._to_local(frame, pos, vel, acc)
        yaw = math.nan if mask & _YAW_BIT else msg.yaw
        yaw_rate = math.nan if mask & _YAW_RATE_BIT else msg.yaw_rate
        used = [raw_p[i] for i, b in enumerate(_POS_BITS) if not mask & b]
        used += [raw_v[i] for i, b in enumerate(_VEL_BITS) if not mask & b]
        used += [raw_a[i] for i, b in enumerate(_ACC_BITS) if not mask & b]
        used += [] if mask & _YAW_BIT else [msg.yaw]
        used += [] if mask & _YAW_RATE_BIT else [msg.yaw_rate]
        non_finite = not all(math.isfinite(x) for x in used)
        self._stats.setpoint(now_s, mask, pos, vel, acc, non_finite=non_finite)
        # stream liveness (PX4 offboard rules) counts every setpoint that arrives
        prev = self.setpoint.t_s if self.setpoint is not None else None
        if prev is None or now_s - prev > OFFBOARD_MAX_GAP_S or self._sp_stream_start is None:
            self._sp_stream_start = now_s
        nothing = all(not math.isfinite(x) for x in pos + vel + acc)
        if non_finite or nothing:
            self._stats.setpoints_rejected += 1
            if self.setpoint is not None:  # keep the stream alive, keep the old target
                self.setpoint = Setpoint(now_s, *self._setpoint_fields(self.setpoint))
            elif not nothing:
                log.warning("non-finite setpoint rejected")
            return
        if not self.is_px4 and self.mode.behaviour is not Behaviour.EXTERNAL:
            self._stats.setpoints_rejected += 1  # ArduPilot ignores them outside GUIDED
            return
        self.setpoint = Setpoint(now_s, mask, pos, vel, acc, yaw, yaw_rate)
        self._guid_timed_out = False

    @staticmethod
    def _setpoint_fields(sp: Setpoint) -> tuple[int, Vec3, Vec3, Vec3, float, float]:
        return (sp.type_mask, sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, sp.yaw_rad,
                sp.yaw_rate_rad_s)

    # --- mission protocol: download answered, uploads refused (see README, "Missions")

    def _mission_count(self, mission_type: int) -> int:
        """PX4: no mission. ArduPilot: one item, item 0 is home (fence and rally: none)."""
        if self.is_px4 or mission_type != M.MAV_MISSION_TYPE_MISSION:
            return 0
        return 1

    def _mission_ack(self, msg: Any, result: int, mission_type: int) -> None:
        self._send(self._mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                result, mission_type))

    def _on_mission_request_list(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mt = msg.mission_type
        self._send(self._mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                  self._mission_count(mt), mt))

    def _on_mission_request_int(self, msg: Any, now_s: float) -> None:
        self._send_mission_item(msg, as_int=True)

    def _on_mission_request(self, msg: Any, now_s: float) -> None:  # deprecated float form
        self._send_mission_item(msg, as_int=False)

    def _send_mission_item(self, msg: Any, *, as_int: bool) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        mt = msg.mission_type
        if msg.seq >= self._mission_count(mt):
            self._mission_ack(msg, M.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        p = self.state.pos_ned_m  # home not set yet: where the vehicle stands
        g = self._home_geo() or self._geo((p[0], p[1], 0.0))
        lat: float = g.lat_deg
        lon: float = g.lon_deg
        encode = self._mav.mission_item_encode
        if as_int:
            lat, lon, encode = int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), (
                self._mav.mission_item_int_encode)
        self._send(encode(msg.get_srcSystem(), msg.get_srcComponent(), msg.seq,
                          M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                          lat, lon, g.alt_m, mt))

    def _on_mission_clear_all(self, msg: Any, now_s: float) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            self._mission_ack(msg, M.MAV_MISSION_ACCEPTED, msg.mission_type)

    def _on_mission_count(self, msg: Any, now_s: float) -> None:
        """An upload: an empty one is accepted (it clears), anything else is refused."""
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.count == 0:
            self._mission_ack(msg, M.MAV_MISSION_ACCEPTED, msg.mission_type)
        else:
            log.info("mission upload of %d items refused (unsupported)", msg.count)
            self._mission_ack(msg, M.MAV_MISSION_UNSUPPORTED, msg.mission_type)

    # --- parameters

    def _param_value(self, index: int) -> Any:
        spec = self.params.spec(index)
        wire = encode_value(self.params.value_at(index), spec.param_type, self.params.encoding)
        return self._mav.param_value_encode(spec.name.encode("ascii"), wire, spec.param_type,
                                            len(self.params), index)

    def _on_param_request_list(self, msg: Any, now_s: float) -> None:
        if self._for_us(msg.target_system, msg.target_component):
            for i in range(len(self.params)):
                self._send(self._param_value(i))

    def _on_param_request_read(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(self.params):
                self._send(self._param_value(msg.param_index))
            return
        name = msg.param_id
        if name in self.params:
            self._send(self._param_value(self.params.index_of(name)))
        else:
            log.info("PARAM_REQUEST_READ of unknown %r ignored", name)

    def _on_param_set(self, msg: Any, now_s: float) -> None:
        if not self._for_us(msg.target_system, msg.target_component):
            return
        name = msg.param_id
        if name not in self.params:
            log.info("PARAM_SET of unknown %r ignored", name)
            return
        i = self.params.index_of(name)
        value = decode_value(msg.param_value, self.params.spec(i).param_type,
                             self.params.encoding)
        if not self.params.set(name, value):
            log.warning("PARAM_SET %s=%r rejected", name, value)
        self._limits = self._limits_from_params()
        self._send(self._param_value(i))

    # ------------------------------------------------------------------ commands

    def _cmd_set_message_interval(self, cmd: Command) -> int:
        mid, interval_us = _iparam(cmd, 0), cmd.params[1]
        if not math.isfinite(interval_us):
            raise _BadParam(f"param2 (interval) is {interval_us}")
        if mid not in self._generators:
            return M.MAV_RESULT_DENIED
        if interval_us < 0:
            self._set_stream(mid, None, self.t_s)
        elif interval_us == 0:
            defaults = PX4_DEFAULT_STREAMS_HZ if self.is_px4 else AP_DEFAULT_STREAMS_HZ
            self._set_stream(mid, 1.0 / defaults.get(mid, FALLBACK_RATE_HZ), self.t_s)
        else:
            self._set_stream(mid, interval_us / 1e6, self.t_s)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, cmd: Command) -> int:
        mid = _iparam(cmd, 0)
        if mid not in self._generators:
            interval = 0
        else:
            s = self._streams.get(mid)
            interval = -1 if s is None else int(s.interval_s * 1e6)
        self._after_ack.append(self._mav.message_interval_encode(mid, interval))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, cmd: Command) -> int:
        mid = _iparam(cmd, 0)
        gen = self._generators.get(mid)
        if gen is None:
            return M.MAV_RESULT_DENIED
        msg = gen()
        if msg is None:  # e.g. HOME_POSITION before home is set
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._after_ack.append(msg)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_capabilities(self, cmd: Command) -> int:
        if cmd.params[0] != 1:
            return M.MAV_RESULT_ACCEPTED
        self._after_ack.append(self._msg_autopilot_version())
        return M.MAV_RESULT_ACCEPTED

    def _deny(self, text: str) -> int:
        if self.is_px4:
            self._statustext(M.MAV_SEVERITY_CRITICAL, text)
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._statustext(M.MAV_SEVERITY_CRITICAL, text)
        return M.MAV_RESULT_FAILED

    def _cmd_arm_disarm(self, cmd: Command) -> int:
        force = abs(cmd.params[1] - FORCE_MAGIC) < 0.5
        if cmd.params[0] == 1.0:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED
            if not force:
                if not self._position_valid(self.t_s):
                    return self._deny("Arming denied: no position estimate" if self.is_px4
                                      else "PreArm: Need Position Estimate")
                if self.is_px4 and self.mode.name == "OFFBOARD" and not self._offboard_stream_ok(
                        self.t_s):
                    return self._deny("Arming denied: no offboard signal")
                if self.mode.behaviour in (Behaviour.RTL, Behaviour.LAND, Behaviour.DESCEND):
                    return self._deny("Arming denied: mode not armable" if self.is_px4
                                      else "Arm: Mode not armable")
            self._arm(self.t_s)
            return M.MAV_RESULT_ACCEPTED
        if cmd.params[0] == 0.0:
            if not self.armed:
                return M.MAV_RESULT_ACCEPTED
            if not self.state.on_ground and not force:
                return self._deny("Disarming denied: not landed" if self.is_px4
                                  else "Disarm: vehicle in air")
            self._disarm("commanded")
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _arm(self, t_s: float) -> None:
        self.armed = True
        self._arm_t = t_s
        self._ground_since = t_s
        self._has_flown = False
        p = self.state.pos_ned_m
        self._home_ned = (p[0], p[1], 0.0 if self.state.on_ground else p[2])
        self._hold_pos = self._home_ned if self.state.on_ground else p
        self._statustext(M.MAV_SEVERITY_INFO, "Armed by external command" if self.is_px4
                         else "Arming motors")

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._takeoff_z = None
        self._guided_takeoff_t = None
        log.info("disarmed (%s) at t=%.2f", why, self.t_s)
        self._statustext(M.MAV_SEVERITY_INFO, f"Disarmed ({why})" if self.is_px4 else "Disarming")

    def _cmd_takeoff(self, cmd: Command) -> int:
        if not self.armed:
            return self._deny("Takeoff denied: disarmed" if self.is_px4
                              else "Takeoff: vehicle not armed")
        if not self._position_valid(self.t_s):
            return self._deny("Takeoff denied: no position estimate")
        ground_z = self._home_ned[2] if self._home_ned is not None else 0.0
        p7 = cmd.params[6]
        if self.is_px4:
            min_rel = self.params.get("MIS_TAKEOFF_ALT")
            rel = max(p7 - self.config.home.alt_m, min_rel) if math.isfinite(p7) else min_rel
            self._enter_mode(self._px4_mode("AUTO.TAKEOFF"))
            self._takeoff_z = ground_z - rel
            return M.MAV_RESULT_ACCEPTED
        if self.mode.name != "GUIDED":
            return self._deny("Takeoff: not in GUIDED mode")
        if not self.state.on_ground:
            return self._deny("Takeoff: already flying")
        if not (math.isfinite(p7) and p7 > 0.0):
            return M.MAV_RESULT_DENIED
        self._takeoff_z = self.state.pos_ned_m[2] - p7
        self._guided_takeoff_t = self.t_s
        p = self.state.pos_ned_m
        self._hold_pos = (p[0], p[1], self._takeoff_z)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_land(self, cmd: Command) -> int:
        return self._request_mode(self._px4_mode("AUTO.LAND") if self.is_px4
                                  else self._ap_mode("LAND"), self.t_s)

    def _cmd_rtl(self, cmd: Command) -> int:
        if self._home_ned is None:
            return self._deny("Return denied: no home position")
        return self._request_mode(self._px4_mode("AUTO.RTL") if self.is_px4
                                  else self._ap_mode("RTL"), self.t_s)

    def _cmd_do_set_mode(self, cmd: Command) -> int:
        base = _iparam(cmd, 0)
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        if self.is_px4:
            main, sub = _iparam(cmd, 1), _iparam(cmd, 2)
            custom = (sub << 24) | (main << 16)
        else:
            custom = _iparam(cmd, 1)
        return self._request_mode(mode_by_custom(self.flavor, custom), self.t_s)

    def _cmd_reboot(self, cmd: Command) -> int:
        if _iparam(cmd, 0) != 1:
            return M.MAV_RESULT_DENIED
        if self.armed:
            return self._deny("Reboot denied: armed")
        self._after_ack.append("reboot")
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ streams

    def _set_stream(self, mid: int, interval_s: float | None, now_s: float) -> None:
        if interval_s is None or not math.isfinite(interval_s) or interval_s <= 0:
            self._streams.pop(mid, None)
        else:
            self._streams[mid] = _Stream(interval_s, now_s)

    def _emit_streams(self, now_s: float) -> None:
        for mid, s in list(self._streams.items()):
            if now_s + 1e-9 >= s.next_t_s:
                msg = self._generators[mid]()
                if msg is not None:
                    self._send(msg)
                s.next_t_s += s.interval_s
                if s.next_t_s < now_s:  # fell behind: do not burst
                    s.next_t_s = now_s + s.interval_s

    # ------------------------------------------------------------------ physics / timers

    def step(self, now_s: float, dt_s: float) -> None:
        """Advance to now_s (one physics step of dt_s) and emit what is due."""
        self.t_s = now_s
        if self.signer is not None:
            self.signer.advance(now_s)
        while self._pending_reboots and self._pending_reboots[0] <= now_s:
            self._pending_reboots.pop(0)
            self.reboot()
        while self._pending_pilot and self._pending_pilot[0][0] <= now_s:
            self.set_pilot_mode(self._pending_pilot.pop(0)[1])
        self._check_position(now_s)
        self._check_failsafes(now_s)
        ref, limits = self._reference(now_s)
        self.state = dynamics.step(self.state, ref, dt_s, limits=limits, gains=self._gains,
                                   wind_ned_m_s=self.config.wind_ned_m_s)
        v = self.state.vel_ned_m_s
        self._stats.max_flown_speed = max(self._stats.max_flown_speed, math.sqrt(
            v[0] ** 2 + v[1] ** 2 + v[2] ** 2))
        self._update_landed(now_s)
        self._emit_streams(now_s)

    def _check_position(self, now_s: float) -> None:
        valid = self._position_valid(now_s)
        if valid and not self._was_pos_valid:
            if self._home_ned is None:
                p = self.state.pos_ned_m
                self._home_ned = (p[0], p[1], 0.0 if self.state.on_ground else p[2])
                if not self.is_px4:  # ArduPilot announces origin and home once
                    self._statustext(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
                    for gen in (self._msg_gps_global_origin, self._msg_home_position):
                        m = gen()
                        if m is not None:
                            self._send(m)
        elif not valid and self._was_pos_valid and self._gps_lost(now_s):
            self._pos_lost_t = now_s
        if valid:
            self._pos_lost_t = None
        elif self._pos_lost_t is not None and (  # PX4 waits COM_POS_FS_DELAY, ArduPilot does not
                not self.is_px4 or now_s - self._pos_lost_t >= self.params.get("COM_POS_FS_DELAY")):
            self._pos_lost_t = None
            self._position_lost()
        self._was_pos_valid = valid

    def _position_lost(self) -> None:
        flying = self.armed and not self.state.on_ground
        if not flying or self.mode.behaviour in (Behaviour.ALT_HOLD, Behaviour.DESCEND):
            return
        if self.is_px4:
            self._statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: no position, Descend")
            self._enter_mode(PX4_DESCEND)
        else:
            self._statustext(M.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND mode")
            land = self._ap_mode("LAND")
            self._enter_mode(ModeSpec(land.name, land.custom_mode, Behaviour.DESCEND, False,
                                      land.base_flags))

    def _check_failsafes(self, now_s: float) -> None:
        if self.is_px4 and self.mode.name == "OFFBOARD":
            last = self.setpoint.t_s if self.setpoint is not None else self._mode_t
            if now_s - last > self.params.get("COM_OF_LOSS_T"):
                self._offboard_lost()
        if self.armed and self._ground_since is not None:
            if self._has_flown:  # landed: disarm shortly after touchdown
                delay = self.params.get("COM_DISARM_LAND") if self.is_px4 else 1.0
            else:  # armed but never took off
                delay = (self.params.get("COM_DISARM_PRFLT") if self.is_px4
                         else self.params.get("DISARM_DELAY"))
            if delay > 0 and now_s - self._ground_since > delay:
                self._disarm("landed" if self._has_flown else "auto preflight disarming")

    def _offboard_lost(self) -> None:
        action = int(self.params.get("COM_OBL_RC_ACT"))
        names = {3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER"}
        if action in names and self._home_ned is None and action == 3:
            action = 4
        if action in names:
            spec = self._px4_mode(names[action])
            what = {3: "Return", 4: "Land", 5: "Hold"}[action]
        elif action in (6, 7):
            spec, what = self._px4_mode("AUTO.LOITER"), "Terminate" if action == 6 else "Disarm"
        else:  # 0 Position, 1 Altitude, 2 Manual: all need RC; without RC PX4 ends in Descend
            spec, what = PX4_DESCEND, "Descend"
        self._statustext(M.MAV_SEVERITY_CRITICAL,
                         f"Failsafe activated: no offboard signal, {what}")
        self._enter_mode(spec)
        if action in (6, 7) and self.armed:
            self._disarm("failsafe")

    def _reference(self, now_s: float) -> tuple[Reference | None, Limits]:
        limits = self._limits
        if not self.armed:
            return None, limits
        p = self.state.pos_ned_m
        b = self.mode.behaviour
        if b is Behaviour.TAKEOFF and self._takeoff_z is None:
            b = Behaviour.HOLD
        if b is Behaviour.EXTERNAL:
            return self._external_reference(now_s, limits)
        if b is Behaviour.HOLD:
            if self.state.on_ground and self._hold_pos[2] >= 0.0:
                return Reference.hold((p[0], p[1], 0.0)), limits
            return Reference.hold(self._hold_pos), limits
        if b is Behaviour.ALT_HOLD:
            if self.state.on_ground:
                return Reference.hold((p[0], p[1], 0.0)), limits
            return Reference(pos_ned_m=(math.nan, math.nan, self._alt_hold_z),
                             free_horizontal=True), limits
        if b is Behaviour.TAKEOFF:
            z_to = self._takeoff_z
            assert z_to is not None
            if abs(p[2] - z_to) < TAKEOFF_DONE_TOL_M:
                self._enter_mode(self._px4_mode("AUTO.LOITER"))
                self._hold_pos = (p[0], p[1], z_to)
                return Reference.hold(self._hold_pos), limits
            tko = self.params.get("MPC_TKO_SPEED")
            return (Reference.hold((self._hold_pos[0], self._hold_pos[1], z_to)),
                    Limits(limits.max_speed_h_m_s, min(tko, limits.max_speed_up_m_s),
                           limits.max_speed_down_m_s, limits.max_accel_h_m_s2,
                           limits.max_accel_v_m_s2))
        if b in (Behaviour.LAND, Behaviour.DESCEND):
            return self._land_reference(b is Behaviour.DESCEND), limits
        if b is Behaviour.RTL:
            return self._rtl_reference(), limits
        return Reference.hold(p), limits  # pragma: no cover - all behaviours handled

    def _land_speed(self) -> float:
        if self.is_px4:
            return self.params.get("MPC_LAND_SPEED")
        return self.params.get("LAND_SPEED") / 100.0

    def _land_reference(self, free: bool) -> Reference:
        ground_z = 0.0
        height = ground_z - self.state.pos_ned_m[2]
        vz = (self._limits.max_speed_down_m_s if (height > LAND_FAST_ABOVE_M and not free)
              else self._land_speed())
        if free:
            return Reference(vel_ned_m_s=(math.nan, math.nan, vz), free_horizontal=True)
        return Reference(pos_ned_m=(self._hold_pos[0], self._hold_pos[1], math.nan),
                         vel_ned_m_s=(0.0, 0.0, vz))

    def _rtl_reference(self) -> Reference:
        home = self._home_ned or (0.0, 0.0, 0.0)
        p = self.state.pos_ned_m
        rtl_alt = (self.params.get("RTL_RETURN_ALT") if self.is_px4
                   else self.params.get("RTL_ALT") / 100.0)
        z_ret = min(self._hold_pos[2], home[2] - rtl_alt)
        if self._rtl_phase == 0:  # climb
            if abs(p[2] - z_ret) < 0.5:
                self._rtl_phase = 1
            return Reference.hold((self._hold_pos[0], self._hold_pos[1], z_ret))
        if self._rtl_phase == 1:  # return
            if math.hypot(p[0] - home[0], p[1] - home[1]) < 0.5:
                self._rtl_phase = 2
                self._hold_pos = (home[0], home[1], p[2])
            return Reference.hold((home[0], home[1], z_ret))
        return self._land_reference(False)

    def _external_reference(self, now_s: float, limits: Limits) -> tuple[Reference, Limits]:
        p = self.state.pos_ned_m
        sp = self.setpoint
        if not self.is_px4:
            if self._takeoff_z is not None:  # guided takeoff, until a newer setpoint arrives
                if sp is None or sp.t_s < (self._guided_takeoff_t or 0.0):
                    if abs(p[2] - self._takeoff_z) < TAKEOFF_DONE_TOL_M:
                        self._takeoff_z = None
                    return Reference.hold(self._hold_pos), limits
                self._takeoff_z = None
            if self.state.on_ground:  # horizontal setpoints need a takeoff first
                return Reference.hold((p[0], p[1], 0.0)), limits
            if sp is None or sp.t_s < (self._guided_takeoff_t or 0.0):
                return Reference.hold(self._hold_pos), limits
            if now_s - sp.t_s > self.params.get("GUID_TIMEOUT") and sp.has_vel_or_acc:
                if not self._guid_timed_out:  # zero velocity/acceleration, hold the target
                    self._guid_timed_out = True
                    self._hold_pos = (sp.pos_ned_m if all(math.isfinite(x) for x in sp.pos_ned_m)
                                      else p)
                return Reference.hold(self._hold_pos), limits
        elif sp is None:
            return Reference.hold(self._hold_pos), limits
        assert sp is not None
        return Reference(pos_ned_m=sp.pos_ned_m, vel_ned_m_s=sp.vel_ned_m_s,
                         acc_ned_m_s2=sp.acc_ned_m_s2, yaw_rad=sp.yaw_rad,
                         yaw_rate_rad_s=sp.yaw_rate_rad_s), limits

    def _update_landed(self, now_s: float) -> None:
        on_ground = self.state.on_ground and abs(self.state.vel_ned_m_s[2]) < 0.1
        if not on_ground:
            self._ground_since = None
            if self.armed and self.state.pos_ned_m[2] < -0.5:
                self._has_flown = True
        elif self._ground_since is None:
            self._ground_since = now_s
        b = self.mode.behaviour
        if on_ground:
            self.landed_state = _LANDED_ON_GROUND
        elif self.armed and (self._takeoff_z is not None):
            self.landed_state = _LANDED_TAKEOFF
        elif self.armed and b in (Behaviour.LAND, Behaviour.DESCEND) or (
                b is Behaviour.RTL and self._rtl_phase == 2):
            self.landed_state = _LANDED_LANDING
        else:
            self.landed_state = _LANDED_IN_AIR

    # ------------------------------------------------------------------ message builders

    def _msg_heartbeat(self) -> Any:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | self.mode.base_flags
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.armed:
            status = M.MAV_STATE_ACTIVE
        elif not self.is_px4 and not self._position_valid(self.t_s) and (
                self.t_s - self._boot_t) < 2.0:
            status = M.MAV_STATE_BOOT
        else:
            status = M.MAV_STATE_STANDBY
        autopilot = M.MAV_AUTOPILOT_PX4 if self.is_px4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA
        return self._mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, autopilot, base,
                                          self.mode.custom_mode, status, 3)

    def _msg_sys_status(self) -> Any:
        health = _SENSORS_PRESENT
        if not self._position_valid(self.t_s):
            health &= ~_NEEDS_POSITION
        remaining = self._battery_remaining()
        return self._mav.sys_status_encode(_SENSORS_PRESENT, _SENSORS_PRESENT, health, 200,
                                           16200, 500 if self.armed else 50, remaining,
                                           0, 0, 0, 0, 0, 0)

    def _battery_remaining(self) -> int:
        used = (self.t_s - self._arm_t) * 0.05 if self.armed else 0.0
        return max(0, int(round(100.0 - used)))

    def _msg_battery_status(self) -> Any:
        return self._mav.battery_status_encode(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767,
            [16200] + [65535] * 9, 500 if self.armed else 50, -1, -1,
            self._battery_remaining(), 0, M.MAV_BATTERY_CHARGE_STATE_OK)

    def _msg_extended_sys_state(self) -> Any:
        return self._mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, self.landed_state)

    def _msg_local_position_ned(self) -> Any:
        if not self._position_valid(self.t_s):
            return None
        p = self._reported_pos()
        v = self.state.vel_ned_m_s
        return self._mav.local_position_ned_encode(self.time_boot_ms, p[0], p[1], p[2],
                                                   v[0], v[1], v[2])

    def _msg_global_position_int(self) -> Any:
        if not self._position_valid(self.t_s):
            return None
        p = self._reported_pos()
        g = self._geo(p)
        v = self.state.vel_ned_m_s
        home = self._home_ned or (0.0, 0.0, 0.0)
        hdg = int(round(math.degrees(self.state.yaw_rad) * 100.0)) % 36000
        return self._mav.global_position_int_encode(
            self.time_boot_ms, int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)),
            int(round(g.alt_m * 1000.0)), int(round((home[2] - p[2]) * 1000.0)),
            _clamp_int(v[0] * 100, -32768, 32767), _clamp_int(v[1] * 100, -32768, 32767),
            _clamp_int(v[2] * 100, -32768, 32767), hdg)

    def _msg_attitude(self) -> Any:
        roll, pitch = dynamics.attitude_from_accel(self.state)
        return self._mav.attitude_encode(self.time_boot_ms, roll, pitch, self.state.yaw_rad,
                                         0.0, 0.0, 0.0)

    def _msg_home_position(self) -> Any:
        g = self._home_geo()
        if g is None or self._home_ned is None:
            return None
        # PX4 sends home's local position; ArduPilot's send_home_position() passes x = y = z = 0
        # (its local frame is the EKF origin, announced by GPS_GLOBAL_ORIGIN)
        h = self._home_ned if self.is_px4 else (0.0, 0.0, 0.0)
        return self._mav.home_position_encode(
            int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), int(round(g.alt_m * 1000)),
            h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            int((self.t_s - self._boot_t) * 1e6))

    def _msg_gps_global_origin(self) -> Any:
        if self._home_ned is None:
            return None
        g = self.config.home
        return self._mav.gps_global_origin_encode(int(round(g.lat_deg * 1e7)),
                                                  int(round(g.lon_deg * 1e7)),
                                                  int(round(g.alt_m * 1000)),
                                                  int((self.t_s - self._boot_t) * 1e6))

    def _msg_gps_raw_int(self) -> Any:
        t_us = int((self.t_s - self._boot_t) * 1e6)
        if self._gps_lost(self.t_s):
            return self._mav.gps_raw_int_encode(t_us, M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535,
                                                65535, 0, 0, 0)
        g = self._geo(self._reported_pos())
        v = self.state.vel_ned_m_s
        speed = math.hypot(v[0], v[1])
        cog = int(round(math.degrees(math.atan2(v[1], v[0])) * 100.0)) % 36000
        fix = M.GPS_FIX_TYPE_3D_FIX if self._position_valid(self.t_s) else M.GPS_FIX_TYPE_2D_FIX
        alt_mm = int(round(g.alt_m * 1000))
        return self._mav.gps_raw_int_encode(
            t_us, fix, int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7)), alt_mm, 70, 110,
            _clamp_int(speed * 100, 0, 65534), cog, 10, alt_mm, int(GPS_H_ACC_M * 1000),
            int(GPS_V_ACC_M * 1000), 400, 0, 0)

    def _msg_altitude(self) -> Any:
        if not self._position_valid(self.t_s):
            return None
        z = self._reported_pos()[2]
        home_z = self._home_ned[2] if self._home_ned is not None else 0.0
        amsl = self.config.home.alt_m - z
        return self._mav.altitude_encode(int((self.t_s - self._boot_t) * 1e6), amsl, amsl, -z,
                                         home_z - z, -z, -z)

    def _msg_position_target(self) -> Any:
        sp = self.setpoint
        if sp is None:
            return None

        def out(x: float) -> float:
            return x if math.isfinite(x) else (math.nan if self.is_px4 else 0.0)

        return self._mav.position_target_local_ned_encode(
            self.time_boot_ms, M.MAV_FRAME_LOCAL_NED, sp.type_mask,
            *(out(x) for x in sp.pos_ned_m + sp.vel_ned_m_s + sp.acc_ned_m_s2),
            out(sp.yaw_rad), out(sp.yaw_rate_rad_s))

    def _msg_ekf_status(self) -> Any:
        since = self.t_s - self._boot_t
        delay = self.config.effective_ekf_delay_s
        if self._gps_lost(self.t_s):
            flags = _EKF_ALIGNING | M.EKF_GPS_GLITCHING
        elif since >= delay:
            flags = _EKF_GOOD
        elif since >= delay / 2.0:
            flags = _EKF_ALIGNING
        else:
            flags = M.EKF_UNINITIALIZED
        return self._mav.ekf_status_report_encode(flags, 0.05, 0.05, 0.05, 0.05, 0.0, 0.0)

    def _msg_estimator_status(self) -> Any:
        """PX4's ESTIMATOR_STATUS: flags 0 (uninitialised) for the first half of the EKF delay,
        then attitude and height only (constant position mode), then the absolute horizontal
        position (POS_HORIZ_ABS, PRED_POS_HORIZ_ABS, ...) while the position is valid; with the
        GPS lost, back to constant position mode with GPS_GLITCH. Accuracies: the GPS receiver's
        (or --pos-noise if larger) while the flag for that axis is set, else
        NO_POSITION_ACCURACY_M."""
        since = self.t_s - self._boot_t
        if self._gps_lost(self.t_s):
            flags = _EST_ALIGNING | M.ESTIMATOR_GPS_GLITCH
        elif self._position_valid(self.t_s):
            flags = _EST_GOOD
        elif since >= self.config.effective_ekf_delay_s / 2.0:
            flags = _EST_ALIGNING
        else:
            flags = 0
        noise = self.config.pos_noise_m
        horiz = bool(flags & M.ESTIMATOR_POS_HORIZ_ABS)
        h_acc = max(GPS_H_ACC_M, noise) if horiz else NO_POSITION_ACCURACY_M
        v_acc = (max(GPS_V_ACC_M, noise) if flags & M.ESTIMATOR_POS_VERT_ABS
                 else NO_POSITION_ACCURACY_M)
        gps_ratio = 0.1 if horiz else 0.0  # innovation test ratios (< 1 passes); 0: not fused
        return self._mav.estimator_status_encode(
            int(since * 1e6), flags, gps_ratio, gps_ratio, 0.1 if flags else 0.0,
            0.05 if flags else 0.0, 0.0, 0.0, h_acc, v_acc)

    def _msg_autopilot_version(self) -> Any:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
        if self.is_px4:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (16 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        else:
            caps |= M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (7 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_DEV
        return self._mav.autopilot_version_encode(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5349544C4D4F434B + self.config.system_id, [0] * 18)
