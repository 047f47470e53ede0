"""The asyncio application: one TaskGroup wiring the link, the search, the replan loop and the
setpoint stream, with the supervisor deciding.

Data flow (DESIGN.md): LOCAL_POSITION_NED -> :class:`VehicleTrack`; each beacon measurement is
paired with the interpolated position at its arrival and fed to the estimator; every ΔT the
planner solves in a worker thread from the predicted state at the time the new plan takes over
(:mod:`companion.app.replanner`); the stream samples the commanded trajectory at "now" at a fixed
rate and never waits on a solve (:mod:`companion.app.setpoints`). Ten times a second the mission
gathers what it observes into :class:`~companion.app.supervisor.Facts`, the supervisor decides
and moves the state machine, and the mission carries out the step the new state calls for
(:mod:`companion.app.phases`).

Mission time is seconds since the mission started (``clock() - epoch``); events are stamped by
the link with the same clock, so measurements and positions pair on one time base. The clock is
monotonic: a companion board without a real-time clock has its wall clock set by NTP or gpsd
after the service started, and a step of it must not drop positions, pair ranges with old
positions or end the search at once. Wall-clock time is used only where it means something
outside the process: signing timestamps and the stamps of the tlog and the mission log.

Failsafes (the supervisor's rules; README "Flying a real vehicle"): a planner exception, NaN or
late solve keeps the previous plan and after ``mission.max_planner_failures`` in a row holds; no
beacon measurement for ``beacon.silence_timeout_s`` holds; outside the area by more than
``mission.geofence_margin_m`` brakes and holds inside; battery below
``mission.battery_rtl_fraction`` returns to launch; the link gone stops streaming, listens and
re-acquires; the vehicle leaving the companion's mode, or disarming (an in-air reboot looks like
that), stops commanding at once; no LOCAL_POSITION_NED for ``POSITION_STALE_S`` while the
autopilot is still heard (GPS loss, EKF failure) brakes from the last setpoint to a hover there,
the only thing that is safe to send without a position. Measurements that cannot be paired with
a position are counted as ``unpaired``, never fed to the estimator.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.app.observer import Observer
from companion.app.phases import Outcomes, Phases
from companion.app.recorder import JsonlLog, TlogWriter
from companion.app.replanner import Replanner
from companion.app.result import Causes, MissionCounters, MissionResult, Status, result_of
from companion.app.series import ThinnedSeries
from companion.app.setpoints import Commanded
from companion.app.supervisor import (
    Event,
    Facts,
    Limits,
    State,
    Supervisor,
    Transition,
)
from companion.config import Config, as_dict
from companion.errors import CommandRejected, CommandTimeout, CompanionError, LinkLost, VehicleError
from companion.estimation import Estimate
from companion.maths.trajectory import Trajectory
from companion.mavlink.autopilot import Autopilot, autopilot_for
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import (
    BeaconInputSpec,
    BeaconMeasurement,
    Direction,
    LocalPosition,
)
from companion.mavlink.link import Link, LinkState
from companion.mavlink.signing import spec_from_config
from companion.planning import Planner, PlanRequest
from companion.search.multi import MultiSearch
from companion.search.tracking import TrackPoint, VehicleTrack

__all__ = ["Mission", "MissionCounters", "MissionResult", "Status"]

log = logging.getLogger(__name__)

MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6
POSITION_STALE_S = 1.0  # no LOCAL_POSITION_NED for this long while searching: position failsafe
REBOOT_BACKSTEP_S = 1.0  # time_boot_ms going back by more than this: the autopilot rebooted
TICK_S = 0.1  # how often the supervisor decides
OFF_GROUND_M = 1.0  # above this height (and in the air, or armed) the vehicle has left the ground
TAKEOFF_TIMEOUT_S = 60.0
REQUEST_PERIOD_S = 1.0  # a message the mission waits for is asked for at most this often
ENGAGE_HEARTBEAT_WAIT_S = 1.5
"""Stopped while engaging: how long to wait for a HEARTBEAT in our mode (the mode command may
have been accepted with the 1 Hz HEARTBEAT not showing it yet), streaming meanwhile; if none
comes the vehicle is not ours and nothing is sent."""


class Mission:
    """One search mission over a MAVLink link. ``await Mission(cfg, ...).run()``."""

    def __init__(self, cfg: Config, *, log_dir: Path, clock: Callable[[], float] = time.monotonic,
                 wall_clock: Callable[[], float] = time.time,
                 on_status: Callable[[Status], None] | None = None,
                 planner: Planner | None = None) -> None:
        self.cfg = cfg
        self.log_dir = log_dir
        self.clock = clock
        self.wall_clock = wall_clock
        self.on_status = on_status
        self.epoch = clock()
        self._signing = spec_from_config(cfg.link.signing)  # a bad key file stops start-up here
        self.planner = planner if planner is not None else Planner(cfg)  # built once, at start-up
        # track; per beacon: estimator, density history (one beacon: one SearchPipeline)
        self.search = MultiSearch(cfg, on_localized=self._beacon_localized)
        self.track: VehicleTrack = self.search.track
        mc = cfg.mission
        self.sup = Supervisor(limits=Limits(
            position_timeout_s=mc.position_timeout_s, handover_timeout_s=mc.handover_timeout_s,
            takeoff_timeout_s=TAKEOFF_TIMEOUT_S, max_search_s=cfg.termination.max_time_s,
            auto_takeoff=mc.auto_takeoff, reengage=mc.reengage), on_change=self._on_transition)
        self.counters = MissionCounters()
        self.altitude_m = cfg.vehicle.search_altitude_m
        self.commanded = Commanded(cfg, self.track, self.now, self.altitude_m)
        self.replanner = Replanner(self)
        self.phases = Phases(self)
        self.observe = Observer(self)
        self.outcomes = Outcomes()
        self.causes = Causes(self.event)
        self.link: Link | None = None
        self.ap: Autopilot | None = None
        self.engaged_once = False
        self.localized_at: float | None = None
        self.last_meas_t: float | None = None
        self.streaming = False  # what the stream last did (the heartbeat's health gate)
        self._last_stream_tick: float | None = None
        # for the plot, the exports and the page, bounded (thinned evenly when full): (t, n, e)
        self.path: ThinnedSeries[tuple[float, float, float]] = ThinnedSeries()
        # (t, n, e, sigma) of the lowest id's estimates, and of every beacon's
        self.estimates: ThinnedSeries[tuple[float, float, float, float]] = ThinnedSeries()
        self.beacon_estimates: dict[int, ThinnedSeries[tuple[float, float, float, float]]] = {}
        self._warned = 0  # the search's warnings logged so far
        self.origin: tuple[float, float, float] | None = None
        self.reason = ""
        self._jlog: JsonlLog | None = None
        self._last_boot_s: float | None = None
        self.stop_request: str | None = None  # why the mission is being stopped, if it is
        self._ended = False  # the mission ran to its end (the link may still be closing)

    # ------------------------------------------------------------------ time and logging

    def now(self) -> float:
        return self.clock() - self.epoch

    def event(self, event_kind: str, /, **fields: Any) -> None:
        if self._jlog is not None:
            self._jlog.write(event_kind, mission_t=round(self.now(), 3), **fields)

    def statustext(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        if self.link is not None:
            with contextlib.suppress(OSError, CompanionError, RuntimeError):  # RuntimeError: closed
                self.link.statustext(severity, f"BCN: {text}")

    def _healthy(self) -> bool:
        """Heartbeat gate: the stream is ticking when it should."""
        if self.streaming and self._last_stream_tick is not None:
            return self.now() - self._last_stream_tick < 1.0
        return True

    async def wait_for(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.1) -> bool:
        try:
            async with asyncio.timeout(timeout_s):
                while not predicate():  # noqa: ASYNC110 - state owned by other tasks and the link
                    await asyncio.sleep(poll_s)
        except TimeoutError:
            return False
        return True

    # ------------------------------------------------------------------ the application

    async def run(self) -> MissionResult:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        tlog = TlogWriter(self.log_dir / "flight.tlog")
        self._jlog = JsonlLog(self.log_dir / "mission.jsonl", clock=self.wall_clock)
        self.event("config", config=as_dict(self.cfg))
        bc = self.cfg.beacon
        beacon = BeaconInputSpec(source=bc.source, range_name=bc.range_name, rss_name=bc.rss_name,
                                 component=bc.component, sensor_id=bc.sensor_id,
                                 ids=bc.id_list)
        lc = self.cfg.link
        wall = self.wall_clock

        def record(direction: Direction, raw: bytes, _t: float) -> None:
            tlog.on_frame(direction, raw, wall())  # a tlog's stamps are Unix time, whatever the link's clock

        endpoint = Endpoint(system_id=lc.system_id, component_id=lc.component_id,
                            target_system=lc.target_system, target_component=lc.target_component,
                            beacon=beacon, on_frame=record, clock=wall, signing=self._signing)
        try:
            async with Link(endpoint, lc.url, healthy=self._healthy,
                            link_timeout_s=lc.heartbeat_timeout_s, clock=self.clock) as link:
                self.link = link
                try:
                    await self._run_tasks(link)
                    self._ended = True
                except asyncio.CancelledError:
                    _uncancel()
                    await self._stop_on_request(link)
                finally:
                    self.link = None  # closing: nothing may send on it any more
        except asyncio.CancelledError:  # before the link was open, a second stop, or while closing
            _uncancel()
            if not self._ended:
                self._stopped()
        except (OSError, CompanionError) as exc:
            self.reason = self.reason or f"{type(exc).__name__}: {exc}"
            log.error("mission stopped: %s", self.reason)
            self.sup.abort(self.now(), self.reason)
        finally:
            self.sup.release()
            self.streaming = False
            tlog.close()
        result = result_of(self, endpoint)
        self.event("result", localized=result.localized, time_to_localize_s=result.time_to_localize_s,
                   reason=result.reason, counters=vars(self.counters))
        self._jlog.close()
        return result

    async def _run_tasks(self, link: Link) -> None:
        async with asyncio.TaskGroup() as tg:
            workers = [
                tg.create_task(self._ingest_positions(link), name="positions"),
                tg.create_task(self._ingest_beacon(link), name="beacon"),
                tg.create_task(self._streamer(link), name="streamer"),
                tg.create_task(self.replanner.loop(), name="planner"),
                tg.create_task(self._status_loop(), name="status"),
            ]
            try:
                await self._supervise(link)
            finally:
                for w in workers:
                    w.cancel()

    # ------------------------------------------------------------------ stopping

    def request_stop(self, why: str) -> None:
        """Record why the mission is being stopped (``SIGTERM``, ``SIGINT``); the caller then
        cancels :meth:`run`, which hands the vehicle back to a hover and returns its result."""
        if self.stop_request is None and not self._ended:  # a stop after the end changes nothing
            self.stop_request = why

    def _ours(self) -> bool:
        return self.observe.vehicle_lost() is None and self.observe.in_our_mode()

    def _stopped(self) -> None:
        why = self.stop_request or "cancelled"
        self.sup.release()
        self.reason = self.reason or f"stopped ({why})"
        self.sup.abort(self.now(), f"stopped ({why})")

    async def _stop_on_request(self, link: Link) -> None:
        """Stopped while it may be commanding (the service stopped, Ctrl-C): leave the vehicle
        hovering in the autopilot's own hold mode, never to its offboard-loss failsafe (PX4's
        default COM_OBL_RC_ACT descends without holding position), or carry out the final action
        (land, RTL) the stop interrupted. Streams the brake to a hover until the autopilot accepts
        the mode, as a final action does; sends nothing if the pilot has the vehicle or the
        companion was not commanding it."""
        ap = self.ap
        owed, self.phases.owed_action = self.phases.owed_action, None
        commanding = owed is not None or (self.sup.commanding and self.commanded.current is not None)
        if commanding and ap is not None and link.state is LinkState.UP:
            streamer = asyncio.create_task(self._streamer(link), name="final streamer")
            try:
                if self.sup.state is State.ENGAGING:  # our mode may be accepted, not yet in a HEARTBEAT
                    await self.wait_for(self._ours, ENGAGE_HEARTBEAT_WAIT_S)
                if self._ours():
                    why, action = self.stop_request or "cancelled", owed or "hover"
                    log.warning("stopping (%s): handing the vehicle back (%s)", why, action)
                    self.statustext(f"stopping ({why}): {action}", MAV_SEVERITY_WARNING)
                    self.commanded.hold_commanded()
                    await self.phases.hand_back(ap, action)
            finally:
                streamer.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await streamer
        self._stopped()

    # ------------------------------------------------------------------ inputs

    async def _ingest_positions(self, link: Link) -> None:
        last_path_t = -1.0
        target = link.endpoint.target_system

        def from_autopilot(p: LocalPosition) -> bool:
            # a second vehicle or a simulator behind the same router must never move our track
            ap_id = link.autopilot_id
            return (p.system, p.component) == ap_id if ap_id is not None else p.system == target

        with link.subscribe(LocalPosition, maxsize=256, predicate=from_autopilot) as sub:
            async for p in sub:
                t = p.received_s - self.epoch
                if self._last_boot_s is not None and p.time_boot_s < self._last_boot_s - REBOOT_BACKSTEP_S:
                    self.counters.reboots += 1
                    self.event("warning", text=f"autopilot rebooted (time_boot {self._last_boot_s:.1f} s -> "
                                               f"{p.time_boot_s:.1f} s)")
                self._last_boot_s = p.time_boot_s
                self.search.add_position(TrackPoint(t, p.north_m, p.east_m, p.down_m,
                                                    p.vn_m_s, p.ve_m_s, p.vd_m_s))
                if t - last_path_t >= 0.5:
                    last_path_t = t
                    self.path.append((t, p.north_m, p.east_m))

    async def _ingest_beacon(self, link: Link) -> None:
        with link.subscribe(BeaconMeasurement, maxsize=256) as sub:
            async for m in sub:
                self._on_measurement(m)

    def _on_measurement(self, m: BeaconMeasurement) -> None:
        t = m.received_s - self.epoch
        out = self.search.add_measurement(t, m.value, m.kind, m.beacon_id)
        n, c = self.search.counts, self.counters  # the pipeline counts; the report's counters mirror it
        c.measurements, c.accepted, c.rejected, c.unpaired, c.wrong_kind = (
            n.received, n.accepted, n.rejected, n.unpaired, n.wrong_kind)
        if out is None:  # a beacon id not searched for (counted)
            return
        paired, res = out.measurement, out.result
        if paired is None or res is None:  # unpaired, or of the other kind
            return
        if out.accepted:
            self.last_meas_t = t
        ids = {} if self.search.single else {"beacon": m.beacon_id}
        self.event("measurement", value=m.value, beacon_kind=m.kind, north_m=paired.sensor_north_m,
                   east_m=paired.sensor_east_m, down_m=paired.sensor_down_m, accepted=res.accepted,
                   reason=res.reason, **ids)
        est = out.estimate
        if est is not None:
            row = (t, est.north_m, est.east_m, est.sigma_m)
            self.beacon_estimates.setdefault(m.beacon_id, ThinnedSeries()).append(row)
            if self.search.single or m.beacon_id == self.search.primary_id:
                self.estimates.append(row)
            self.event("estimate", north_m=est.north_m, east_m=est.east_m, sigma_m=est.sigma_m,
                       ambiguous=est.ambiguous, n=est.n_measurements, **ids)

    def _beacon_localized(self, beacon_id: int, est: Estimate, t_s: float) -> None:
        """One of several beacons localized: reported at once; the search goes on for the others."""
        lat, lon = self.latlon(est.north_m, est.east_m)
        where = f"{lat:.6f},{lon:.6f}" if lat is not None else f"N{est.north_m:.1f} E{est.east_m:.1f}"
        self.statustext(f"beacon {beacon_id} found {where} +-{est.sigma_m:.1f}m", MAV_SEVERITY_NOTICE)
        start = self.sup.search_start_s
        self.event("beacon_localized", beacon=beacon_id, north_m=est.north_m, east_m=est.east_m,
                   sigma_m=est.sigma_m, lat=lat, lon=lon,
                   time_to_localize_s=None if start is None else t_s - start,
                   left=self.search.unlocalized())
        log.info("beacon %d localized at N %.2f E %.2f (1-sigma %.2f m); %d left", beacon_id,
                 est.north_m, est.east_m, est.sigma_m, len(self.search.unlocalized()))
        for w in self.search.warnings[self._warned:]:
            log.warning("%s", w)
            self.event("warning", text=w)
            self.statustext(w, MAV_SEVERITY_WARNING)
        self._warned = len(self.search.warnings)
        self.replanner.now()  # plan for the next one

    def plan_request(self, t_start: float, *, previous: Trajectory | None) -> PlanRequest:
        """The planning problem from the commanded state at ``t_start``."""
        pos, vel = self.commanded.state_at(t_start)
        return self.search.plan_request(t_start, self.commanded.clamp_ne(pos), vel,
                                        self.commanded.altitude_at(t_start), previous)

    # ------------------------------------------------------------------ setpoint stream

    async def _streamer(self, link: Link) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.cfg.mission.setpoint_rate_hz
        next_tick = loop.time()
        while True:
            next_tick += period
            delay = next_tick - loop.time()
            if delay < -period:  # fell behind (loop stalled): resynchronise, don't burst
                next_tick = loop.time()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
            self.streaming = self.sup.streams(self.observe.stream_facts(link))
            if not self.streaming:
                continue
            self._last_stream_tick = self.now()
            sp = self.commanded.setpoint(self.now())
            if sp is None:
                continue
            link.send_setpoint(sp)
            self.counters.setpoints_sent += 1

    # ------------------------------------------------------------------ what the mission observes

    def streams_now(self) -> bool:
        """Whether the stream sends setpoints at this instant (the supervisor's rule)."""
        return self.link is not None and self.sup.streams(self.observe.stream_facts(self.link))

    async def _status_loop(self) -> None:
        while True:
            await asyncio.sleep(0.5)
            if self.on_status is not None:
                self.on_status(self.status())

    def status(self) -> Status:
        est = self.search.estimate
        last = self.track.last
        dist = None
        if est is not None and last is not None:
            dist = math.hypot(last.north_m - est.north_m, last.east_m - est.east_m)
        start = self.sup.search_start_s
        return Status(state=self.sup.state.value, elapsed_s=self.now(),
                      search_s=None if start is None else self.now() - start,
                      estimate_ne_m=None if est is None else (est.north_m, est.east_m),
                      sigma_m=None if est is None else est.sigma_m, distance_to_estimate_m=dist,
                      measurements=self.counters.accepted,
                      **({} if self.search.single else {
                          "beacon_id": self.search.focus_id, "beacons": len(self.search.beacons),
                          "beacons_localized": len(self.search.localized_at)}))

    async def _supervise(self, link: Link) -> None:
        lc = self.cfg.link
        try:
            await link.wait_link_up(lc.connect_timeout_s)
        except LinkLost:
            why = self.observe.why_silent(link)
            self.reason = f"no autopilot HEARTBEAT on {lc.url} within {lc.connect_timeout_s:g} s{why}"
            self.sup.abort(self.now(), "no autopilot")
            return
        flavour = None if lc.flavour == "auto" else lc.flavour
        self.ap = ap = autopilot_for(link, flavour, command_timeout_s=lc.command_timeout_s,
                                     arm_timeout_s=self.cfg.mission.arm_timeout_s,
                                     command_retries=lc.command_retries,
                                     mode_confirm_timeout_s=max(5.0, 2.0 * lc.heartbeat_timeout_s))
        self.sup.step(Facts(time_s=self.now(), link_up=True))
        await self._prepare(ap)
        keep = asyncio.create_task(ap.keep_streams(), name="streams")
        try:
            await self.decide_until_done()
        finally:
            keep.cancel()
            await asyncio.wait([keep])  # its end, without taking an exception of its own as ours
            if not keep.cancelled() and keep.exception() is not None:
                log.error("keeping the streams failed: %r", keep.exception())

    async def decide_until_done(self) -> None:
        """Ten times a second: gather the facts, let the supervisor decide, carry out the step."""
        link, ap = self.link, self.ap
        assert link is not None and ap is not None
        while not self.sup.done:
            self.causes.link_tick(self.now(), link.quiet_s())
            tr = self.sup.step(self.observe.facts())
            if tr is not None:
                await self.phases.enter(tr, ap)
                continue
            await self.phases.while_in(self.sup.state, link, ap)
            await asyncio.sleep(TICK_S)

    async def _prepare(self, ap: Autopilot) -> None:
        failures = await ap.request_streams()
        for f in failures:
            self.event("warning", text=f"stream request failed: {f}")
        try:
            report = await ap.read_safety_params(fix=self.cfg.mission.fix_safety_params)
        except (CommandTimeout, CommandRejected, VehicleError) as exc:
            log.warning("could not read safety parameters: %s", exc)
            return
        for w in report.warnings:
            log.warning("safety: %s", w)
            self.event("safety", text=w)
            self.statustext(w, MAV_SEVERITY_WARNING)  # chunked (MAVLink 2 STATUSTEXT id/chunk_seq)
        for f in report.fixed:
            self.event("safety_fixed", text=f)

    def _on_transition(self, tr: Transition) -> None:
        log.info("state %s -> %s (%s%s)", tr.old, tr.new, tr.event, f": {tr.reason}" if tr.reason else "")
        self.event("state", old=tr.old.value, new=tr.new.value, event=tr.event.value, reason=tr.reason)
        self.statustext(f"{tr.new.value}" + (f" ({tr.reason})" if tr.reason else ""))
        if tr.event is Event.LINK_LOST:
            self.causes.note(tr.time_s, f"link lost: nothing from the autopilot for "
                                        f"{self.cfg.link.heartbeat_timeout_s:g} s")
        elif tr.event is Event.ENGAGE_FAILED:
            self.causes.note(tr.time_s, tr.reason)
        if tr.new is State.DONE and not self.reason and tr.event is not Event.ACTION_DONE:
            if tr.old is State.OVERRIDDEN:
                ph = self.phases
                rebooted = ph.lost_disarmed and self.counters.reboots > 0  # seen once positions resume
                final = ph.lost_reason + (" (the autopilot rebooted)" if rebooted else "")
            else:
                final = tr.reason
            self.reason = self.causes.reason(final)


    def latlon(self, north_m: float, east_m: float) -> tuple[float | None, float | None]:
        if self.origin is None:
            return None, None
        import pymap3d

        lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, *self.origin)
        return float(lat), float(lon)


def _uncancel() -> None:
    """The mission handles the cancellation it was sent (a stop request) and ends normally; the
    task's pending-cancel count goes back so that timeouts inside the final hold still work."""
    task = asyncio.current_task()
    if task is not None:
        task.uncancel()
