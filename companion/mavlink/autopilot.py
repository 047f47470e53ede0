"""PX4 and ArduPilot Copter specifics: modes, arming, takeoff, streams, safety parameters.

The flavour comes from HEARTBEAT.autopilot (MAV_AUTOPILOT_PX4 = 12, MAV_AUTOPILOT_ARDUPILOTMEGA = 3)
unless overridden. Mode changes use MAV_CMD_DO_SET_MODE with param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
(1): PX4 param2 = main mode, param3 = sub mode (custom_mode = main << 16 | sub << 24); ArduPilot
param2 = the Copter mode number. A change counts only once a HEARTBEAT shows it; a refused change
is retried a bounded number of times (PX4 refuses OFFBOARD until setpoints have streamed > 2 Hz
for about a second: the caller's streamer must already be running).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import CommandRejected, CommandTimeout, VehicleError
from companion.mavlink.arming import NOT_CONFIRMED, ArmGate
from companion.mavlink.events import (
    EkfStatus,
    Heartbeat,
    HomePosition,
    LocalPosition,
    SensorStatus,
    StatusText,
)
from companion.mavlink.link import Link, Subscription
from companion.mavlink.wire import message_id

log = logging.getLogger(__name__)


class Flavour(enum.StrEnum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE"}  # fmt: skip
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                      8: "FOLLOW_TARGET", 9: "PRECLAND"}  # fmt: skip
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
                15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
                20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
                25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}  # fmt: skip
_PX4_BY_NAME = {name: (main, 0) for main, name in PX4_MAIN_MODES.items() if main != 4} | {
    f"AUTO.{sub_name}": (4, sub) for sub, sub_name in PX4_AUTO_SUB_MODES.items()
}
_COPTER_BY_NAME = {name: number for number, name in COPTER_MODES.items()}
_FORCE_ARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force
STREAM_CHECK_S = 3.0
"""How often :meth:`Autopilot.keep_streams` looks for streams that do not arrive."""
STREAM_BACKOFF_MAX_S = 30.0
"""The longest wait between two requests for a stream that stays away."""


def flavour_of(hb: Heartbeat) -> Flavour:
    """PX4 or ArduPilot from HEARTBEAT.autopilot; VehicleError for anything else."""
    if hb.autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Flavour.PX4
    if hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Flavour.ARDUPILOT
    raise VehicleError(f"unsupported autopilot MAV_AUTOPILOT {hb.autopilot}: override the flavour")


def mode_name(hb: Heartbeat, flavour: Flavour | None = None) -> str:
    """Human mode name: PX4 "OFFBOARD", "AUTO.LOITER"; ArduPilot "GUIDED"; else "MODE_<n>"."""
    flavour = flavour or flavour_of(hb)
    if flavour is Flavour.PX4:
        main, sub = (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main, f"MODE_{main}")
        if main == 4:
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, f'SUB_{sub}')}"
        return name
    return COPTER_MODES.get(hb.custom_mode, f"MODE_{hb.custom_mode}")


def is_companion_mode(hb: Heartbeat, flavour: Flavour | None = None) -> bool:
    """Whether the vehicle is in the mode the companion flies in (PX4 OFFBOARD, ArduPilot GUIDED)."""
    return mode_name(hb, flavour) == ("OFFBOARD" if (flavour or flavour_of(hb)) is Flavour.PX4 else "GUIDED")


@dataclass(frozen=True, slots=True)
class PositionTrust:
    ok: bool
    reason: str


@dataclass(frozen=True, slots=True)
class SafetyCheck:
    name: str
    is_unsafe: Callable[[float], bool]
    warning: str
    safe_value: float | None = None


@dataclass(frozen=True, slots=True)
class SafetyReport:
    values: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    fixed: tuple[str, ...] = ()


PX4_SAFETY = (
    SafetyCheck("COM_OF_LOSS_T", lambda v: v > 2.0,
                "COM_OF_LOSS_T={v:g} s: PX4 keeps flying the last setpoint that long after the "
                "offboard stream stops; 1 s or less is recommended", 1.0),
    SafetyCheck("COM_OBL_RC_ACT", lambda v: v in (0, 1, 2),
                "COM_OBL_RC_ACT={v:g} with no RC: losing the offboard stream ends in a descent "
                "without horizontal hold; 5 (Hold) keeps the vehicle in place", 5),
    SafetyCheck("COM_RCL_EXCEPT", lambda v: not int(v) & 4,
                "COM_RCL_EXCEPT={v:g}: bit 2 (Offboard) clear, so RC loss ends offboard control; "
                "set it only when flying without RC on purpose"),
)  # fmt: skip
ARDUPILOT_SAFETY = (
    SafetyCheck("GUID_TIMEOUT", lambda v: v > 3.0,
                "GUID_TIMEOUT={v:g} s: the vehicle keeps the last velocity that long after the "
                "setpoint stream stops; 3 s or less is recommended", 3.0),
    SafetyCheck("FENCE_ENABLE", lambda v: v == 0, "FENCE_ENABLE=0: no geofence backs up the companion", 1),
    SafetyCheck("FENCE_ACTION", lambda v: v == 0,
                "FENCE_ACTION=0: a fence breach is only reported; 1 (RTL or Land) acts on it", 1),
    SafetyCheck("FENCE_RADIUS", lambda v: v < 30.0,
                "FENCE_RADIUS={v:g} m: smaller than a useful search area"),
)  # fmt: skip


class Autopilot:
    """Flavour-specific sequences over a :class:`Link`. Build with :func:`autopilot_for`."""

    flavour: Flavour
    companion_mode: str
    streams: tuple[tuple[str, float], ...]  # (message, rate_hz) for MAV_CMD_SET_MESSAGE_INTERVAL
    safety_checks: tuple[SafetyCheck, ...]

    def __init__(
        self,
        link: Link,
        *,
        mode_attempts: int = 5,
        mode_confirm_timeout_s: float = 3.0,
        retry_delay_s: float = 0.5,
        command_timeout_s: float = 1.0,
        position_max_age_s: float = 1.0,
        command_retries: int = 3,
        arm_timeout_s: float = 60.0,
    ) -> None:
        if mode_attempts < 1:
            raise ValueError(f"mode_attempts must be >= 1, got {mode_attempts}")
        self.link = link
        self.mode_attempts = mode_attempts
        self.mode_confirm_timeout_s = mode_confirm_timeout_s
        self.retry_delay_s = retry_delay_s
        self.command_timeout_s = command_timeout_s
        if command_retries < 0:
            raise ValueError(f"command_retries must be >= 0, got {command_retries}")
        self.command_retries = command_retries
        self.position_max_age_s = position_max_age_s
        self.arm_timeout_s = arm_timeout_s

    # -- modes
    def mode_name(self, hb: Heartbeat | None = None) -> str | None:
        hb = hb or self.link.autopilot
        return None if hb is None else mode_name(hb, self.flavour)

    def is_companion_mode(self, hb: Heartbeat | None = None) -> bool:
        return self.mode_name(hb) == self.companion_mode

    def _mode_params(self, name: str) -> tuple[float, ...]:
        raise NotImplementedError

    async def _wait_heartbeat(self, predicate: Callable[[Heartbeat], bool], timeout_s: float | None) -> bool:
        """True once a HEARTBEAT of the autopilot satisfies ``predicate`` (None: no time limit)."""
        current = self.link.autopilot
        if current is not None and predicate(current):
            return True
        source = self.link.autopilot_id

        def match(hb: Heartbeat) -> bool:
            return (hb.system, hb.component) == source and predicate(hb)

        with self.link.subscribe(Heartbeat, maxsize=4, predicate=match) as beats:
            try:
                await beats.get(timeout_s)
            except TimeoutError:
                return False
        return True

    async def set_mode(self, name: str) -> None:
        """DO_SET_MODE to ``name``; retry refusals; done when a HEARTBEAT shows the mode."""
        params = self._mode_params(name)
        last: VehicleError = CommandRejected("MAV_CMD_DO_SET_MODE", "not attempted", name)
        for attempt in range(1, self.mode_attempts + 1):
            try:
                await self.link.command(
                    mavlink.MAV_CMD_DO_SET_MODE, *params, timeout_s=self.command_timeout_s,
                    retries=self.command_retries
                )
            except CommandRejected as exc:
                if exc.result == "MAV_RESULT_UNSUPPORTED":
                    raise  # will never work: no point retrying
                last = exc
                log.info("mode %s refused (attempt %d/%d): %s", name, attempt, self.mode_attempts, exc.result)
                await asyncio.sleep(self.retry_delay_s)
                continue
            except CommandTimeout:
                # every ACK lost on a lossy link: the HEARTBEAT still says whether it happened
                shown = await self._wait_heartbeat(lambda hb: self.mode_name(hb) == name,
                                                   self.mode_confirm_timeout_s)
                if shown:
                    log.info("mode %s: no ACK, confirmed by HEARTBEAT", name)
                    return
                raise
            if await self._wait_heartbeat(lambda hb: self.mode_name(hb) == name, self.mode_confirm_timeout_s):
                log.info("mode %s confirmed by HEARTBEAT", name)
                return
            last = CommandRejected("MAV_CMD_DO_SET_MODE", NOT_CONFIRMED, name)
        raise last

    async def enter_companion_mode(self) -> None:
        await self.set_mode(self.companion_mode)

    async def hold(self) -> None:
        raise NotImplementedError

    async def land(self) -> None:
        raise NotImplementedError

    async def rtl(self) -> None:
        raise NotImplementedError

    async def takeoff(self, alt_m: float) -> None:
        raise NotImplementedError

    # -- arming
    async def _arm_disarm(self, arm: bool, force: bool) -> None:
        """The command, confirmed by its ACK or by its effect, whichever comes first: on a lossy
        link the HEARTBEAT's armed flag can show the vehicle armed while the ACKs are still
        being lost, and ArduPilot disarms again if no takeoff follows within DISARM_DELAY (10 s;
        ArduCopter/motors.cpp auto_disarm_check), so the retries must not outlast the effect."""
        command = asyncio.ensure_future(self.link.command(
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, _FORCE_ARM_MAGIC if force else 0,
            timeout_s=self.command_timeout_s, retries=self.command_retries,
        ))  # fmt: skip
        effect = asyncio.ensure_future(self._wait_heartbeat(lambda hb: hb.armed == arm, None))
        try:
            await asyncio.wait((command, effect), return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in (command, effect):
                t.cancel()
            await asyncio.wait((command, effect))
        if effect.done() and not effect.cancelled() and effect.result():
            return  # the HEARTBEAT shows it done
        try:
            command.result()
        except CommandTimeout:
            # every ACK lost on a lossy link: the HEARTBEAT still says whether it happened
            log.warning("no ACK for %s; checking the HEARTBEAT", "arm" if arm else "disarm")
        if not await self._wait_heartbeat(lambda hb: hb.armed == arm, self.mode_confirm_timeout_s):
            raise CommandRejected("MAV_CMD_COMPONENT_ARM_DISARM", NOT_CONFIRMED,
                                  "armed" if arm else "disarmed")  # fmt: skip

    async def arm(self, force: bool = False) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(1), confirmed by the HEARTBEAT armed flag."""
        await self._arm_disarm(True, force)

    async def arm_when_ready(self, timeout_s: float | None = None) -> None:
        """Arm as soon as the autopilot allows (:class:`~companion.mavlink.arming.ArmGate`):
        after its pre-arm checks pass, retrying a "not yet" with a back-off, for at most
        ``timeout_s`` (default :attr:`arm_timeout_s`); CommandRejected with the autopilot's reason."""
        loop = asyncio.get_running_loop()
        gate = ArmGate(start_s=loop.time(), timeout_s=timeout_s or self.arm_timeout_s,
                       autopilot=self.link.autopilot_id)
        news: Subscription[Any] = self.link.subscribe(SensorStatus, StatusText, maxsize=64)
        with news:
            latest = self.link.latest(SensorStatus)
            if latest is not None:
                gate.observe(latest)
            while True:
                hb = self.link.autopilot
                if hb is not None and hb.armed:
                    return
                step = gate.next_step(loop.time())
                if step.action == "give_up":
                    raise CommandRejected("MAV_CMD_COMPONENT_ARM_DISARM", "not armed", step.reason)
                if step.action == "wait":
                    with contextlib.suppress(TimeoutError):
                        gate.observe(await news.get(max(step.until_s - loop.time(), 0.0)))
                    continue
                gate.sent(loop.time())
                try:
                    await self.arm()
                except CommandRejected as exc:
                    while not news.queue.empty():  # the reason the autopilot gave with its refusal
                        gate.observe(news.queue.get_nowait())
                    gate.refused(str(exc.result), loop.time())
                    log.info("ARM refused (%s); %s", exc.result, gate.why())
                    continue
                if gate.attempts > 1:
                    log.info("armed at attempt %d", gate.attempts)
                return

    async def disarm(self, force: bool = False) -> None:
        """MAV_CMD_COMPONENT_ARM_DISARM(0); ``force`` (21196) disarms in flight: a crash."""
        await self._arm_disarm(False, force)

    # -- telemetry
    async def request_streams(self) -> list[str]:
        """Ask for :attr:`streams` with MAV_CMD_SET_MESSAGE_INTERVAL; return what failed."""
        failures = []
        for name, rate_hz in self.streams:
            try:
                await self.link.request_message_interval(name, rate_hz, timeout_s=self.command_timeout_s)
            except (CommandRejected, CommandTimeout) as exc:
                log.warning("could not set the rate of %s: %s", name, exc)
                failures.append(f"{name}: {exc}")
        return failures

    async def keep_streams(self, check_s: float = STREAM_CHECK_S) -> None:
        """Ask again for each of :attr:`streams` that does not arrive, for as long as it runs.

        A rate request can be lost with every retry (at 40 % loss each way a request and its
        ACK get through with p = 0.36, so four attempts all fail one time in six), and a
        rebooted autopilot forgets the rates. The stream arriving is the confirmation: every
        ``check_s`` each stream with no frame since the last check is asked for again with one
        SET_MESSAGE_INTERVAL (no wait for the ACK), the wait between two requests for the same
        message doubling up to :data:`STREAM_BACKOFF_MAX_S` while it stays away (a message the
        autopilot cannot send yet, HOME_POSITION before home is set, costs one frame a
        half-minute).
        """
        ep = self.link.endpoint
        wait = {name: check_s for name, _ in self.streams}
        due = dict.fromkeys(wait, 0.0)
        missing: set[str] = set()
        seen = {name: ep.message_count(name) for name in wait}
        elapsed = 0.0
        while True:
            await asyncio.sleep(check_s)
            elapsed += check_s
            for name, rate_hz in self.streams:
                count = ep.message_count(name)
                if count > seen[name]:
                    if name in missing:
                        log.info("%s arriving again", name)
                        missing.discard(name)
                    wait[name], due[name] = check_s, 0.0
                elif elapsed >= due[name]:
                    if name not in missing:
                        log.warning("%s: none for %.0f s; asking for it again (every %.0f-%.0f s "
                                    "until it comes)", name, check_s, check_s, STREAM_BACKOFF_MAX_S)
                        missing.add(name)
                    self.link.send(ep.set_message_interval(message_id(name), 1.0 / rate_hz))
                    due[name] = elapsed + wait[name]
                    wait[name] = min(2.0 * wait[name], STREAM_BACKOFF_MAX_S)
                seen[name] = count

    def position_trusted(self) -> PositionTrust:
        raise NotImplementedError

    def _fresh_local_position(self) -> PositionTrust | None:
        age = self.link.age_s(LocalPosition)
        if math.isinf(age):
            return PositionTrust(False, "no LOCAL_POSITION_NED received")
        if age > self.position_max_age_s:
            return PositionTrust(False, f"no LOCAL_POSITION_NED for {age:.1f} s")
        return None

    # -- safety parameters
    async def read_safety_params(self, fix: bool = False) -> SafetyReport:
        """Read the failsafe parameters that matter with an offboard companion and warn.

        With ``fix``, a parameter with a known safe value is set to it (and reported in ``fixed``).
        """
        values: dict[str, float] = {}
        warnings: list[str] = []
        fixed: list[str] = []
        for check in self.safety_checks:
            try:
                value = float((await self.link.get_param(check.name, timeout_s=self.command_timeout_s)).value)
            except CommandTimeout:
                warnings.append(f"{check.name}: could not be read")
                continue
            values[check.name] = value
            if not check.is_unsafe(value):
                continue
            text = check.warning.format(v=value)
            if fix and check.safe_value is not None:
                await self.link.set_param(check.name, check.safe_value, timeout_s=self.command_timeout_s)
                values[check.name] = check.safe_value
                fixed.append(f"{check.name}: {value:g} -> {check.safe_value:g}")
                log.info("%s; set to %g", text, check.safe_value)
            else:
                warnings.append(text)  # the caller reports these (log, STATUSTEXT, mission log)
        return SafetyReport(values, tuple(warnings), tuple(fixed))


_COMMON_STREAMS = (
    ("LOCAL_POSITION_NED", 20.0), ("GLOBAL_POSITION_INT", 5.0), ("HOME_POSITION", 1.0),
    ("SYS_STATUS", 2.0), ("BATTERY_STATUS", 1.0), ("EXTENDED_SYS_STATE", 2.0),
)  # fmt: skip


class Px4(Autopilot):
    flavour = Flavour.PX4
    companion_mode = "OFFBOARD"
    streams = (*_COMMON_STREAMS, ("ESTIMATOR_STATUS", 2.0))
    safety_checks = PX4_SAFETY

    def _mode_params(self, name: str) -> tuple[float, ...]:
        if name not in _PX4_BY_NAME:
            raise ValueError(f"unknown PX4 mode {name!r}; known: {sorted(_PX4_BY_NAME)}")
        main, sub = _PX4_BY_NAME[name]
        return (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    async def enter_offboard(self) -> None:
        """OFFBOARD: DO_SET_MODE(1, 6). Setpoints must already stream (> 2 Hz for >= 1 s)."""
        await self.set_mode("OFFBOARD")

    async def hold(self) -> None:
        await self.set_mode("AUTO.LOITER")

    async def land(self) -> None:
        await self.set_mode("AUTO.LAND")

    async def rtl(self) -> None:
        await self.set_mode("AUTO.RTL")

    async def takeoff(self, alt_m: float) -> None:
        """Arm if needed, then MAV_CMD_NAV_TAKEOFF with param7 = AMSL = home altitude + ``alt_m``."""
        if not math.isfinite(alt_m) or alt_m <= 0:
            raise ValueError(f"alt_m must be > 0, got {alt_m!r}")
        home = self.link.latest(HomePosition)
        if home is None:
            with self.link.subscribe(HomePosition, maxsize=1) as homes:
                await self.link.request_message("HOME_POSITION", timeout_s=self.command_timeout_s)
                try:
                    home = await homes.get(self.mode_confirm_timeout_s)
                except TimeoutError:
                    raise VehicleError("no HOME_POSITION: cannot compute the takeoff altitude") from None
        hb = self.link.autopilot
        if hb is None or not hb.armed:
            await self.arm_when_ready()
        nan = math.nan  # NaN = "current" for yaw, latitude, longitude
        await self.link.command(mavlink.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, nan, nan, nan, home.alt_m + alt_m,
                                timeout_s=self.command_timeout_s, retries=self.command_retries)  # fmt: skip

    def position_trusted(self) -> PositionTrust:
        """LOCAL_POSITION_NED arriving, and HOME_POSITION set or the estimator's absolute
        horizontal position flag (ESTIMATOR_STATUS) set."""
        stale = self._fresh_local_position()
        if stale is not None:
            return stale
        ekf = self.link.latest(EkfStatus)
        if self.link.latest(HomePosition) is None and not (ekf is not None and ekf.pos_horiz_abs_ok):
            return PositionTrust(False, "no HOME_POSITION and no absolute position in ESTIMATOR_STATUS")
        return PositionTrust(True, "local position streaming with home set")


class ArduCopter(Autopilot):
    flavour = Flavour.ARDUPILOT
    companion_mode = "GUIDED"
    streams = (*_COMMON_STREAMS, ("EKF_STATUS_REPORT", 2.0))
    safety_checks = ARDUPILOT_SAFETY
    data_streams = ((mavlink.MAV_DATA_STREAM_POSITION, 10), (mavlink.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
                    (mavlink.MAV_DATA_STREAM_EXTRA3, 2))  # fmt: skip
    hold_mode = "BRAKE"  # stops and holds position without pilot input (LOITER would read sticks)

    def _mode_params(self, name: str) -> tuple[float, ...]:
        if name not in _COPTER_BY_NAME:
            raise ValueError(f"unknown ArduCopter mode {name!r}; known: {sorted(_COPTER_BY_NAME)}")
        return (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, _COPTER_BY_NAME[name])

    async def set_mode(self, name: str) -> None:
        """DO_SET_MODE(1, number); if the command is unsupported or unanswered, SET_MODE."""
        try:
            await super().set_mode(name)
        except (CommandTimeout, CommandRejected) as exc:
            if isinstance(exc, CommandRejected) and exc.result != "MAV_RESULT_UNSUPPORTED":
                raise
            log.info("DO_SET_MODE failed (%s); trying SET_MODE", exc)
            self.link.send(self.link.endpoint.set_mode(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                       _COPTER_BY_NAME[name]))  # fmt: skip
            shown = await self._wait_heartbeat(
                lambda hb: self.mode_name(hb) == name, self.mode_confirm_timeout_s
            )
            if not shown:
                raise CommandRejected("SET_MODE", NOT_CONFIRMED, name) from exc

    async def enter_guided(self) -> None:
        """GUIDED (Copter mode 4)."""
        await self.set_mode("GUIDED")

    async def hold(self) -> None:
        await self.set_mode(self.hold_mode)

    async def land(self) -> None:
        await self.set_mode("LAND")

    async def rtl(self) -> None:
        await self.set_mode("RTL")

    async def takeoff(self, alt_m: float) -> None:
        """GUIDED, arm, then MAV_CMD_NAV_TAKEOFF with param7 = ``alt_m`` above home (relative)."""
        if not math.isfinite(alt_m) or alt_m <= 0:
            raise ValueError(f"alt_m must be > 0, got {alt_m!r}")
        if not self.is_companion_mode():
            await self.enter_guided()
        hb = self.link.autopilot
        if hb is None or not hb.armed:
            await self.arm_when_ready()
        await self.link.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m,
                                timeout_s=self.command_timeout_s, retries=self.command_retries)  # fmt: skip

    async def request_streams(self) -> list[str]:
        """REQUEST_DATA_STREAM groups (ArduPilot honours them), then per-message intervals."""
        for stream_id, rate_hz in self.data_streams:
            self.link.send(self.link.endpoint.request_data_stream(stream_id, rate_hz))
        return await super().request_streams()

    def position_trusted(self) -> PositionTrust:
        """EKF_STATUS_REPORT with EKF_POS_HORIZ_ABS and EKF_PRED_POS_HORIZ_ABS, not uninitialised,
        no GPS glitch, not in constant-position mode (about 40 s after boot on SITL; the prearm
        check passes earlier and is not enough), and LOCAL_POSITION_NED arriving."""
        stale = self._fresh_local_position()
        if stale is not None:
            return stale
        ekf = self.link.latest(EkfStatus)
        if ekf is None or self.link.age_s(EkfStatus) > max(self.position_max_age_s, 2.0):
            return PositionTrust(False, "no recent EKF_STATUS_REPORT")
        if ekf.uninitialized or ekf.gps_glitch or ekf.const_pos_mode:
            return PositionTrust(False, f"EKF not usable (flags 0x{ekf.flags:x})")
        if not (ekf.pos_horiz_abs_ok and ekf.pred_pos_horiz_abs_ok):
            return PositionTrust(False, f"EKF has no absolute horizontal position (flags 0x{ekf.flags:x})")
        return PositionTrust(True, "EKF absolute horizontal position valid")


def autopilot_for(link: Link, flavour: Flavour | str | None = None, **kwargs: float) -> Autopilot:
    """The :class:`Autopilot` for the link's autopilot (HEARTBEAT.autopilot) or ``flavour``."""
    if flavour is None:
        hb = link.autopilot
        if hb is None:
            raise VehicleError("no autopilot HEARTBEAT yet: wait for the link or give the flavour")
        flavour = flavour_of(hb)
    cls = {Flavour.PX4: Px4, Flavour.ARDUPILOT: ArduCopter}[Flavour(flavour)]
    return cls(link, **kwargs)  # type: ignore[arg-type]
