"""Commands: COMMAND_LONG / COMMAND_INT dispatch, and arming.

`Commands` decodes both forms into a `Command` and answers every one addressed to us with
exactly one COMMAND_ACK: the handler's result, UNSUPPORTED without a handler, DENIED for a
NaN/inf parameter the handler needs as a number (`BadParam`), FAILED if the handler raises;
what a handler queued on `Vehicle.after_ack` goes out after the ACK. `Arming` holds the
commands that arm, disarm and take off, each flavour's arming checks (the boot readiness,
--ready-after; the position; the mode), the landed state and the auto-disarm timers.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.autopilot.guidance import Guidance
from sitl_mock.autopilot.vehicle import Vehicle
from sitl_mock.flavours import Behaviour

log = logging.getLogger(__name__)

M = mavlink2
FORCE_MAGIC = 21196.0  # COMPONENT_ARM_DISARM param2 to force


@dataclass(frozen=True, slots=True)
class Command:
    command: int
    params: tuple[float, float, float, float, float, float, float]
    src_system: int
    src_component: int


CommandHandler = Callable[[Command], int]


class BadParam(ValueError):
    """A command parameter the handler needs as a number is NaN or infinite."""


def iparam(cmd: Command, index: int) -> int:
    """Command parameter `index` (0-based) as an int; BadParam (-> DENIED) if not finite."""
    x = cmd.params[index]
    if not math.isfinite(x):
        raise BadParam(f"param{index + 1} is {x}")
    return int(x)


class Commands:
    """Decode, dispatch and acknowledge commands; `handlers` maps MAV_CMD to its handler."""

    def __init__(self, vehicle: Vehicle, handlers: dict[int, CommandHandler]) -> None:
        self._v = vehicle
        self.handlers = handlers

    def on_command_long(self, msg: Any, now_s: float) -> None:
        if not self._v.for_us(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        self.dispatch(Command(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent()),
                      now_s)

    def on_command_int(self, msg: Any, now_s: float) -> None:
        if not self._v.for_us(msg.target_system, msg.target_component):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self.dispatch(Command(msg.command, params, msg.get_srcSystem(), msg.get_srcComponent()),
                      now_s)

    def dispatch(self, cmd: Command, now_s: float) -> None:
        v = self._v
        v.recorder.commands_received += 1
        handler = self.handlers.get(cmd.command)
        if handler is None:
            v.recorder.commands_unsupported += 1
            log.info("unsupported command %d", cmd.command)
            result = M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                result = handler(cmd)
            except BadParam as exc:
                log.info("command %d denied: %s", cmd.command, exc)
                result, v.after_ack = M.MAV_RESULT_DENIED, []
            except Exception:  # a handler bug still answers, exactly once
                v.handler_failed(f"command {cmd.command}")
                result, v.after_ack = M.MAV_RESULT_FAILED, []
        v.send(v.mav.command_ack_encode(cmd.command, result, 0, 0, cmd.src_system,
                                        cmd.src_component))
        after, v.after_ack = v.after_ack, []
        for action in after:
            action()


class Arming:
    """Arm, disarm, take off; the landed state; auto-disarm on the ground."""

    def __init__(self, vehicle: Vehicle, guidance: Guidance) -> None:
        self._v = vehicle
        self._guidance = guidance
        self.boot(0.0)

    def boot(self, t_s: float) -> None:
        self._ground_since: float | None = t_s
        self._has_flown = False

    def px4_failed_check(self, now_s: float) -> str | None:
        """PX4: the first health and arming check that fails for the current mode (what
        `HealthAndArmingChecks::canArm(nav_state)` would refuse), as the check's event text, or
        None. The boot: until --ready-after, as the recorded PX4 SITL flights show (before its
        first health report with a valid position, PX4 reports check_modes_local_pos /
        check_modes_global_pos); then the mode requirements of checks/modeCheck.cpp."""
        v = self._v
        if not v.prearm_ready(now_s):
            return "pre-arm checks not passed yet (booting)"
        if not v.position_valid(now_s):
            return "No valid global position estimate"  # check_modes_global_pos
        if v.mode.name == "OFFBOARD" and not self._guidance.offboard_available(now_s):
            return "No offboard signal"  # check_modes_offboard_signal
        if v.mode.behaviour in (Behaviour.RTL, Behaviour.LAND, Behaviour.DESCEND):
            return "Mode not suitable for arming"  # check_modes_cannot_takeoff
        return None

    def ardupilot_prearm_failure(self, now_s: float) -> str | None:
        """ArduPilot: the failing pre-arm check's STATUSTEXT, or None.

        AP_Arming_Copter::mandatory_gps_checks (ArduCopter/AP_Arming.cpp) checks the AHRS first
        (`AP::ahrs().pre_arm_check()`, which says "Not healthy" while the AHRS is not healthy,
        libraries/AP_AHRS/AP_AHRS.cpp), reported through AP_Arming::check_failed as "PreArm:
        AHRS: Not healthy"; then "Need Position Estimate" without a position. The mock's AHRS is
        healthy from --ready-after on; it needs the position in every mode (ArduCopter only in
        modes that require GPS)."""
        v = self._v
        if not v.prearm_ready(now_s):
            return "PreArm: AHRS: Not healthy"
        if not v.position_valid(now_s):
            return "PreArm: Need Position Estimate"
        return None

    def prearm_ok(self, now_s: float) -> bool:
        """What SYS_STATUS reports as MAV_SYS_STATUS_PREARM_CHECK in health: PX4's
        `can_arm_mode_flags` for the current mode (SYS_STATUS.hpp), ArduPilot's pre-arm checks."""
        if self._v.is_px4:
            return self.px4_failed_check(now_s) is None
        return self.ardupilot_prearm_failure(now_s) is None

    def cmd_arm_disarm(self, cmd: Command) -> int:
        v = self._v
        force = abs(cmd.params[1] - FORCE_MAGIC) < 0.5
        if cmd.params[0] == 1.0:
            if v.armed:
                return M.MAV_RESULT_ACCEPTED
            if not force:
                if v.is_px4:
                    failed = self.px4_failed_check(v.t_s)
                    if failed is not None:
                        # Commander::arm (src/modules/commander/Commander.cpp): canArm() false
                        # -> this text and event commander_arm_denied_resolve_failures (seen
                        # in px4_sitl_companion_arm_rejected.tlog right after the rejected
                        # ARM); Commander::handle_command answers TEMPORARILY_REJECTED. PX4
                        # names the failing checks in EVENT messages only; the mock logs it.
                        log.info("arming denied: %s", failed)
                        return v.deny("Arming denied: Resolve system health failures first")
                else:
                    # AP_Arming::arm runs the pre-arm checks with reporting on; a failure is
                    # MAV_RESULT_FAILED (GCS_MAVLINK::handle_command_component_arm_disarm,
                    # libraries/GCS_MAVLink/GCS_Common.cpp)
                    failure = self.ardupilot_prearm_failure(v.t_s)
                    if failure is not None:
                        return v.deny(failure)
                    if v.mode.behaviour in (Behaviour.RTL, Behaviour.LAND, Behaviour.DESCEND):
                        return v.deny("Arm: Mode not armable")
            self._arm(v.t_s)
            return M.MAV_RESULT_ACCEPTED
        if cmd.params[0] == 0.0:
            if not v.armed:
                return M.MAV_RESULT_ACCEPTED
            if not v.state.on_ground and not force:
                return v.deny("Disarming denied: not landed" if v.is_px4
                              else "Disarm: vehicle in air")
            self.disarm("commanded")
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _arm(self, t_s: float) -> None:
        v = self._v
        v.armed = True
        v.arm_t = t_s
        self._ground_since = t_s
        self._has_flown = False
        p = v.state.pos_ned_m
        v.home_ned = (p[0], p[1], 0.0 if v.state.on_ground else p[2])
        self._guidance.hold_at(v.home_ned if v.state.on_ground else p)
        v.statustext(M.MAV_SEVERITY_INFO, "Armed by external command" if v.is_px4
                     else "Arming motors")

    def disarm(self, why: str) -> None:
        v = self._v
        v.armed = False
        self._guidance.cancel_takeoff()
        log.info("disarmed (%s) at t=%.2f", why, v.t_s)
        v.statustext(M.MAV_SEVERITY_INFO, f"Disarmed ({why})" if v.is_px4 else "Disarming")

    def cmd_takeoff(self, cmd: Command) -> int:
        v = self._v
        if not v.armed:
            return v.deny("Takeoff denied: disarmed" if v.is_px4
                          else "Takeoff: vehicle not armed")
        if not v.position_valid(v.t_s):
            return v.deny("Takeoff denied: no position estimate")
        ground_z = v.home_ned[2] if v.home_ned is not None else 0.0
        p7 = cmd.params[6]
        if v.is_px4:
            min_rel = v.params.get("MIS_TAKEOFF_ALT")
            rel = max(p7 - v.config.home.alt_m, min_rel) if math.isfinite(p7) else min_rel
            self._guidance.start_px4_takeoff(ground_z - rel)
            return M.MAV_RESULT_ACCEPTED
        if v.mode.name != "GUIDED":
            return v.deny("Takeoff: not in GUIDED mode")
        if not v.state.on_ground:
            return v.deny("Takeoff: already flying")
        if not (math.isfinite(p7) and p7 > 0.0):
            return M.MAV_RESULT_DENIED
        self._guidance.start_guided_takeoff(v.state.pos_ned_m[2] - p7)
        return M.MAV_RESULT_ACCEPTED

    def update_landed(self, now_s: float) -> None:
        """After the physics step: ground contact, has-flown, and the reported landed state."""
        v = self._v
        on_ground = v.state.on_ground and abs(v.state.vel_ned_m_s[2]) < 0.1
        if not on_ground:
            self._ground_since = None
            if v.armed and v.state.pos_ned_m[2] < -0.5:
                self._has_flown = True
        elif self._ground_since is None:
            self._ground_since = now_s
        b = v.mode.behaviour
        if on_ground:
            v.landed_state = M.MAV_LANDED_STATE_ON_GROUND
        elif v.armed and self._guidance.taking_off:
            v.landed_state = M.MAV_LANDED_STATE_TAKEOFF
        elif v.armed and b in (Behaviour.LAND, Behaviour.DESCEND) or (
                b is Behaviour.RTL and self._guidance.rtl_landing):
            v.landed_state = M.MAV_LANDED_STATE_LANDING
        else:
            v.landed_state = M.MAV_LANDED_STATE_IN_AIR

    def check_auto_disarm(self, now_s: float) -> None:
        """Disarm on the ground: shortly after touchdown, or if armed but never took off."""
        v = self._v
        if v.armed and self._ground_since is not None:
            if self._has_flown:  # landed: disarm shortly after touchdown
                delay = v.params.get("COM_DISARM_LAND") if v.is_px4 else 1.0
            else:  # armed but never took off
                delay = (v.params.get("COM_DISARM_PRFLT") if v.is_px4
                         else v.params.get("DISARM_DELAY"))
            if delay > 0 and now_s - self._ground_since > delay:
                self.disarm("landed" if self._has_flown else "auto preflight disarming")
