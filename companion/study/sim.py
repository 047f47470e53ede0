"""Closed-loop simulation without MAVLink: ideal tracking, simulated beacon, estimator, replanning.

The vehicle follows each planned trajectory exactly (paper's assumption of a tracking
autopilot). Beacon measurements arrive at ``measurement.rate_hz``, taken where the vehicle is,
drawn from the configured model (RSS: or from ``sim.truth_*``, a beacon whose path loss the
configuration only has priors for, with log-normal shadowing correlated over the position if
``sim.truth_shadowing_db`` > 0, drawn from its own generator ``default_rng([seed, 1])`` so that
the noise is the same with and without it); the vehicle's altitude is the one its trajectory
flies (``down_m``); the search itself (estimator, density history, plan
request, termination test) is the :class:`companion.search.pipeline.SearchPipeline` the live
mission uses. Every ``replan_period_s`` the planner solves from the state at that time. The
mission ends when the vehicle is within ``termination.radius_m`` of its *own* estimate and the
estimate's 1-sigma radius is below ``termination.max_sigma_m`` (the truth is never consulted),
or at ``termination.max_time_s``.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from companion.config import Config
from companion.estimation import Estimate, Measurement
from companion.maths import density
from companion.maths.bernstein import FloatArray
from companion.maths.measurement import MeasurementModel, RssModel
from companion.maths.trajectory import Trajectory, hover
from companion.planning import Planner, PlanResult
from companion.search.pipeline import SearchPipeline
from companion.study.shadowing import Shadowing

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ReplanRecord:
    time_s: float
    ok: bool
    status: str
    solve_time_s: float
    iterations: int
    fallback: str
    horizon_s: float
    end_ne_m: tuple[float, float]


@dataclass(frozen=True, slots=True)
class SimResult:
    localized: bool
    time_s: float
    target_ne_m: tuple[float, float]
    estimate_ne_m: tuple[float, float] | None
    estimate_sigma_m: float
    eloc_final_m: float
    eloc_20_m: float
    replans: tuple[ReplanRecord, ...]
    times_s: FloatArray
    path_ne_m: FloatArray
    estimates_ne_m: FloatArray  # NaN rows before the first estimate
    errors_m: FloatArray
    last_density: density.Density2D | None
    trajectories: tuple[Trajectory, ...] = field(default=(), repr=False)

    @property
    def solve_times_s(self) -> list[float]:
        return [r.solve_time_s for r in self.replans]

    def summary(self) -> dict[str, object]:
        st = np.array(self.solve_times_s) if self.replans else np.zeros(1)
        return {
            "localized": self.localized,
            "time_to_localize_s": self.time_s if self.localized else None,
            "t_f_s": self.time_s,
            "target": {"north_m": self.target_ne_m[0], "east_m": self.target_ne_m[1]},
            "estimate": None if self.estimate_ne_m is None else
            {"north_m": self.estimate_ne_m[0], "east_m": self.estimate_ne_m[1],
             "sigma_m": self.estimate_sigma_m},
            "eloc_tf_m": self.eloc_final_m,
            "eloc_20s_m": self.eloc_20_m,
            "replans": len(self.replans),
            "planner_failures": sum(not r.ok for r in self.replans),
            "solve_time_ms": {"median": float(np.median(st) * 1e3), "p95": float(np.percentile(st, 95) * 1e3),
                              "max": float(np.max(st) * 1e3)},
            "solve_times_s": self.solve_times_s,
        }


def _truth_model(cfg: Config, model: MeasurementModel) -> MeasurementModel:
    """The simulated beacon: the configured model, or for RSS the ``sim.truth_*`` path loss."""
    sc = cfg.sim
    if not isinstance(model, RssModel) or (
            sc.truth_p0_dbm is None and sc.truth_path_loss_exponent is None and sc.truth_sigma_db is None):
        return model
    return dataclasses.replace(
        model,
        p0_dbm=model.p0_dbm if sc.truth_p0_dbm is None else sc.truth_p0_dbm,
        path_loss_exponent=model.path_loss_exponent if sc.truth_path_loss_exponent is None
        else sc.truth_path_loss_exponent,
        sigma_db=model.sigma_db if sc.truth_sigma_db is None else sc.truth_sigma_db)


def simulate(cfg: Config, target_ne_m: tuple[float, float], seed: int, *,
             planner: Planner | None = None, keep_trajectories: bool = False) -> SimResult:
    """Run one closed-loop mission. Deterministic for (cfg, target, seed)."""
    rng = np.random.default_rng(seed)
    planner = planner if planner is not None else Planner(cfg)
    search = SearchPipeline(cfg)
    model = search.model
    truth = _truth_model(cfg, model)
    shadowing = None
    if isinstance(truth, RssModel) and cfg.sim.truth_shadowing_db > 0.0:
        shadowing = Shadowing(cfg.sim.truth_shadowing_db, cfg.sim.truth_shadowing_m,
                              np.random.default_rng([seed, 1]))
    alt = cfg.vehicle.search_altitude_m
    target = np.asarray(target_ne_m, dtype=float)
    start = np.array([cfg.vehicle.start_north_m, cfg.vehicle.start_east_m])
    traj: Trajectory = hover(start, 0.0, cfg.planner.replan_period_s, -alt)
    dt_meas = 1.0 / cfg.measurement.rate_hz
    period = cfg.planner.replan_period_s
    t_max = cfg.termination.max_time_s
    n_steps = int(np.floor(t_max / dt_meas + 1e-9)) + 1

    times: list[float] = []
    path: list[FloatArray] = []
    ests: list[tuple[float, float]] = []
    replans: list[ReplanRecord] = []
    trajs: list[Trajectory] = []
    est: Estimate | None = None
    next_replan = 0.0
    localized = False
    t = 0.0
    last_density: density.Density2D | None = None
    for k in range(n_steps):
        t = k * dt_meas
        s = traj.sample(t)
        pos = s.position_ne_m
        down = s.down_m  # the plan's altitude (fixed, or chosen within vehicle.*_altitude_m)
        # measurement at the current position
        sensor = np.array([pos[0], pos[1], down])
        z_true = truth.predict(sensor, target)
        if shadowing is not None:
            z_true = z_true + float(shadowing.at(sensor))
        noise = truth.sigma * rng.standard_normal()
        z = z_true + noise
        out = search.add_paired(Measurement(time_s=t, sensor_north_m=float(pos[0]),
                                            sensor_east_m=float(pos[1]), sensor_down_m=float(down),
                                            value=float(z), kind=model.kind))
        est = search.estimate
        if not out.accepted and est is not None:
            # unlike the mission, one estimate a step: a rejected reading repeats the last one
            search.history.add(est)
        times.append(t)
        path.append(pos.copy())
        ests.append((est.north_m, est.east_m) if est is not None else (np.nan, np.nan))
        if search.is_localized(pos):
            localized = True
            break
        if t + 1e-9 >= next_replan and est is not None:
            req = search.plan_request(t, pos, s.velocity_ne_m_s, -float(down), traj)
            last_density = search.last_density
            res: PlanResult = planner.plan(req)
            traj = res.trajectory
            if keep_trajectories:
                trajs.append(traj)
            replans.append(ReplanRecord(t, res.ok, res.status, res.solve_time_s, res.iterations, res.fallback,
                                        traj.duration_s, (float(traj.end[0]), float(traj.end[1]))))
            next_replan = t + period
    times_a = np.array(times)
    ests_a = np.array(ests)
    errors = np.hypot(ests_a[:, 0] - target[0], ests_a[:, 1] - target[1])
    final_err = float(errors[-1]) if est is not None else float("nan")
    i20 = int(np.searchsorted(times_a, 20.0 - 1e-9))
    e20 = float(errors[min(i20, len(errors) - 1)])
    return SimResult(
        localized=localized, time_s=float(t), target_ne_m=(float(target[0]), float(target[1])),
        estimate_ne_m=None if est is None else (est.north_m, est.east_m),
        estimate_sigma_m=float("nan") if est is None else float(est.sigma_m),
        eloc_final_m=final_err, eloc_20_m=e20, replans=tuple(replans), times_s=times_a,
        path_ne_m=np.array(path), estimates_ne_m=ests_a, errors_m=errors, last_density=last_density,
        trajectories=tuple(trajs))
