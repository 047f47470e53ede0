"""Closed-loop simulation without MAVLink: ideal tracking, simulated beacon, estimator, replanning.

The vehicle follows each planned trajectory exactly (paper's assumption of a tracking
autopilot). Beacon measurements arrive at ``measurement.rate_hz``; each is given to the
estimator, whose estimate joins the history used by the density. Every ``replan_period_s``
the planner solves from the state at that time. The mission ends when the vehicle is within
``termination.radius_m`` of its *own* estimate and the estimate's 1-sigma radius is below
``termination.max_sigma_m`` (the truth is never consulted), or at ``termination.max_time_s``.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from companion import density
from companion.bernstein import FloatArray
from companion.config import Config
from companion.estimator import Estimate, Measurement, TargetEstimator, make_estimator
from companion.measurement import MeasurementModel, RangeModel, RssModel
from companion.planner import Planner, PlanRequest, PlanResult
from companion.trajectory import Trajectory, hover

log = logging.getLogger(__name__)


def measurement_model(cfg: Config) -> MeasurementModel:
    """The measurement model named by the configuration."""
    mc = cfg.measurement
    if mc.kind == "rss":
        r = mc.rss
        return RssModel(p0_dbm=r.p0_dbm, path_loss_exponent=r.path_loss_exponent, d0_m=r.d0_m,
                        sigma_db=r.sigma_db, max_range_m=mc.max_range_m)
    return RangeModel(sigma_m=mc.sigma_m, max_range_m=mc.max_range_m)


def make_estimator_from_config(cfg: Config, model: MeasurementModel) -> TargetEstimator:
    """The estimator named by the configuration."""
    ec = cfg.estimator
    if ec.kind == "nls":
        return make_estimator("nls", model, gate_k=ec.gate_sigma, window_size=ec.window)
    return make_estimator("ekf", model, gate_k=ec.gate_sigma)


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


def is_localized(cfg: Config, est: Estimate | None, position_ne_m: FloatArray) -> bool:
    """The termination test: near the own estimate, and the estimate certain enough."""
    if est is None or getattr(est, "ambiguous", False):
        return False
    tc = cfg.termination
    if est.n_measurements < tc.min_measurements or est.sigma_m > tc.max_sigma_m:
        return False
    d = float(np.hypot(position_ne_m[0] - est.north_m, position_ne_m[1] - est.east_m))
    return d < tc.radius_m


def own_sigma(est: Estimate) -> float:
    """1-sigma radius of the best candidate itself: an ambiguous estimate's covariance is
    inflated by d d^T towards its mirror (d = alternative - best); the terminal pull uses the
    candidate's own spread (the information term keeps the inflated one, which is what makes the
    planner seek the measurements that tell the two apart)."""
    alt = getattr(est, "alternative_ne", None)
    if not getattr(est, "ambiguous", False) or alt is None:
        return float(est.sigma_m)
    d = np.asarray(alt, dtype=float) - np.array([est.north_m, est.east_m])
    own = np.asarray(est.cov, dtype=float) - np.outer(d, d)
    return float(np.sqrt(max(float(np.max(np.linalg.eigvalsh(0.5 * (own + own.T)))), 0.0)))


def _alternative_of(est: Estimate) -> FloatArray | None:
    alt = getattr(est, "alternative_ne", None)
    if not getattr(est, "ambiguous", False) or alt is None:
        return None
    return np.asarray(alt, dtype=float)


def information_of(est: Estimate) -> FloatArray:
    """The information matrix (inverse covariance) of an estimate, regularised."""
    cov = np.asarray(est.cov, dtype=float)
    cov = 0.5 * (cov + cov.T) + 1e-9 * np.eye(2)
    return np.linalg.inv(cov)


class DensityHistory:
    """The estimates the density is built from (all of them, or a recent window)."""

    def __init__(self, cfg: Config, domain_n: tuple[float, float], domain_e: tuple[float, float]) -> None:
        self.cfg = cfg
        self.domain_n = domain_n
        self.domain_e = domain_e
        w = cfg.density.window
        # bounded when a window is configured (a long flight keeps only what the density uses)
        self._est: deque[tuple[float, float]] = deque(maxlen=w if w > 0 else None)

    def add(self, est: Estimate) -> None:
        """Add an estimate; a first fix (the centre of a range circle, not a position of the
        target) is skipped, so that hovering or climbing in place leaves no bump at the vehicle."""
        if is_first_fix(est):
            return
        self._est.append((est.north_m, est.east_m))

    def __len__(self) -> int:
        return len(self._est)

    def density(self) -> density.Density2D:
        if not self._est:
            return density.uniform_density(self.domain_n, self.domain_e)
        arr = np.array(self._est)
        return density.estimate_density(arr, self.domain_n, self.domain_e, self.cfg.density.max_order)


def is_first_fix(est: Estimate) -> bool:
    """The estimator knows only a range circle (no baseline yet): see estimator's first-fix policy."""
    return bool(getattr(est, "ambiguous", False)) and getattr(est, "alternative_ne", None) is None \
        and not est.converged


EXPLORE_PAIR_BEARING_DEG = 45.0
"""Bearing, from straight on, of the mirror pair the first leg is bent to tell apart."""


def _explore_direction(cfg: Config, pos: FloatArray, vel: FloatArray,
                       previous: Trajectory | None) -> FloatArray:
    """The unit vector "straight on": the current velocity if moving, else the direction of the
    previous plan, else towards the centre of the search area (north when already there)."""
    a = cfg.area
    p = np.asarray(pos, dtype=float)
    d = np.asarray(vel, dtype=float)
    if float(np.hypot(*d)) < 0.2 and previous is not None:
        d = previous.end - previous.start
    if float(np.hypot(*d)) < 0.2:
        d = np.array([(a.north_min_m + a.north_max_m) / 2, (a.east_min_m + a.east_max_m) / 2]) - p
    n = float(np.hypot(*d))
    return d / n if n > 1.0 else np.array([1.0, 0.0])


def _circle_radius(est: Estimate) -> float:
    """Radius of the range circle of a first fix (its covariance is R^2 I), at least 1 m."""
    return float(np.sqrt(max(np.max(np.linalg.eigvalsh(np.asarray(est.cov))), 1.0)))


def exploration_point(cfg: Config, pos: FloatArray, vel: FloatArray, est: Estimate,
                      previous: Trajectory | None) -> FloatArray:
    """Where to fly while only a range circle is known: straight on, one replan period away.

    With a single range every point of the circle is equally likely, so any direction breaks the
    symmetry as well as another, and keeping it avoids flying back and forth. The NLP with its
    FIM term would otherwise face a rotationally symmetric problem (a continuum of optima). The
    point is at most ``v_max * replan_period_s`` ahead (or on the circle, if nearer): the leg is
    flown for one period only, and one polynomial stretched to a point 30-50 m away would still
    be ramping up to half speed when the next replan comes.
    """
    direction = _explore_direction(cfg, pos, vel, previous)
    reach = cfg.vehicle.max_speed_m_s * cfg.planner.replan_period_s
    return np.asarray(pos, dtype=float) + direction * min(_circle_radius(est), reach)


def explore_pair(cfg: Config, pos: FloatArray, vel: FloatArray, est: Estimate,
                 previous: Trajectory | None) -> FloatArray:
    """A mirror pair of the range circle across the first leg (rows: right, left of it).

    A straight leg cannot tell a target from its mirror image across the line of travel. The
    planner with its information term bends the leg so that its measurements tell this pair
    apart (``PlanRequest.explore_pair_ne``), and the first replan mostly picks the right side;
    without the FIM term the leg stays straight and the first replan picks one of two equally
    likely candidates. The pair lies at :data:`EXPLORE_PAIR_BEARING_DEG` either side of
    straight on: a pair at bearing phi is 2 R sin(phi) apart and a small bend separates their
    ranges by a part proportional to sin(phi), so the pair at 45 degrees asks for twice the
    bend that tells the pair abeam apart, and covers the half of the circle where a wrong pick
    costs most.
    """
    d = _explore_direction(cfg, pos, vel, previous)
    right = np.array([-d[1], d[0]])
    centre = np.array([est.north_m, est.east_m])
    r = _circle_radius(est)
    phi = np.radians(EXPLORE_PAIR_BEARING_DEG)
    return np.vstack([centre + r * (np.cos(phi) * d + np.sin(phi) * right),
                      centre + r * (np.cos(phi) * d - np.sin(phi) * right)])


def make_request(cfg: Config, planner: Planner, t_s: float, pos: FloatArray, vel: FloatArray,
                 est: Estimate, dens: density.Density2D, altitude_m: float,
                 previous: Trajectory | None) -> PlanRequest:
    explore = is_first_fix(est)
    if explore:
        target = exploration_point(cfg, pos, vel, est, previous)
    else:
        target = np.array([est.north_m, est.east_m])
    pair = explore_pair(cfg, pos, vel, est, previous) if explore else None
    return PlanRequest(
        t_start_s=t_s, position_ne_m=pos, velocity_ne_m_s=vel,
        estimate_ne_m=target, information=information_of(est),
        sigma_est_m=0.0 if explore else own_sigma(est),
        density_params=dens.fixed_size_parameters(cfg.density.max_order),
        altitude_m=altitude_m, previous=None if explore else previous, explore=explore,
        alternative_ne=_alternative_of(est) if not explore else None, explore_pair_ne=pair,
        measurement_sigma=cfg.measurement.rss.sigma_db if cfg.measurement.kind == "rss"
        else cfg.measurement.sigma_m)


def simulate(cfg: Config, target_ne_m: tuple[float, float], seed: int, *,
             planner: Planner | None = None, keep_trajectories: bool = False) -> SimResult:
    """Run one closed-loop mission. Deterministic for (cfg, target, seed)."""
    rng = np.random.default_rng(seed)
    planner = planner if planner is not None else Planner(cfg)
    model = measurement_model(cfg)
    estimator = make_estimator_from_config(cfg, model)
    history = DensityHistory(cfg, planner.domain_n, planner.domain_e)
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
        # measurement at the current position
        sensor = np.array([pos[0], pos[1], -alt])
        z_true = model.predict(sensor, target)
        noise = model.sigma * rng.standard_normal()
        z = z_true + noise
        estimator.update(Measurement(time_s=t, sensor_north_m=float(pos[0]), sensor_east_m=float(pos[1]),
                                     sensor_down_m=-alt, value=float(z), kind=model.kind))
        est = estimator.estimate()
        if est is not None:
            history.add(est)
        times.append(t)
        path.append(pos.copy())
        ests.append((est.north_m, est.east_m) if est is not None else (np.nan, np.nan))
        if is_localized(cfg, est, pos):
            localized = True
            break
        if t + 1e-9 >= next_replan and est is not None:
            dens = history.density()
            last_density = dens
            req = make_request(cfg, planner, t, pos, s.velocity_ne_m_s, est, dens, alt, traj)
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
