"""Flight-mode changes and failsafes.

`Modes`: mode requests (DO_SET_MODE, SET_MODE, NAV_LAND, NAV_RETURN_TO_LAUNCH) and their
refusals (a mode that needs a position without one; PX4's OFFBOARD without a setpoint within
COM_OF_LOSS_T),
answered as each flavour answers; the pilot's mode switch, which no check stops.
`Failsafes`: the position estimate (home is set when it first becomes valid; losing it while
flying in a position mode lands: PX4 Descend after COM_POS_FS_DELAY, ArduPilot LAND at once) and
PX4's offboard loss (a setpoint gap over COM_OF_LOSS_T acts per COM_OBL_RC_ACT).
"""

from __future__ import annotations

import logging
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.autopilot.commands import Arming, Command, iparam
from sitl_mock.autopilot.guidance import Guidance
from sitl_mock.autopilot.telemetry import Telemetry
from sitl_mock.autopilot.vehicle import Vehicle
from sitl_mock.config import Flavour
from sitl_mock.flavours import PX4_DESCEND, Behaviour, ModeSpec, mode_by_custom, mode_by_name, mode_named

log = logging.getLogger(__name__)

M = mavlink2


MAV_COMP_ID_MISSIONPLANNER = 190  # a ground station (MAVSDK's default component id as one)

# PX4's names of its navigation states in "Switching to %s is currently not available"
# (mode_util::nav_state_names, src/modules/commander/ModeUtil/conversions.hpp)
PX4_NAV_STATE_NAMES = {
    "MANUAL": "Manual", "ALTCTL": "Altitude", "POSCTL": "Position", "AUTO.LOITER": "Hold",
    "AUTO.RTL": "Return", "AUTO.TAKEOFF": "Takeoff", "AUTO.LAND": "Land",
    "OFFBOARD": "Offboard", "STABILIZED": "Stabilized",
}
PX4_REJECT_PRINT_INTERVAL_S = 1.0  # Commander::printRejectMode prints at most once a second


class Modes:
    """Mode requests from the link and from the pilot."""

    def __init__(self, vehicle: Vehicle, guidance: Guidance) -> None:
        self._v = vehicle
        self._guidance = guidance
        self._last_reject_print_t: float | None = None

    def _refusal(self, spec: ModeSpec | None, now_s: float) -> str | None:
        """None if the mode may be entered now, else the reason."""
        if spec is None:
            return "unsupported mode"
        if spec.needs_position and not self._v.position_valid(now_s):
            return "no position estimate"
        if self._v.is_px4 and spec.name == "OFFBOARD" and not (
                self._guidance.offboard_available(now_s)):
            return "no offboard signal"
        return None

    def request(self, spec: ModeSpec | None, now_s: float, announce: bool = True) -> int:
        """A mode change asked over the link: the MAV_RESULT, with a STATUSTEXT if refused.

        PX4 (Commander::handle_command, src/modules/commander/Commander.cpp): a refused switch
        is TEMPORARILY_REJECTED; Commander::printRejectMode sends "Switching to <mode> is
        currently not available" (MAV_SEVERITY_CRITICAL, at most once a second), for
        DO_SET_MODE only when it came from a ground station (source component 190), always for
        NAV_LAND and NAV_RETURN_TO_LAUNCH: `announce` says which. ArduPilot answers FAILED."""
        v = self._v
        reason = self._refusal(spec, now_s)
        if reason is not None:
            name = spec.name if spec else "?"
            log.info("mode change to %s refused: %s", name, reason)
            if v.is_px4:
                last = self._last_reject_print_t
                if announce and (last is None or now_s - last > PX4_REJECT_PRINT_INTERVAL_S):
                    self._last_reject_print_t = now_s
                    shown = PX4_NAV_STATE_NAMES.get(name, name)
                    v.statustext(M.MAV_SEVERITY_CRITICAL,
                                 f"Switching to {shown} is currently not available")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            v.statustext(M.MAV_SEVERITY_WARNING, f"Flight mode change failed: {reason}")
            return M.MAV_RESULT_FAILED
        assert spec is not None
        if spec != v.mode:
            self._guidance.enter_mode(spec)
        return M.MAV_RESULT_ACCEPTED

    def set_pilot_mode(self, name: str) -> bool:
        """The pilot flips the mode switch: no checks, as RC wins."""
        spec = mode_by_name(self._v.flavour, name)
        if spec is None:
            log.warning("pilot mode change: unknown mode %r", name)
            return False
        log.info("pilot mode change to %s at t=%.2f", spec.name, self._v.t_s)
        self._guidance.enter_mode(spec)
        return True

    def on_set_mode(self, msg: Any, now_s: float) -> None:
        v = self._v
        if not v.for_us(msg.target_system):
            return
        if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            # PX4's MavlinkReceiver turns SET_MODE into a DO_SET_MODE vehicle command from the
            # sender's component: announced as a DO_SET_MODE from it would be
            result = self.request(mode_by_custom(v.flavour, msg.custom_mode), now_s,
                                  announce=msg.get_srcComponent() == MAV_COMP_ID_MISSIONPLANNER)
        else:
            result = M.MAV_RESULT_DENIED
        # ArduPilot acks SET_MODE with command = message id 11; PX4 turns it into a
        # DO_SET_MODE vehicle command, and its commander acks that (command 176)
        command = M.MAV_CMD_DO_SET_MODE if v.is_px4 else M.MAVLINK_MSG_ID_SET_MODE
        v.send(v.mav.command_ack_encode(command, result, 0, 0,
                                        msg.get_srcSystem(), msg.get_srcComponent()))

    def cmd_land(self, cmd: Command) -> int:
        v = self._v
        return self.request(mode_named(Flavour.PX4, "AUTO.LAND") if v.is_px4
                            else mode_named(Flavour.ARDUPILOT, "LAND"), v.t_s)

    def cmd_rtl(self, cmd: Command) -> int:
        v = self._v
        if v.home_ned is None:
            return v.deny("Return denied: no home position")
        return self.request(mode_named(Flavour.PX4, "AUTO.RTL") if v.is_px4
                            else mode_named(Flavour.ARDUPILOT, "RTL"), v.t_s)

    def cmd_do_set_mode(self, cmd: Command) -> int:
        v = self._v
        base = iparam(cmd, 0)
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        if v.is_px4:
            main, sub = iparam(cmd, 1), iparam(cmd, 2)
            custom = (sub << 24) | (main << 16)
            return self.request(mode_by_custom(v.flavour, custom), v.t_s,
                                announce=cmd.src_component == MAV_COMP_ID_MISSIONPLANNER)
        return self.request(mode_by_custom(v.flavour, iparam(cmd, 1)), v.t_s)


class Failsafes:
    """The position estimate's transitions and PX4's offboard-loss timer."""

    def __init__(self, vehicle: Vehicle, guidance: Guidance, arming: Arming,
                 telemetry: Telemetry) -> None:
        self._v = vehicle
        self._guidance = guidance
        self._arming = arming
        self._telemetry = telemetry
        self.boot()

    def boot(self) -> None:
        self._was_pos_valid = False
        self._pos_lost_t: float | None = None  # GPS loss: when the position went invalid

    def check_position(self, now_s: float) -> None:
        v = self._v
        valid = v.position_valid(now_s)
        if valid and not self._was_pos_valid:
            if v.home_ned is None:
                p = v.state.pos_ned_m
                v.home_ned = (p[0], p[1], 0.0 if v.state.on_ground else p[2])
                if not v.is_px4:  # ArduPilot announces origin and home once
                    v.statustext(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
                    self._telemetry.send_origin_and_home()
        elif not valid and self._was_pos_valid and v.gps_lost(now_s):
            self._pos_lost_t = now_s
        if valid:
            self._pos_lost_t = None
        elif self._pos_lost_t is not None and (  # PX4 waits COM_POS_FS_DELAY, ArduPilot does not
                not v.is_px4 or now_s - self._pos_lost_t >= v.params.get("COM_POS_FS_DELAY")):
            self._pos_lost_t = None
            self._position_lost()
        self._was_pos_valid = valid

    def _position_lost(self) -> None:
        v = self._v
        flying = v.armed and not v.state.on_ground
        if not flying or v.mode.behaviour in (Behaviour.ALT_HOLD, Behaviour.DESCEND):
            return
        if v.is_px4:
            v.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: no position, Descend")
            self._guidance.enter_mode(PX4_DESCEND)
        else:
            v.statustext(M.MAV_SEVERITY_CRITICAL, "EKF Failsafe: changed to LAND mode")
            land = mode_named(Flavour.ARDUPILOT, "LAND")
            self._guidance.enter_mode(ModeSpec(land.name, land.custom_mode, Behaviour.DESCEND,
                                               False, land.base_flags))

    def check_offboard(self, now_s: float) -> None:
        """PX4 in OFFBOARD: no setpoint for COM_OF_LOSS_T -> offboard_control_signal_lost
        (offboardCheck.cpp, as `Guidance.offboard_available`) -> the COM_OBL_RC_ACT failsafe.
        Entered without a signal (the pilot's switch): the loss time counts from the switch."""
        v = self._v
        if v.is_px4 and v.mode.name == "OFFBOARD":
            last = self._guidance.offboard_signal_t
            if last is None:
                last = v.mode_t
            if now_s - last >= v.params.get("COM_OF_LOSS_T"):
                self._offboard_lost()

    def _offboard_lost(self) -> None:
        v = self._v
        action = int(v.params.get("COM_OBL_RC_ACT"))
        names = {3: "AUTO.RTL", 4: "AUTO.LAND", 5: "AUTO.LOITER"}
        if action in names and v.home_ned is None and action == 3:
            action = 4
        if action in names:
            spec = mode_named(Flavour.PX4, names[action])
            what = {3: "Return", 4: "Land", 5: "Hold"}[action]
        elif action in (6, 7):
            spec = mode_named(Flavour.PX4, "AUTO.LOITER")
            what = "Terminate" if action == 6 else "Disarm"
        else:  # 0 Position, 1 Altitude, 2 Manual: all need RC; without RC PX4 ends in Descend
            spec, what = PX4_DESCEND, "Descend"
        v.statustext(M.MAV_SEVERITY_CRITICAL,
                     f"Failsafe activated: no offboard signal, {what}")
        self._guidance.enter_mode(spec)
        if action in (6, 7) and v.armed:
            self._arming.disarm("failsafe")
