"""The planner with an RSS beacon as it comes: the path loss marginalised (Schur complement),
the altitude a decision between the operator's bounds, and the finish.

- The Schur-complement information (numpy and CasADi) against the position block of the
  inverse of the full information, computed directly; a vehicle parked at one point earns
  nothing about the position once P0 is unknown, an orbit does.
- A free altitude: every solution's altitude within the bounds, the climb within the vertical
  limits (sampled densely), the horizontal limits as before; bounds that are equal give the
  fixed-altitude solution to the last bit.
- The setpoints never leave the altitude bounds; the finish flies straight to an estimate that
  meets the termination rule's precision.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from companion.app.setpoints import Commanded
from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.estimation import Estimate
from companion.maths import density, fim
from companion.maths.trajectory import Trajectory, climb_duration_s
from companion.planning import Planner, PlanRequest
from companion.search.request import make_request
from companion.search.termination import finishes
from companion.search.tracking import VehicleTrack

REPO = Path(__file__).resolve().parents[1]
UNBOUNDED_S = 600.0  # a loaded machine must not make a solve "late" here


def _rss_cfg(**overrides: object) -> Config:
    cfg = load_config(REPO / "configs" / "rss.yaml")
    cfg = replace_path(cfg, "planner.solver.max_wall_time_s", UNBOUNDED_S)
    for k, v in overrides.items():
        cfg = replace_path(cfg, k.replace("__", "."), v)
    return cfg


# ------------------------------------------------------------------ the Schur complement


def _direct_schur(points: np.ndarray, target: np.ndarray, h: float, n: float, d0: float,
                  unknown: tuple[str, ...], prior: np.ndarray, scale: float) -> np.ndarray:
    """The position block of the inverse of the full information, inverted (no closed form)."""
    rows = []
    for p in points:
        d = p - target
        r2 = float(d @ d) + h * h
        c = 10.0 * n / math.log(10.0)
        row = [c * d[0] / r2, c * d[1] / r2]
        if "p0" in unknown:
            row.append(1.0)
        if "n" in unknown:
            row.append(-10.0 * math.log10(math.sqrt(r2) / d0))
        rows.append(row)
    a = np.array(rows)
    full = prior + scale * a.T @ a
    return np.linalg.inv(np.linalg.inv(full)[:2, :2])


@pytest.mark.parametrize("unknown", [("p0",), ("n",), ("p0", "n")])
def test_schur_information_is_the_inverse_of_the_position_block(unknown: tuple[str, ...]) -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        dim = 2 + len(unknown)
        pts = rng.uniform(-30, 30, (12, 2))
        target = rng.uniform(-20, 20, 2)
        m = rng.standard_normal((dim, dim))
        prior = m @ m.T + 0.1 * np.eye(dim)
        h, n, scale = rng.uniform(3, 15), rng.uniform(1.8, 3.2), rng.uniform(0.1, 5.0)
        want = _direct_schur(pts, target, h, n, 1.0, unknown, prior, scale)
        got = fim.schur_position_information(pts, target, h, n, 1.0, unknown, prior, scale)
        np.testing.assert_allclose([got[0], got[1], got[2]], [want[0, 0], want[0, 1], want[1, 1]],
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(fim.schur_complement(prior), np.linalg.inv(np.linalg.inv(prior)[:2, :2]),
                                   rtol=1e-9)


def test_schur_information_symbolic_equals_numeric() -> None:
    rng = np.random.default_rng(4)
    unknown = ("p0", "n")
    pts_s, tgt_s = ca.SX.sym("pts", 12, 2), ca.SX.sym("t", 2, 1)
    h_s, n_s, prior_s, sc_s = ca.SX.sym("h"), ca.SX.sym("n"), ca.SX.sym("prior", 4, 4), ca.SX.sym("s")
    out = fim.schur_position_information(pts_s, tgt_s, h_s, n_s, 1.0, unknown, prior_s, sc_s)
    f = ca.Function("schur", [pts_s, tgt_s, h_s, n_s, prior_s, sc_s], list(out))
    pts, target = rng.uniform(-30, 30, (12, 2)), rng.uniform(-20, 20, 2)
    m = rng.standard_normal((4, 4))
    prior = m @ m.T + 0.1 * np.eye(4)
    want = fim.schur_position_information(pts, target, 7.0, 2.4, 1.0, unknown, prior, 2.0)
    got = [float(v) for v in f(pts, target, 7.0, 2.4, prior, 2.0)]
    np.testing.assert_allclose(got, [float(w) for w in want], rtol=1e-10)


def test_parking_earns_no_position_information_once_p0_is_unknown_an_orbit_does() -> None:
    target = np.array([0.0, 0.0])
    prior = np.diag([1e-3, 1e-3, 1e-9])  # next to nothing known, P0 above all
    parked = np.tile([[10.0, 0.0]], (12, 1))
    angles = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    orbit = 10.0 * np.column_stack([np.cos(angles), np.sin(angles)])
    known = fim.fim_matrix(parked, target, 10.0, fim.FimModel(kind="rss", sigma=1.0, path_loss_exponent=2.4))
    p = fim.schur_position_information(parked, target, 10.0, 2.4, 1.0, ("p0",), prior, 1.0)
    o = fim.schur_position_information(orbit, target, 10.0, 2.4, 1.0, ("p0",), prior, 1.0)
    assert known[0, 0] > 1.0  # with P0 known, the parked point tells the range well
    assert p[0] < 1e-2  # with P0 unknown, it tells nothing P0 does not explain
    assert min(np.linalg.eigvalsh([[o[0], o[1]], [o[1], o[2]]])) > 1.0


# ------------------------------------------------------------------ the climb


def test_climb_keeps_within_the_vertical_limits_and_reaches_the_altitude() -> None:
    cp = np.zeros((8, 2))
    cases = ((-10.0, -4.0, 1.0, 1.0), (-4.0, -15.0, 0.7, 2.0), (-10.0, -9.5, 1.0, 0.5))
    for from_down, to_down, v, a in cases:
        traj = Trajectory(cp, 3.0, 13.0, to_down).with_climb(from_down, v, a)
        d = climb_duration_s(to_down - from_down, v, a)
        t = np.linspace(3.0, 3.0 + d + 2.0, 4001)
        samples = [traj.sample(float(x)) for x in t]
        down = np.array([s.down_m for s in samples])
        vd = np.array([s.vd_m_s for s in samples])
        ad = np.array([s.ad_m_s2 for s in samples])
        assert down[0] == from_down and down[-1] == to_down
        assert np.max(np.abs(vd)) <= v * (1 + 1e-9) and np.max(np.abs(ad)) <= a * (1 + 1e-9)
        np.testing.assert_allclose(np.gradient(down, t)[5:-5], vd[5:-5], atol=2e-3)
        rest = traj.split_at(5.0)
        assert rest.sample(6.0).down_m == traj.sample(6.0).down_m
    flat = Trajectory(cp, 0.0, 5.0, -10.0)
    assert flat.with_climb(-10.0, 1.0, 1.0) is flat


# ------------------------------------------------------------------ the altitude decision


def _request(rng: np.random.Generator, cfg: Config, planner: Planner, altitude_m: float) -> PlanRequest:
    a = cfg.area
    p0 = rng.uniform([a.north_min_m + 1, a.east_min_m + 1], [a.north_max_m - 1, a.east_max_m - 1])
    target = rng.uniform([a.north_min_m, a.east_min_m], [a.north_max_m, a.east_max_m])
    ests = target + rng.uniform(0.1, 4.0) * rng.standard_normal((int(rng.integers(10, 200)), 2))
    dens = density.estimate_density(ests, planner.domain_n, planner.domain_e, cfg.density.max_order)
    sig = rng.uniform(0.3, 5.0)
    full = np.diag([1 / sig**2, 1 / sig**2, 1 / rng.uniform(0.5, 8.0) ** 2, 1 / rng.uniform(0.02, 0.6) ** 2])
    return PlanRequest(t_start_s=10.0, position_ne_m=p0, velocity_ne_m_s=rng.uniform(-0.5, 0.5, 2),
                       estimate_ne_m=target, information=fim.schur_complement(full), sigma_est_m=sig,
                       density_params=dens.fixed_size_parameters(cfg.density.max_order),
                       altitude_m=altitude_m, full_information=full,
                       path_loss_exponent=float(rng.uniform(1.8, 3.2)))


def test_free_altitude_stays_within_the_bounds_and_the_limits() -> None:
    cfg = _rss_cfg(vehicle__min_altitude_m=4.0, vehicle__max_altitude_m=15.0)
    planner = Planner(cfg)
    rng = np.random.default_rng(11)
    chosen = []
    for _ in range(12):
        req = _request(rng, cfg, planner, float(rng.uniform(4.0, 15.0)))
        res = planner.plan(req)
        assert res.ok, res.status
        traj = res.trajectory
        h = -traj.down_m
        assert 4.0 - 1e-9 <= h <= 15.0 + 1e-9
        chosen.append(h)
        t = np.linspace(traj.t0_s, traj.t0_s + 40.0, 801)
        samples = [traj.sample(float(x)) for x in t]
        down = np.array([s.down_m for s in samples])
        assert down[0] == pytest.approx(-req.altitude_m)
        assert np.all(down <= -4.0 + 1e-9) and np.all(down >= -15.0 - 1e-9)
        assert max(abs(s.vd_m_s) for s in samples) <= cfg.vehicle.max_vertical_speed_m_s * (1 + 1e-9)
        v = traj.velocities(np.linspace(traj.t0_s, traj.tf_s, 2000))
        assert np.max(np.linalg.norm(v, axis=1)) <= cfg.vehicle.max_speed_m_s * (1 + 1e-6)
    # the information per reading grows as the range shrinks: most plans go low
    assert np.median(chosen) < 6.0


def test_equal_altitude_bounds_give_the_fixed_altitude_solution_exactly() -> None:
    fixed = Planner(_rss_cfg(vehicle__min_altitude_m=None, vehicle__max_altitude_m=None))
    pinned = Planner(_rss_cfg(vehicle__min_altitude_m=10.0, vehicle__max_altitude_m=10.0))
    rng = np.random.default_rng(5)
    for _ in range(4):
        req = _request(rng, fixed.cfg, fixed, 10.0)
        a, b = fixed.plan(req), pinned.plan(req)
        assert a.ok and b.ok
        assert np.array_equal(a.trajectory.control_points, b.trajectory.control_points)
        assert a.trajectory.tf_s == b.trajectory.tf_s and b.trajectory.down_m == -10.0
        assert b.trajectory.climb_from_down_m is None


def test_explore_legs_keep_the_altitude() -> None:
    cfg = _rss_cfg(vehicle__min_altitude_m=4.0, vehicle__max_altitude_m=15.0)
    planner = Planner(cfg)
    req = dataclasses.replace(_request(np.random.default_rng(2), cfg, planner, 12.0), explore=True)
    res = planner.plan(req)
    assert res.ok and res.trajectory.down_m == -12.0


def test_known_path_loss_and_no_full_information_still_plan() -> None:
    cfg = _rss_cfg(measurement__rss__p0_spread_db=0.0, measurement__rss__path_loss_exponent_spread=0.0)
    planner = Planner(cfg)
    req = _request(np.random.default_rng(8), cfg, planner, 10.0)
    assert planner.plan(dataclasses.replace(req, full_information=None)).ok
    unknown = Planner(_rss_cfg())
    assert unknown.plan(dataclasses.replace(req, full_information=None, path_loss_exponent=None)).ok


# ------------------------------------------------------------------ setpoints and the finish


def test_setpoints_stay_within_the_altitude_bounds() -> None:
    cfg = _rss_cfg(vehicle__min_altitude_m=4.0, vehicle__max_altitude_m=15.0)
    now = [0.0]
    cmd = Commanded(cfg, VehicleTrack(), lambda: now[0], cfg.vehicle.search_altitude_m)
    cmd.set(Trajectory(np.zeros((8, 2)), 0.0, 10.0, -30.0).with_climb(-10.0, 1.0, 1.0))
    downs = []
    for t in np.linspace(0.0, 40.0, 401):
        now[0] = float(t)
        sp = cmd.setpoint(float(t))
        assert sp is not None
        downs.append(sp.down_m)
    assert min(downs) == -15.0 and max(downs) <= -10.0 + 1e-12
    assert cmd.clamped > 0
    assert cmd.altitude_at(40.0) == 15.0


def _estimate(sigma: float, n: int = 100, ambiguous: bool = False) -> Estimate:
    return Estimate(north_m=14.0, east_m=-23.0, cov=sigma**2 * np.eye(2), n_measurements=n, time_s=100.0,
                    converged=not ambiguous, rejected=0, ambiguous=ambiguous, path_loss_exponent=2.4)


def test_the_finish_flies_straight_to_an_estimate_precise_enough() -> None:
    cfg = _rss_cfg()
    max_sigma = cfg.termination.max_sigma_m
    assert finishes(cfg, _estimate(0.9 * max_sigma))
    assert not finishes(cfg, _estimate(1.1 * max_sigma))
    assert not finishes(cfg, _estimate(0.9 * max_sigma, ambiguous=True))
    assert not finishes(cfg, _estimate(0.9 * max_sigma, n=cfg.termination.min_measurements - 1))
    assert not finishes(replace_path(cfg, "planner.finish", "never"), _estimate(0.9 * max_sigma))
    rng_cfg = replace_path(cfg, "measurement.kind", "range")
    assert not finishes(rng_cfg, _estimate(0.1))
    assert finishes(replace_path(rng_cfg, "planner.finish", "always"), _estimate(0.1))

    planner = Planner(cfg)
    ests = np.array([[14.0, -23.0]] * 20) + np.random.default_rng(1).normal(size=(20, 2))
    dens = density.estimate_density(ests, planner.domain_n, planner.domain_e, cfg.density.max_order)
    pos, vel = np.array([22.0, -17.0]), np.array([0.0, 0.8])
    # a loop around the estimate: the plan being flown
    angles = np.linspace(0, 2 * np.pi, 8)
    loop = Trajectory(np.array([14.0, -23.0]) + 9.0 * np.column_stack([np.cos(angles), np.sin(angles)]),
                      95.0, 125.0, -10.0)
    req = make_request(cfg, 100.0, pos, vel, _estimate(0.9 * max_sigma), dens, 10.0, loop)
    assert req.explore and req.previous is None
    res = planner.plan(req)
    assert res.ok
    end = res.trajectory.end
    assert math.hypot(end[0] - 14.0, end[1] - -23.0) < 0.5 * cfg.termination.radius_m
    dist = math.hypot(pos[0] - 14.0, pos[1] - -23.0)
    # about the straight flight at v_max, with the turn from the current velocity
    assert res.trajectory.duration_s < dist / cfg.vehicle.max_speed_m_s + 8.0
    req = make_request(cfg, 100.0, pos, vel, _estimate(1.5 * max_sigma), dens, 10.0, loop)
    assert not req.explore and req.previous is loop
