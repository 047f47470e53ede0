"""The steps the mission carries out when the supervisor moves it: take off, engage, the final
action (fly over the estimate, hand the vehicle back to the autopilot's own mode), and the hold
a stop leaves behind. Each step reports its outcome as a fact (``mission.outcomes``); the next
decision is the supervisor's.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
from typing import TYPE_CHECKING

import numpy as np

from companion.errors import CommandRejected, CommandTimeout, VehicleError
from companion.mavlink.autopilot import Autopilot, Flavour
from companion.mavlink.endpoint import result_name
from companion.mavlink.events import CommandAck
from companion.mavlink.link import Subscription

if TYPE_CHECKING:
    from companion.app.mission import Mission

log = logging.getLogger(__name__)

MAV_SEVERITY_WARNING = 4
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

    async def takeoff(self, ap: Autopilot) -> None:
        m = self.m
        try:
            await ap.takeoff(m.altitude_m)
        except (CommandRejected, CommandTimeout, VehicleError) as exc:
            # a retried NAV_TAKEOFF whose first ACK was lost is refused because the vehicle is
            # already taking off (ArduPilot): believe the vehicle, not the answer
            if not await m.wait_for(m.climbing, CLIMB_CHECK_S):
                m.outcomes.takeoff = str(exc)
                return
            m.event("warning", text=f"takeoff answered {exc}, but the vehicle is climbing")
        m.outcomes.takeoff = ""

    async def engage(self, ap: Autopilot, *, offered: bool) -> None:
        """Stream a hover and switch to the companion's mode (unless the vehicle is in it)."""
        m = self.m
        if m.outside_area():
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
        taken = m.vehicle_lost()
        if taken is not None:  # the pilot wins, during the final action too: no mode command
            m.sup.release()
            m.counters.overrides += 1
            m.statustext(f"{taken}: stopped", MAV_SEVERITY_WARNING)
            m.event("warning", text=f"{taken} during the final action ({action}); nothing more sent")
            m.outcomes.action = f"{action} not sent: {taken}"[:60]
            return
        await self.hand_back(ap, action)
        m.outcomes.action = f"{action} after localized"

    async def move_over_estimate(self, ap: Autopilot) -> None:
        """Fly the last metre to a hover over the estimate: the NLP with only its time,
        smoothness and terminal terms (explore weights) keeps within the limits."""
        m = self.m
        est = m.estimator.estimate()
        if est is None:
            m.commanded.hold_here()
            return
        t = m.now()
        req = m.plan_request(t, est, previous=None)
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
        if await m.wait_for(lambda: m.vehicle_lost() is not None,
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
