"""Closed-loop simulation of a search for several beacons, without MAVLink.

As :func:`companion.study.sim.simulate` (ideal tracking, readings where the vehicle is, the
planner every ``replan_period_s``), with K beacons at once: at each measurement instant every
beacon sends one reading, drawn from its own noise stream, and the search is the
:class:`companion.search.multi.MultiSearch` the live mission uses. When a beacon is localized the
planner is asked at once for the next (a plan that ended over a found beacon is not flown on), and
so it is when the search asks for it (``on_replan_wanted``: ``joint``, an estimate changed kind),
as the mission's replanner does. The
mission ends when every beacon is localized (the vehicle within r_t of each one's own estimate,
certain enough; the truth is never consulted) or at ``termination.max_time_s``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from companion.config import Config
from companion.estimation import Measurement
from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory, hover
from companion.planning import Planner, PlanResult
from companion.search.multi import MultiSearch
from companion.study.sim import ReplanRecord, _truth_model

__all__ = ["BeaconOutcome", "MultiSimResult", "simulate_multi"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class BeaconOutcome:
    beacon_id: int
    target_ne_m: tuple[float, float]
    localized: bool
    time_to_localize_s: float | None
    estimate_ne_m: tuple[float, float] | None
    sigma_m: float
    error_m: float  # of the last estimate (NaN without one)


@dataclass(frozen=True, slots=True)
class MultiSimResult:
    beacons: tuple[BeaconOutcome, ...]
    time_s: float
    replans: tuple[ReplanRecord, ...]
    times_s: FloatArray
    path_ne_m: FloatArray
    estimates_ne_m: FloatArray  # (steps, K, 2), NaN before a beacon's first estimate
    focus: tuple[int, ...] = field(default=(), repr=False)  # the beacon planned for, per replan

    @property
    def all_localized(self) -> bool:
        return all(b.localized for b in self.beacons)

    @property
    def first_s(self) -> float | None:
        ts = [b.time_to_localize_s for b in self.beacons if b.time_to_localize_s is not None]
        return min(ts) if ts else None

    @property
    def last_s(self) -> float:
        """When the last beacon was localized (t_max when one was not)."""
        return self.time_s

    @property
    def max_error_m(self) -> float:
        return max(b.error_m for b in self.beacons)

    def summary(self) -> dict[str, object]:
        return {
            "all_localized": self.all_localized,
            "t_f_s": self.time_s,
            "first_s": self.first_s,
            "max_eloc_tf_m": self.max_error_m,
            "replans": len(self.replans),
            "planner_failures": sum(not r.ok for r in self.replans),
            "beacons": [{"id": b.beacon_id,
                         "target": {"north_m": b.target_ne_m[0], "east_m": b.target_ne_m[1]},
                         "localized": b.localized, "time_to_localize_s": b.time_to_localize_s,
                         "estimate": None if b.estimate_ne_m is None else
                         {"north_m": b.estimate_ne_m[0], "east_m": b.estimate_ne_m[1], "sigma_m": b.sigma_m},
                         "error_m": b.error_m} for b in self.beacons],
        }


def simulate_multi(cfg: Config, targets_ne_m: list[tuple[float, float]], seed: int, *,
                   planner: Planner | None = None,
                   silent_after_s: dict[int, float] | None = None) -> MultiSimResult:
    """Run one closed-loop mission for ``targets_ne_m`` (beacon ids 0, 1, ...).

    Deterministic for (cfg, targets, seed); beacon k's noise is stream k of ``seed``. The
    config's ``beacon.ids`` is replaced by the targets' ids. ``silent_after_s``: beacons that
    send nothing from that time on (a dead battery).
    """
    silent = silent_after_s or {}
    from companion.config import replace_path

    k_n = len(targets_ne_m)
    if not 1 <= k_n <= 10:
        raise ValueError(f"1 to 10 targets, got {k_n}")
    cfg = replace_path(cfg, "beacon.ids", list(range(k_n)))
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(k_n)]
    planner = planner if planner is not None else Planner(cfg)
    found: list[int] = []
    search = MultiSearch(cfg, on_localized=lambda i, _e, _t: found.append(i))
    wanted: list[bool] = []
    search.on_replan_wanted = lambda: wanted.append(True)
    model = search.focus.model
    truth = _truth_model(cfg, model)
    alt = cfg.vehicle.search_altitude_m
    targets = np.asarray(targets_ne_m, dtype=float)
    start = np.array([cfg.vehicle.start_north_m, cfg.vehicle.start_east_m])
    traj: Trajectory = hover(start, 0.0, cfg.planner.replan_period_s, -alt)
    dt_meas = 1.0 / cfg.measurement.rate_hz
    period = cfg.planner.replan_period_s
    n_steps = int(np.floor(cfg.termination.max_time_s / dt_meas + 1e-9)) + 1

    times: list[float] = []
    path: list[FloatArray] = []
    ests: list[list[tuple[float, float]]] = []
    replans: list[ReplanRecord] = []
    focus: list[int] = []
    next_replan = 0.0
    t = 0.0
    for step in range(n_steps):
        t = step * dt_meas
        s = traj.sample(t)
        pos = s.position_ne_m
        sensor = np.array([pos[0], pos[1], -alt])
        row = []
        for i in range(k_n):
            if t >= silent.get(i, np.inf):
                row.append(ests[-1][i] if ests else (np.nan, np.nan))
                continue
            z = truth.predict(sensor, targets[i]) + truth.sigma * rngs[i].standard_normal()
            out = search.add_paired(Measurement(time_s=t, sensor_north_m=float(pos[0]),
                                                sensor_east_m=float(pos[1]), sensor_down_m=-alt,
                                                value=float(z), kind=model.kind), i)
            p = search.beacons[i]
            est = p.estimate
            if out is not None and not out.accepted and est is not None:
                p.history.add(est)  # one estimate a step, as the one-beacon simulator
            row.append((est.north_m, est.east_m) if est is not None else (np.nan, np.nan))
        times.append(t)
        path.append(pos.copy())
        ests.append(row)
        n_found = len(found)
        if search.is_localized(pos, now_s=t):
            break
        if len(found) > n_found or wanted:
            next_replan = t  # a beacon found, or an estimate changed kind (joint): plan now
            wanted.clear()
        if t + 1e-9 >= next_replan and any(p.estimate is not None for p in search.beacons.values()):
            req = search.plan_request(t, pos, s.velocity_ne_m_s, alt, traj)
            res: PlanResult = planner.plan(req)
            traj = res.trajectory
            focus.append(search.focus_id)
            replans.append(ReplanRecord(t, res.ok, res.status, res.solve_time_s, res.iterations, res.fallback,
                                        traj.duration_s, (float(traj.end[0]), float(traj.end[1]))))
            next_replan = t + period
    outcomes = []
    for st in search.states(t):
        i = st.beacon_id
        e = st.estimate
        err = float("nan") if e is None else float(np.hypot(e.north_m - targets[i, 0],
                                                            e.east_m - targets[i, 1]))
        outcomes.append(BeaconOutcome(
            beacon_id=i, target_ne_m=(float(targets[i, 0]), float(targets[i, 1])),
            localized=st.localized_at_s is not None, time_to_localize_s=st.localized_at_s,
            estimate_ne_m=None if e is None else (e.north_m, e.east_m),
            sigma_m=float("nan") if e is None else float(e.sigma_m), error_m=err))
    return MultiSimResult(beacons=tuple(outcomes), time_s=float(t), replans=tuple(replans),
                          times_s=np.array(times), path_ne_m=np.array(path),
                          estimates_ne_m=np.array(ests, dtype=float), focus=tuple(focus))
