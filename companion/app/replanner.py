"""The replan loop: every ΔT (or at once when asked: a beacon localized, or with several beacons
planned jointly one whose estimate changed kind), a solve in a worker thread from the state at
the time the new plan takes over; a failed, NaN or late solve keeps the previous plan and counts.
Whether it may plan at all is the supervisor's (:func:`companion.app.supervisor.plans`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import TYPE_CHECKING

from companion.planning import PlanResult

if TYPE_CHECKING:
    from companion.app.mission import Mission

log = logging.getLogger(__name__)


class Replanner:
    def __init__(self, mission: Mission) -> None:
        self.m = mission
        self.wake = asyncio.Event()
        self.consecutive_failures = 0
        self.last_error = ""
        self.solve_times_s: list[float] = []
        # several beacons, joint: an estimate that changed kind (MultiSearch) replans at once
        mission.search.on_replan_wanted = self.now

    def now(self) -> None:
        """Replan at once (engaged, or a hold's cause went away)."""
        self.wake.set()

    @property
    def failing(self) -> str:
        """Too many failed replans in a row: why, else ""."""
        if self.consecutive_failures < self.m.cfg.mission.max_planner_failures:
            return ""
        return f"{self.consecutive_failures} planner failures: {self.last_error}"

    async def loop(self) -> None:
        m = self.m
        period = m.cfg.planner.replan_period_s
        next_t = m.now()
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(max(next_t - m.now(), 0.0)):
                    await self.wake.wait()
            self.wake.clear()
            if not m.sup.plans:
                next_t = m.now() + 0.1
                continue
            est = m.search.estimate
            if est is None:
                next_t = m.now() + 0.1
                continue
            next_t = m.now() + period
            await self._replan()

    async def _replan(self) -> None:
        m = self.m
        mc = m.cfg.mission
        t_start = m.now() + mc.plan_lead_s
        req = m.plan_request(t_start, previous=m.commanded.latest())
        t0 = m.now()
        try:
            res: PlanResult | None = await asyncio.to_thread(m.planner.plan, req)
            error = ""
        except Exception as exc:  # a planner bug must not take the vehicle down: hold instead
            log.exception("planner raised")
            res, error = None, f"{type(exc).__name__}: {exc}"
        elapsed = m.now() - t0
        self.solve_times_s.append(elapsed)
        m.counters.replans += 1
        ok = res is not None and res.ok and elapsed <= mc.late_solve_s
        if res is not None and elapsed > mc.late_solve_s:
            m.counters.late_solves += 1
            error = f"late solve ({elapsed:.2f} s)"
        elif res is not None and not res.ok:
            error = f"solver: {res.status}"
        m.event("plan", ok=ok, error=error, solve_s=round(elapsed, 4),
                iterations=None if res is None else res.iterations,
                horizon_s=None if res is None else res.trajectory.duration_s,
                end=None if res is None else [float(x) for x in res.trajectory.end],
                t_start=t_start, explore=req.explore)
        if ok and res is not None:
            if m.sup.plans:
                self.consecutive_failures = 0
                m.commanded.queue(res.trajectory)
            else:  # the state moved on during the solve (localized, a hold): not a failure, not used
                log.debug("replan done after planning stopped (%s); dropped", m.sup.state)
            return
        m.counters.planner_failures += 1
        self.consecutive_failures += 1
        self.last_error = error
        log.warning("replan failed (%s); %d in a row", error, self.consecutive_failures)
