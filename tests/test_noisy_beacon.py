"""A noisy beacon: the vehicle keeps gaining information until the termination rule holds.

With the default configuration (max_sigma 0.27 m at 10 m altitude) a beacon of sigma >= 1 m
used to leave the vehicle parked over its estimate until t_max, the 1-sigma radius stuck at
0.27-0.29 m: a range taken from straight above carries no horizontal information. Seeds chosen
before looking at any result.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.maths import density
from companion.planning import Planner, PlanRequest
from companion.study.sim import simulate

REPO = Path(__file__).resolve().parents[1]
TARGET = (-25.0, 15.0)


def _cfg(name: str, sigma: float) -> Config:
    return replace_path(load_config(REPO / "configs" / name), "measurement.sigma_m", sigma)


@pytest.mark.parametrize(("name", "sigma", "seed"), [
    ("default.yaml", 1.0, 11), ("default.yaml", 1.0, 12), ("default.yaml", 1.0, 13),
    ("px4.yaml", 1.5, 11),
])
def test_noisy_beacon_localizes_before_t_max(name: str, sigma: float, seed: int) -> None:
    cfg = _cfg(name, sigma)
    res = simulate(cfg, TARGET, seed)
    assert res.localized, f"not localized by t_max; final 1-sigma {res.estimate_sigma_m:.3f} m"
    assert res.time_s < cfg.termination.max_time_s
    assert res.estimate_sigma_m <= cfg.termination.max_sigma_m
    assert res.eloc_final_m < cfg.termination.radius_m


def _parked_request(cfg: Config, cov: np.ndarray) -> PlanRequest:
    """At rest over the estimate, no previous plan left, the estimate just short of the goal."""
    est = np.array(TARGET)
    margin = cfg.density.margin_m
    a = cfg.area
    rng = np.random.default_rng(0)
    pts = est + 0.3 * rng.standard_normal((200, 2))
    dens = density.estimate_density(pts, (a.north_min_m - margin, a.north_max_m + margin),
                                    (a.east_min_m - margin, a.east_max_m + margin), cfg.density.max_order)
    return PlanRequest(
        t_start_s=100.0, position_ne_m=est + np.array([0.02, -0.01]), velocity_ne_m_s=np.zeros(2),
        estimate_ne_m=est, information=np.linalg.inv(cov),
        sigma_est_m=float(np.sqrt(np.max(np.linalg.eigvalsh(cov)))),
        density_params=dens.fixed_size_parameters(cfg.density.max_order),
        altitude_m=cfg.vehicle.search_altitude_m)


@pytest.mark.parametrize("kind", ["range", "rss"])
def test_planner_leaves_a_hover_short_of_the_goal(kind: str) -> None:
    cfg = _cfg("default.yaml", 1.0)
    if kind == "rss":
        cfg = replace_path(replace_path(cfg, "measurement.kind", "rss"), "measurement.rss.sigma_db", 2.0)
    planner = Planner(cfg)
    # major 1-sigma 0.273 m > max_sigma 0.27 m: what the parked runs ended with
    res = planner.plan(_parked_request(cfg, np.array([[0.0745, 0.0], [0.0, 0.0154]])))
    assert res.ok, res.status
    traj = res.trajectory
    reach = float(np.max(np.linalg.norm(traj.control_points - np.array(TARGET), axis=1)))
    assert reach > 3.0, f"the plan stays within {reach:.2f} m of the estimate (a hover)"


def test_planner_hovers_once_the_goal_is_met() -> None:
    cfg = _cfg("default.yaml", 1.0)
    res = Planner(cfg).plan(_parked_request(cfg, np.diag([0.02, 0.015])))
    assert res.ok, res.status
    reach = float(np.max(np.linalg.norm(res.trajectory.control_points - np.array(TARGET), axis=1)))
    assert reach < 1.0
    assert res.terms["to_go"] < 0.05
