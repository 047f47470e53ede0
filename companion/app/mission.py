"""The asyncio application: one TaskGroup wiring the link, estimator, planner and streamer.

Data flow (DESIGN.md): LOCAL_POSITION_NED -> :class:`VehicleTrack`; each beacon measurement is
paired with the interpolated position at its arrival and fed to the estimator; every ΔT the
planner solves in a worker thread (``asyncio.to_thread``) from the predicted state at the time
the new plan takes over; the streamer samples the current trajectory at "now" at a fixed rate
and never waits on a solve; the supervisor task observes the vehicle and moves the state machine
of :mod:`companion.app.supervisor`, acting on each state it enters.

Mission time is seconds since the mission started (``clock() - epoch``); events are stamped by
the link with the same clock, so measurements and positions pair on one time base. The clock is
monotonic: a companion board without a real-time clock has its wall clock set by NTP or gpsd
after the service started, and a step of it must not drop positions, pair ranges with old
positions or end the search at once. Wall-clock time is used only where it means something
outside the process: signing timestamps and the stamps of the tlog and the mission log.

Failsafes (issue #5):
- planner exception, NaN or late solve: keep the previous plan; after
  ``mission.max_planner_failures`` in a row, brake and hold at the current position;
- no beacon measurement for ``beacon.silence_timeout_s``: finish the current plan (it ends in a
  hover), stop replanning, report; resume when measurements come back;
- outside the search area by more than ``mission.geofence_margin_m``: brake and hold inside;
- battery below ``mission.battery_rtl_fraction``: RTL;
- no autopilot HEARTBEAT for ``link.heartbeat_timeout_s``: stop streaming, keep listening,
  re-acquire;
- the vehicle leaves the mode the companion put it in: stop commanding at once (the pilot
  wins); re-engage only if ``mission.reengage`` and the pilot hands back an armed vehicle;
- the vehicle disarms while engaged (an autopilot reboot in the air looks like this: boot mode,
  disarmed, time_boot_ms restarted): the same as a mode loss, stop commanding at once, report it
  as a disarm (and as a reboot when LOCAL_POSITION_NED's time_boot_ms went back); never re-take
  a disarmed vehicle;
- no LOCAL_POSITION_NED for ``POSITION_STALE_S`` (1 s) while searching, and the autopilot still
  heard (a HEARTBEAT at least 0.5 s after the last position: GPS loss, EKF failure; a silent link
  is the link failsafe's): stop replanning and hold: the setpoint stream brakes from the last
  commanded setpoint (position, velocity) to a hover there, the only thing that is safe to send
  without a position (no plan, no geofence check, no localization from a stale position).
  Measurements that cannot be paired with a position are counted as ``unpaired``, never fed to
  the estimator. Resume when positions come back; if the autopilot's own failsafe leaves our
  mode, that is a mode loss.
A setpoint is never NaN and never outside the search-area box.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.app.recorder import JsonlLog, TlogWriter
from companion.app.supervisor import Event, State, Supervisor, Transition
from companion.config import Config, as_dict
from companion.errors import CommandRejected, CommandTimeout, CompanionError, LinkLost, VehicleError
from companion.estimation import Estimate, Measurement
from companion.maths.trajectory import Trajectory
from companion.mavlink.autopilot import Autopilot, Flavour, autopilot_for
from companion.mavlink.endpoint import Endpoint, result_name
from companion.mavlink.events import (
    BatteryStatus,
    BeaconInputSpec,
    BeaconMeasurement,
    CommandAck,
    Direction,
    ExtendedSysState,
    GpsGlobalOrigin,
    HomePosition,
    LandedState,
    LocalPosition,
    Setpoint,
)
from companion.mavlink.link import Link, LinkState, Subscription
from companion.mavlink.signing import spec_from_config
from companion.planning import Planner, PlanResult, brake_trajectory
from companion.search.history import DensityHistory
from companion.search.models import make_estimator_from_config, measurement_model
from companion.search.request import make_request
from companion.search.termination import is_localized
from companion.search.tracking import TrackPoint, VehicleTrack

log = logging.getLogger(__name__)

MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5
MAV_SEVERITY_INFO = 6
POSITION_STALE_S = 1.0  # no LOCAL_POSITION_NED for this long while searching: position failsafe
REBOOT_BACKSTEP_S = 1.0  # time_boot_ms going back by more than this: the autopilot rebooted


@dataclass
class MissionCounters:
    measurements: int = 0
    accepted: int = 0
    rejected: int = 0
    unpaired: int = 0
    wrong_kind: int = 0
    setpoints_sent: int = 0
    setpoints_clamped: int = 0
    setpoints_replaced: int = 0
    replans: int = 0
    planner_failures: int = 0
    late_solves: int = 0
    failsafes: int = 0
    link_losses: int = 0
    overrides: int = 0
    disarms: int = 0  # disarmed while engaged (an in-air reboot among them)
    reboots: int = 0  # time_boot_ms went back


@dataclass(frozen=True, slots=True)
class Status:
    """What the CLI's status line shows."""

    state: str
    elapsed_s: float
    search_s: float | None
    estimate_ne_m: tuple[float, float] | None
    sigma_m: float | None
    distance_to_estimate_m: float | None
    measurements: int


@dataclass
class MissionResult:
    localized: bool
    time_to_localize_s: float | None
    estimate: Estimate | None
    origin_lla: tuple[float, float, float] | None
    flavour: str | None
    final_state: str
    reason: str
    log_dir: Path
    counters: MissionCounters
    transitions: list[Transition]
    path: list[tuple[float, float, float]]  # (t, north, east) at ~2 Hz
    estimates: list[tuple[float, float, float, float]]  # (t, north, east, sigma)
    solve_times_s: list[float]
    endpoint_stats: dict[str, Any] = field(default_factory=dict)
    stopped_by: str | None = None  # SIGTERM, SIGINT, ...: the mission was stopped, not finished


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
        self.model = measurement_model(cfg)
        self.estimator = make_estimator_from_config(cfg, self.model)
        self.history = DensityHistory(cfg, self.planner.domain_n, self.planner.domain_e)
        self.track = VehicleTrack(maxlen=4000)
        self.sup = Supervisor(on_change=self._on_transition)
        self.counters = MissionCounters()
        self.altitude_m = cfg.vehicle.search_altitude_m
        self._traj: Trajectory | None = None
        self._pending: Trajectory | None = None
        self._streaming = False
        self._link: Link | None = None
        self._ap: Autopilot | None = None
        self._search_start: float | None = None
        self._localized_at: float | None = None
        self._last_meas_t: float | None = None
        self._consecutive_failures = 0
        self._failsafe_reason = ""
        self._fatal: str | None = None
        self._engaged_once = False
        self._last_stream_tick: float | None = None
        self._path: list[tuple[float, float, float]] = []
        self._estimates: list[tuple[float, float, float, float]] = []
        self._solve_times: list[float] = []
        self._origin: tuple[float, float, float] | None = None
        self._reason = ""
        self._replan_now = asyncio.Event()
        self._jlog: JsonlLog | None = None
        self._last_boot_s: float | None = None
        self._lost_reason = "the pilot took the vehicle"  # why OVERRIDDEN: the pilot, or a disarm
        self._lost_disarmed = False
        self.stop_request: str | None = None  # why the mission is being stopped, if it is
        self._owed_action: str | None = None  # a final action a stop interrupted
        self._ended = False  # the mission ran to its end (the link may still be closing)

    # ------------------------------------------------------------------ time and logging

    def now(self) -> float:
        return self.clock() - self.epoch

    def _event(self, event_kind: str, /, **fields: Any) -> None:
        if self._jlog is not None:
            self._jlog.write(event_kind, mission_t=round(self.now(), 3), **fields)

    def _statustext(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        if self._link is not None:
            with contextlib.suppress(OSError, CompanionError, RuntimeError):  # RuntimeError: closed
                self._link.statustext(severity, f"BCN: {text}")

    def _on_transition(self, tr: Transition) -> None:
        log.info("state %s -> %s (%s%s)", tr.old, tr.new, tr.event, f": {tr.reason}" if tr.reason else "")
        self._event("state", old=tr.old.value, new=tr.new.value, event=tr.event.value, reason=tr.reason)
        self._statustext(f"{tr.new.value}" + (f" ({tr.reason})" if tr.reason else "")[:40])

    def _fire(self, event: Event, reason: str = "") -> State:
        return self.sup.fire(event, self.now(), reason)

    def _healthy(self) -> bool:
        """Heartbeat gate: no fatal error, and the streamer is ticking when it should."""
        if self._fatal is not None:
            return False
        if self._streaming and self._last_stream_tick is not None:
            return self.now() - self._last_stream_tick < 1.0
        return True

    # ------------------------------------------------------------------ the application

    async def run(self) -> MissionResult:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        tlog = TlogWriter(self.log_dir / "flight.tlog")
        self._jlog = JsonlLog(self.log_dir / "mission.jsonl", clock=self.wall_clock)
        self._event("config", config=as_dict(self.cfg))
        bc = self.cfg.beacon
        beacon = BeaconInputSpec(source=bc.source, range_name=bc.range_name, rss_name=bc.rss_name,
                                 component=bc.component, sensor_id=bc.sensor_id)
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
                self._link = link
                try:
                    await self._run_tasks(link)
                    self._ended = True
                except asyncio.CancelledError:
                    _uncancel()
                    await self._stop_on_request(link)
                finally:
                    self._link = None  # closing: nothing may send on it any more
        except asyncio.CancelledError:  # before the link was open, a second stop, or while closing
            _uncancel()
            if not self._ended:
                self._stopped()
        except (OSError, CompanionError) as exc:
            self._reason = self._reason or f"{type(exc).__name__}: {exc}"
            log.error("mission stopped: %s", self._reason)
            if not self.sup.done:
                self.sup.fire(Event.ABORT, self.now(), self._reason[:60])
        finally:
            self._streaming = False
            tlog.close()
        result = self._result(endpoint)
        self._event("result", localized=result.localized, time_to_localize_s=result.time_to_localize_s,
                    reason=result.reason, counters=vars(self.counters))
        self._jlog.close()
        return result

    def _why_silent(self, link: Link) -> str:
        """What the link saw instead of an autopilot HEARTBEAT, for the reason of an abort."""
        ep = link.endpoint
        parts = []
        error = getattr(link.transport, "last_error", None)
        if error:
            parts.append(f"{self.cfg.link.url}: {error}")
        sig = ep.signing_stats
        refused = 0
        if sig is not None:
            refused = sig.unsigned_rejected + sig.bad_signature_rejected + sig.replay_rejected
        if sig is not None and refused:
            parts.append(f"{refused} frames refused by signing ({sig.bad_signature_rejected} with a wrong "
                         f"signature: another key?, {sig.unsigned_rejected} unsigned)")
        frames = ep.stats.frames
        if frames:
            parts.append(f"{frames} frames received, no HEARTBEAT of system {ep.target_system}'s autopilot")
        elif not refused:
            parts.append("nothing received")
        return "; " + "; ".join(parts)

    def request_stop(self, why: str) -> None:
        """Record why the mission is being stopped (``SIGTERM``, ``SIGINT``); the caller then
        cancels :meth:`run`, which hands the vehicle back to a hover and returns its result."""
        if self.stop_request is None and not self._ended:  # a stop after the end changes nothing
            self.stop_request = why

    def _stopped(self) -> None:
        why = self.stop_request or "cancelled"
        self._streaming = False
        self._reason = self._reason or f"stopped ({why})"
        if not self.sup.done:
            self.sup.fire(Event.ABORT, self.now(), f"stopped ({why})")

    async def _stop_on_request(self, link: Link) -> None:
        """Stopped while it may be commanding (the service stopped, Ctrl-C): leave the vehicle
        hovering in the autopilot's own hold mode, never to its offboard-loss failsafe (PX4's
        default COM_OBL_RC_ACT descends without holding position), or carry out the final action
        (land, RTL) the stop interrupted. Streams the brake to a hover until the autopilot accepts
        the mode, as a final action does; sends nothing if the pilot has the vehicle or the
        companion was not commanding it."""
        ap = self._ap
        owed, self._owed_action = self._owed_action, None
        commanding = owed is not None or (
            self._streaming and self.sup.state in (State.ENGAGING, State.SEARCH, State.HOLD, State.LOCALIZED))
        if commanding and ap is not None and link.state is LinkState.UP:
            streamer = asyncio.create_task(self._streamer(link), name="final streamer")
            try:
                if self.sup.state is State.ENGAGING:  # our mode may be accepted, not yet in a HEARTBEAT
                    await self._wait_for(lambda: self._pilot_has_it(ap) is None, ENGAGE_HEARTBEAT_WAIT_S)
                if self._pilot_has_it(ap) is None:
                    why, action = self.stop_request or "cancelled", owed or "hover"
                    log.warning("stopping (%s): handing the vehicle back (%s)", why, action)
                    self._statustext(f"stopping ({why}): {action}", MAV_SEVERITY_WARNING)
                    self._hold_commanded()
                    self._streaming = True
                    await self._finish(ap, action)
            finally:
                streamer.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await streamer
        self._stopped()

    async def _run_tasks(self, link: Link) -> None:
        async with asyncio.TaskGroup() as tg:
            workers = [
                tg.create_task(self._ingest_positions(link), name="positions"),
                tg.create_task(self._ingest_beacon(link), name="beacon"),
                tg.create_task(self._streamer(link), name="streamer"),
                tg.create_task(self._planner_loop(), name="planner"),
                tg.create_task(self._status_loop(), name="status"),
            ]
            try:
                await self._supervise(link)
            finally:
                for w in workers:
                    w.cancel()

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
                    self._event("warning", text=f"autopilot rebooted (time_boot {self._last_boot_s:.1f} s -> "
                                                f"{p.time_boot_s:.1f} s)")
                self._last_boot_s = p.time_boot_s
                self.track.add(TrackPoint(t, p.north_m, p.east_m, p.down_m, p.vn_m_s, p.ve_m_s, p.vd_m_s))
                if t - last_path_t >= 0.5:
                    last_path_t = t
                    self._path.append((t, p.north_m, p.east_m))

    async def _ingest_beacon(self, link: Link) -> None:
        with link.subscribe(BeaconMeasurement, maxsize=256) as sub:
            async for m in sub:
                self._on_measurement(m)

    def _on_measurement(self, m: BeaconMeasurement) -> None:
        c = self.counters
        c.measurements += 1
        t = m.received_s - self.epoch
        if m.kind != self.model.kind:
            c.wrong_kind += 1
            return
        pos = self.track.at(t)
        if pos is None:
            c.unpaired += 1
            return
        meas = Measurement(time_s=t, sensor_north_m=pos.north_m, sensor_east_m=pos.east_m,
                           sensor_down_m=pos.down_m, value=float(m.value), kind=m.kind)
        res = self.estimator.update(meas)
        if res.accepted:
            c.accepted += 1
            self._last_meas_t = t
        else:
            c.rejected += 1
        est = self.estimator.estimate()
        self._event("measurement", value=m.value, beacon_kind=m.kind, north_m=pos.north_m, east_m=pos.east_m,
                    down_m=pos.down_m, accepted=res.accepted, reason=res.reason)
        if est is not None and res.accepted:
            self.history.add(est)
            self._estimates.append((t, est.north_m, est.east_m, est.sigma_m))
            self._event("estimate", north_m=est.north_m, east_m=est.east_m, sigma_m=est.sigma_m,
                        ambiguous=est.ambiguous, n=est.n_measurements)

    # ------------------------------------------------------------------ setpoint streamer

    def _set_trajectory(self, traj: Trajectory) -> None:
        self._traj = traj
        self._pending = None

    def _hold_here(self) -> None:
        """Brake from the commanded (or measured) state to a hover, inside the area."""
        t = self.now()
        p, v = self._state_at(t)
        self._set_trajectory(brake_trajectory(self._clamp_ne(p), v, t, self.cfg.vehicle.max_accel_m_s2,
                                              self.cfg.planner.order, -self.altitude_m))

    def _hold_commanded(self) -> None:
        """Brake from the setpoint being streamed now to a hover (no measured state needed)."""
        t = self.now()
        traj = self._pending if self._pending is not None and t >= self._pending.t0_s else self._traj
        if traj is None:
            self._hold_here()
            return
        s = traj.sample(t)
        p, v = s.position_ne_m, s.velocity_ne_m_s
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            self._hold_here()
            return
        self._set_trajectory(brake_trajectory(self._clamp_ne(p), v, t, self.cfg.vehicle.max_accel_m_s2,
                                              self.cfg.planner.order, -self.altitude_m))

    def _clamp_ne(self, p: np.ndarray) -> np.ndarray:
        a = self.cfg.area
        return np.array([np.clip(p[0], a.north_min_m, a.north_max_m),
                         np.clip(p[1], a.east_min_m, a.east_max_m)])

    def _setpoint(self, t: float) -> Setpoint | None:
        pending = self._pending
        if pending is not None and t >= pending.t0_s:
            self._set_trajectory(pending)
        traj = self._traj
        if traj is None:
            return None
        s = traj.sample(t)
        p = s.position_ne_m
        v = s.velocity_ne_m_s
        a = s.accel_ne_m_s2
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            self.counters.setpoints_replaced += 1
            self._hold_here()
            return self._setpoint(t)
        pc = self._clamp_ne(p)
        if not np.array_equal(pc, p):
            self.counters.setpoints_clamped += 1
            v = np.where(pc == p, v, 0.0)
            a = np.where(pc == p, a, 0.0)
        return Setpoint(north_m=float(pc[0]), east_m=float(pc[1]), down_m=float(s.down_m),
                        vn_m_s=float(v[0]), ve_m_s=float(v[1]), vd_m_s=0.0,
                        an_m_s2=float(a[0]), ae_m_s2=float(a[1]), ad_m_s2=0.0)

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
            if not self._streaming or link.state is not LinkState.UP or self._vehicle_left_our_mode(link):
                continue
            self._last_stream_tick = self.now()
            sp = self._setpoint(self.now())
            if sp is None:
                continue
            link.send_setpoint(sp)
            self.counters.setpoints_sent += 1

    def _vehicle_left_our_mode(self, link: Link) -> bool:
        """Engaged, but the last HEARTBEAT shows another mode (the pilot, or our final action,
        took the vehicle): send nothing more, at once; the supervisor reports it on its next tick."""
        if self._ap is None or self.sup.state not in (State.SEARCH, State.HOLD, State.LOCALIZED):
            return False
        return self._pilot_has_it(self._ap, link) is not None

    # ------------------------------------------------------------------ planner

    def _state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The state a new plan starts from: the commanded one while tracking is good, else the
        measured one (extrapolated)."""
        measured = self.track.at(t) or self.track.last
        traj = self._pending if self._pending is not None and t >= self._pending.t0_s else self._traj
        if traj is not None:
            s = traj.sample(t)
            if measured is None:
                return s.position_ne_m, s.velocity_ne_m_s
            err = math.hypot(s.position_ne_m[0] - measured.north_m, s.position_ne_m[1] - measured.east_m)
            if err <= self.cfg.mission.max_tracking_error_m:
                return s.position_ne_m, s.velocity_ne_m_s
        if measured is None:
            return np.zeros(2), np.zeros(2)
        return np.array([measured.north_m, measured.east_m]), np.array([measured.vn_m_s, measured.ve_m_s])

    def _planning_allowed(self) -> bool:
        st = self.sup.state
        return st is State.SEARCH or (st is State.HOLD and self._failsafe_reason == "planner")

    async def _planner_loop(self) -> None:
        period = self.cfg.planner.replan_period_s
        next_t = self.now()
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(next_t - self.now(), 0.0)):
                    await self._replan_now.wait()
            self._replan_now.clear()
            if not self._planning_allowed():
                next_t = self.now() + 0.1
                continue
            est = self.estimator.estimate()
            if est is None:
                next_t = self.now() + 0.1
                continue
            dens = self.history.density()
            next_t = self.now() + period
            await self._replan(est, dens)

    async def _replan(self, est: Estimate, dens: Any) -> None:
        mc = self.cfg.mission
        t_start = self.now() + mc.plan_lead_s
        pos, vel = self._state_at(t_start)
        previous = self._pending or self._traj
        req = make_request(self.cfg, self.planner, t_start, self._clamp_ne(pos), vel, est, dens,
                                   self.altitude_m, previous)
        t0 = self.now()
        try:
            res: PlanResult | None = await asyncio.to_thread(self.planner.plan, req)
            error = ""
        except Exception as exc:  # a planner bug must not take the vehicle down: hold instead
            log.exception("planner raised")
            res, error = None, f"{type(exc).__name__}: {exc}"
        elapsed = self.now() - t0
        self._solve_times.append(elapsed)
        self.counters.replans += 1
        ok = res is not None and res.ok and elapsed <= mc.late_solve_s
        if res is not None and elapsed > mc.late_solve_s:
            self.counters.late_solves += 1
            error = f"late solve ({elapsed:.2f} s)"
        elif res is not None and not res.ok:
            error = f"solver: {res.status}"
        self._event("plan", ok=ok, error=error, solve_s=round(elapsed, 4),
                    iterations=None if res is None else res.iterations,
                    horizon_s=None if res is None else res.trajectory.duration_s,
                    end=None if res is None else [float(x) for x in res.trajectory.end],
                    t_start=t_start, explore=req.explore)
        if ok and res is not None and self._planning_allowed():
            self._consecutive_failures = 0
            if res.trajectory.t0_s > self.now():
                self._pending = res.trajectory
            else:
                self._set_trajectory(res.trajectory)
            if self.sup.state is State.HOLD and self._failsafe_reason == "planner":
                self._failsafe_reason = ""
                self._fire(Event.RECOVERED, "planner ok")
            return
        self.counters.planner_failures += 1
        self._consecutive_failures += 1
        log.warning("replan failed (%s); %d in a row", error, self._consecutive_failures)
        if self._consecutive_failures >= mc.max_planner_failures and self.sup.state is State.SEARCH:
            self._failsafe("planner", f"{self._consecutive_failures} planner failures: {error}"[:60])

    # ------------------------------------------------------------------ supervisor

    def _failsafe(self, reason: str, detail: str) -> None:
        self.counters.failsafes += 1
        self._failsafe_reason = reason
        self._event("failsafe", reason=reason, detail=detail)
        self._statustext(f"failsafe {reason}", MAV_SEVERITY_WARNING)
        if reason in ("planner", "geofence"):
            self._hold_here()
        elif reason == "position":
            self._hold_commanded()
        self._fire(Event.FAILSAFE, detail)

    async def _status_loop(self) -> None:
        while True:
            await asyncio.sleep(0.5)
            if self.on_status is not None:
                self.on_status(self.status())

    def status(self) -> Status:
        est = self.estimator.estimate()
        last = self.track.last
        dist = None
        if est is not None and last is not None:
            dist = math.hypot(last.north_m - est.north_m, last.east_m - est.east_m)
        return Status(state=self.sup.state.value, elapsed_s=self.now(),
                      search_s=None if self._search_start is None else self.now() - self._search_start,
                      estimate_ne_m=None if est is None else (est.north_m, est.east_m),
                      sigma_m=None if est is None else est.sigma_m, distance_to_estimate_m=dist,
                      measurements=self.counters.accepted)

    async def _wait_for(self, predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.1) -> bool:
        try:
            async with asyncio.timeout(timeout_s):
                while not predicate():  # noqa: ASYNC110 - state owned by other tasks and the link
                    await asyncio.sleep(poll_s)
        except TimeoutError:
            return False
        return True

    def _airborne(self) -> bool:
        last = self.track.last
        ext = self._link.latest(ExtendedSysState) if self._link is not None else None
        high = last is not None and -last.down_m >= 0.8 * self.altitude_m
        return high or (ext is not None and ext.landed_state is LandedState.IN_AIR and last is not None
                        and -last.down_m > 1.0)

    async def _supervise(self, link: Link) -> None:
        lc, mc = self.cfg.link, self.cfg.mission
        try:
            await link.wait_link_up(lc.connect_timeout_s)
        except LinkLost:
            self._reason = f"no autopilot HEARTBEAT within {lc.connect_timeout_s:g} s{self._why_silent(link)}"
            self._fire(Event.ABORT, "no autopilot")
            return
        flavour = None if lc.flavour == "auto" else lc.flavour
        self._ap = ap = autopilot_for(link, flavour, command_timeout_s=lc.command_timeout_s,
                                      command_retries=lc.command_retries,
                                      mode_confirm_timeout_s=max(5.0, 2.0 * lc.heartbeat_timeout_s))
        self._fire(Event.LINK_UP, f"{ap.flavour.value} autopilot")
        await self._prepare(ap)
        while not self.sup.done:
            st = self.sup.state
            if st is State.WAIT_POSITION:
                await self._do_wait_position(ap)
            elif st is State.WAIT_HANDOVER:
                await self._do_wait_handover(ap)
            elif st is State.TAKEOFF:
                await self._do_takeoff(ap)
            elif st is State.ENGAGING:
                await self._do_engage(ap)
            elif st in (State.SEARCH, State.HOLD):
                await self._do_search(ap)
            elif st is State.LOCALIZED:
                await self._do_action(ap, self.cfg.mission.on_localized, "localized")
            elif st is State.OVERRIDDEN:
                await self._do_overridden(ap)
            elif st is State.LINK_LOST:
                await self._do_link_lost(link)
            else:  # pragma: no cover - every state is handled above
                raise RuntimeError(f"no handler for state {st}")
        del mc

    async def _prepare(self, ap: Autopilot) -> None:
        failures = await ap.request_streams()
        for f in failures:
            self._event("warning", text=f"stream request failed: {f}")
        try:
            report = await ap.read_safety_params(fix=self.cfg.mission.fix_safety_params)
        except (CommandTimeout, CommandRejected, VehicleError) as exc:
            log.warning("could not read safety parameters: %s", exc)
            return
        for w in report.warnings:
            log.warning("safety: %s", w)
            self._event("safety", text=w)
            self._statustext(w[:44], MAV_SEVERITY_WARNING)
        for f in report.fixed:
            self._event("safety_fixed", text=f)

    def _link_lost(self) -> bool:
        if self._link is not None and self._link.state is LinkState.LOST:
            self._streaming = False
            self.counters.link_losses += 1
            self._fire(Event.LINK_LOST, "no autopilot heartbeat")
            return True
        return False

    async def _do_wait_position(self, ap: Autopilot) -> None:
        mc = self.cfg.mission
        deadline = self.now() + mc.position_timeout_s
        while self.now() < deadline:
            if self._link_lost():
                return
            trust = ap.position_trusted()
            home = self._link.latest(HomePosition) if self._link is not None else None
            origin = self._frame_origin(ap)
            if trust.ok and home is not None and origin is not None:
                self._origin = origin
                if mc.auto_takeoff and not self._airborne():
                    outside = self._outside_area()
                    if outside is not None:
                        self._reason = f"will not take off: {outside}"
                        self._fire(Event.ABORT, "outside the area")
                        return
                    self._fire(Event.AUTO_TAKEOFF, trust.reason)
                else:
                    self._fire(Event.POSITION_OK, trust.reason)
                return
            if self._link is not None and int(self.now()) % 2 == 0:
                for name, missing in (("HOME_POSITION", home is None), ("GPS_GLOBAL_ORIGIN", origin is None)):
                    if missing:
                        with contextlib.suppress(CommandTimeout, CommandRejected):
                            await self._link.request_message(name, timeout_s=0.5)
            await asyncio.sleep(0.2)
        if self._origin is None and self._link is not None and self._link.latest(HomePosition) is not None \
                and ap.position_trusted().ok:
            self._reason = f"no GPS_GLOBAL_ORIGIN (the EKF origin) within {mc.position_timeout_s:g} s"
        else:
            self._reason = f"no trusted position within {mc.position_timeout_s:g} s"
        self._fire(Event.ABORT, "no position")

    async def _do_wait_handover(self, ap: Autopilot) -> None:
        """Wait for an armed, airborne vehicle in our mode (the pilot hands over), or, with
        auto_takeoff / reengage after a link loss, take it ourselves."""
        mc = self.cfg.mission
        deadline = self.now() + mc.handover_timeout_s
        last_outside: str | None = None
        while self.now() < deadline:
            if self._link_lost():
                return
            hb = self._link.autopilot if self._link is not None else None
            if hb is not None and hb.armed and self._airborne():
                outside = self._outside_area()
                if outside is not None:  # a hold there would be a setpoint step to the area's edge
                    if last_outside is None:
                        log.warning("no handover: %s", outside)
                        self._event("warning", text=f"no handover: {outside}")
                        self._statustext(f"fly into the area: {outside}"[:50], MAV_SEVERITY_WARNING)
                    self._streaming, self._traj, last_outside = False, None, outside  # rebuilt inside
                    await asyncio.sleep(0.1)
                    continue
                if self._traj is None or not self._streaming:
                    self._hold_here()
                    self._streaming = True  # lets the pilot switch to OFFBOARD/GUIDED
                take_it = self._engaged_once and (mc.reengage or mc.auto_takeoff)
                if ap.is_companion_mode(hb) or take_it:
                    self._fire(Event.HANDED_OVER, ap.mode_name(hb) or "")
                    return
            await asyncio.sleep(0.1)
        self._reason = "no handover from the pilot" + (f" ({last_outside})" if last_outside else "")
        self._fire(Event.ABORT, "no handover")

    async def _do_takeoff(self, ap: Autopilot) -> None:
        try:
            await ap.takeoff(self.altitude_m)
        except (CommandRejected, CommandTimeout, VehicleError) as exc:
            # a retried NAV_TAKEOFF whose first ACK was lost is refused because the vehicle is
            # already taking off (ArduPilot): believe the vehicle, not the answer
            if not await self._wait_for(self._climbing, 3.0):
                self._reason = f"takeoff failed: {exc}"
                self._fire(Event.ENGAGE_FAILED, "takeoff failed")
                return
            self._event("warning", text=f"takeoff answered {exc}, but the vehicle is climbing")
        ok = await self._wait_for(lambda: self._airborne() or self._link_state_lost(), 60.0)
        if self._link_lost():
            return
        if not ok:
            self._reason = "did not reach the search altitude"
            self._fire(Event.ENGAGE_FAILED, "takeoff timeout")
            return
        self._fire(Event.AIRBORNE, f"{-(self.track.last.down_m if self.track.last else 0):.1f} m")

    def _climbing(self) -> bool:
        """Armed and more than 1 m up (the takeoff under way)."""
        hb = self._link.autopilot if self._link is not None else None
        last = self.track.last
        return hb is not None and hb.armed and last is not None and -last.down_m > 1.0

    def _link_state_lost(self) -> bool:
        return self._link is not None and self._link.state is LinkState.LOST

    def _outside_area(self) -> str | None:
        """Why the vehicle may not be handed to the planner here: more than the geofence
        margin outside the search area (the first setpoint would jump to the area's edge)."""
        last = self.track.last
        mc = self.cfg.mission
        if last is None or self.cfg.area.contains(last.north_m, last.east_m, mc.geofence_margin_m):
            return None
        return (f"the vehicle is at N {last.north_m:.1f} m, E {last.east_m:.1f} m, outside the search "
                f"area (+{mc.geofence_margin_m:g} m)")

    async def _do_engage(self, ap: Autopilot) -> None:
        outside = self._outside_area()
        if outside is not None:
            self._streaming, self._traj = False, None
            self._reason = f"not engaged: {outside}"
            self._fire(Event.ENGAGE_FAILED, "outside the area")
            return
        if self._traj is None or not self._streaming:
            self._hold_here()
        self._streaming = True
        hb = self._link.autopilot if self._link is not None else None
        if hb is None or not ap.is_companion_mode(hb):
            await asyncio.sleep(self.cfg.mission.prestream_s)
            try:
                await ap.enter_companion_mode()
            except (CommandRejected, CommandTimeout, VehicleError) as exc:
                self._streaming = False
                self._reason = f"could not enter {ap.companion_mode}: {exc}"
                self._fire(Event.ENGAGE_FAILED, f"{ap.companion_mode} refused")
                return
        self._engaged_once = True
        if self._search_start is None:
            self._search_start = self.now()
        self._fire(Event.ENGAGED, ap.companion_mode)
        self._replan_now.set()

    async def _do_search(self, ap: Autopilot) -> None:
        """One supervision tick while searching (10 Hz)."""
        mc, tc, bc = self.cfg.mission, self.cfg.termination, self.cfg.beacon
        await asyncio.sleep(0.1)
        if self._link_lost():
            return
        link = self._link
        assert link is not None and self._search_start is not None
        hb = link.autopilot
        if hb is not None and not hb.armed:
            self._streaming = False
            self.counters.disarms += 1
            self._lost_reason, self._lost_disarmed = f"the vehicle disarmed in {ap.mode_name(hb)}", True
            self._statustext(f"vehicle disarmed ({ap.mode_name(hb)}): stopped", MAV_SEVERITY_WARNING)
            self._fire(Event.MODE_LOST, f"disarmed, mode {ap.mode_name(hb)}")
            return
        if hb is not None and not ap.is_companion_mode(hb):
            self._streaming = False
            self.counters.overrides += 1
            self._lost_reason, self._lost_disarmed = "the pilot took the vehicle", False
            self._statustext(f"pilot took over ({ap.mode_name(hb)}): stopped", MAV_SEVERITY_WARNING)
            self._fire(Event.MODE_LOST, f"mode {ap.mode_name(hb)}")
            return
        t = self.now()
        batt = link.latest(BatteryStatus)
        low = batt is not None and batt.remaining_frac is not None \
            and batt.remaining_frac < mc.battery_rtl_fraction
        if low and batt is not None and batt.remaining_frac is not None:
            self._reason = f"battery {batt.remaining_frac:.0%}"
            self._fire(Event.BATTERY_LOW, self._reason)
            await self._finish(ap, "rtl")
            return
        if t - self._search_start > tc.max_time_s:
            self._reason = f"not localized within t_max = {tc.max_time_s:g} s"
            self._fire(Event.TIMEOUT, "t_max")
            await self._finish(ap, mc.on_timeout)
            return
        last = self.track.last
        st = self.sup.state
        if last is None or t - last.time_s > POSITION_STALE_S:  # nothing below may use it: hold
            heard = hb is not None and hb.received_s - self.epoch > (last.time_s if last else 0.0) + 0.5
            if st is State.SEARCH and heard:  # else the link is silent: LINK_LOST comes instead
                age = "none" if last is None else f"{t - last.time_s:.1f} s old"
                self._failsafe("position", f"no vehicle position ({age})")
            return
        est = self.estimator.estimate()
        if is_localized(self.cfg, est, np.array([last.north_m, last.east_m])):
            self._localized_at = t
            assert est is not None
            self._fire(Event.LOCALIZED, f"sigma {est.sigma_m:.2f} m")
            self._report_target(est)
            return
        # failsafes and recovery
        silent = self._last_meas_t is None and t - self._search_start > bc.silence_timeout_s or (
            self._last_meas_t is not None and t - self._last_meas_t > bc.silence_timeout_s)
        outside = not self.cfg.area.contains(last.north_m, last.east_m, mc.geofence_margin_m)
        if st is State.SEARCH:
            if outside:
                self._failsafe("geofence", f"outside the area at ({last.north_m:.1f}, {last.east_m:.1f})")
            elif silent:
                self._failsafe("beacon", f"no beacon measurement for {bc.silence_timeout_s:g} s")
        elif st is State.HOLD:
            reason = self._failsafe_reason
            if (reason == "beacon" and not silent) or (reason == "geofence" and not outside) or (
                    reason == "position"):  # fresh again (a stale position returned above)
                self._failsafe_reason = ""
                self._fire(Event.RECOVERED, f"{reason} ok")
                self._replan_now.set()

    def _report_target(self, est: Estimate) -> None:
        lat, lon = self.latlon(est.north_m, est.east_m)
        text = f"target {lat:.6f},{lon:.6f} +-{est.sigma_m:.1f}m" if lat is not None else \
            f"target N{est.north_m:.1f} E{est.east_m:.1f} +-{est.sigma_m:.1f}m"
        self._statustext(text, MAV_SEVERITY_NOTICE)
        self._event("localized", north_m=est.north_m, east_m=est.east_m, sigma_m=est.sigma_m,
                    lat=lat, lon=lon)

    def _frame_origin(self, ap: Autopilot) -> tuple[float, float, float] | None:
        """Geodetic point of LOCAL_POSITION_NED's origin: GPS_GLOBAL_ORIGIN when the autopilot
        sent it; else, on PX4, from HOME_POSITION (home's geodetic point and its local x, y, z).
        ArduPilot's HOME_POSITION has x = y = z = 0 whatever the distance from the EKF origin (set
        at the first GPS fix) to home (set at arming), so there only GPS_GLOBAL_ORIGIN will do."""
        if self._link is None:
            return None
        origin = self._link.latest(GpsGlobalOrigin)
        if origin is not None:
            return origin.lat_deg, origin.lon_deg, origin.alt_m
        home = self._link.latest(HomePosition)
        if home is None or ap.flavour is Flavour.ARDUPILOT:
            return None
        return _home_origin(home)

    def latlon(self, north_m: float, east_m: float) -> tuple[float | None, float | None]:
        if self._origin is None:
            return None, None
        import pymap3d

        lat, lon, _ = pymap3d.ned2geodetic(north_m, east_m, 0.0, *self._origin)
        return float(lat), float(lon)

    def _pilot_has_it(self, ap: Autopilot, link: Link | None = None) -> str | None:
        """Why the vehicle is no longer ours (disarmed, or out of our mode), or None."""
        link = link or self._link
        hb = link.autopilot if link is not None else None
        if hb is None:
            return None
        if not hb.armed:
            return f"the vehicle disarmed in {ap.mode_name(hb)}"
        if not ap.is_companion_mode(hb):
            return f"the pilot took the vehicle ({ap.mode_name(hb)})"
        return None

    async def _do_action(self, ap: Autopilot, action: str, why: str) -> None:
        if action == "hover":
            await self._move_over_estimate(ap)
        taken = self._pilot_has_it(ap)
        if taken is not None:  # the pilot wins, during the final action too: no mode command
            self._streaming = False
            self.counters.overrides += 1
            self._statustext(f"{taken}: stopped", MAV_SEVERITY_WARNING)
            self._event("warning", text=f"{taken} during the final action ({action}); nothing more sent")
            self._fire(Event.ACTION_DONE, f"{action} not sent: {taken}"[:60])
            return
        await self._finish(ap, action)
        if not self.sup.done:
            self._fire(Event.ACTION_DONE, f"{action} after {why}")

    async def _move_over_estimate(self, ap: Autopilot) -> None:
        """Fly the last metre to a hover over the estimate: the NLP with only its time,
        smoothness and terminal terms (explore weights) keeps within the limits."""
        est = self.estimator.estimate()
        if est is None:
            self._hold_here()
            return
        dens = self.history.density()
        t = self.now()
        pos, vel = self._state_at(t)
        req = make_request(self.cfg, self.planner, t, self._clamp_ne(pos), vel, est, dens,
                                   self.altitude_m, None)
        req = dataclasses.replace(req, explore=True, sigma_est_m=0.0,
                                  estimate_ne_m=self._clamp_ne(np.array([est.north_m, est.east_m])))
        try:
            res = await asyncio.to_thread(self.planner.plan, req)
        except Exception:  # never let the final move crash the mission: brake instead
            log.exception("planner raised on the final move")
            self._hold_here()
            return
        self._set_trajectory(res.trajectory)
        # the move ends early when the pilot takes the vehicle: the stream stops at once
        if await self._wait_for(lambda: self._pilot_has_it(ap) is not None,
                                min(res.trajectory.duration_s, 15.0)):
            self._streaming = False

    async def _finish(self, ap: Autopilot, action: str) -> None:
        """Hand the vehicle back to the autopilot's own modes, then stop streaming.

        The stream stops as soon as the autopilot accepts the mode command: a HEARTBEAT confirms
        the new mode up to a second later, and setpoints sent meanwhile go to a mode that ignores
        them (ArduPilot outside GUIDED). Until then it streams (PX4 leaves OFFBOARD on a gap).
        ArduPilot has no gap failsafe (GUIDED holds the last target), so there the stream stops
        before the command goes out: a setpoint sent between the command and its ACK would
        reach the new mode.
        """
        assert self._link is not None
        if ap.flavour is Flavour.ARDUPILOT:
            self._streaming = False
        link = self._link

        def mode_accepted(a: CommandAck) -> bool:  # the autopilot's, for the mode command: a router
            # also forwards the ACKs of a ground station's commands, and stopping on one of those
            # would leave PX4 without a stream, in OFFBOARD, before the mode change
            ep = link.endpoint
            return (a.command in _MODE_COMMANDS and (a.system, a.component) == link.autopilot_id
                    and a.target_system in (0, ep.system_id) and a.target_component in (0, ep.component_id)
                    and result_name(a.result) == "MAV_RESULT_ACCEPTED")

        acks = link.subscribe(CommandAck, maxsize=8, predicate=mode_accepted)  # before the command goes out
        watcher = asyncio.create_task(self._stop_streaming_on(acks))
        try:
            async with asyncio.timeout(self.cfg.mission.action_timeout_s):
                if action == "land":
                    await ap.land()
                elif action == "rtl":
                    await ap.rtl()
                else:
                    await ap.hold()
        except (CommandRejected, CommandTimeout, VehicleError, TimeoutError) as exc:
            log.warning("final action %s failed: %s", action, exc)
            self._event("warning", text=f"final action {action} failed: {exc}")
        except asyncio.CancelledError:  # stopped before the autopilot took it: the stop hands it back
            self._owed_action = action
            raise
        finally:
            watcher.cancel()
            acks.close()
            if self._owed_action is None:
                self._streaming = False

    async def _stop_streaming_on(self, acks: Subscription[CommandAck]) -> None:
        await acks.get()
        self._streaming = False

    async def _do_overridden(self, ap: Autopilot) -> None:
        mc = self.cfg.mission
        deadline = self.now() + mc.handover_timeout_s
        while self.now() < deadline:
            await asyncio.sleep(0.2)
            if self._link_lost():
                return
            hb = self._link.autopilot if self._link is not None else None
            if mc.reengage and hb is not None and hb.armed and ap.is_companion_mode(hb):
                self._fire(Event.REENGAGE, "pilot handed back")
                return
        rebooted = self._lost_disarmed and self.counters.reboots > 0  # seen once positions resume
        self._reason = self._lost_reason + (" (the autopilot rebooted)" if rebooted else "")
        self._fire(Event.TIMEOUT, "overridden")

    async def _do_link_lost(self, link: Link) -> None:
        self._streaming = False
        ok = await self._wait_for(lambda: link.state is LinkState.UP, self.cfg.mission.handover_timeout_s)
        if ok:
            self._fire(Event.LINK_BACK, "heartbeat again")
        else:
            self._reason = "link lost for good"
            self._fire(Event.TIMEOUT, "link lost")

    # ------------------------------------------------------------------ result

    def _result(self, endpoint: Endpoint) -> MissionResult:
        est = self.estimator.estimate()
        localized = self._localized_at is not None
        tt = None
        if localized and self._search_start is not None and self._localized_at is not None:
            tt = self._localized_at - self._search_start
        st, signing = endpoint.stats, endpoint.signing_stats
        return MissionResult(
            localized=localized, time_to_localize_s=tt, estimate=est, origin_lla=self._origin,
            flavour=None if self._ap is None else self._ap.flavour.value, final_state=self.sup.state.value,
            reason=self._reason or ("localized" if localized else ""), log_dir=self.log_dir,
            counters=self.counters, transitions=list(self.sup.history), path=list(self._path),
            estimates=list(self._estimates), solve_times_s=list(self._solve_times),
            endpoint_stats={"frames": st.frames, "bad_frames": st.bad_frames,
                            "unknown_frames": st.unknown_frames, "invalid_values": st.invalid_values,
                            "duplicate_measurements": st.duplicate_measurements,
                            "sent_frames": st.sent_frames,
                            "signing": None if signing is None else dataclasses.asdict(signing)},
            stopped_by=self.stop_request)


ENGAGE_HEARTBEAT_WAIT_S = 1.5
"""Stopped while engaging: how long to wait for a HEARTBEAT in our mode (the mode command may
have been accepted with the 1 Hz HEARTBEAT not showing it yet), streaming meanwhile; if none
comes the vehicle is not ours and nothing is sent."""
_MODE_COMMANDS = (176, 11)  # MAV_CMD_DO_SET_MODE; ArduPilot acks a SET_MODE message (#11) as command 11


def _uncancel() -> None:
    """The mission handles the cancellation it was sent (a stop request) and ends normally; the
    task's pending-cancel count goes back so that timeouts inside the final hold still work."""
    task = asyncio.current_task()
    if task is not None:
        task.uncancel()


def _home_origin(home: HomePosition) -> tuple[float, float, float]:
    """Geodetic origin of the local NED frame from HOME_POSITION (home's geodetic and local)."""
    import pymap3d

    lat, lon, alt = pymap3d.ned2geodetic(-home.north_m, -home.east_m, -home.down_m,
                                         home.lat_deg, home.lon_deg, home.alt_m)
    return float(lat), float(lon), float(alt)
