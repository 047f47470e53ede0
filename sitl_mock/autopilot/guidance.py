"""Guidance: the setpoints a companion sends, the targets of each mode, and the reference the
flight controller tracks.

Setpoints: SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED and
BODY_OFFSET_NED; SET_POSITION_TARGET_GLOBAL_INT in the GLOBAL frames, converted to local NED;
type_mask ignore bits per flavour; non-finite and unsupported-frame setpoints counted and not
flown; PX4's offboard signal (when the last setpoint arrived, for the OFFBOARD rules).
Targets: the position held, the altitude held, the takeoff altitude and the RTL phase, all
re-captured when a mode is entered (`enter_mode`). `reference()` turns mode, targets and
setpoint into a `dynamics.Reference`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.autopilot.vehicle import Vehicle
from sitl_mock.config import Flavour
from sitl_mock.dynamics import NAN3, Limits, Reference, Vec3
from sitl_mock.flavours import Behaviour, ModeSpec, mode_named
from sitl_mock.geo import GeoPoint, geodetic_to_ned

log = logging.getLogger(__name__)

M = mavlink2
TAKEOFF_DONE_TOL_M = 0.3
LAND_FAST_ABOVE_M = 10.0  # above this height LAND descends at the descent limit

# type_mask ignore bits (POSITION_TARGET_TYPEMASK)
_POS_BITS = (1, 2, 4)
_VEL_BITS = (8, 16, 32)
_ACC_BITS = (64, 128, 256)
_FORCE_BIT = 512
_YAW_BIT = 1024
_YAW_RATE_BIT = 2048

# SET_POSITION_TARGET_LOCAL_NED frames flown (see Guidance._to_local)
_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                 M.MAV_FRAME_BODY_OFFSET_NED)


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


def _setpoint_fields(sp: Setpoint) -> tuple[int, Vec3, Vec3, Vec3, float, float]:
    return (sp.type_mask, sp.pos_ned_m, sp.vel_ned_m_s, sp.acc_ned_m_s2, sp.yaw_rad,
            sp.yaw_rate_rad_s)


class Guidance:
    """The latest setpoint and the per-mode targets of one autopilot."""

    def __init__(self, vehicle: Vehicle) -> None:
        self._v = vehicle
        self._bad_frames_seen: set[tuple[str, int]] = set()  # unsupported setpoint frames
        self.boot()

    def boot(self) -> None:
        p = self._v.state.pos_ned_m
        self._hold_pos: Vec3 = p
        self._alt_hold_z = p[2]
        self._takeoff_z: float | None = None
        self._guided_takeoff_t: float | None = None
        self._rtl_phase = 0
        self.setpoint: Setpoint | None = None
        # PX4: when the last setpoint that counts as an offboard signal arrived (see
        # `offboard_available`), and whether it commanded position or velocity
        self.offboard_signal_t: float | None = None
        self._offboard_signal_needs_position = False
        self._guid_timed_out = False

    # ------------------------------------------------------------------ modes and targets

    def enter_mode(self, spec: ModeSpec) -> None:
        """Switch to `spec` (no checks); the targets are re-captured from where the vehicle is."""
        v = self._v
        if spec != v.mode:
            log.info("mode %s -> %s at t=%.2f", v.mode.name, spec.name, v.t_s)
        v.mode = spec
        v.mode_t = v.t_s
        p = v.state.pos_ned_m
        self._hold_pos = (p[0], p[1], p[2] if not v.state.on_ground else 0.0)
        self._alt_hold_z = p[2]
        self._rtl_phase = 0
        if spec.behaviour is not Behaviour.TAKEOFF:
            self._takeoff_z = None
        self._guided_takeoff_t = None
        self._guid_timed_out = False

    def hold_at(self, pos: Vec3) -> None:
        self._hold_pos = pos

    def start_px4_takeoff(self, z_m: float) -> None:
        """AUTO.TAKEOFF: climb to down = z_m, then AUTO.LOITER."""
        self.enter_mode(mode_named(Flavour.PX4, "AUTO.TAKEOFF"))
        self._takeoff_z = z_m

    def start_guided_takeoff(self, z_m: float) -> None:
        """ArduPilot's NAV_TAKEOFF in GUIDED: climb to down = z_m; a newer setpoint takes over."""
        v = self._v
        self._takeoff_z = z_m
        self._guided_takeoff_t = v.t_s
        p = v.state.pos_ned_m
        self._hold_pos = (p[0], p[1], self._takeoff_z)

    def cancel_takeoff(self) -> None:
        self._takeoff_z = None
        self._guided_takeoff_t = None

    @property
    def taking_off(self) -> bool:
        return self._takeoff_z is not None

    @property
    def rtl_landing(self) -> bool:
        """RTL has reached home and descends."""
        return self._rtl_phase == 2

    def offboard_available(self, now_s: float) -> bool:
        """PX4: is there an offboard signal now, i.e. did a setpoint arrive within COM_OF_LOSS_T?

        As PX4's OffboardChecks::checkAndReport
        (src/modules/commander/HealthAndArmingChecks/checks/offboardCheck.cpp): the offboard
        control mode is available while `now < last offboard_control_mode + COM_OF_LOSS_T`,
        and not if it commands position or velocity without a valid local position/velocity;
        otherwise `offboard_control_signal_lost` is set, which the OFFBOARD mode requirement
        (checks/modeCheck.cpp, "No offboard signal") turns into a refused switch, a refused arm
        and, in OFFBOARD, the offboard-loss failsafe. No minimum stream duration or rate: one
        setpoint just before the switch is enough (MAVSDK's offboard example does exactly
        that)."""
        t = self.offboard_signal_t
        # a setpoint that arrived after the last physics step (commands are judged at the
        # step's time) is as recent as can be: age 0, not negative
        if t is None or not max(now_s - t, 0.0) < self._v.params.get("COM_OF_LOSS_T"):
            return False
        return not self._offboard_signal_needs_position or self._v.position_valid(now_s)

    # ------------------------------------------------------------------ setpoint messages

    def _unsupported_frame(self, msg: Any) -> None:
        rec = self._v.recorder
        rec.setpoints_received += 1
        rec.setpoints_unsupported_frame += 1
        rec.setpoints_rejected += 1
        kind = (msg.get_type(), msg.coordinate_frame)
        first = kind not in self._bad_frames_seen  # clients stream at 20 Hz: warn once
        self._bad_frames_seen.add(kind)
        log.log(logging.WARNING if first else logging.DEBUG,
                "%s in unsupported frame %d ignored%s", *kind,
                " (further ones logged at DEBUG)" if first else "")

    def on_set_position_target_local_ned(self, msg: Any, now_s: float) -> None:
        if not self._v.for_us(msg.target_system, msg.target_component):
            return
        if msg.coordinate_frame not in _LOCAL_FRAMES:
            self._unsupported_frame(msg)
            return
        self._take_setpoint(msg, (msg.x, msg.y, msg.z), now_s, msg.coordinate_frame)

    def on_set_position_target_global_int(self, msg: Any, now_s: float) -> None:
        """lat/lon -> local NED around the origin (--home); alt per frame: GLOBAL(_INT) AMSL,
        GLOBAL_RELATIVE_ALT(_INT) above home, GLOBAL_TERRAIN_ALT(_INT) treated as relative (the
        ground is flat). Velocities and accelerations are NED already; type_mask as LOCAL_NED."""
        v = self._v
        if not v.for_us(msg.target_system, msg.target_component):
            return
        f = msg.coordinate_frame
        if f in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            down = v.config.home.alt_m - msg.alt
        elif f in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                   M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            down = (v.home_ned[2] if v.home_ned is not None else 0.0) - msg.alt
        else:
            self._unsupported_frame(msg)
            return
        north, east, _ = geodetic_to_ned(
            v.config.home, GeoPoint(msg.lat_int / 1e7, msg.lon_int / 1e7, 0.0))
        self._take_setpoint(msg, (north, east, down), now_s)

    def _to_local(self, frame: int, pos: Vec3, vel: Vec3, acc: Vec3) -> tuple[Vec3, Vec3, Vec3]:
        """Offset/body frames -> LOCAL_NED, as ArduPilot Copter: BODY_NED and BODY_OFFSET_NED
        rotate x/y of position, velocity and acceleration by the current yaw; LOCAL_OFFSET_NED,
        BODY_NED and BODY_OFFSET_NED add the current position to the position."""
        state = self._v.state
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)

            def rot(v: Vec3) -> Vec3:
                return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

            pos, vel, acc = rot(pos), rot(vel), rot(acc)
        if frame != M.MAV_FRAME_LOCAL_NED:
            p = state.pos_ned_m
            pos = (pos[0] + p[0], pos[1] + p[1], pos[2] + p[2])
        return pos, vel, acc

    def _take_setpoint(self, msg: Any, raw_p: Vec3, now_s: float,
                       frame: int = M.MAV_FRAME_LOCAL_NED) -> None:
        """A SET_POSITION_TARGET_* with its position in `frame` (one of _LOCAL_FRAMES); the
        rest read from msg."""
        v = self._v
        mask = msg.type_mask
        raw_v, raw_a = (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz)

        def pick(raw: Vec3, bits: tuple[int, int, int]) -> Vec3:
            if v.is_px4:  # per axis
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
        v.recorder.setpoint(now_s, mask, pos, vel, acc, non_finite=non_finite)
        if v.is_px4:
            self._offboard_signal(now_s, pos, vel, acc)
        nothing = all(not math.isfinite(x) for x in pos + vel + acc)
        if non_finite or nothing:
            v.recorder.setpoints_rejected += 1
            if self.setpoint is not None:  # keep the stream alive, keep the old target
                self.setpoint = Setpoint(now_s, *_setpoint_fields(self.setpoint))
            elif not nothing:
                log.warning("non-finite setpoint rejected")
            return
        if not v.is_px4 and v.mode.behaviour is not Behaviour.EXTERNAL:
            v.recorder.setpoints_rejected += 1  # ArduPilot ignores them outside GUIDED
            return
        self.setpoint = Setpoint(now_s, mask, pos, vel, acc, yaw, yaw_rate)
        self._guid_timed_out = False

    def _offboard_signal(self, now_s: float, pos: Vec3, vel: Vec3, acc: Vec3) -> None:
        """PX4's MavlinkReceiver::handle_message_set_position_target_local_ned (and _global_int),
        src/modules/mavlink/mavlink_receiver.cpp, publishes offboard_control_mode with each
        setpoint, in any mode: position / velocity / acceleration set where that vector, after
        the type_mask, is not all NaN; a setpoint with none of them publishes nothing. That
        message's timestamp is what the offboard check compares with COM_OF_LOSS_T."""
        def used(vec: Vec3) -> bool:
            return not all(math.isnan(x) for x in vec)

        if used(pos) or used(vel) or used(acc):
            self.offboard_signal_t = now_s
            self._offboard_signal_needs_position = used(pos) or used(vel)

    # ------------------------------------------------------------------ reference

    def reference(self, now_s: float) -> tuple[Reference | None, Limits]:
        """What the flight controller tracks now (None: disarmed) and the limits it flies by."""
        v = self._v
        limits = v.limits
        if not v.armed:
            return None, limits
        p = v.state.pos_ned_m
        b = v.mode.behaviour
        if b is Behaviour.TAKEOFF and self._takeoff_z is None:
            b = Behaviour.HOLD
        if b is Behaviour.EXTERNAL:
            return self._external_reference(now_s, limits)
        if b is Behaviour.HOLD:
            if v.state.on_ground and self._hold_pos[2] >= 0.0:
                return Reference.hold((p[0], p[1], 0.0)), limits
            return Reference.hold(self._hold_pos), limits
        if b is Behaviour.ALT_HOLD:
            if v.state.on_ground:
                return Reference.hold((p[0], p[1], 0.0)), limits
            return Reference(pos_ned_m=(math.nan, math.nan, self._alt_hold_z),
                             free_horizontal=True), limits
        if b is Behaviour.TAKEOFF:
            z_to = self._takeoff_z
            assert z_to is not None
            if abs(p[2] - z_to) < TAKEOFF_DONE_TOL_M:
                self.enter_mode(mode_named(Flavour.PX4, "AUTO.LOITER"))
                self._hold_pos = (p[0], p[1], z_to)
                return Reference.hold(self._hold_pos), limits
            tko = v.params.get("MPC_TKO_SPEED")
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
        v = self._v
        if v.is_px4:
            return v.params.get("MPC_LAND_SPEED")
        return v.params.get("LAND_SPEED") / 100.0

    def _land_reference(self, free: bool) -> Reference:
        ground_z = 0.0
        height = ground_z - self._v.state.pos_ned_m[2]
        vz = (self._v.limits.max_speed_down_m_s if (height > LAND_FAST_ABOVE_M and not free)
              else self._land_speed())
        if free:
            return Reference(vel_ned_m_s=(math.nan, math.nan, vz), free_horizontal=True)
        return Reference(pos_ned_m=(self._hold_pos[0], self._hold_pos[1], math.nan),
                         vel_ned_m_s=(0.0, 0.0, vz))

    def _rtl_reference(self) -> Reference:
        v = self._v
        home = v.home_ned or (0.0, 0.0, 0.0)
        p = v.state.pos_ned_m
        rtl_alt = (v.params.get("RTL_RETURN_ALT") if v.is_px4
                   else v.params.get("RTL_ALT") / 100.0)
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
        v = self._v
        p = v.state.pos_ned_m
        sp = self.setpoint
        if not v.is_px4:
            if self._takeoff_z is not None:  # guided takeoff, until a newer setpoint arrives
                if sp is None or sp.t_s < (self._guided_takeoff_t or 0.0):
                    if abs(p[2] - self._takeoff_z) < TAKEOFF_DONE_TOL_M:
                        self._takeoff_z = None
                    return Reference.hold(self._hold_pos), limits
                self._takeoff_z = None
            if v.state.on_ground:  # horizontal setpoints need a takeoff first
                return Reference.hold((p[0], p[1], 0.0)), limits
            if sp is None or sp.t_s < (self._guided_takeoff_t or 0.0):
                return Reference.hold(self._hold_pos), limits
            if now_s - sp.t_s > v.params.get("GUID_TIMEOUT") and sp.has_vel_or_acc:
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
