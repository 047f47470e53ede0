"""The steps the mission carries out when the supervisor moves it (:meth:`Phases.enter`) and
while it stays (:meth:`Phases.while_in`): take off, engage, hold for a failsafe, offer a hover
for the pilot's handover, the final action (fly over the estimate, hand the vehicle back to the
autopilot's own mode). Each step reports its outcome as a fact (``mission.outcomes``); the next
decision is the supervisor's.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
from typing import TYPE_CHECKING

import numpy as np

from companion.app.supervisor import HANDS_BACK, Cause, Event, State, Transition
from companion.errors import CommandRejected, CommandTimeout, VehicleError
from companion.estimation import Estimate
from companion.mavlink.autopilot import Autopilot, Flavour
from companion.mavlink.events import CommandAck, HomePosition
from companion.mavlink.link import Link, Subscription
from companion.mavlink.wire import result_name

if TYPE_CHECKING:
    from companion.app.mission import Mission

log = logging.getLogger(__name__)

MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
REQUEST_PERIOD_S = 1.0  # a message the mission waits for is asked for at most this often
REQUEST_GIVE_UP = 30  # and at most this many times
CLIMB_CHECK_S = 3.0  # a refused takeoff: how long to look for the climb it may have started anyway
FINAL_MOVE_MAX_S = 15.0  # the last metre to the estimate, at most
MODE_COMMANDS = (176, 11)  # MAV_CMD_DO_SET_MODE; ArduPilot acks a SET_MODE message (#11) as command 11


@dataclasses.dataclass
class Outcomes:
    """The outcome of each step: None while it has not finished, "" for success, else why not."""

    takeoff: str | None = None
    engage: str | None = None
    action: str | None = None


class Phases:
    """The mission's steps, on its link and autopilot."""

    def __init__(self, mission: Mission) -> None:
        self.m = mission
        self.owed_action: str | None = None  # a final action a stop interrupted
        self.offered = False  # a hover is streamed for the pilot's handover
        self.outside_warned: str | None = None
        self.requested: dict[str, tuple[int, float]] = {}  # awaited message: (requests, last request)
        self.lost_reason = "the pilot took the vehicle"  # why OVERRIDDEN: the pilot, or a disarm
        self.lost_disarmed = False

    async def enter(self, tr: Transition, ap: Autopilot) -> None:
        """Carry out what entering ``tr.new`` calls for."""
        m = self.m
        new, ev = tr.new, tr.event
        if ev is Event.LINK_LOST:
            m.counters.link_losses += 1
        if tr.old is State.WAIT_POSITION and ev in (Event.POSITION_OK, Event.AUTO_TAKEOFF):
            m.origin = m.observe.frame_origin(ap)
        if new is State.TAKEOFF:
            m.outcomes.takeoff = None
            await self.takeoff(ap)
        elif new is State.ENGAGING:
            m.outcomes.engage = None
            await self.engage(ap, offered=tr.old is State.WAIT_HANDOVER and self.offered)
        elif new is State.SEARCH:
            if not (ev is Event.RECOVERED and tr.cause is Cause.PLANNER):  # that replan was just applied
                m.replanner.now()
        elif new is State.HOLD:
            self._failsafe(tr)
        elif new is State.LOCALIZED:
            m.localized_at = tr.time_s
            est = m.search.estimate
            assert est is not None
            self._report_target(est)
            m.outcomes.action = None
            await self.final_action(ap, m.cfg.mission.on_localized)
        elif new is State.OVERRIDDEN:
            self._overridden(tr, ap)
        elif (tr.old, ev) in HANDS_BACK:
            await self.hand_back(ap, "rtl" if ev is Event.BATTERY_LOW else m.cfg.mission.on_timeout)
        if new is not State.WAIT_HANDOVER:
            self.offered = False
        if new in (State.WAIT_POSITION, State.WAIT_HANDOVER, State.OVERRIDDEN, State.LINK_LOST):
            m.commanded.set(None)  # nothing of an earlier plan is sent again

    def _failsafe(self, tr: Transition) -> None:
        m = self.m
        cause = tr.cause
        assert cause is not None
        m.counters.failsafes += 1
        m.event("failsafe", reason=cause.value, detail=tr.reason)
        m.statustext(f"failsafe {cause.value}", MAV_SEVERITY_WARNING)
        if cause in (Cause.PLANNER, Cause.GEOFENCE):
            m.commanded.hold_here()
        elif cause is Cause.POSITION:
            m.commanded.hold_commanded()

    def _overridden(self, tr: Transition, ap: Autopilot) -> None:
        m = self.m
        if tr.event is not Event.MODE_LOST:
            return
        hb = m.link.autopilot if m.link is not None else None
        mode = ap.mode_name(hb) if hb is not None else "?"
        if hb is not None and not hb.armed:
            m.counters.disarms += 1
            self.lost_reason, self.lost_disarmed = f"the vehicle disarmed in {mode}", True
            m.statustext(f"vehicle disarmed ({mode}): stopped", MAV_SEVERITY_WARNING)
        else:
            m.counters.overrides += 1
            quiet = m.causes.quiet_before(tr.time_s)
            if quiet is not None:  # the autopilot's own loss failsafe, most likely, not the pilot
                m.causes.note(tr.time_s, f"link quiet {quiet:.1f} s")
                self.lost_reason = (f"the autopilot left {ap.companion_mode} for {mode} after the link was "
                                    f"quiet {quiet:.1f} s (its setpoint-loss failsafe?)")
                m.statustext(f"autopilot left {ap.companion_mode} ({mode}): stopped", MAV_SEVERITY_WARNING)
            else:
                self.lost_reason = "the pilot took the vehicle"
                m.statustext(f"pilot took over ({mode}): stopped", MAV_SEVERITY_WARNING)
            self.lost_disarmed = False
        m.causes.note(tr.time_s, self.lost_reason)

    async def while_in(self, state: State, link: Link, ap: Autopilot) -> None:
        """What a state asks for on every tick in which nothing changes."""
        m = self.m
        if state is State.WAIT_POSITION:
            for name, missing in (("HOME_POSITION", link.latest(HomePosition) is None),
                                  ("GPS_GLOBAL_ORIGIN", m.observe.frame_origin(ap) is None)):
                if missing:
                    await self._request(link, name)
        elif state is State.WAIT_HANDOVER:
            self._offer_hover(link)

    async def _request(self, link: Link, name: str) -> None:
        """Ask for a message the mission waits for: at most once per REQUEST_PERIOD_S, one
        COMMAND_LONG each time (no resend: the next request is the retry), and after
        REQUEST_GIVE_UP requests not any more, with one warning (ArduPilot cannot send
        GPS_GLOBAL_ORIGIN before its EKF origin is set; asking faster changes nothing)."""
        m = self.m
        sent, last = self.requested.get(name, (0, -math.inf))
        if sent >= REQUEST_GIVE_UP or m.now() - last < REQUEST_PERIOD_S:
            return
        self.requested[name] = (sent + 1, m.now())
        if sent + 1 == REQUEST_GIVE_UP:
            text = (f"{name}: asked {REQUEST_GIVE_UP} times without it; not asking again (still "
                    "waiting for the autopilot to send it)")
            log.warning(text)
            m.event("warning", text=text)
        with contextlib.suppress(CommandTimeout, CommandRejected):
            await link.request_message(name, timeout_s=REQUEST_PERIOD_S / 2, retries=0)

    def _offer_hover(self, link: Link) -> None:
        """Stream a hover for the pilot's switch once the vehicle is armed and airborne in the
        area; outside, say once why not, and drop the hover (it would be a step to the edge)."""
        m = self.m
        if m.sup.streams(m.observe.stream_facts(link)):
            if not self.offered or m.commanded.current is None:
                m.commanded.hold_here()
            self.offered, self.outside_warned = True, None
            return
        hb = link.autopilot
        outside = m.observe.outside_area()
        if outside and hb is not None and hb.armed and m.observe.airborne():
            if self.outside_warned is None:
                log.warning("no handover: %s", outside)
                m.event("warning", text=f"no handover: {outside}")
                m.statustext(f"fly into the area: {outside}", MAV_SEVERITY_WARNING)
            self.outside_warned = outside
            m.commanded.set(None)  # rebuilt inside
        self.offered = False

    def _report_target(self, est: Estimate) -> None:
        m = self.m
        lat, lon = m.latlon(est.north_m, est.east_m)
        text = f"target {lat:.6f},{lon:.6f} +-{est.sigma_m:.1f}m" if lat is not None else \
            f"target N{est.north_m:.1f} E{est.east_m:.1f} +-{est.sigma_m:.1f}m"
        m.statustext(text, MAV_SEVERITY_NOTICE)
        m.event("localized", north_m=est.north_m, east_m=est.east_m, sigma_m=est.sigma_m,
                   lat=lat, lon=lon)

    async def takeoff(self, ap: Autopilot) -> None:
        m = self.m
        try:
            await ap.takeoff(m.altitude_m)
        except (CommandRejected, CommandTimeout, VehicleError) as exc:
            # a retried NAV_TAKEOFF whose first ACK was lost is refused because the vehicle is
            # already taking off (ArduPilot): believe the vehicle, not the answer
            if not await m.wait_for(m.observe.climbing, CLIMB_CHECK_S):
                m.outcomes.takeoff = str(exc)
                return
            m.event("warning", text=f"takeoff answered {exc}, but the vehicle is climbing")
        m.outcomes.takeoff = ""

    async def engage(self, ap: Autopilot, *, offered: bool) -> None:
        """Stream a hover and switch to the companion's mode (unless the vehicle is in it)."""
        m = self.m
        if m.observe.outside_area():
            m.commanded.set(None)  # no setpoint towards the area's edge, nor an old hold
            return  # the supervisor refuses the engagement
        if not offered or m.commanded.current is None:
            m.commanded.hold_here()
        hb = m.link.autopilot if m.link is not None else None
        if hb is None or not ap.is_companion_mode(hb):
            await asyncio.sleep(m.cfg.mission.prestream_s)
            try:
                await ap.enter_companion_mode()
            except (CommandRejected, CommandTimeout, VehicleError) as exc:
                m.outcomes.engage = f"could not enter {ap.companion_mode}: {exc}"
                return
        m.engaged_once = True
        m.outcomes.engage = ""

    async def final_action(self, ap: Autopilot, action: str) -> None:
        """After localizing: hover over the estimate (or land, RTL), unless the pilot has it."""
        m = self.m
        if action == "hover":
            await self.move_over_estimate(ap)
        taken = m.observe.vehicle_lost()
        if taken is not None:  # the pilot wins, during the final action too: no mode command
            m.sup.release()
            m.counters.overrides += 1
            m.statustext(f"{taken}: stopped", MAV_SEVERITY_WARNING)
            m.event("warning", text=f"{taken} during the final action ({action}); nothing more sent")
            m.outcomes.action = f"{action} not sent: {taken}"
            return
        await self.hand_back(ap, action)
        m.outcomes.action = f"{action} after localized"

    async def move_over_estimate(self, ap: Autopilot) -> None:
        """Fly the last metre to a hover over the estimate: the NLP with only its time,
        smoothness and terminal terms (explore weights) keeps within the limits."""
        m = self.m
        est = m.search.estimate
        if est is None:
            m.commanded.hold_here()
            return
        t = m.now()
        req = m.plan_request(t, previous=None)
        req = dataclasses.replace(req, explore=True, sigma_est_m=0.0,
                                  estimate_ne_m=m.commanded.clamp_ne(np.array([est.north_m, est.east_m])))
        try:
            res = await asyncio.to_thread(m.planner.plan, req)
        except Exception:  # never let the final move crash the mission: brake instead
            log.exception("planner raised on the final move")
            m.commanded.hold_here()
            return
        m.commanded.set(res.trajectory)
        # the move ends early when the pilot takes the vehicle: the stream stops at once
        if await m.wait_for(lambda: m.observe.vehicle_lost() is not None,
                            min(res.trajectory.duration_s, FINAL_MOVE_MAX_S)):
            m.sup.release()

    async def hand_back(self, ap: Autopilot, action: str) -> None:
        """Hand the vehicle to the autopilot's own mode for ``action``, then stop streaming.

        The stream stops as soon as the autopilot accepts the mode command: a HEARTBEAT confirms
        the new mode up to a second later, and setpoints sent meanwhile go to a mode that ignores
        them (ArduPilot outside GUIDED). Until then it streams (PX4 leaves OFFBOARD on a gap).
        ArduPilot has no gap failsafe (GUIDED holds the last target), so there the stream stops
        before the command goes out: a setpoint sent between the command and its ACK would
        reach the new mode.
        """
        m = self.m
        link = m.link
        assert link is not None
        m.sup.hand_back()
        if ap.flavour is Flavour.ARDUPILOT:
            m.sup.release()

        def mode_accepted(a: CommandAck) -> bool:  # the autopilot's, for the mode command: a router
            # also forwards the ACKs of a ground station's commands, and stopping on one of those
            # would leave PX4 without a stream, in OFFBOARD, before the mode change
            ep = link.endpoint
            return (a.command in MODE_COMMANDS and (a.system, a.component) == link.autopilot_id
                    and a.target_system in (0, ep.system_id) and a.target_component in (0, ep.component_id)
                    and result_name(a.result) == "MAV_RESULT_ACCEPTED")

        acks = link.subscribe(CommandAck, maxsize=8, predicate=mode_accepted)  # before the command goes out
        watcher = asyncio.create_task(self._release_on(acks))
        try:
            async with asyncio.timeout(m.cfg.mission.action_timeout_s):
                if action == "land":
                    await ap.land()
                elif action == "rtl":
                    await ap.rtl()
                else:
                    await ap.hold()
        except (CommandRejected, CommandTimeout, VehicleError, TimeoutError) as exc:
            log.warning("final action %s failed: %s", action, exc)
            m.event("warning", text=f"final action {action} failed: {exc}")
        except asyncio.CancelledError:  # stopped before the autopilot took it: the stop hands it back
            self.owed_action = action
            raise
        finally:
            watcher.cancel()
            acks.close()
            if self.owed_action is None:
                m.sup.release()

    async def _release_on(self, acks: Subscription[CommandAck]) -> None:
        await acks.get()
        self.m.sup.release()
