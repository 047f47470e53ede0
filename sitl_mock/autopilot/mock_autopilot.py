"""`MockAutopilot`, the face of the package: it builds the parts, routes each decoded message
and command to the part that handles it, and steps them in a fixed order.

Input: `receive_data` frames one peer's bytes (`Framer`), drops what signing rejects, and hands
each message to its handler (table `_message_handlers`); a handler that raises is counted and
logged, and the rest of the input carries on. Each `step` runs the timed faults (reboots, pilot
mode changes), the position and offboard failsafes, auto-disarm, one physics step towards the
guidance reference, the landed state, then the streams due.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import dynamics
from sitl_mock.autopilot.commands import Arming, Command, Commands, iparam
from sitl_mock.autopilot.framing import Framer
from sitl_mock.autopilot.guidance import Guidance, Setpoint
from sitl_mock.autopilot.microservices import Missions, Parameters, Timesync
from sitl_mock.autopilot.modes import Failsafes, Modes
from sitl_mock.autopilot.telemetry import Telemetry
from sitl_mock.autopilot.vehicle import Vehicle
from sitl_mock.config import Flavour, MockConfig
from sitl_mock.dynamics import Limits, State, Vec3
from sitl_mock.flavours import ModeSpec
from sitl_mock.params import ParamTable
from sitl_mock.signing import Signer
from sitl_mock.stats import MockStats

log = logging.getLogger(__name__)

M = mavlink2
COMPANION_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER, for the heartbeat statistics

MessageHandler = Callable[[Any, float], None]


class MockAutopilot:
    """One autopilot (system `config.system_id`, component `config.component_id`)."""

    def __init__(self, config: MockConfig, rng: np.random.Generator | None = None) -> None:
        rng = rng if rng is not None else np.random.default_rng(config.seed)
        self._vehicle = v = Vehicle(config, rng)
        self._parsers: dict[Hashable, Framer] = {}
        self._codec = M.MAVLink(None)  # decodes only, never signs nor checks signatures
        self._gains = dynamics.Gains()
        self._pending_pilot = sorted(config.faults.pilot_mode_changes)
        self._pending_reboots = sorted(config.faults.reboot_at_s)
        self._guidance = Guidance(v)
        self._arming = Arming(v, self._guidance)
        self._modes = Modes(v, self._guidance)
        self._telemetry = Telemetry(v, self._guidance, self._arming)
        self._failsafes = Failsafes(v, self._guidance, self._arming, self._telemetry)
        missions, parameters, timesync = Missions(v), Parameters(v), Timesync(v)
        self._commands = Commands(v, {
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._telemetry.cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._telemetry.cmd_get_message_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._telemetry.cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._telemetry.cmd_request_capabilities,
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._arming.cmd_arm_disarm,
            M.MAV_CMD_NAV_TAKEOFF: self._arming.cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._modes.cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._modes.cmd_rtl,
            M.MAV_CMD_DO_SET_MODE: self._modes.cmd_do_set_mode,
            M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._cmd_reboot,
        })
        self._message_handlers: dict[str, MessageHandler] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._commands.on_command_long,
            "COMMAND_INT": self._commands.on_command_int,
            "SET_MODE": self._modes.on_set_mode,
            "TIMESYNC": timesync.on_timesync,
            "REQUEST_DATA_STREAM": self._telemetry.on_request_data_stream,
            "SET_POSITION_TARGET_LOCAL_NED": self._guidance.on_set_position_target_local_ned,
            "SET_POSITION_TARGET_GLOBAL_INT": self._guidance.on_set_position_target_global_int,
            "MISSION_REQUEST_LIST": missions.on_mission_request_list,
            "MISSION_REQUEST_INT": missions.on_mission_request_int,
            "MISSION_REQUEST": missions.on_mission_request,
            "MISSION_CLEAR_ALL": missions.on_mission_clear_all,
            "MISSION_COUNT": missions.on_mission_count,
            "PARAM_REQUEST_LIST": parameters.on_param_request_list,
            "PARAM_REQUEST_READ": parameters.on_param_request_read,
            "PARAM_SET": parameters.on_param_set,
        }
        self._boot(0.0)

    # ------------------------------------------------------------------ lifecycle

    def _boot(self, t_s: float) -> None:
        self._vehicle.boot(t_s)
        self._arming.boot(t_s)
        self._guidance.boot()
        self._failsafes.boot()
        self._telemetry.boot(t_s)
        if not self._vehicle.is_px4:
            self._vehicle.statustext(M.MAV_SEVERITY_INFO, "ArduPilot Ready")

    def reboot(self) -> None:
        """Restart the autopilot: time_boot_ms restarts, disarmed, boot mode, default streams."""
        log.info("autopilot reboot at t=%.2f", self._vehicle.t_s)
        self._boot(self._vehicle.t_s)

    def set_pilot_mode(self, name: str) -> bool:
        """The pilot flips the mode switch: no checks, as RC wins."""
        return self._modes.set_pilot_mode(name)

    def _cmd_reboot(self, cmd: Command) -> int:
        v = self._vehicle
        if iparam(cmd, 0) != 1:
            return M.MAV_RESULT_DENIED
        if v.armed:
            return v.deny("Reboot denied: armed")
        v.after_ack.append(self.reboot)
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ public I/O

    def receive_data(self, data: bytes, now_s: float, channel: Hashable = 0) -> None:
        """Feed bytes from one peer (each channel has its own buffer)."""
        v = self._vehicle
        state = self._parsers.get(channel)
        if state is None:
            state = self._parsers[channel] = Framer()
        msgs, bad = state.feed(data, self._codec)
        v.recorder.bad_frames += bad
        for msg in msgs:
            if v.signer is not None:
                why = v.signer.check(msg)
                if why is not None:
                    if why == "unsigned":
                        v.recorder.unsigned_rejected += 1
                    else:
                        v.recorder.bad_signature_rejected += 1
                    log.debug("%s %s from %d/%d dropped", why, msg.get_type(),
                              msg.get_srcSystem(), msg.get_srcComponent())
                    continue
            self.receive_message(msg, now_s)

    def receive_message(self, msg: Any, now_s: float) -> None:
        """Act on one decoded pymavlink message."""
        v = self._vehicle
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            v.recorder.bad_frames += 1
            return
        v.recorder.frames_received += 1
        if msg.get_srcSystem() == v.config.system_id and (
            msg.get_srcComponent() == v.config.component_id
        ):
            return  # our own echo through a router
        handler = self._message_handlers.get(mtype)
        if handler is not None:
            try:
                handler(msg, now_s)
            except Exception:  # one bad message must not stop the others nor the sim
                v.handler_failed(mtype)

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        if msg.get_srcComponent() == COMPANION_COMPONENT_ID:
            self._vehicle.recorder.companion_heartbeat(now_s)

    def data_to_send(self) -> list[bytes]:
        return self._vehicle.take_frames()

    def stats(self, target_ned_m: Vec3 = (math.nan, math.nan, 0.0)) -> MockStats:
        v = self._vehicle
        return v.recorder.snapshot(flavour=v.flavour.value, sim_time_s=v.t_s,
                                   target_ned_m=target_ned_m,
                                   final_position_ned_m=v.state.pos_ned_m)

    def step(self, now_s: float, dt_s: float) -> None:
        """Advance to now_s (one physics step of dt_s) and emit what is due."""
        v = self._vehicle
        v.t_s = now_s
        if v.signer is not None:
            v.signer.advance(now_s)
        while self._pending_reboots and self._pending_reboots[0] <= now_s:
            self._pending_reboots.pop(0)
            self.reboot()
        while self._pending_pilot and self._pending_pilot[0][0] <= now_s:
            self.set_pilot_mode(self._pending_pilot.pop(0)[1])
        self._failsafes.check_position(now_s)
        self._failsafes.check_offboard(now_s)
        self._arming.check_auto_disarm(now_s)
        ref, limits = self._guidance.reference(now_s)
        v.state = dynamics.step(v.state, ref, dt_s, limits=limits, gains=self._gains,
                                wind_ned_m_s=v.config.wind_ned_m_s)
        vel = v.state.vel_ned_m_s
        v.recorder.max_flown_speed = max(v.recorder.max_flown_speed, math.sqrt(
            vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2))
        self._arming.update_landed(now_s)
        self._telemetry.emit(now_s)

    # ------------------------------------------------------------------ read-only views

    @property
    def config(self) -> MockConfig:
        return self._vehicle.config

    @property
    def flavour(self) -> Flavour:
        return self._vehicle.flavour

    @property
    def is_px4(self) -> bool:
        return self._vehicle.is_px4

    @property
    def signer(self) -> Signer | None:
        return self._vehicle.signer

    @property
    def params(self) -> ParamTable:
        return self._vehicle.params

    @property
    def limits(self) -> Limits:
        """The speed and acceleration limits in force (from the parameters)."""
        return self._vehicle.limits

    @property
    def state(self) -> State:
        return self._vehicle.state

    @property
    def t_s(self) -> float:
        return self._vehicle.t_s

    @property
    def time_boot_ms(self) -> int:
        return self._vehicle.time_boot_ms

    @property
    def armed(self) -> bool:
        return self._vehicle.armed

    @property
    def mode(self) -> ModeSpec:
        return self._vehicle.mode

    @property
    def landed_state(self) -> int:
        return self._vehicle.landed_state

    @property
    def setpoint(self) -> Setpoint | None:
        return self._guidance.setpoint

    @property
    def statustexts(self) -> list[str]:
        return self._vehicle.statustexts

    @property
    def ready_to_arm(self) -> bool:
        """The arming checks pass now (SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health bit)."""
        return self._arming.prearm_ok(self._vehicle.t_s)

    @property
    def position_valid(self) -> bool:
        return self._vehicle.position_valid(self._vehicle.t_s)

    @property
    def home_ned_m(self) -> Vec3 | None:
        return self._vehicle.home_ned
