"""Planner outputs checked by dense sampling over many random problems (DESIGN "Tests").

Every solved trajectory must respect, at 2000 samples: speed <= v_max, acceleration <= a_max,
clearance >= obstacle radius + d_safe, the search-area box, and the boundary conditions
p(t_i) = p0, v(t_i) = v0. Failures must fall back to finite trajectories that also respect the
limits (the previous plan's rest, or a braking trajectory).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from companion.config import Config, config_from_dict, replace_path
from companion.config.loader import load_config
from companion.maths import density
from companion.maths.trajectory import Trajectory
from companion.planning import Planner, PlanRequest, brake_trajectory

REPO = Path(__file__).resolve().parents[1]

OBSTACLES = [{"north_m": 12.0, "east_m": 8.0, "radius_m": 3.0},
             {"north_m": -15.0, "east_m": -10.0, "radius_m": 4.0}]
TOL = 1e-6


UNBOUNDED_S = 600.0
"""planner.solver.max_wall_time_s in these tests: a solve slower than the configured limit counts
as failed ("late"), which is the planner's rule under real time, not what these tests check (the
late rule has its own test); a loaded machine must not fail them."""


def _cfg(**overrides: object) -> Config:
    cfg = load_config(REPO / "configs" / "paper.yaml")
    cfg = replace_path(cfg, "area.obstacles", OBSTACLES)
    cfg = replace_path(cfg, "planner.solver.max_wall_time_s", UNBOUNDED_S)
    for k, v in overrides.items():
        cfg = replace_path(cfg, k.replace("__", "."), v)
    return cfg


@pytest.fixture(scope="module")
def planner() -> Planner:
    return Planner(_cfg())


def _free_point(rng: np.random.Generator, cfg: Config, margin: float = 1.0) -> np.ndarray:
    a = cfg.area
    while True:
        p = np.array([rng.uniform(a.north_min_m + margin, a.north_max_m - margin),
                      rng.uniform(a.east_min_m + margin, a.east_max_m - margin)])
        if all(math.hypot(p[0] - o.north_m, p[1] - o.east_m) > o.radius_m + a.safe_distance_m + 1.0
               for o in a.obstacles):
            return p


def random_request(rng: np.random.Generator, planner: Planner, cfg: Config,
                   previous: Trajectory | None = None) -> PlanRequest:
    p0 = _free_point(rng, cfg)
    ang = rng.uniform(0, 2 * np.pi)
    speed = rng.uniform(0, cfg.vehicle.max_speed_m_s)
    v0 = speed * np.array([np.cos(ang), np.sin(ang)])
    target = _free_point(rng, cfg, margin=0.0)
    spread = rng.uniform(0.05, 5.0)
    n = int(rng.integers(3, 200))
    ests = target + spread * rng.standard_normal((n, 2))
    dens = density.estimate_density(ests, planner.domain_n, planner.domain_e, cfg.density.max_order)
    sig = rng.uniform(0.05, 10.0)
    info = np.eye(2) / sig**2
    return PlanRequest(t_start_s=float(rng.uniform(0, 100)), position_ne_m=p0, velocity_ne_m_s=v0,
                       estimate_ne_m=target, information=info, sigma_est_m=sig,
                       density_params=dens.fixed_size_parameters(cfg.density.max_order),
                       altitude_m=cfg.vehicle.search_altitude_m, previous=previous)


def check_trajectory(traj: Trajectory, cfg: Config, req: PlanRequest, *, boundary: bool = True) -> None:
    t = np.linspace(traj.t0_s, traj.tf_s, 2000)
    p = traj.positions(t)
    v = traj.velocities(t)
    a = traj.accelerations(t)
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))
    vmax, amax = cfg.vehicle.max_speed_m_s, cfg.vehicle.max_accel_m_s2
    assert np.max(np.linalg.norm(v, axis=1)) <= vmax * (1 + 1e-6) + TOL
    assert np.max(np.linalg.norm(a, axis=1)) <= amax * (1 + 1e-6) + TOL
    ar = cfg.area
    # c_1 may stand outside the box by at most T v0 / m, c_2..c_m may not
    slack = float(np.hypot(*req.velocity_ne_m_s)) * traj.duration_s / traj.order + TOL
    assert np.all(p[:, 0] >= ar.north_min_m - slack) and np.all(p[:, 0] <= ar.north_max_m + slack)
    assert np.all(p[:, 1] >= ar.east_min_m - slack) and np.all(p[:, 1] <= ar.east_max_m + slack)
    for o in ar.obstacles:
        d = np.hypot(p[:, 0] - o.north_m, p[:, 1] - o.east_m)
        assert np.min(d) >= o.radius_m + ar.safe_distance_m - 1e-5
    if boundary:
        s0 = traj.sample(req.t_start_s)
        np.testing.assert_allclose(s0.position_ne_m, req.position_ne_m, atol=1e-9)
        v0 = np.asarray(req.velocity_ne_m_s)
        limit = 0.995 * vmax
        if np.hypot(*v0) > limit:
            v0 = v0 * limit / np.hypot(*v0)
        np.testing.assert_allclose(s0.velocity_ne_m_s, v0, atol=1e-9)
        assert traj.t0_s == req.t_start_s
        assert traj.duration_s >= cfg.planner.min_horizon_s - 1e-9


def test_random_problems_respect_limits_obstacles_box_and_boundary_conditions(planner: Planner) -> None:
    cfg = planner.cfg
    rng = np.random.default_rng(20261213)
    solved = 0
    for _ in range(60):
        req = random_request(rng, planner, cfg)
        res = planner.plan(req)
        check_trajectory(res.trajectory, cfg, req, boundary=res.fallback != "brake")
        solved += res.ok
    assert solved >= 57  # failures are allowed to fall back, but they must be rare


def test_warm_started_replans_from_a_previous_plan_stay_feasible(planner: Planner) -> None:
    cfg = planner.cfg
    rng = np.random.default_rng(7)
    req = random_request(rng, planner, cfg)
    prev = planner.plan(req).trajectory
    for _ in range(8):
        t = prev.t0_s + cfg.planner.replan_period_s
        s = prev.sample(t)
        nxt = dataclasses.replace(req, t_start_s=t, position_ne_m=s.position_ne_m,
                                  velocity_ne_m_s=s.velocity_ne_m_s, previous=prev)
        res = planner.plan(nxt)
        assert res.ok, res.status
        check_trajectory(res.trajectory, cfg, nxt)
        prev = res.trajectory
    # after several replans towards a fixed estimate, the plan ends near it
    assert math.hypot(*(prev.end - req.estimate_ne_m)) < 3.0


def test_start_at_exactly_v_max_is_not_infeasible(planner: Planner) -> None:
    """The first elevated speed coefficient equals |v0|^2: at exactly v_max the problem would be
    infeasible within tolerance unless the start speed is clamped (the issue's known trap)."""
    cfg = planner.cfg
    rng = np.random.default_rng(3)
    for _ in range(5):
        req = random_request(rng, planner, cfg)
        v = np.asarray(req.velocity_ne_m_s)
        ang = math.atan2(v[1], v[0]) if np.hypot(*v) > 0 else 0.3
        v_edge = cfg.vehicle.max_speed_m_s * np.array([math.cos(ang), math.sin(ang)])
        res = planner.plan(dataclasses.replace(req, velocity_ne_m_s=v_edge))
        assert res.ok, res.status
        check_trajectory(res.trajectory, cfg, dataclasses.replace(req, velocity_ne_m_s=v_edge))


def test_horizon_never_below_the_replan_period(planner: Planner) -> None:
    cfg = planner.cfg
    rng = np.random.default_rng(11)
    for _ in range(10):
        req = random_request(rng, planner, cfg)
        # estimate right under the vehicle: the tempting plan is a very short one
        req = dataclasses.replace(req, estimate_ne_m=np.asarray(req.position_ne_m) + 0.2)
        res = planner.plan(req)
        assert res.trajectory.duration_s >= cfg.planner.replan_period_s - 1e-9


def test_non_finite_request_falls_back_without_nan(planner: Planner) -> None:
    cfg = planner.cfg
    rng = np.random.default_rng(5)
    req = random_request(rng, planner, cfg)
    bad = dataclasses.replace(req, estimate_ne_m=np.array([np.nan, 1.0]))
    res = planner.plan(bad)
    assert not res.ok and res.fallback == "brake"
    check_trajectory(res.trajectory, cfg, req, boundary=False)
    # with a previous plan covering the start time, the fallback keeps it
    prev = planner.plan(req).trajectory
    t = prev.t0_s + 1.0
    res2 = planner.plan(dataclasses.replace(bad, t_start_s=t, previous=prev))
    assert res2.fallback == "previous"
    np.testing.assert_allclose(res2.trajectory.sample(t + 0.5).position_ne_m,
                               prev.sample(t + 0.5).position_ne_m, atol=1e-9)


def test_start_inside_an_obstacle_is_reported_not_raised(planner: Planner) -> None:
    cfg = planner.cfg
    o = cfg.area.obstacles[0]
    rng = np.random.default_rng(9)
    req = dataclasses.replace(random_request(rng, planner, cfg),
                              position_ne_m=np.array([o.north_m, o.east_m]), velocity_ne_m_s=np.zeros(2))
    res = planner.plan(req)
    assert not res.ok
    assert np.all(np.isfinite(res.trajectory.control_points))


def test_brake_trajectory_stops_within_the_acceleration_limit() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        v0 = rng.uniform(-1, 1, 2)
        amax = float(rng.uniform(0.2, 3.0))
        tr = brake_trajectory(np.zeros(2), v0, 0.0, amax, 7, -10.0)
        t = np.linspace(tr.t0_s, tr.tf_s, 1000)
        assert np.max(np.linalg.norm(tr.accelerations(t), axis=1)) <= amax * (1 + 1e-9)
        np.testing.assert_allclose(tr.velocities(np.array([tr.tf_s])), [[0.0, 0.0]], atol=1e-12)
        np.testing.assert_allclose(tr.sample(0.0).velocity_ne_m_s, v0, atol=1e-12)
    with pytest.raises(ValueError):
        brake_trajectory(np.array([np.nan, 0.0]), np.zeros(2), 0.0, 1.0, 7, -10.0)


def test_cost_terms_are_scaled_so_none_dwarfs_the_others(planner: Planner) -> None:
    """The documented scaling: at solutions of typical problems every active term is O(1..10),
    and no term is more than 100 times another active one (the raw paper terms differ by 1e4+)."""
    cfg = planner.cfg
    rng = np.random.default_rng(17)
    for _ in range(15):
        req = random_request(rng, planner, cfg)
        res = planner.plan(req)
        if not res.ok:
            continue
        terms = {k: abs(v) for k, v in res.terms.items()}
        assert all(v < 60.0 for v in terms.values()), terms
        assert terms["time"] > 0.3  # T >= 5 s is 0.5 units


def test_faithful_mode_uses_the_papers_raw_terms() -> None:
    cfg = _cfg(planner__faithful=True)
    pl = Planner(cfg)
    rng = np.random.default_rng(2)
    req = random_request(rng, pl, cfg)
    res = pl.plan(req)
    check_trajectory(res.trajectory, cfg, req, boundary=res.fallback != "brake")
    # the paper's terms: time in seconds, density as the norm of the marginals, raw det FIM
    assert res.terms["time"] == pytest.approx(res.trajectory.duration_s * cfg.planner.faithful_weights.time)
    assert res.terms["density"] <= 0.0 and res.terms["fim"] <= 0.0


def test_a_wrong_size_parameter_falls_back_instead_of_reaching_ipopt(planner: Planner) -> None:
    """A density of the wrong order is a bad request (brake), not a CasADi error out of plan()."""
    cfg = planner.cfg
    req = random_request(np.random.default_rng(6), planner, cfg)
    short = np.asarray(req.density_params)[:, :-1]
    res = planner.plan(dataclasses.replace(req, density_params=short))
    assert not res.ok and res.fallback == "brake"
    assert res.status.startswith("bad request: dens must have")
    check_trajectory(res.trajectory, cfg, req, boundary=False)


def test_stale_density_bump_triggers_a_reseed(planner: Planner) -> None:
    """A warm start that ends where the density has decayed (estimates moved away) is replaced
    by a straight line to the estimate (the issue's known trap)."""
    cfg = planner.cfg
    rng = np.random.default_rng(4)
    req = random_request(rng, planner, cfg)
    prev = planner.plan(req).trajectory
    # the estimates jump far away from where the previous plan ends
    far = -np.asarray(prev.end)
    ests = far + 0.1 * rng.standard_normal((100, 2))
    dens = density.estimate_density(ests, planner.domain_n, planner.domain_e, cfg.density.max_order)
    t = prev.t0_s + 1.0
    s = prev.sample(t)
    nxt = dataclasses.replace(req, t_start_s=t, position_ne_m=s.position_ne_m,
                              velocity_ne_m_s=s.velocity_ne_m_s, estimate_ne_m=far,
                              density_params=dens.fixed_size_parameters(cfg.density.max_order),
                              previous=prev)
    assert planner._guess.stale(prev.split_at(t).end, nxt)
    res = planner.plan(nxt)
    assert res.ok
    assert math.hypot(*(res.trajectory.end - far)) < math.hypot(*(prev.end - far))


def test_measurement_sigma_is_a_parameter_not_a_rebuild() -> None:
    cfg = config_from_dict({})
    pl = Planner(cfg)
    rng = np.random.default_rng(8)
    req = random_request(rng, pl, cfg)
    a = pl.plan(dataclasses.replace(req, measurement_sigma=0.05))
    b = pl.plan(dataclasses.replace(req, measurement_sigma=2.0))
    assert a.ok and b.ok
    assert a.terms["fim"] != pytest.approx(b.terms["fim"])


def test_concurrent_plan_calls_are_served_one_at_a_time(planner: Planner) -> None:
    """The mission's final move can call plan() while a replan still runs in the executor;
    two simultaneous calls into one CasADi solver abort the whole process. With the lock each
    thread gets the same answer as a solve on its own."""
    cfg = planner.cfg
    rng = np.random.default_rng(7)
    reqs = [random_request(rng, planner, cfg) for _ in range(4)]
    alone = [planner.plan(r) for r in reqs]
    results: dict[int, list[np.ndarray]] = {i: [] for i in range(len(reqs))}
    start = threading.Barrier(len(reqs))

    def worker(i: int) -> None:
        start.wait()
        for _ in range(3):
            results[i].append(planner.plan(reqs[i]).trajectory.control_points)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(len(reqs))]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=120)
    assert not any(th.is_alive() for th in threads)
    for i, res in enumerate(alone):
        assert len(results[i]) == 3
        for cp in results[i]:
            np.testing.assert_allclose(cp, res.trajectory.control_points, rtol=1e-9, atol=1e-9)


def test_a_solve_slower_than_the_wall_time_limit_is_a_failure_with_a_fallback() -> None:
    """planner.solver.max_wall_time_s: a limit no solve can meet makes every solve "late"."""
    cfg = _cfg(planner__solver__max_wall_time_s=1e-6)
    slow = Planner(cfg)
    res = slow.plan(random_request(np.random.default_rng(5), slow, cfg))
    assert not res.ok and res.status.startswith("late"), res.status
    assert res.fallback and np.all(np.isfinite(res.trajectory.positions(np.linspace(
        res.trajectory.t0_s, res.trajectory.t0_s + res.trajectory.duration_s, 50))))
