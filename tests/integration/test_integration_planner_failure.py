"""Must show 2, an injected planner failure: an exception, a NaN solution or a late solve.

From the third replan on the planner fails; after ``mission.max_planner_failures`` failures in a
row the companion takes the "planner" failsafe: state HOLD, braking to a hover where it was,
and it stays there (every later replan fails too) until t_max, when it hands the vehicle to the
autopilot's own hold. At the mock: every setpoint finite and inside the limits, and the final
position within 2 m of where the vehicle was when the failsafe fired.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from integration_support import MissionRun

from companion.config import Config
from companion.planning import Planner, PlanRequest, PlanResult

FAIL_FROM_CALL = 3
LATE_SLEEP_S = 1.6  # > mission.late_solve_s (1.0 s)


class _NaNSolver:
    """Wraps the planner's CasADi solver: the solve runs, its solution comes back NaN."""

    def __init__(self, real: Any) -> None:
        self.real = real

    def __call__(self, **kwargs: Any) -> dict[str, Any]:
        sol = self.real(**kwargs)
        return {"x": np.full(np.asarray(sol["x"]).shape, np.nan), "f": math.nan}

    def stats(self) -> dict[str, Any]:
        return dict(self.real.stats())


class FailingPlanner(Planner):
    """The real planner, until call ``fail_from``; then it raises, solves to NaN, or is late."""

    def __init__(self, cfg: Config, mode: str, fail_from: int = FAIL_FROM_CALL) -> None:
        super().__init__(cfg)
        self.mode = mode
        self.fail_from = fail_from
        self.calls = 0
        self._real_solver = self._solver

    def plan(self, req: PlanRequest) -> PlanResult:
        self.calls += 1
        if self.calls < self.fail_from:
            return super().plan(req)
        if self.mode == "raise":
            raise RuntimeError("injected planner failure")
        if self.mode == "late":
            time.sleep(LATE_SLEEP_S)
            return super().plan(req)
        assert self.mode == "nan"
        self._solver = _NaNSolver(self._real_solver)
        try:
            return super().plan(req)
        finally:
            self._solver = self._real_solver


CASES = [("raise", "px4"), ("nan", "ardupilot"), ("late", "px4")]


@pytest.mark.slow
@pytest.mark.parametrize(("mode", "flavor"), CASES, ids=[f"{m}-{f}" for m, f in CASES])
def test_planner_failure_holds_where_it_was(run_mission, mode: str, flavor: str) -> None:
    planners: list[FailingPlanner] = []

    def factory(cfg: Config) -> Planner:
        planners.append(FailingPlanner(cfg, mode))
        return planners[-1]

    # far target: not localized before the failsafe; t_max ends the hold (with the autopilot's hold)
    run: MissionRun = run_mission(
        flavor, target=(-25.0, 15.0), seed=4, planner_factory=factory,
        overrides={"mission.max_planner_failures": 2, "termination.max_time_s": 28.0,
                   "mission.on_timeout": "hover"})
    assert planners[0].calls >= FAIL_FROM_CALL + 1

    plans = run.kind("plan")
    assert [p["ok"] for p in plans[:FAIL_FROM_CALL - 1]] == [True] * (FAIL_FROM_CALL - 1)
    failed = plans[FAIL_FROM_CALL - 1:]
    assert failed and not any(p["ok"] for p in failed)
    expected = {"raise": "RuntimeError: injected planner failure", "late": "late solve",
                "nan": "solver: "}[mode]
    assert all(p["error"].startswith(expected) for p in failed), [p["error"] for p in failed]

    # the failsafe, after two failures in a row, from SEARCH to HOLD, held until t_max
    failsafes = run.kind("failsafe")
    assert [f["reason"] for f in failsafes] == ["planner"], failsafes
    fs = failsafes[0]
    assert fs["t"] > failed[1]["t"] - 1e-3
    hold = run.first_state("HOLD")
    assert hold is not None and hold["old"] == "SEARCH" and hold["event"] == "failsafe"
    after = [(s["old"], s["event"], s["new"]) for s in run.states if s["t"] >= hold["t"]]
    assert after == [("SEARCH", "failsafe", "HOLD"), ("HOLD", "timeout", "DONE")], after
    assert not run.report["localized"]

    # the vehicle was moving, then held where it was
    n0, e0 = run.position_at(fs["t"])
    assert math.hypot(n0, e0) > 2.0  # it had left the start
    fn, fe, _ = run.stats["final_position_ned_m"]
    assert math.hypot(fn - n0, fe - e0) < 2.0, ((n0, e0), (fn, fe))
    # ...and was commanded to: the last setpoints are a hover near that point
    last = run.setpoints()[-1].msg
    assert math.hypot(last.x - n0, last.y - e0) < 2.0
    assert math.hypot(last.vx, last.vy) < 1e-6
    run.assert_setpoints_safe()
